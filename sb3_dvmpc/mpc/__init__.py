"""Model-predictive control for any robot that offers the prediction-model interface (:mod:`.interface`)."""

from .costs import CostBuilder
from .interface import ModelParameter, PredictionModel, check_prediction_model
from .result import MpcResult
from .settings import MODES, QP_SOLVERS, VALUE_CURVATURES, MpcSettings
from .sqp import MpcSolver
from .value import ValueNet, ValueSpec, casadi_value, flat_parameters, load_flat_parameters

__all__ = [
    "MODES",
    "QP_SOLVERS",
    "VALUE_CURVATURES",
    "CostBuilder",
    "ModelParameter",
    "MpcResult",
    "MpcSettings",
    "MpcSolver",
    "PredictionModel",
    "ValueNet",
    "ValueSpec",
    "casadi_value",
    "check_prediction_model",
    "flat_parameters",
    "load_flat_parameters",
]
