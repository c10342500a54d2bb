"""Floor 2: the controller's modules and the closed loop that wires a controller to a plant.

RBF networks (7)-(8), Nussbaum functions (5), saturation (2), the NN observer (16), DSC filters (27), gains,
compensators (63)-(74) and the assembled controllers. See docs/method.md for the equations.

Internal: the public names are re-exported by :mod:`torch_adaptive`.
"""
