"""Backbone weight files: torchvision state dicts and mmdetection checkpoints load tensor for tensor, or say why not."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest
import torch
import torchvision

from ego3rt.config import load_run_config
from ego3rt.errors import UserError
from ego3rt.model.backbone import Backbone, weights_from_checkpoint
from ego3rt.model.config import BackboneConfig
from ego3rt.pretrained import read_weights

MMDET_CONFIG = """model = dict(type='FCOS3DMono', backbone=dict(type='ResNet', depth=50, style='caffe',
    dcn=dict(type='DCNv2', deform_groups=1, fallback_on_stride=False), stage_with_dcn=(False, False, True, True)))
img_norm_cfg = dict(mean=[103.530, 116.280, 123.675], std=[1.0, 1.0, 1.0], to_rgb=False)
"""


def _seeded(name: str, seed: int) -> dict[str, torch.Tensor]:
    torch.manual_seed(seed)
    net = getattr(torchvision.models, name)(weights=None)
    with torch.no_grad():  # BatchNorm statistics off their defaults, so that a skipped buffer shows
        for module in net.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.normal_()
                module.running_var.uniform_(0.5, 2.0)
                module.num_batches_tracked.fill_(7)
    return net.state_dict()


def _backbone_tensors(backbone: Backbone) -> dict[str, torch.Tensor]:
    """The backbone's tensors under torchvision's names (stem.0 -> conv1, stages.1 -> layer2, ...)."""
    stem = {"0": "conv1", "1": "bn1"}
    out = {}
    for key, value in backbone.state_dict().items():
        part, index, rest = key.split(".", 2)
        name = f"{stem[index]}.{rest}" if part == "stem" else f"layer{int(index) + 1}.{rest}"
        out[name] = value
    return out


@pytest.mark.parametrize("name, dcn", [("resnet18", ()), ("resnet50", (3, 4)), ("resnet101", (3, 4))])
def test_torchvision_state_dict_every_tensor_equals_the_file(tmp_path: Path, name: str, dcn: tuple, capsys) -> None:
    state = _seeded(name, seed=len(name))
    path = tmp_path / f"{name}.pth"
    torch.save(state, path)
    backbone = Backbone(BackboneConfig(name=name, pretrained=str(path), dcn_stages=dcn, caffe_stride=False, frozen_stages=1))
    mine = _backbone_tensors(backbone)
    for key, value in mine.items():
        if ".conv_offset." in key:  # not in a torchvision file: the plain conv (zero offsets)
            assert not value.any(), key
        else:
            assert torch.equal(value, state[key]), key
    assert not set(state) - set(mine) - {"fc.weight", "fc.bias"}
    report = backbone.pretrained
    offsets = sum(1 for k in mine if ".conv_offset." in k)
    assert report.loaded == len([k for k in mine if not k.endswith("num_batches_tracked")]) - offsets == report.total - offsets
    assert report.normalization == "imagenet" and report.prefix == ""
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"model.backbone.pretrained: loaded {report.loaded} of {report.total} backbone tensors")
    dcn_convs = {"resnet18": 0, "resnet50": 6 + 3, "resnet101": 23 + 3}[name]  # blocks of stages 3 and 4
    assert report.zero_offsets == dcn_convs and (f"DCN offsets of {dcn_convs} convs start at zero" in line) == bool(dcn_convs)


def _mmdet_checkpoint(tmp_path: Path, prefix: str = "backbone.") -> tuple[Path, dict[str, torch.Tensor]]:
    """An mmdet3d-style FCOS3D checkpoint of a ResNet-50 with DCNv2 in stages 3-4: nested, prefixed, with a neck and head."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        donor = Backbone(BackboneConfig(name="resnet50", dcn_stages=(3, 4), caffe_stride=True, frozen_stages=-1))
    torch.manual_seed(3)
    state = {}
    for key, value in _backbone_tensors(donor).items():
        if key.endswith("running_var"):
            state[key] = value.uniform_(0.5, 2.0)
        else:
            state[key] = value.normal_(std=0.1) if value.is_floating_point() else value.fill_(5)
    assert any(".conv_offset." in k for k in state)
    checkpoint = {
        "meta": {"mmdet_version": "2.19.0", "config": MMDET_CONFIG, "epoch": 12, "CLASSES": ("car", "truck")},
        "state_dict": {**{prefix + k: v for k, v in state.items()},
                       "neck.lateral_convs.0.conv.weight": torch.zeros(256, 512, 1, 1),
                       "bbox_head.cls_convs.0.conv.weight": torch.zeros(256, 256, 3, 3)},
        "optimizer": {"state": {}, "param_groups": [{"lr": 0.002, "params": [0, 1]}]},
    }
    path = tmp_path / "fcos3d_r50_dcn.pth"
    torch.save(checkpoint, path)
    return path, state


@pytest.mark.parametrize("prefix", ["backbone.", "img_backbone."])
def test_mmdet_checkpoint_with_dcn_offsets_every_tensor_equals_the_file(tmp_path: Path, prefix: str) -> None:
    path, state = _mmdet_checkpoint(tmp_path, prefix)
    backbone = Backbone(BackboneConfig(name="resnet50", pretrained=str(path), dcn_stages=(3, 4), caffe_stride=True))
    mine = _backbone_tensors(backbone)
    assert mine.keys() == state.keys()
    assert all(torch.equal(mine[k], state[k]) for k in state)  # the DCN offsets included
    report = backbone.pretrained
    assert report.prefix == prefix and report.kind == "an mmdetection checkpoint" and report.zero_offsets == 0
    assert report.loaded == report.total == len([k for k in state if not k.endswith("num_batches_tracked")])
    weights = read_weights(str(path))
    assert (weights.normalization, weights.style) == ("caffe", "caffe")


