"""Model settings. Defaults are the authors' main configuration (shared notes, official-code.md).

Deliberate differences from the authors' code are marked "ours:" below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from ego3rt.config.checks import at_least, divides, in_range

BACKBONES = ("resnet18", "resnet34", "resnet50", "resnet101", "efficientnet_b0", "vovnet39", "vovnet57", "vovnet99")


@dataclass(frozen=True)
class BackboneConfig:
    name: str = "resnet101"
    # A local weights file, read when a run starts (never downloaded); "" = random init. A torchvision /
    # timm state dict, or an mmdetection / mmdet3d checkpoint (FCOS3D): see ego3rt.pretrained.
    pretrained: str = ""
    prefix: str = ""  # the key prefix of the backbone in the file ("backbone.", "img_backbone."); "" = detected
    allow_partial: bool = False  # load what fits (named in the report) instead of refusing a partial match
    # The input the weights were trained with; "auto": from the file (mmdet config / caffe in the name:
    # caffe; a torchvision / timm state dict: imagenet). data.normalization "auto" follows it.
    weights_normalization: Literal["auto", "caffe", "imagenet"] = "auto"
    dcn_stages: tuple[int, ...] = (3, 4)  # ResNet stages (1..4) whose 3x3 convs are deformable (DCNv2)
    caffe_stride: bool = True  # stride on the 1x1 conv of a bottleneck (caffe) instead of the 3x3 (pytorch)
    frozen_stages: int = 1  # -1 none, 0 stem, k stem + stages 1..k (parameters frozen)
    norm_eval: bool = True  # keep the backbone's BatchNorm in eval mode while training
    out_indices: tuple[int, ...] = (2, 3, 4)  # which stages feed the model: C3, C4, C5 (strides 8/16/32)

    def __post_init__(self) -> None:
        if self.name not in BACKBONES:
            raise ValueError(f"model.backbone.name: expected one of {', '.join(BACKBONES)}, got {self.name!r}")
        if not self.out_indices or any(i not in (1, 2, 3, 4) for i in self.out_indices):
            raise ValueError(f"model.backbone.out_indices: expected stage numbers in 1..4, got {self.out_indices}")
        if any(s not in (1, 2, 3, 4) for s in self.dcn_stages):
            raise ValueError(f"model.backbone.dcn_stages: expected stage numbers in 1..4, got {self.dcn_stages}")
        if list(self.out_indices) != sorted(set(self.out_indices)):
            raise ValueError(f"model.backbone.out_indices: expected increasing stage numbers, got {list(self.out_indices)}")
        if not -1 <= self.frozen_stages <= 4:
            raise ValueError(f"model.backbone.frozen_stages: expected -1 (none) .. 4, got {self.frozen_stages}")


@dataclass(frozen=True)
class ImageEncoderConfig:
    """Deformable-DETR encoder on every camera's multi-scale features (shared weights)."""

    num_layers: int = 6
    heads: int = 8
    points: int = 3
    ffn_dim: int = 1024
    dropout: float = 0.1
    checkpoint: bool = False  # recompute each layer in the backward pass instead of keeping its activations

    def __post_init__(self) -> None:
        at_least(0, num_layers=self.num_layers)
        at_least(1, heads=self.heads, points=self.points, ffn_dim=self.ffn_dim)
        in_range(0.0, 1.0, high_open=True, dropout=self.dropout)


