"""Backbone weight files (``model.backbone.pretrained``): what they hold, how they load, what input they expect.

Accepted files (``torch.save`` pickles read with ``weights_only=True``, or safetensors)::

    torchvision / timm     a plain state dict of the library model            {"conv1.weight": ..., "fc.weight": ...}
    mmdetection / mmdet3d  a checkpoint, weights under "state_dict" and a      {"meta": {...}, "state_dict":
                           "backbone." / "img_backbone." prefix (FCOS3D,         {"backbone.conv1.weight": ...,
                           the authors' R101-DCN start point); DCNv2 offsets      "backbone.layer3.0.conv2.conv_offset.weight": ...,
                           as mmcv names them (``conv2.conv_offset``)              "neck.…", "bbox_head.…"}}
    others                 weights under "model" / "module" / "net", "module." (DDP) stripped

The prefix is the one of ``model.backbone.prefix`` or, when empty, the candidate that matches the
most tensors of the backbone. Every tensor the backbone uses must come from the file, with the
same shape, and every backbone-like tensor of the file must find a place, unless
``model.backbone.allow_partial``; two exceptions are not partial: a file without any DCN offsets
leaves the offset convs at zero (the plain convolution, as the authors start DCN from ImageNet),
and a file without ``num_batches_tracked`` leaves those counters. Keys of the library model that
the backbone does not use (a classifier ``fc``, stages past ``out_indices``) are ignored.

Input normalisation the weights expect (``model.backbone.weights_normalization: auto``)::

    mmdetection checkpoint   its config's img_norm_cfg when the meta holds it, else caffe
    plain state dict         caffe when the file name says caffe / msra (detectron2's MSRA ResNets), else imagenet

``data.normalization: auto`` follows it (``caffe`` without a weights file: the authors' input);
an explicit value that contradicts it is kept, with a warning naming both.
"""

from __future__ import annotations

import dataclasses
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from ego3rt.errors import UserError

KEY = "model.backbone.pretrained"
NESTING = ("state_dict", "model", "module", "net")  # where checkpoints keep their weights
PREFIXES = ("", "backbone.", "img_backbone.", "backbone.body.", "model.backbone.", "encoder.")
CAFFE_MEAN_BGR = (103.53, 116.28, 123.675)
IMAGENET_MEAN_RGB_255 = (123.675, 116.28, 103.53)
SHOWN = 3


@dataclass
class WeightsFile:
    """The tensors of a weights file and what it says about itself.

    kind: "mmdet" (a checkpoint with meta / state_dict nesting or a detector prefix), "checkpoint"
    (nested otherwise), "state_dict" (plain: torchvision / timm). normalization and style
    ("caffe" | "pytorch"): what the weights were trained with, None when the file does not tell.
    """

    path: str
    tensors: dict[str, Tensor]
    kind: str
    normalization: str | None
    style: str | None
    nesting: str = ""

    @property
    def described(self) -> str:
        return {"mmdet": "an mmdetection checkpoint", "checkpoint": "a nested checkpoint",
                "state_dict": "a torchvision/timm state dict"}[self.kind]


@dataclass
class LoadReport:
    """What :func:`load_backbone_weights` did: ``loaded`` of ``total`` backbone tensors from ``path``."""

    path: str
    kind: str
    prefix: str
    loaded: int
    total: int
    normalization: str | None
    zero_offsets: int = 0  # DCN offset convs left at zero (the file has no offsets)
    skipped: list[str] = field(default_factory=list)  # allow_partial: what was not loaded, and why

    def line(self) -> str:
        extra = f"; the DCN offsets of {self.zero_offsets} convs start at zero (none in the file)" if self.zero_offsets else ""
        partial = f"; allow_partial: {len(self.skipped)} not loaded ({_some(self.skipped)})" if self.skipped else ""
        prefix = f", prefix {self.prefix!r}" if self.prefix else ""
        return (f"{KEY}: loaded {self.loaded} of {self.total} backbone tensors from {self.path} "
                f"({self.kind}{prefix}; expects {self.normalization or 'unknown'} input){extra}{partial}")

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _some(keys: list[str]) -> str:
    more = f" and {len(keys) - SHOWN} more" if len(keys) > SHOWN else ""
    return ", ".join(keys[:SHOWN]) + more


def _tensor_dict(value: Any) -> bool:
    return isinstance(value, dict) and bool(value) and all(isinstance(v, Tensor) for v in value.values())


