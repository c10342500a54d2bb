"""torch_adaptive: batched observer-based adaptive NN control with one Nussbaum gain, DSC, input delay and
saturation (spec: shared/spec/CONTROLLER.md), on torchdiffeq. The public API is listed here."""

from .accuracy import AccuracyWarning as AccuracyWarning
from .accuracy import StepChoice as StepChoice
from .accuracy import StepError as StepError
from .accuracy import choose_step as choose_step
from .accuracy import estimate_error as estimate_error
from .actuator import Saturation as Saturation
from .actuator import saturate as saturate
from .closed_loop import ClosedLoop as ClosedLoop
from .compensators import AuxiliarySystem as AuxiliarySystem
from .compensators import IntegralDelayCompensator as IntegralDelayCompensator
from .compensators import NoAuxiliarySystem as NoAuxiliarySystem
from .compensators import NoDelayCompensation as NoDelayCompensation
from .controller import Measurements as Measurements
from .controller import ObserverDSCController as ObserverDSCController
from .dde import LinearDDE as LinearDDE
from .delay import ConstantDelay as ConstantDelay
from .delay import DelayLine as DelayLine
from .delay import TimeVaryingDelay as TimeVaryingDelay
from .examples import EXAMPLES as EXAMPLES
from .examples import build_example as build_example
from .examples import get_example as get_example
from .filters import ExactDerivative as ExactDerivative
from .filters import FirstOrderFilter as FirstOrderFilter
from .gains import NussbaumLastStepGain as NussbaumLastStepGain
from .gains import RegularizedInverseGain as RegularizedInverseGain
from .multi_nussbaum import MultiNussbaumController as MultiNussbaumController
from .nussbaum import NUSSBAUM_FUNCTIONS as NUSSBAUM_FUNCTIONS
from .nussbaum import nussbaum_function as nussbaum_function
from .observer import NNObserver as NNObserver
from .plants import ChainBenchmarkPlant as ChainBenchmarkPlant
from .plants import CSTRPlant as CSTRPlant
from .plants import Example1Plant as Example1Plant
from .plants import StrictFeedbackPlant as StrictFeedbackPlant
from .rbf import CenteredRBF as CenteredRBF
from .rbf import GridRBF as GridRBF
from .rbf import RBFApproximator as RBFApproximator
from .results import SimResult as SimResult
from .simulate import simulate as simulate
from .variants import VARIANTS as VARIANTS
from .variants import Design as Design

__version__ = "0.1.0"
