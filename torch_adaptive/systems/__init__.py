"""Floor 1: the systems to be controlled: strict-feedback plants (1), (89), (100), reference signals, delay models
tau(t), and a linear delay-differential test system. Knows nothing of controllers.

Internal: the public names are re-exported by :mod:`torch_adaptive`.
"""