@dataclass(frozen=True)
class EyesConfig:
    """Imaginary eyes. layout "polar": rings x rays (R x S); "rect": rings rows (+y) x rays columns (+x)."""

    layout: Literal["polar", "rect"] = "polar"
    rings: int = 80
    rays: int = 256
    height: float = 0.8  # metres above the ground (the authors' z = -1.0 m in the lidar frame)
    # Ours, not the paper's (BEVFormer's pillar): each eye's MVAA points around its projections at
    # several heights, point k of every view, scale and head at heights[k % len(heights)] (at most
    # decoder.mvaa_points of them). Empty: every point around the projection at ``height`` (the paper).
    heights: tuple[float, ...] = ()
    # Ours, with ``heights``: how MVAA combines an eye's readings at its heights. "sum": all points of
    # a head in one softmax and one sum (BEVFormer). "apart": each height's points get their own softmax
    # and sum, and the heights' features are concatenated and collapsed to C by MVAA's learned output
    # layer, as OFT keeps a column of heights apart (decoder.mvaa_points a multiple of len(heights)).
    pillar: Literal["sum", "apart"] = "sum"
    # "learned": the position embedding is one learned vector per eye (the authors'); "learned+sine"
    # (ours) adds a learned linear map of a sine encoding of each eye's (x, y): every eye's gradient
    # then also trains what all eyes share, so geometry is learned in far fewer steps.
    position: Literal["learned", "learned+sine"] = "learned"

    def __post_init__(self) -> None:
        if self.rings < 2 or self.rays < 2:
            raise ValueError(f"model.eyes: expected rings and rays >= 2, got {self.rings} x {self.rays}")
        if any(not math.isfinite(h) for h in self.heights):
            raise ValueError(f"model.eyes.heights: expected finite numbers, got {list(self.heights)}")
        if self.pillar == "apart" and not self.heights:
            raise ValueError("model.eyes.pillar: expected 'sum' without model.eyes.heights ('apart' keeps the heights apart), got 'apart'")

    @property
    def groups(self) -> int:
        """How many readings per eye MVAA keeps apart: one per height for pillar 'apart', else 1."""
        return len(self.heights) if self.pillar == "apart" else 1


@dataclass(frozen=True)
class DecoderConfig:
    """Back tracing decoder: per layer self deformable attention, polar attention, MVAA, FFN (pre-norm)."""

    num_layers: int = 6
    self_heads: int = 4
    self_points: int = 4
    polar_attention: bool = True
    polar_heads: int = 8
    polar_qk_dim: int = 16
    polar_v_dim: int = 32
    mvaa_heads: int = 8
    mvaa_points: int = 3
    adaptive_offsets: bool = True  # False: the ablation with fixed offsets b (no W y)
    # ours: the initial offsets b (Deformable DETR's pattern, point k of a head k cells of each level out along
    # its direction) times this; 1 is the authors' init. Below 1 an eye starts reading near its own projection.
    offset_scale: float = 1.0
    ffn_dim: int = 1024
    dropout: float = 0.0  # ours: the official decoder uses 0.1 in attention; 0 keeps forward deterministic
    max_views: int = 6  # offsets and weights are per camera slot, as in the official code (6 x 3 = 18 levels)
    sparse: bool = True  # MVAA computed for visible (eye, view) pairs only; False = the dense reference
    checkpoint: bool = False  # recompute each layer in the backward pass instead of keeping its activations

    def __post_init__(self) -> None:
        at_least(1, num_layers=self.num_layers, self_heads=self.self_heads, self_points=self.self_points,
                 polar_heads=self.polar_heads, polar_qk_dim=self.polar_qk_dim, polar_v_dim=self.polar_v_dim,
                 mvaa_heads=self.mvaa_heads, mvaa_points=self.mvaa_points, ffn_dim=self.ffn_dim, max_views=self.max_views)
        in_range(0.0, 1.0, high_open=True, dropout=self.dropout)
        in_range(0.0, math.inf, low_open=True, high_open=True, offset_scale=self.offset_scale)


@dataclass(frozen=True)
class BevEncoderConfig:
    num_blocks: int = 8  # residual bottlenecks (1x1 -> 3x3 -> 1x1) at embed_dim channels

    def __post_init__(self) -> None:
        at_least(0, num_blocks=self.num_blocks)


@dataclass(frozen=True)
class HeadsConfig:
    det_channels: int = 64
    # ours (True: CenterPoint's one first conv for every task group): False gives each group its own
    # (README "The detection head's shared channels")
    det_shared: bool = True
    heatmap_bias: float = -2.19  # ours: CenterNet's prior; the authors' config uses -8
    seg_channels: int = 64

    def __post_init__(self) -> None:
        at_least(1, det_channels=self.det_channels, seg_channels=self.seg_channels)


VIEW_TRANSFORMS = ("ego3rt", "lss", "oft")


