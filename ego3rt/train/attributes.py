"""Moved to :mod:`ego3rt.postprocess.attributes` (decoding is shared by training, evaluation and inference); kept for old imports."""

from ego3rt.postprocess.attributes import *  # noqa: F401,F403
