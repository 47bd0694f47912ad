"""Task heads on the BEV features, returning raw tensors (targets, losses and decoding live elsewhere).

Detection: CenterPoint, one head per task group of ``ego3rt.classes.TASK_GROUPS``, on the det grid.
Segmentation: one up-sampling module per map class (1x1 conv + BN + ReLU, bilinear up to the seg
grid, 3x3 conv to one logit map), outputs stacked in ``ego3rt.classes.MAP_CLASSES`` order.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ego3rt.classes import MAP_CLASSES, TASK_GROUPS
from ego3rt.precision import at_least_fp32, full_precision

# name -> channels of every CenterPoint sub-head except the heatmap.
REGRESSION_HEADS = {"reg": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2}
NUM_ATTRIBUTES = 8


class OutputConv(nn.Conv2d):
    """The last conv of a head, always in fp32 (also under bf16 autocast): scores and box codes keep
    their resolution (bf16 would round a logit of 2 to steps of 1/64 and create ties in the ranking)."""

    def forward(self, x: Tensor) -> Tensor:
        with full_precision(x.device):
            return super().forward(at_least_fp32(x))


def _conv_bn_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _sub_head(channels: int, out: int) -> nn.Sequential:
    """Two 3x3 convs: conv + BN + ReLU, then the output conv."""
    return nn.Sequential(_conv_bn_relu(channels, channels), OutputConv(channels, out, 3, padding=1))


class DetectionHead(nn.Module):
    """(B, C, H, W) -> one dict per task group: heatmap (B, n_cls, H, W) logits, reg (B, 2), height (B, 1),
    dim (B, 3) log (l, w, h), rot (B, 2) (sin, cos), vel (B, 2) [, attr (B, 8)], all (.., H, W).

    shared: one first conv (C -> channels) for every task group (CenterPoint), or (ours, False) one per
    group, so that no group's box code has to pass through channels the other groups also need.
    """

    def __init__(self, dim: int, channels: int = 64, heatmap_bias: float = -2.19, attributes: bool = False,
                 shared: bool = True) -> None:
        super().__init__()
        self.shared = _conv_bn_relu(dim, channels) if shared else None
        self.task_inputs = None if shared else nn.ModuleList(_conv_bn_relu(dim, channels) for _ in TASK_GROUPS)
        outputs = dict(REGRESSION_HEADS, **({"attr": NUM_ATTRIBUTES} if attributes else {}))
        self.tasks = nn.ModuleList()
        for group in TASK_GROUPS:
            heads = nn.ModuleDict({"heatmap": _sub_head(channels, len(group))})
            heads.update({name: _sub_head(channels, out) for name, out in outputs.items()})
            nn.init.constant_(heads["heatmap"][-1].bias, heatmap_bias)
            self.tasks.append(heads)

    def forward(self, bev: Tensor) -> list[dict[str, Tensor]]:
        if self.shared is not None:
            inputs = [self.shared(bev)] * len(self.tasks)
        else:
            inputs = [conv(bev) for conv in self.task_inputs]
        return [{name: head(x) for name, head in task.items()} for task, x in zip(self.tasks, inputs)]


class SegmentationHead(nn.Module):
    """(B, C, H, W) on the det grid -> (B, len(MAP_CLASSES), Hs, Ws) logits on the seg grid (same extent)."""

    def __init__(self, dim: int, out_shape: tuple[int, int], channels: int = 64) -> None:
        super().__init__()
        self.out_shape = out_shape
        self.reduce = nn.ModuleList(
            nn.Sequential(nn.Conv2d(dim, channels, 1, bias=False), nn.BatchNorm2d(channels), nn.ReLU(inplace=True))
            for _ in MAP_CLASSES
        )
        self.predict = nn.ModuleList(OutputConv(channels, 1, 3, padding=1) for _ in MAP_CLASSES)

    def forward(self, bev: Tensor) -> Tensor:
        maps = []
        for reduce, predict in zip(self.reduce, self.predict):
            x = F.interpolate(reduce(bev), size=self.out_shape, mode="bilinear", align_corners=False)
            maps.append(predict(x))
        return torch.cat(maps, 1)
