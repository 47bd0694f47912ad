"""Loading a checkpoint's weights into a model, with a one-line UserError naming what does not fit.

``nn.Module.load_state_dict`` raises a RuntimeError listing every mismatch on many lines (or,
with ``strict=False``, still raises on a shape mismatch); the config that built the model and
the weights disagree whenever someone edited a checkpoint's ``config.yaml`` or starts a run
``train.init_from`` a checkpoint of another shape.
"""

from __future__ import annotations

import torch
from torch import nn

from ego3rt.errors import UserError

SHOWN = 3  # keys named per kind of mismatch


def _shape(tensor: torch.Tensor) -> str:
    return f"({', '.join(map(str, tensor.shape))})"


def _some(keys: list[str]) -> str:
    more = f" and {len(keys) - SHOWN} more" if len(keys) > SHOWN else ""
    return ", ".join(keys[:SHOWN]) + more


def weight_mismatches(model: nn.Module, weights: dict[str, torch.Tensor], allow_missing: bool = False) -> list[str]:
    """Descriptions of what keeps ``weights`` from loading into ``model`` (empty when they fit).

    Shapes first (the usual consequence of a changed config), then weights the model lacks,
    then (unless ``allow_missing``) model weights the checkpoint lacks.
    """
    own = model.state_dict()  # in the model's order: the first mismatch named is the first the forward meets
    shapes = [k for k in own if k in weights and tuple(weights[k].shape) != tuple(own[k].shape)]
    unexpected = sorted(k for k in weights if k not in own)
    missing = [] if allow_missing else [k for k in own if k not in weights]
    problems = []
    if shapes:
        shown = "; ".join(f"{k} is {_shape(weights[k])} in the checkpoint, {_shape(own[k])} in the model" for k in shapes[:SHOWN])
        more = f" (and {len(shapes) - SHOWN} more)" if len(shapes) > SHOWN else ""
        problems.append(f"{len(shapes)} shape(s) differ: {shown}{more}")
    if unexpected:
        problems.append(f"{len(unexpected)} weight(s) the model lacks: {_some(unexpected)}")
    if missing:
        problems.append(f"{len(missing)} weight(s) missing from the checkpoint: {_some(missing)}")
    return problems


def load_weights(model: nn.Module, weights: dict[str, torch.Tensor], where: str, allow_missing: bool = False) -> list[str]:
    """Copy ``weights`` into ``model``; UserError ``"<where>: weights do not fit the model of the config: ..."``.

    ``allow_missing``: model weights absent from ``weights`` keep their values (returned, by key).
    """
    problems = weight_mismatches(model, weights, allow_missing)
    if problems:
        raise UserError(f"{where}: weights do not fit the model of the config: {'; '.join(problems)}")
    result = model.load_state_dict(weights, strict=not allow_missing)
    return list(result.missing_keys)
