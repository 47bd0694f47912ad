"""Image backbones from torchvision and timm, cut into a stem and four stages (strides 4/8/16/32).

    resnet18/34/50/101   torchvision; optional caffe-style stride and DCNv2 in chosen stages
    efficientnet_b0      torchvision (the paper's segmentation model)
    vovnet39/57/99       timm ese_vovnet*b (the paper's VoVNet-99 row)

Weights: ``pretrained`` is a local file, loaded after the DCN replacement so that a DCN checkpoint's
offset convs are kept: a torchvision / timm state dict or an mmdetection / mmdet3d checkpoint
(:mod:`ego3rt.pretrained` reads it, strips its prefix and names what does not fit); nothing is
ever downloaded. A model whose weights come from an ego3rt checkpoint is built inside
:func:`weights_from_checkpoint`, which skips the file (it may be gone) and the warning below.
Without a file, stages frozen by ``frozen_stages`` stay at their random initialisation: a warning.
"""

from __future__ import annotations

import contextlib
import contextvars
import warnings

import torch
from torch import Tensor, nn

from ego3rt.errors import UserError
from ego3rt.model.config import BackboneConfig
from ego3rt.model.dcn import ModulatedDeformConv2d
from ego3rt.pretrained import LoadReport, announce, load_backbone_weights

STRIDES = (4, 8, 16, 32)
TIMM_NAMES = {"vovnet39": "ese_vovnet39b", "vovnet57": "ese_vovnet57b", "vovnet99": "ese_vovnet99b"}


_FROM_CHECKPOINT: contextvars.ContextVar[bool] = contextvars.ContextVar("weights_from_checkpoint", default=False)


@contextlib.contextmanager
def weights_from_checkpoint():
    """Build backbones without reading ``pretrained`` (their weights come from a checkpoint next)."""
    token = _FROM_CHECKPOINT.set(True)
    try:
        yield
    finally:
        _FROM_CHECKPOINT.reset(token)


def _resnet(cfg: BackboneConfig) -> tuple[nn.Module, nn.Module, list[nn.Module]]:
    import torchvision

    net = getattr(torchvision.models, cfg.name)(weights=None)
    stages = [net.layer1, net.layer2, net.layer3, net.layer4]
    for number, stage in enumerate(stages, start=1):
        for block in stage:
            bottleneck = hasattr(block, "conv3")
            if cfg.caffe_stride and bottleneck and block.conv2.stride != (1, 1):
                block.conv1.stride, block.conv2.stride = block.conv2.stride, (1, 1)
            if number in cfg.dcn_stages:
                block.conv2 = ModulatedDeformConv2d(block.conv2)
    stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
    return net, stem, stages


def _efficientnet(cfg: BackboneConfig) -> tuple[nn.Module, nn.Module, list[nn.Module]]:
    import torchvision

    net = torchvision.models.efficientnet_b0(weights=None)
    f = net.features
    return net, nn.Sequential(f[0], f[1]), [f[2], f[3], nn.Sequential(f[4], f[5]), nn.Sequential(f[6], f[7])]


def _vovnet(cfg: BackboneConfig) -> tuple[nn.Module, nn.Module, list[nn.Module]]:
    try:
        import timm
    except ImportError:
        raise UserError(f"model.backbone.name {cfg.name}: needs timm (pip install 'ego3rt[timm]')") from None
    net = timm.create_model(TIMM_NAMES[cfg.name], pretrained=False)
    return net, net.stem, list(net.stages)


class Backbone(nn.Module):
    """images (M, 3, H, W) -> the maps of ``out_indices`` stages, (M, channels[i], H / strides[i], W / strides[i])."""

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        if cfg.name.startswith("resnet"):
            net, stem, stages = _resnet(cfg)
        elif cfg.name == "efficientnet_b0":
            net, stem, stages = _efficientnet(cfg)
        else:
            net, stem, stages = _vovnet(cfg)
        self.stem = stem
        self.stages = nn.ModuleList(stages[: max(cfg.out_indices)])
        self.out_indices = tuple(cfg.out_indices)
        self.norm_eval = cfg.norm_eval
        self.frozen_stages = -1
        self.strides = tuple(STRIDES[i - 1] for i in self.out_indices)
        with torch.no_grad():
            was_training = self.training
            self.eval()
            maps = self(torch.zeros(1, 3, 64, 64))
            self.train(was_training)
        self.channels = tuple(m.shape[1] for m in maps)
        self.pretrained: LoadReport | None = None  # what the weights file gave, when one was read
        if cfg.pretrained and not _FROM_CHECKPOINT.get():
            self.pretrained = load_backbone_weights(net, self, cfg.pretrained, cfg.prefix, cfg.allow_partial)
            announce(self.pretrained)
        self._freeze(cfg.frozen_stages)
        if cfg.frozen_stages >= 0 and not cfg.pretrained and not _FROM_CHECKPOINT.get():
            frozen = "the stem" + (f" and stages 1-{cfg.frozen_stages}" if cfg.frozen_stages > 1 else
                                   " and stage 1" if cfg.frozen_stages == 1 else "")
            warnings.warn(f"model.backbone.frozen_stages={cfg.frozen_stages}: {frozen} stay frozen at their random "
                          f"initialisation (model.backbone.pretrained is not set; set it, or frozen_stages=-1)", stacklevel=2)

    def _freeze(self, frozen_stages: int) -> None:
        modules = ([self.stem] if frozen_stages >= 0 else []) + list(self.stages[: max(frozen_stages, 0)])
        for module in modules:
            module.eval()
            for p in module.parameters():
                p.requires_grad_(False)
        self.frozen_stages = frozen_stages

    def train(self, mode: bool = True) -> "Backbone":
        super().train(mode)
        if mode:
            frozen = ([self.stem] if self.frozen_stages >= 0 else []) + list(self.stages[: max(self.frozen_stages, 0)])
            for module in frozen:
                module.eval()
            if self.norm_eval:
                for m in self.modules():
                    if isinstance(m, nn.modules.batchnorm._BatchNorm):
                        m.eval()
        return self

    def forward(self, images: Tensor) -> list[Tensor]:
        x = self.stem(images)
        out = []
        for number, stage in enumerate(self.stages, start=1):
            x = stage(x)
            if number in self.out_indices:
                out.append(x)
        return out