@dataclass(frozen=True)
class LiftSplatConfig:
    """Lift-Splat baseline (``view_transform: lss``, :mod:`ego3rt.model.lift_splat`)."""

    level: int = 1  # image-feature level lifted (0 = stride 8, 1 = stride 16, the LSS paper's)
    depth_min: float = 1.0  # m: depth bins are depth_min + (k + 1/2) depth_step up to depth_max
    depth_max: float = 61.0
    depth_step: float = 1.0
    z_range: tuple[float, float] = (-2.0, 4.0)  # m above the ego frame's ground: points splatted

    def __post_init__(self) -> None:
        if not 0 <= self.depth_min < self.depth_max or self.depth_step <= 0:
            raise ValueError(f"model.lss: expected 0 <= depth_min < depth_max and depth_step > 0, got "
                             f"[{self.depth_min}, {self.depth_max}] step {self.depth_step}")
        if self.z_range[0] >= self.z_range[1]:
            raise ValueError(f"model.lss.z_range: expected low < high, got {list(self.z_range)}")

    def depth_centres(self):
        import torch

        count = max(int(round((self.depth_max - self.depth_min) / self.depth_step)), 1)
        return self.depth_min + (torch.arange(count, dtype=torch.float32) + 0.5) * self.depth_step


@dataclass(frozen=True)
class OftConfig:
    """Orthographic-feature-transform baseline (``view_transform: oft``, :mod:`ego3rt.model.oft`)."""

    level: int = 0  # image-feature level sampled (0 = stride 8)
    heights: tuple[float, ...] = (0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.25, 3.75)  # m, voxel centres of a column

    def __post_init__(self) -> None:
        if not self.heights:
            raise ValueError("model.oft.heights: expected at least one height")


@dataclass(frozen=True)
class DepthHeadConfig:
    """ours (the paper has no depth supervision): an auxiliary per-pixel depth classifier on one image-feature
    level, trained from the lidar points projected into the cameras (:mod:`ego3rt.train.depth`).

    Training only: it asks the shared image features to say how far each pixel's surface is, so an eye
    that reads a car's pixels from behind the car (every eye on the ray to it reads the same pixels)
    can tell that the car stands nearer than itself. Not run at inference unless ``gate``. Bins are
    depth_min + (k + 1/2) depth_step up to depth_max, as the lift-splat baseline's.

    gate (ours): "none", or the head also runs at inference and MVAA weighs each (eye, view) pair by
    what it says of the eye there (:mod:`ego3rt.model.depth_gate`): "surface", the probability that the
    eye is the surface its camera sees; "visible", that nothing seen stands more than one eye spacing in front of it.
    """

    enabled: bool = False
    gate: Literal["none", "surface", "visible"] = "none"
    level: int = 0  # image-feature level classified (0 = the finest, stride 8)
    depth_min: float = 1.0
    depth_max: float = 61.0
    depth_step: float = 1.0

    def __post_init__(self) -> None:
        at_least(0, level=self.level)
        if not 0 <= self.depth_min < self.depth_max or self.depth_step <= 0:
            raise ValueError(f"model.depth_head: expected 0 <= depth_min < depth_max and depth_step > 0, got "
                             f"[{self.depth_min}, {self.depth_max}] step {self.depth_step}")
        if self.gate != "none" and not self.enabled:
            raise ValueError(f"model.depth_head.gate: {self.gate!r} needs model.depth_head.enabled true (the gate reads the depth head), got enabled false")
        if self.bins < 2:
            raise ValueError(f"model.depth_head: expected at least 2 depth bins, got {self.bins} "
                             f"([{self.depth_min}, {self.depth_max}] step {self.depth_step})")

    @property
    def bins(self) -> int:
        return int(round((self.depth_max - self.depth_min) / self.depth_step))

    def centres(self):
        """(bins,) float32 metres: depth_min + (k + 1/2) depth_step."""
        import torch

        return self.depth_min + (torch.arange(self.bins, dtype=torch.float32) + 0.5) * self.depth_step