def _norm_from_config(text: str) -> tuple[str | None, str | None]:
    """(normalisation, style) from an mmdet config's text (its img_norm_cfg and the backbone's style=)."""
    normalization = None
    match = re.search(r"img_norm_cfg\s*=\s*dict\((.*?)\)", text, re.DOTALL) or \
        re.search(r"data_preprocessor\s*=\s*dict\((.*?bgr_to_rgb\s*=\s*\w+.*?)\)", text, re.DOTALL)
    if match:
        body = match.group(1)
        mean = re.search(r"mean\s*=\s*\[([^\]]*)\]", body)
        std = re.search(r"std\s*=\s*\[([^\]]*)\]", body)
        rgb = re.search(r"(?:to_rgb|bgr_to_rgb)\s*=\s*(True|False)", body)
        try:
            mean_v = [float(v) for v in mean.group(1).split(",")] if mean else None
            std_v = [float(v) for v in std.group(1).split(",")] if std else None
        except ValueError:
            mean_v = std_v = None
        to_rgb = rgb is not None and rgb.group(1) == "True"
        close = lambda a, b: a is not None and len(a) == 3 and all(abs(x - y) < 0.5 for x, y in zip(a, b))  # noqa: E731
        if close(mean_v, CAFFE_MEAN_BGR) and not to_rgb and (std_v is None or close(std_v, (1.0, 1.0, 1.0))):
            normalization = "caffe"
        elif close(mean_v, IMAGENET_MEAN_RGB_255) and to_rgb:
            normalization = "imagenet"
    style = re.search(r"style\s*=\s*['\"](caffe|pytorch)['\"]", text)
    return normalization, style.group(1) if style else None


def read_weights(path: str) -> WeightsFile:
    """The weights of ``path`` (see the module docstring); UserError naming the file when it cannot be used."""
    file = Path(path)
    if not file.is_file():
        raise UserError(f"{KEY}: no such file {path!r}")
    try:
        if file.suffix == ".safetensors":
            from safetensors.torch import load_file

            data: Any = load_file(str(file))
        else:
            data = torch.load(file, map_location="cpu", weights_only=True, mmap=_zip(file))
    except Exception as error:  # noqa: BLE001 - any unreadable checkpoint is the user's file
        cause = str(error).splitlines()[0][:160] if "weights_only" not in str(error) else \
            "it holds pickled objects besides tensors; save its state_dict alone"
        raise UserError(f"{KEY}: cannot read {path!r} ({type(error).__name__}: {cause})") from None
    if not isinstance(data, dict):
        raise UserError(f"{KEY}: {path!r} holds a {type(data).__name__}, expected a state dict or a checkpoint dict")
    meta = data.get("meta") if isinstance(data.get("meta"), dict) else {}
    nesting = next((k for k in NESTING if _tensor_dict(data.get(k))), "")
    tensors = data[nesting] if nesting else {k: v for k, v in data.items() if isinstance(v, Tensor)}
    if not tensors:
        raise UserError(f"{KEY}: {path!r} holds no tensors (expected a state dict, or one under "
                        f"{' / '.join(repr(k) for k in NESTING)})")
    if all(k.startswith("module.") for k in tensors):  # saved from DistributedDataParallel
        tensors = {k[len("module."):]: v for k, v in tensors.items()}
    detector = any(k.startswith(("backbone.", "img_backbone.")) for k in tensors)
    mmdet = bool(meta) or nesting == "state_dict" or detector
    normalization, style = _norm_from_config(str(meta.get("config", ""))) if meta else (None, None)
    caffe_name = re.search(r"caffe|msra", file.name, re.IGNORECASE) is not None
    if mmdet:
        normalization = normalization or "caffe"
        style = style or ("caffe" if normalization == "caffe" else None)
    else:
        normalization = "caffe" if caffe_name else "imagenet"
        style = "caffe" if caffe_name else "pytorch"
    kind = "mmdet" if mmdet else ("checkpoint" if nesting else "state_dict")
    return WeightsFile(str(path), dict(tensors), kind, normalization, style, nesting)


def _zip(file: Path) -> bool:
    """Whether torch.load can memory-map the file (the zip format of torch.save since 1.6)."""
    with open(file, "rb") as handle:
        return handle.read(4) == b"PK\x03\x04"


def _choose_prefix(tensors: dict[str, Tensor], own: set[str], prefix: str) -> str:
    if prefix:
        if not any(k.startswith(prefix) for k in tensors):
            raise UserError(f"model.backbone.prefix: no key of the weights starts with {prefix!r} "
                            f"(the file's first keys: {_some(list(tensors))})")
        return prefix
    counts = {p: sum(1 for k in tensors if k.startswith(p) and k[len(p):] in own) for p in PREFIXES}
    return max(PREFIXES, key=lambda p: (counts[p], -PREFIXES.index(p)))


def _used_keys(net: nn.Module, used: nn.Module) -> list[str]:
    """Keys of ``net``'s state dict whose tensors belong to ``used`` (a module built from parts of ``net``)."""
    mine = {t.data_ptr() for t in used.state_dict().values()}
    return [k for k, t in net.state_dict().items() if t.data_ptr() in mine]


