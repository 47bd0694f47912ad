"""Evaluation with the official referee.

- :mod:`ego3rt.eval.results`: predictions -> nuScenes results JSON (:class:`ResultsWriter`).
- :mod:`ego3rt.eval.validate`: one-line errors for a malformed results file.
- :mod:`ego3rt.eval.detection`: :func:`evaluate_detection` with the devkit's ``DetectionEval``,
  plus the overlap / non-overlap breakdown of :mod:`ego3rt.eval.overlap`.
- :mod:`ego3rt.eval.segmentation`: :class:`SegmentationMeter` (IoU per map class at 0.5, a sweep).
- :mod:`ego3rt.eval.report`: the printed table and ``metrics.json``.
- :mod:`ego3rt.eval.inference`: :func:`run_inference`, the model -> results / IoU loop.
- :mod:`ego3rt.eval.mirrored`: the heads reading a mirrored BEV, mapped back (`benchmarks/bench_mirrors.py`).
"""

from ego3rt.eval.detection import evaluate_detection
from ego3rt.eval.report import format_metrics, write_metrics
from ego3rt.eval.results import ResultsWriter, sample_results
from ego3rt.eval.segmentation import SegmentationMeter
from ego3rt.eval.validate import load_results, validate_results

__all__ = [
    "ResultsWriter",
    "SegmentationMeter",
    "evaluate_detection",
    "format_metrics",
    "load_results",
    "sample_results",
    "validate_results",
    "write_metrics",
]
