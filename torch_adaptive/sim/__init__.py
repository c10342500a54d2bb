"""Floor 4: the batched simulator: fixed-grid Runge-Kutta on torchdiffeq or a fused loop, the delay history,
online metrics, results, and process-parallel runs.

Internal: the public names are re-exported by :mod:`torch_adaptive`.
"""
