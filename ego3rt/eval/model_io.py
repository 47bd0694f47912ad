"""A trained model from a checkpoint, and its decoder, for ``ego3rt eval`` / ``ego3rt predict``."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ego3rt.errors import UserError
from ego3rt.eval.inference import Decoder


def load_trained_model(checkpoint: str | Path, dataroot: str | None, device: torch.device) -> tuple[nn.Module, Any, dict[str, Any]]:
    """(model in eval mode on ``device``, run config with ``data.dataroot`` replaced, checkpoint state).

    UserError when the checkpoint is not ours or its weights do not fit the model its config builds.
    """
    from ego3rt.model import build_model
    from ego3rt.model.backbone import weights_from_checkpoint
    from ego3rt.train.checkpoint import load_checkpoint
    from ego3rt.train.weights import load_weights

    cfg, state = load_checkpoint(checkpoint, with_train_state=False)
    if dataroot:
        cfg = replace(cfg, data=replace(cfg.data, dataroot=str(dataroot)))
    try:
        with weights_from_checkpoint():  # model.backbone.pretrained is the run's start, not read again
            model = build_model(cfg)
    except ValueError as error:  # a config.yaml edited into one that loads but builds no model
        raise UserError(f"{state['path'] / 'config.yaml'}: its model cannot be built ({error})") from None
    load_weights(model, state["model"], str(state["path"]))
    model = model.to(device)
    if cfg.train.channels_last:
        model = model.to(memory_format=torch.channels_last)
    return model.eval(), cfg, state


def with_eval_overrides(cfg: Any, overrides: list[str] | tuple[str, ...]) -> Any:
    """``cfg`` with ``--set eval.KEY=VALUE`` overrides applied and validated (UserError, one line).

    Only the eval section can change for a trained checkpoint: its model and training are what they were.
    """
    from ego3rt.config import apply_overrides, from_dict, to_dict
    from ego3rt.config.loader import parse_override
    from ego3rt.config.schema import Config
    from ego3rt.errors import UserError

    for item in overrides:
        keys, _ = parse_override(item)
        if keys[0] != "eval" or len(keys) < 2:
            raise UserError(f"--set {item}: expected an eval.* key (a checkpoint's model and training are fixed), "
                            f"e.g. eval.decode.score_threshold=0.2")
    return from_dict(Config, apply_overrides(to_dict(cfg), list(overrides))) if overrides else cfg


def load_run(checkpoint: str | Path, args: Any) -> tuple[nn.Module, Any, dict[str, Any]]:
    """:func:`load_trained_model` with the command line's --data / --version / --batch-size / --workers and
    ``--set eval.*`` applied."""
    from ego3rt.eval.devkit import version_for
    from ego3rt.train.distributed import pick_device

    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    model, cfg, state = load_trained_model(checkpoint, args.data, pick_device(args.device, local_rank))
    version = version_for(args.data, cfg.data.version, args.version)
    evaluation = cfg.eval if args.batch_size is None else replace(cfg.eval, batch_size=args.batch_size)
    training = cfg.train if args.workers is None else replace(cfg.train, workers=args.workers)
    cfg = replace(cfg, data=replace(cfg.data, version=version), eval=evaluation, train=training)
    return model, with_eval_overrides(cfg, getattr(args, "set", None) or ()), state


def decoder_for(cfg: Any) -> Decoder:
    """out.det -> per-sample :class:`ego3rt.postprocess.decode.Detections` (BEV frame), on cfg.grid.det.

    The decode settings are the run config's ``train.decode`` (or ``eval.decode``) section when
    it has one, else the official defaults of :class:`ego3rt.train.loss_config.DecodeConfig`.
    """
    from ego3rt.postprocess.decode import decode_detections
    from ego3rt.train.loss_config import DecodeConfig

    settings = getattr(cfg.eval, "decode", None) or getattr(cfg.train, "decode", None) or DecodeConfig()
    grid = cfg.grid.det

    def decode(det: Any) -> list[Any]:
        return decode_detections(det, grid, settings)

    return decode
