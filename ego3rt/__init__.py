"""ego3rt: Ego3RT (ECCV 2022) camera-only 3D detection and BEV map segmentation in pure PyTorch.

The names a user needs, imported on first use (so that ``ego3rt --help`` stays fast)::

    from ego3rt import Predictor, CameraRig, load_rig, load_run_config, build_model

    predictor = Predictor.from_checkpoint("runs/tiny")
    prediction = predictor(images, "rig.json")       # boxes (ego frame), scores, class_names, map_probabilities
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "Predictor": "ego3rt.inference.predictor",
    "Prediction": "ego3rt.inference.prediction",
    "CameraRig": "ego3rt.geometry.camera_rig",
    "RigSpec": "ego3rt.geometry.rig_file",
    "load_rig": "ego3rt.geometry.rig_file",
    "load_run_config": "ego3rt.config",
    "build_model": "ego3rt.model",
    "Detections": "ego3rt.postprocess.decode",
    "decode_detections": "ego3rt.postprocess.decode",
    "UserError": "ego3rt.errors",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ego3rt' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
