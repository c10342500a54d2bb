"""Floor 3: designs and their parameters: the typed parameter records, the designs made of parts (the variants),
the examples (parameter sets, population rules), config files, and the paper's design checks.

Internal: the public names are re-exported by :mod:`torch_adaptive`.
"""
