"""What a training run needs from the data before it starts: split names checked, indices built once.

:func:`prepare_training_data` is :attr:`ego3rt.train.parts.TrainParts.prepare_data`: every process
of ``torchrun`` calls it before the process group exists and before any CUDA work, so the forked
map-rasterising pool never inherits a CUDA context and no rank waits in a collective (whose
timeout is minutes) while another indexes for an hour. The ranks take turns on the index's lock
(:func:`ego3rt.data.index.load_index`): the first builds, the others read the finished cache.
Nothing here opens the devkit's database beyond the index build itself, and it is released after.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from ego3rt.data.index import load_index


def check_split(cfg: Any, split: str, name: str) -> list[str]:
    """The scene names of ``split`` (built-in, or from ``<version>/splits.json``), without loading the tables.

    UserError ``"<name> <split>: not a split of ... (available: ...)"``.
    """
    from ego3rt.data.tables import table_files
    from ego3rt.eval.devkit import split_scene_names

    table_files(cfg.data.dataroot, cfg.data.version)  # the folder and its 13 tables exist
    return split_scene_names(SimpleNamespace(dataroot=cfg.data.dataroot, version=cfg.data.version), split, name)


def prepare_training_data(cfg: Any, evaluates: bool) -> None:
    """Check the split names and build (or, with ``data.index_required``, require) the training index
    and, when the run evaluates, the validation index (the one evaluation reads: missing cameras allowed)."""
    check_split(cfg, cfg.data.train_split, "data.train_split")
    if evaluates:
        check_split(cfg, cfg.data.val_split, "data.val_split")
    load_index(cfg, cfg.data.train_split, skip_bad=cfg.data.skip_bad)
    if evaluates:
        load_index(cfg, cfg.data.val_split, skip_bad=cfg.data.skip_bad, allow_missing=True)
