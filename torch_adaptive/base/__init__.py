"""Floor 0: what every layer shares: stateful-module bookkeeping, the simulator's protocols, argument checks.

Internal: the public names are re-exported by :mod:`torch_adaptive`. Imports nothing of the package above it.
"""