def load_backbone_weights(net: nn.Module, used: nn.Module, path: str, prefix: str = "", allow_partial: bool = False,
                          weights: WeightsFile | None = None) -> LoadReport:
    """Copy the weights of ``path`` into the library model ``net`` (after the DCN replacement), for the
    tensors that the backbone ``used`` holds; UserError naming the first keys that do not fit.

    Returns what was loaded; every loaded tensor equals the file's (cast to the model's dtype).
    """
    weights = weights or read_weights(path)
    own = net.state_dict()
    wanted = _used_keys(net, used)
    chosen = _choose_prefix(weights.tensors, set(own), prefix)
    stripped = {k[len(chosen):]: v for k, v in weights.tensors.items() if k.startswith(chosen)}
    found = [k for k in wanted if k in stripped]
    if not found:
        raise UserError(f"{KEY}: {path!r} has no tensor of the {type(net).__name__} backbone: expected keys like "
                        f"{wanted[0]!r}, the file has {next(iter(weights.tensors))!r} (set model.backbone.prefix "
                        f"to the part to strip, e.g. 'backbone.')")
    has_offsets = any(".conv_offset." in k for k in stripped)
    counters = [k for k in wanted if k.endswith("num_batches_tracked")]  # BatchNorm step counters, not weights
    shapes = [k for k in found if tuple(stripped[k].shape) != tuple(own[k].shape)]
    missing = [k for k in wanted if k not in stripped and k not in counters and not (".conv_offset." in k and not has_offsets)]
    zero_offsets = len({k.rsplit(".conv_offset.", 1)[0] for k in wanted if ".conv_offset." in k and not has_offsets})
    # File tensors with no place in the model: unexpected under a module the backbone uses (a stage's
    # conv, BatchNorm, DCN offsets), ignored under one it leaves out (a classifier, stages past out_indices).
    tops = {k.split(".")[0] for k in wanted}
    unexpected = [k for k in stripped if k not in own and k.split(".")[0] in tops]
    problems = []
    if shapes:
        problems.append(f"{len(shapes)} shape(s) differ: " + "; ".join(
            f"{k} is {tuple(stripped[k].shape)} in the file, {tuple(own[k].shape)} in the model" for k in shapes[:SHOWN]))
    if missing:
        problems.append(f"{len(missing)} backbone tensor(s) missing from the file: {_some(missing)}")
    if unexpected:
        hint = " (DCN offsets: set model.backbone.dcn_stages to the file's)" if any(".conv_offset." in k for k in unexpected) else ""
        problems.append(f"{len(unexpected)} tensor(s) of the file the backbone lacks: {_some(unexpected)}{hint}")
    if problems and not allow_partial:
        raise UserError(f"{KEY}: {path!r} does not fit the backbone ({'; '.join(problems)}); "
                        f"set model.backbone.allow_partial=true to load what fits")
    skipped = [f"{k} (shape)" for k in shapes] + [f"{k} (missing)" for k in missing] + [f"{k} (unexpected)" for k in unexpected]
    loaded = 0
    with torch.no_grad():
        for key in found:
            if key not in shapes:
                own[key].copy_(stripped[key])
                loaded += key not in counters
    return LoadReport(str(path), weights.described, chosen, loaded, len(wanted) - len(counters), weights.normalization,
                      zero_offsets, skipped)


def announce(report: LoadReport) -> None:
    """Print the report's line once (rank 0 of torchrun, or a single process)."""
    if os.environ.get("RANK", "0") == "0":
        print(report.line(), flush=True)


# ----------------------------------------------------------------------------- normalisation


def resolve_normalization(cfg: Any) -> Any:
    """``cfg`` with ``data.normalization`` (and ``model.backbone.weights_normalization``) concrete.

    "auto" follows the weights file (see the module docstring), ``caffe`` without one. An explicit
    ``data.normalization`` that contradicts the weights, or a ResNet stride style that does, is kept
    with a warning naming both. A missing weights file leaves "auto" (building the model says so).
    """
    backbone, data = cfg.model.backbone, cfg.data
    expected = None
    source = ""
    if backbone.pretrained:
        if not Path(backbone.pretrained).is_file():
            return cfg
        weights = read_weights(backbone.pretrained)
        source = f"{backbone.pretrained} ({weights.described})"
        if backbone.weights_normalization != "auto":
            expected, source = backbone.weights_normalization, f"model.backbone.weights_normalization for {source}"
        else:
            expected = weights.normalization
        bottleneck = backbone.name in ("resnet50", "resnet101")
        if bottleneck and weights.style and (weights.style == "caffe") != backbone.caffe_stride:
            want = "true" if weights.style == "caffe" else "false"
            warnings.warn(f"model.backbone.caffe_stride={str(backbone.caffe_stride).lower()} contradicts the weights: "
                          f"{source} is {weights.style}-style (set model.backbone.caffe_stride={want})", stacklevel=2)
    normalization = data.normalization
    if normalization == "auto":
        normalization = expected or "caffe"
    elif expected and normalization != expected:
        warnings.warn(f"data.normalization '{normalization}' contradicts the backbone weights: {source} expects "
                      f"'{expected}' input (set data.normalization={expected}, or auto)", stacklevel=2)
    new_backbone = dataclasses.replace(backbone, weights_normalization=expected or backbone.weights_normalization)
    return dataclasses.replace(cfg, data=dataclasses.replace(data, normalization=normalization),
                               model=dataclasses.replace(cfg.model, backbone=new_backbone))
