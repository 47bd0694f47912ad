"""ego3rt.model: the Ego3RT network in pure PyTorch (see ego3rt/model/ego3rt.py for the pipeline)."""

from ego3rt.model.config import ModelConfig
from ego3rt.model.ego3rt import Ego3RT, Ego3RTOutput, build_model

__all__ = ["Ego3RT", "Ego3RTOutput", "ModelConfig", "build_model"]
