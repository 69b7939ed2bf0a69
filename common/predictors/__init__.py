"""State predictors selectable by name: ``proposed``, ``conventional``, ``none``."""

from common.predictors.base import (
    PREDICTORS,
    Predictor,
    PredictorConfig,
    make_predictor,
    register_predictor,
)
from common.predictors.conventional import ConventionalConfig, ConventionalPredictor
from common.predictors.none import NoPredictor
from common.predictors.proposed import ProposedPredictor

__all__ = [
    "PREDICTORS",
    "ConventionalConfig",
    "ConventionalPredictor",
    "NoPredictor",
    "Predictor",
    "PredictorConfig",
    "ProposedPredictor",
    "make_predictor",
    "register_predictor",
]
