"""ego3rt.inference: a trained checkpoint outside the training loop (``Predictor``), and its export."""

from ego3rt.inference.prediction import Prediction
from ego3rt.inference.predictor import Predictor

__all__ = ["Prediction", "Predictor"]