@dataclass(frozen=True)
class PerspectiveHeadConfig:
    """ours (the paper has none; in the spirit of BEVFormer v2's perspective supervision and FCOS3D's
    centre + depth): an auxiliary head on one image-feature level that finds every training box in
    every camera, as a heatmap per class of the box centres projected into the image and the depth
    (camera z) of each centre (:mod:`ego3rt.train.perspective`).

    Training only: it asks the shared image features to say, at the pixels of each object, which
    class it is and how far its centre stands, which the eyes then read. The Gaussian of a centre has
    CenterPoint's radius of the projected box's image extent (``gaussian_overlap``), at least ``min_radius`` cells.
    """

    enabled: bool = False
    level: int = 0  # image-feature level (0 = the finest, stride 8)
    gaussian_overlap: float = 0.7
    min_radius: int = 1  # cells of that level

    def __post_init__(self) -> None:
        at_least(0, level=self.level, min_radius=self.min_radius)
        if not 0 < self.gaussian_overlap < 1:
            raise ValueError(f"model.perspective_head.gaussian_overlap: expected a number in (0, 1), got {self.gaussian_overlap}")


@dataclass(frozen=True)
class ModelConfig:
    embed_dim: int = 256
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    image_encoder: ImageEncoderConfig = field(default_factory=ImageEncoderConfig)
    eyes: EyesConfig = field(default_factory=EyesConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    bev_encoder: BevEncoderConfig = field(default_factory=BevEncoderConfig)
    heads: HeadsConfig = field(default_factory=HeadsConfig)
    # how image features become the BEV: "ego3rt" (the eyes trace back into the cameras, the paper),
    # or a baseline for comparisons: "lss" (Lift-Splat) or "oft" (orthographic feature transform)
    view_transform: Literal["ego3rt", "lss", "oft"] = "ego3rt"
    lss: LiftSplatConfig = field(default_factory=LiftSplatConfig)
    oft: OftConfig = field(default_factory=OftConfig)
    depth_head: DepthHeadConfig = field(default_factory=DepthHeadConfig)
    perspective_head: PerspectiveHeadConfig = field(default_factory=PerspectiveHeadConfig)
    det_head: bool = True  # the training engineer's switches: --set model.seg_head=true etc.
    attr_head: bool = False
    seg_head: bool = False

    def __post_init__(self) -> None:
        if self.embed_dim < 32 or self.embed_dim % 32:  # GroupNorm(32) on every scale
            raise ValueError(f"model.embed_dim: expected a positive multiple of 32, got {self.embed_dim}")
        divides("model.image_encoder.heads", self.image_encoder.heads, "model.embed_dim", self.embed_dim)
        divides("model.decoder.self_heads", self.decoder.self_heads, "model.embed_dim", self.embed_dim)
        divides("model.decoder.mvaa_heads", self.decoder.mvaa_heads, "model.embed_dim", self.embed_dim)
        if len(self.eyes.heights) > self.decoder.mvaa_points:
            raise ValueError(f"model.eyes.heights: expected at most model.decoder.mvaa_points = {self.decoder.mvaa_points} "
                             f"heights (one per sampling point), got {len(self.eyes.heights)}")
        if self.decoder.mvaa_points % self.eyes.groups:
            raise ValueError(f"model.decoder.mvaa_points: expected a multiple of the {self.eyes.groups} heights kept apart "
                             f"(model.eyes.pillar 'apart'), got {self.decoder.mvaa_points}")
        if self.eyes.layout == "rect" and self.decoder.polar_attention:
            raise ValueError("model.decoder.polar_attention: needs model.eyes.layout 'polar' (set it false for 'rect')")
        levels = len(self.backbone.out_indices)
        for name, head in (("depth_head", self.depth_head), ("perspective_head", self.perspective_head)):
            if head.enabled and head.level >= levels:
                raise ValueError(f"model.{name}.level: expected a level below {levels} "
                                 f"(model.backbone.out_indices {list(self.backbone.out_indices)}), got {head.level}")
        if self.depth_head.gate != "none" and (self.view_transform != "ego3rt" or self.eyes.heights):
            raise ValueError("model.depth_head.gate: needs model.view_transform 'ego3rt' and eyes at one height "
                             f"(model.eyes.heights empty), got {self.view_transform!r} and heights {list(self.eyes.heights)}")
        if not (self.det_head or self.seg_head):
            raise ValueError("model.heads: expected det_head or seg_head (or both) to be true")
