"""The Ego3RT model: images + cameras -> eyes traced back into the views -> BEV -> task heads."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from ego3rt.classes import DETECTION_CLASSES
from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.grid import BevGrid, warp_bev
from ego3rt.model.bev_encoder import BevEncoder
from ego3rt.model.config import ModelConfig
from ego3rt.model.decoder import BackTracingDecoder
from ego3rt.model.depth_gate import depth_gate
from ego3rt.model.depth_head import DepthHead
from ego3rt.model.eyes import ImaginaryEyes
from ego3rt.model.heads import DetectionHead, SegmentationHead
from ego3rt.model.image_features import ImageFeatures
from ego3rt.model.lift_splat import LiftSplat
from ego3rt.model.oft import OrthographicFeatures
from ego3rt.model.perspective_head import PerspectiveHead
from ego3rt.model.tracing import trace_back
from ego3rt.precision import at_least_fp32, full_precision


@dataclass
class Ego3RTOutput:
    """polar (B, C, R, S) eye features (None for the lss / oft view transforms); bev (B, C, H, W) on the det grid (after the augmentation warp);
    det: one dict per task group (see :class:`DetectionHead`) or []; seg (B, 5, Hs, Ws) logits or None;
    depth (B, N, D, h_l, w_l) depth-bin logits of the auxiliary depth head, in training mode only, else None;
    gate (B, N, Q) MVAA's depth gate of every (eye, view) pair (``model.depth_head.gate``), else None;
    perspective (B, N, K + 1, h_l, w_l) the perspective head's class-centre logits and log depth, in training mode only, else None.
    All fp32, also when the model runs under bf16 autocast."""

    polar: Tensor | None
    bev: Tensor
    det: list[dict[str, Tensor]]
    seg: Tensor | None
    depth: Tensor | None = None
    gate: Tensor | None = None
    perspective: Tensor | None = None


class Ego3RT(nn.Module):
    def __init__(self, cfg: ModelConfig, det_grid: BevGrid, seg_grid: BevGrid, rho_max: float) -> None:
        super().__init__()
        dim = cfg.embed_dim
        self.cfg, self.det_grid, self.seg_grid = cfg, det_grid, seg_grid
        self.image_features = ImageFeatures(dim, cfg.backbone, cfg.image_encoder)
        strides = self.image_features.strides
        self.eyes = self.decoder = self.lift = None
        if cfg.view_transform == "ego3rt":  # the paper: imaginary eyes traced back into the cameras
            self.eyes = ImaginaryEyes(cfg.eyes, det_grid, rho_max, dim)
            self.decoder = BackTracingDecoder(dim, self.eyes.shape, self.eyes.wraps, len(strides), cfg.decoder, cfg.eyes.groups)
        elif cfg.view_transform == "lss":  # baselines for comparison: image features lifted forward
            self.lift = LiftSplat(dim, cfg.lss, det_grid, strides)
        else:
            self.lift = OrthographicFeatures(dim, cfg.oft, det_grid, len(strides))
        self.bev_encoder = BevEncoder(dim, cfg.bev_encoder.num_blocks)
        self.det_head = DetectionHead(dim, cfg.heads.det_channels, cfg.heads.heatmap_bias, cfg.attr_head,
                                      cfg.heads.det_shared) if cfg.det_head else None
        self.seg_head = SegmentationHead(dim, seg_grid.shape, cfg.heads.seg_channels) if cfg.seg_head else None
        self.depth_head = DepthHead(dim, cfg.depth_head.bins) if cfg.depth_head.enabled else None
        self.perspective_head = None
        if cfg.perspective_head.enabled:
            self.perspective_head = PerspectiveHead(dim, len(DETECTION_CLASSES), cfg.heads.heatmap_bias)

    def forward(self, images: Tensor, cameras: CameraRig, bev_from_aug: Tensor | None = None, check: bool = True) -> Ego3RTOutput:
        """images (B, N, 3, H, W) normalised as the backbone expects; cameras for the same (B, N) and (H, W);
        bev_from_aug (B, 3, 3) augmented-BEV -> BEV metric transform, or None.

        check: also validate the camera values (``CameraRig.validate``: finite, rigid, invertible,
        a valid camera per sample), which reads tensors on the host; callers that validated their
        cameras once at the boundary (the loader's, ``ego3rt.Predictor``, export) pass False, and the
        forward is then free of host synchronisation (:mod:`ego3rt.model.graph`). Shapes are always checked.
        """
        self._check(images, cameras, bev_from_aug, check)
        features = self.image_features(images, cameras.valid)                   # L x (b n c h_l w_l)
        depth = gate = None
        gated = self.cfg.depth_head.gate != "none"
        if self.depth_head is not None and (self.training or gated):
            depth = self.depth_head(features[self.cfg.depth_head.level])        # b n d h_l w_l
        perspective = None
        if self.perspective_head is not None and self.training:
            perspective = self.perspective_head(features[self.cfg.perspective_head.level])  # b n k+1 h_l w_l
        if self.lift is None:
            polar, gate = self.trace(features, cameras, depth if gated else None)  # b c r s, b n q
            with full_precision(images.device):
                bev = self.eyes.to_bev(polar)                                   # b c h w
        else:
            polar, bev = None, at_least_fp32(self.lift(features, cameras))      # b c h w
        with full_precision(images.device):
            if bev_from_aug is not None:
                bev = warp_bev(bev, at_least_fp32(bev_from_aug), self.det_grid)
        encoded = self.bev_encoder(bev)
        det = self.det_head(encoded) if self.det_head is not None else []
        seg = self.seg_head(encoded) if self.seg_head is not None else None
        det = [{name: at_least_fp32(x) for name, x in task.items()} for task in det]  # fp32, whatever autocast did
        return Ego3RTOutput(polar=polar, bev=bev, det=det, seg=None if seg is None else at_least_fp32(seg),
                            depth=depth if self.training else None, gate=gate, perspective=perspective)

    def trace(self, features: list[Tensor], cameras: CameraRig, depth: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """The eyes traced back into the cameras and decoded: image features L x (B, N, C, h_l, w_l)
        -> eye features (B, C, R, S) (polar [ring, ray], or the rect ablation's rows x columns), and the
        depth gate (B, N, Q) of depth-bin logits (B, N, D, h, w) (None without them)."""
        gate = None
        with full_precision(cameras.valid.device):  # geometry in fp32, also under autocast
            reference, _, attend, eye_depth = trace_back(self.eyes.traced, cameras)  # b n q (z) 2, b n q, b n q (z)
            if depth is not None:
                gate = depth_gate(depth, reference, eye_depth, self.eyes.spacing, self.cfg.depth_head)
        content, pos = self.eyes.content_and_position()                         # q c, q c
        eyes = self.decoder(content, pos, reference, attend, features, gate)    # b q c
        return at_least_fp32(eyes.transpose(1, 2).unflatten(2, self.eyes.shape)), gate

    def _check(self, images: Tensor, cameras: CameraRig, bev_from_aug: Tensor | None, values: bool) -> None:
        b, n = cameras.batch_size, cameras.num_cameras
        h, w = cameras.image_size
        if images.dim() != 5 or images.shape != (b, n, 3, h, w):
            raise ValueError(f"images: expected (B, N, 3, H, W) = ({b}, {n}, 3, {h}, {w}) to match cameras, got {tuple(images.shape)}")
        if n > self.cfg.decoder.max_views:
            raise ValueError(f"cameras: expected at most model.decoder.max_views = {self.cfg.decoder.max_views} cameras, got {n}")
        if values:
            cameras.validate()
        if bev_from_aug is not None and bev_from_aug.shape != (b, 3, 3):
            raise ValueError(f"bev_from_aug: expected ({b}, 3, 3), got {tuple(bev_from_aug.shape)}")

    # ---- parameter groups for the training engineer ---------------------------------------------
    def backbone_parameters(self) -> list[nn.Parameter]:
        """Trainable parameters of the image backbone (lr x 0.1)."""
        return [p for p in self.image_features.backbone.parameters() if p.requires_grad]

    def other_parameters(self) -> list[nn.Parameter]:
        """Trainable parameters outside the backbone."""
        backbone = {id(p) for p in self.image_features.backbone.parameters()}
        return [p for p in self.parameters() if p.requires_grad and id(p) not in backbone]

    def representation_modules(self) -> list[nn.Module]:
        """Image features (and their depth and perspective heads), eyes + decoder and BEV encoder: frozen in the segmentation-only second stage."""
        parts = (self.image_features, self.depth_head, self.perspective_head, self.eyes, self.decoder, self.lift, self.bev_encoder)
        return [m for m in parts if m is not None]


def build_model(cfg) -> Ego3RT:
    """The model of a run :class:`~ego3rt.config.schema.Config` (reads cfg.model and cfg.grid)."""
    return Ego3RT(cfg.model, cfg.grid.det, cfg.grid.seg, cfg.grid.rho_max)
