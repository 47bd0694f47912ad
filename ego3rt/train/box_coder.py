"""Moved to :mod:`ego3rt.postprocess.box_coder` (decoding is shared by training, evaluation and inference); kept for old imports."""

from ego3rt.postprocess.box_coder import *  # noqa: F401,F403
