"""torch_adaptive: batched observer-based adaptive NN control with one Nussbaum gain, DSC, input delay and
saturation (the method: docs/method.md), on torchdiffeq. The public API is listed here.

Names are imported on first use (PEP 562), so that ``import torch_adaptive`` (and the command line's
usage errors and ``--version``) do not import torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from ._version import __version__

if TYPE_CHECKING:  # the static public list, for type checkers and IDEs (the same names as _PUBLIC)
    from .control._actuator import Saturation as Saturation
    from .control._actuator import saturate as saturate
    from .control._closed_loop import ClosedLoop as ClosedLoop
    from .control._compensators import AdaptedInputGainTerm as AdaptedInputGainTerm
    from .control._compensators import AuxiliarySystem as AuxiliarySystem
    from .control._compensators import ExactResidual as ExactResidual
    from .control._compensators import IntegralDelayCompensator as IntegralDelayCompensator
    from .control._compensators import LiteralInputGainTerm as LiteralInputGainTerm
    from .control._compensators import NetworkResidual as NetworkResidual
    from .control._compensators import NoAuxiliarySystem as NoAuxiliarySystem
    from .control._compensators import NoDelayCompensation as NoDelayCompensation
    from .control._compensators import OpenLoopAuxiliarySystem as OpenLoopAuxiliarySystem
    from .control._controller import Measurements as Measurements
    from .control._controller import ObserverDSCController as ObserverDSCController
    from .control._controller import SquaredSurfaceCrossTerm as SquaredSurfaceCrossTerm
    from .control._controller import SurfaceCrossTerm as SurfaceCrossTerm
    from .control._filters import ExactDerivative as ExactDerivative
    from .control._filters import FirstOrderFilter as FirstOrderFilter
    from .control._gains import NussbaumLastStepGain as NussbaumLastStepGain
    from .control._gains import RegularizedInverseGain as RegularizedInverseGain
    from .control._multi_nussbaum import MultiNussbaumController as MultiNussbaumController
    from .control._nussbaum import NUSSBAUM_FUNCTIONS as NUSSBAUM_FUNCTIONS
    from .control._nussbaum import nussbaum_function as nussbaum_function
    from .control._observer import NNObserver as NNObserver
    from .control._rbf import CenteredRBF as CenteredRBF
    from .control._rbf import GridRBF as GridRBF
    from .control._rbf import RBFApproximator as RBFApproximator
    from .design._examples import EXAMPLE1 as EXAMPLE1
    from .design._examples import EXAMPLE2 as EXAMPLE2
    from .design._examples import EXAMPLES as EXAMPLES
    from .design._examples import ExampleSpec as ExampleSpec
    from .design._examples import build_example as build_example
    from .design._examples import get_example as get_example
    from .design._parameters import PARAMETERS as PARAMETERS
    from .design._parameters import Parameters as Parameters
    from .design._parameters import RunSettings as RunSettings
    from .design._population import PopulationSpec as PopulationSpec
    from .design._population import sample_population as sample_population
    from .design._registry import register_design as register_design
    from .design._registry import register_example as register_example
    from .design._registry import resolve_design as resolve_design
    from .design._registry import resolve_example as resolve_example
    from .design._variants import DELAY_ROBUST as DELAY_ROBUST
    from .design._variants import DESIGNS as DESIGNS
    from .design._variants import EXTENSIONS as EXTENSIONS
    from .design._variants import PARTS as PARTS
    from .design._variants import PROPOSED as PROPOSED
    from .design._variants import VARIANTS as VARIANTS
    from .design._variants import Design as Design
    from .design._variants import Part as Part
    from .sim._history import DelayLine as DelayLine
    from .sim._results import SimResult as SimResult
    from .sim._simulate import simulate as simulate
    from .studies._accuracy import AccuracyWarning as AccuracyWarning
    from .studies._accuracy import StepChoice as StepChoice
    from .studies._accuracy import StepError as StepError
    from .studies._accuracy import choose_step as choose_step
    from .studies._accuracy import estimate_error as estimate_error
    from .studies._refine import RefineResult as RefineResult
    from .studies._refine import refine as refine
    from .systems._dde import LinearDDE as LinearDDE
    from .systems._delays import ConstantDelay as ConstantDelay
    from .systems._delays import TimeVaryingDelay as TimeVaryingDelay
    from .systems._plants import ChainBenchmarkPlant as ChainBenchmarkPlant
    from .systems._plants import CSTRPlant as CSTRPlant
    from .systems._plants import Example1Plant as Example1Plant
    from .systems._plants import StrictFeedbackPlant as StrictFeedbackPlant

_PUBLIC = {  # name -> the module that defines it
    "Saturation": "control._actuator",
    "saturate": "control._actuator",
    "ClosedLoop": "control._closed_loop",
    "AdaptedInputGainTerm": "control._compensators",
    "AuxiliarySystem": "control._compensators",
    "ExactResidual": "control._compensators",
    "IntegralDelayCompensator": "control._compensators",
    "LiteralInputGainTerm": "control._compensators",
    "NetworkResidual": "control._compensators",
    "NoAuxiliarySystem": "control._compensators",
    "NoDelayCompensation": "control._compensators",
    "OpenLoopAuxiliarySystem": "control._compensators",
    "Measurements": "control._controller",
    "ObserverDSCController": "control._controller",
    "SquaredSurfaceCrossTerm": "control._controller",
    "SurfaceCrossTerm": "control._controller",
    "ExactDerivative": "control._filters",
    "FirstOrderFilter": "control._filters",
    "NussbaumLastStepGain": "control._gains",
    "RegularizedInverseGain": "control._gains",
    "MultiNussbaumController": "control._multi_nussbaum",
    "NUSSBAUM_FUNCTIONS": "control._nussbaum",
    "nussbaum_function": "control._nussbaum",
    "NNObserver": "control._observer",
    "CenteredRBF": "control._rbf",
    "GridRBF": "control._rbf",
    "RBFApproximator": "control._rbf",
    "EXAMPLE1": "design._examples",
    "EXAMPLE2": "design._examples",
    "EXAMPLES": "design._examples",
    "ExampleSpec": "design._examples",
    "build_example": "design._examples",
    "get_example": "design._examples",
    "PARAMETERS": "design._parameters",
    "Parameters": "design._parameters",
    "RunSettings": "design._parameters",
    "PopulationSpec": "design._population",
    "sample_population": "design._population",
    "register_design": "design._registry",
    "register_example": "design._registry",
    "resolve_design": "design._registry",
    "resolve_example": "design._registry",
    "DELAY_ROBUST": "design._variants",
    "DESIGNS": "design._variants",
    "Design": "design._variants",
    "EXTENSIONS": "design._variants",
    "PARTS": "design._variants",
    "PROPOSED": "design._variants",
    "Part": "design._variants",
    "VARIANTS": "design._variants",
    "DelayLine": "sim._history",
    "SimResult": "sim._results",
    "simulate": "sim._simulate",
    "AccuracyWarning": "studies._accuracy",
    "StepChoice": "studies._accuracy",
    "StepError": "studies._accuracy",
    "choose_step": "studies._accuracy",
    "estimate_error": "studies._accuracy",
    "RefineResult": "studies._refine",
    "refine": "studies._refine",
    "LinearDDE": "systems._dde",
    "ConstantDelay": "systems._delays",
    "TimeVaryingDelay": "systems._delays",
    "CSTRPlant": "systems._plants",
    "ChainBenchmarkPlant": "systems._plants",
    "Example1Plant": "systems._plants",
    "StrictFeedbackPlant": "systems._plants",
}
__all__ = sorted(_PUBLIC) + ["__version__"]


def __getattr__(name: str):
    """The public name ``name``, imported from its module on first use."""
    if name in _PUBLIC:
        value = getattr(importlib.import_module(f"torch_adaptive.{_PUBLIC[name]}"), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
