"""CBF condition objects: each turns (spec, t, x [, estimator]) into linear rows A·[u; z] ≥ b."""

from wrappers.cbf.base import Condition, ConditionRows, DecisionVariable, LieRow, StepContext
from wrappers.cbf.class_k import ClassK, Cubic, Custom, Linear, parse_class_k
from wrappers.cbf.clf import FixedTimeCLF, FixedTimeRate
from wrappers.cbf.uncertainty import KnownParameters, ParameterTreatment, WorstCaseParameters
from wrappers.cbf.zeroing import RelaxedCBF, ZeroingCBF

__all__ = [
    "Condition",
    "ConditionRows",
    "DecisionVariable",
    "LieRow",
    "StepContext",
    "ClassK",
    "Linear",
    "Cubic",
    "Custom",
    "parse_class_k",
    "ZeroingCBF",
    "RelaxedCBF",
    "FixedTimeCLF",
    "FixedTimeRate",
    "ParameterTreatment",
    "KnownParameters",
    "WorstCaseParameters",
]
