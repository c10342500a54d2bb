"""torch_adaptive: batched observer-based adaptive NN control with one Nussbaum gain, DSC, input delay and
saturation (spec: shared/spec/CONTROLLER.md), on torchdiffeq."""
