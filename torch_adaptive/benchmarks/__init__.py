"""Floor 6: speed and work-precision benchmarks, and the independent scipy baseline they compare against.

Internal: ``torch-adaptive bench`` runs them.
"""