def test_explicit_prefix_and_the_errors_naming_keys(tmp_path: Path) -> None:
    path, state = _mmdet_checkpoint(tmp_path)
    cfg = dict(name="resnet50", pretrained=str(path), dcn_stages=(3, 4), caffe_stride=True)
    assert Backbone(BackboneConfig(**cfg, prefix="backbone.")).pretrained.loaded > 0
    with pytest.raises(UserError, match=r"model.backbone.prefix: no key of the weights starts with 'encoder\.'"):
        Backbone(BackboneConfig(**cfg, prefix="encoder."))
    # A DCN checkpoint into a backbone without DCN: its offsets have no place.
    with pytest.raises(UserError) as caught:
        Backbone(BackboneConfig(**{**cfg, "dcn_stages": ()}))
    message = str(caught.value)
    assert "tensor(s) of the file the backbone lacks: layer3.0.conv2.conv_offset.weight" in message
    assert "set model.backbone.dcn_stages" in message and "allow_partial=true" in message and "\n" not in message
    partial = Backbone(BackboneConfig(**{**cfg, "dcn_stages": ()}, allow_partial=True)).pretrained
    assert partial.loaded == partial.total and partial.skipped[0].endswith("(unexpected)")
    # A file of another depth: shapes differ, named with both shapes, and missing keys.
    small = tmp_path / "r18.pth"
    torch.save(_seeded("resnet18", 1), small)
    with pytest.raises(UserError, match=r"shape\(s\) differ: conv1.weight|layer1.0.conv1.weight is \(64, 64, 3, 3\) in the file"):
        Backbone(BackboneConfig(name="resnet50", pretrained=str(small), dcn_stages=()))


def test_a_file_whose_keys_match_nothing_names_the_first_expected_and_found_key(tmp_path: Path) -> None:
    path = tmp_path / "other.pth"
    torch.save({"encoder.stem.weight": torch.zeros(3), "encoder.head.bias": torch.zeros(2)}, path)
    with pytest.raises(UserError) as caught:
        Backbone(BackboneConfig(name="resnet18", pretrained=str(path), dcn_stages=(), frozen_stages=-1))
    message = str(caught.value)
    assert "expected keys like 'conv1.weight', the file has 'encoder.stem.weight'" in message and "\n" not in message
    (tmp_path / "list.pth").write_bytes(b"")
    torch.save([torch.zeros(1)], tmp_path / "list.pth")
    with pytest.raises(UserError, match="holds a list, expected a state dict"):
        read_weights(str(tmp_path / "list.pth"))


def test_normalisation_follows_the_weights_and_a_contradiction_warns(tmp_path: Path) -> None:
    torchvision_file = tmp_path / "resnet101.pth"
    torch.save(_seeded("resnet101", 0), torchvision_file)
    mmdet_file, _ = _mmdet_checkpoint(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_run_config("main").data.normalization == "caffe"  # no file: the authors' input
        cfg = load_run_config("main", [f"model.backbone.pretrained={torchvision_file}", "model.backbone.caffe_stride=false"])
        assert (cfg.data.normalization, cfg.model.backbone.weights_normalization) == ("imagenet", "imagenet")
        cfg = load_run_config("main", [f"model.backbone.pretrained={mmdet_file}", "model.backbone.name=resnet50"])
        assert (cfg.data.normalization, cfg.model.backbone.weights_normalization) == ("caffe", "caffe")
        cfg = load_run_config("main", [f"model.backbone.pretrained={mmdet_file}", "model.backbone.weights_normalization=imagenet",
                                       "model.backbone.caffe_stride=true", "model.backbone.name=resnet50"])
        assert cfg.data.normalization == "imagenet"
    with pytest.warns(UserWarning, match=r"data.normalization 'caffe' contradicts the backbone weights: .*resnet101.pth "
                                         r"\(a torchvision/timm state dict\) expects 'imagenet'"):
        cfg = load_run_config("main", [f"model.backbone.pretrained={torchvision_file}", "data.normalization=caffe",
                                       "model.backbone.caffe_stride=false"])
    assert cfg.data.normalization == "caffe"  # kept, as asked
    with pytest.warns(UserWarning, match="model.backbone.caffe_stride=true contradicts the weights: .* pytorch-style"):
        load_run_config("main", [f"model.backbone.pretrained={torchvision_file}"])


def test_frozen_stages_at_random_init_warn_and_checkpoint_builds_do_not(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match=r"model.backbone.frozen_stages=1: the stem and stage 1 stay frozen at their random"):
        Backbone(BackboneConfig(name="resnet18", dcn_stages=(), frozen_stages=1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Backbone(BackboneConfig(name="resnet18", dcn_stages=(), frozen_stages=-1))
        with weights_from_checkpoint():  # ego3rt eval / predict / resume: weights from the checkpoint, file not read
            built = Backbone(BackboneConfig(name="resnet18", dcn_stages=(), frozen_stages=1,
                                            pretrained=str(tmp_path / "gone.pth")))
    assert built.pretrained is None
