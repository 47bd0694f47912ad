"""Image backbones from torchvision and timm, cut into a stem and four stages (strides 4/8/16/32).

    resnet18/34/50/101   torchvision; optional caffe-style stride and DCNv2 in chosen stages
    efficientnet_b0      torchvision (the paper's segmentation model)
    vovnet39/57/99       timm ese_vovnet*b (the paper's VoVNet-99 row)

Weights: ``pretrained`` is a local file holding a state dict of the library model (as saved by
``torch.save(model.state_dict())`` or safetensors); nothing is ever downloaded.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from ego3rt.errors import UserError
from ego3rt.model.config import BackboneConfig
from ego3rt.model.dcn import ModulatedDeformConv2d

STRIDES = (4, 8, 16, 32)
TIMM_NAMES = {"vovnet39": "ese_vovnet39b", "vovnet57": "ese_vovnet57b", "vovnet99": "ese_vovnet99b"}


def load_weights(model: nn.Module, path: str) -> None:
    """Load a local state dict into a library model; UserError if the file is unusable or matches nothing."""
    file = Path(path)
    if not file.is_file():
        raise UserError(f"model.backbone.pretrained: no such file {path!r}")
    try:
        if file.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(file))
        else:
            state = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - any unreadable checkpoint is the user's file
        raise UserError(f"model.backbone.pretrained: cannot read {path!r} ({type(error).__name__})") from None
    state = state.get("state_dict", state) if isinstance(state, dict) else state
    own = model.state_dict()
    matched = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
    if not matched:
        raise UserError(f"model.backbone.pretrained: {path!r} has no tensor matching the {type(model).__name__} backbone")
    model.load_state_dict(matched, strict=False)


def _resnet(cfg: BackboneConfig) -> tuple[nn.Module, list[nn.Module]]:
    import torchvision

    net = getattr(torchvision.models, cfg.name)(weights=None)
    if cfg.pretrained:
        load_weights(net, cfg.pretrained)
    stages = [net.layer1, net.layer2, net.layer3, net.layer4]
    for number, stage in enumerate(stages, start=1):
        for block in stage:
            bottleneck = hasattr(block, "conv3")
            if cfg.caffe_stride and bottleneck and block.conv2.stride != (1, 1):
                block.conv1.stride, block.conv2.stride = block.conv2.stride, (1, 1)
            if number in cfg.dcn_stages:
                block.conv2 = ModulatedDeformConv2d(block.conv2)
    stem = nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool)
    return stem, stages


def _efficientnet(cfg: BackboneConfig) -> tuple[nn.Module, list[nn.Module]]:
    import torchvision

    net = torchvision.models.efficientnet_b0(weights=None)
    if cfg.pretrained:
        load_weights(net, cfg.pretrained)
    f = net.features
    return nn.Sequential(f[0], f[1]), [f[2], f[3], nn.Sequential(f[4], f[5]), nn.Sequential(f[6], f[7])]


def _vovnet(cfg: BackboneConfig) -> tuple[nn.Module, list[nn.Module]]:
    import timm

    net = timm.create_model(TIMM_NAMES[cfg.name], pretrained=False)
    if cfg.pretrained:
        load_weights(net, cfg.pretrained)
    return net.stem, list(net.stages)


class Backbone(nn.Module):
    """images (M, 3, H, W) -> the maps of ``out_indices`` stages, (M, channels[i], H / strides[i], W / strides[i])."""

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        if cfg.name.startswith("resnet"):
            stem, stages = _resnet(cfg)
        elif cfg.name == "efficientnet_b0":
            stem, stages = _efficientnet(cfg)
        else:
            stem, stages = _vovnet(cfg)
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
        self._freeze(cfg.frozen_stages)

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
