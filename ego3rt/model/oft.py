"""An orthographic feature transform (OFT, Roddick et al. 2018) as an alternative view transform:
voxels projected into the cameras, for comparison with tracing the eyes back (``model.view_transform``).

Every BEV cell carries a column of voxel centres at ``model.oft.heights``. Each voxel centre is
projected into every camera of its sample (``CameraRig.project``) and the image features of one
level (``model.oft.level``) are read there bilinearly; the readings of the cameras that see the
voxel (in the image, in front of the camera) are averaged, a voxel seen by none reads zeros. The
column's Z x C features are then collapsed to C by a learned linear layer (a 1x1 conv over the
concatenated heights). The original integrates the features over each voxel's projected
footprint (integral images); sampling at the centre is the same idea at a point.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.grid import BevGrid
from ego3rt.model.config import OftConfig
from ego3rt.precision import full_precision


class OrthographicFeatures(nn.Module):
    """L maps (B, N, C, h_l, w_l) + cameras -> BEV (B, C, H, W) on ``grid``."""

    def __init__(self, dim: int, cfg: OftConfig, grid: BevGrid, levels: int) -> None:
        super().__init__()
        if not 0 <= cfg.level < levels:
            raise ValueError(f"model.oft.level: expected 0..{levels - 1} (image-feature levels), got {cfg.level}")
        self.cfg, self.grid, self.dim = cfg, grid, dim
        centres = grid.cell_centres()  # h w 2
        heights = torch.tensor(cfg.heights, dtype=torch.float32)
        voxels = torch.cat([centres[None].expand(len(heights), -1, -1, -1),
                            heights.view(-1, 1, 1, 1).expand(-1, *centres.shape[:2], 1)], -1)  # z h w 3
        self.register_buffer("voxels", voxels.reshape(-1, 3), persistent=False)  # (z h w) 3
        self.collapse = nn.Conv2d(len(heights) * dim, dim, 1)

    def sample(self, x: Tensor, cameras: CameraRig) -> Tensor:
        """Mean over the cameras that see each voxel of the features read at its projection: (B, C, Z*H*W)."""
        b, n, c = x.shape[:3]
        with full_precision(x.device):
            pixels, _, seen = cameras.project(self.voxels[None].expand(b, -1, -1).float())  # b n p 2, b n p
            h, w = cameras.image_size
            grid = 2 * pixels / pixels.new_tensor([w, h]) - 1  # align_corners=False: pixel edges at -1 and 1
        samples = F.grid_sample(x.flatten(0, 1).float(), grid.flatten(0, 1)[:, None], mode="bilinear",
                                padding_mode="zeros", align_corners=False)  # (b n) c 1 p
        samples = samples.view(b, n, c, -1) * seen[:, :, None].float()
        return samples.sum(1) / seen.sum(1).clamp(min=1)[:, None].float()  # b c p

    def forward(self, features: list[Tensor], cameras: CameraRig) -> Tensor:
        x = features[self.cfg.level]  # b n c h w
        b = x.shape[0]
        height, width = self.grid.shape
        columns = self.sample(x, cameras).view(b, self.dim, len(self.cfg.heights), height, width)  # b c z h w
        return self.collapse(columns.flatten(1, 2))  # b c h w
