"""torch_adaptive: batched observer-based adaptive NN control with one Nussbaum gain, DSC, input delay and
saturation (spec: shared/spec/CONTROLLER.md), on torchdiffeq. The public API is listed here.

Names are imported on first use (PEP 562), so that ``import torch_adaptive`` (and the command line's
usage errors and ``--version``) do not import torch.
"""

from __future__ import annotations

import importlib
import sys
import types

__version__ = "0.1.0"

_PUBLIC = {  # name -> the module that defines it
    "AccuracyWarning": "accuracy",
    "StepChoice": "accuracy",
    "StepError": "accuracy",
    "choose_step": "accuracy",
    "estimate_error": "accuracy",
    "Saturation": "actuator",
    "saturate": "actuator",
    "ClosedLoop": "closed_loop",
    "AdaptedInputGainTerm": "compensators",
    "AuxiliarySystem": "compensators",
    "ExactResidual": "compensators",
    "IntegralDelayCompensator": "compensators",
    "LiteralInputGainTerm": "compensators",
    "NetworkResidual": "compensators",
    "NoAuxiliarySystem": "compensators",
    "NoDelayCompensation": "compensators",
    "OpenLoopAuxiliarySystem": "compensators",
    "Measurements": "controller",
    "ObserverDSCController": "controller",
    "SquaredSurfaceCrossTerm": "controller",
    "SurfaceCrossTerm": "controller",
    "LinearDDE": "dde",
    "ConstantDelay": "delay",
    "DelayLine": "delay",
    "TimeVaryingDelay": "delay",
    "EXAMPLES": "examples",
    "build_example": "examples",
    "get_example": "examples",
    "ExactDerivative": "filters",
    "FirstOrderFilter": "filters",
    "NussbaumLastStepGain": "gains",
    "RegularizedInverseGain": "gains",
    "MultiNussbaumController": "multi_nussbaum",
    "NUSSBAUM_FUNCTIONS": "nussbaum",
    "nussbaum_function": "nussbaum",
    "NNObserver": "observer",
    "PARAMETERS": "parameters",
    "Parameters": "parameters",
    "RunSettings": "parameters",
    "ChainBenchmarkPlant": "plants",
    "CSTRPlant": "plants",
    "Example1Plant": "plants",
    "StrictFeedbackPlant": "plants",
    "CenteredRBF": "rbf",
    "GridRBF": "rbf",
    "RBFApproximator": "rbf",
    "SimResult": "results",
    "simulate": "simulate",
    "VARIANTS": "variants",
    "DESIGNS": "variants",
    "Design": "variants",
    "PARTS": "variants",
    "Part": "variants",
}
__all__ = sorted(_PUBLIC) + ["__version__"]


def __getattr__(name: str):
    """The public name ``name``, imported from its module on first use."""
    if name in _PUBLIC:
        value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))


class _Package(types.ModuleType):
    """The package module: a public name that is also a submodule's name (``simulate``) stays the function.

    Importing a submodule binds it on its package (``torch_adaptive.simulate = <module>``) once it has run;
    an eager ``from .simulate import simulate`` used to rebind the function afterwards, and this keeps the
    same result when the function is imported lazily.
    """

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, types.ModuleType) and _PUBLIC.get(name) == name and hasattr(value, name):
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
