"""Model parts alone: backbones, DCN, the camera-batched image encoder, seam wrap, polar attention."""

from __future__ import annotations

import math

import pytest
import torch

from ego3rt.errors import UserError
from ego3rt.model.backbone import Backbone
from ego3rt.model.config import BackboneConfig, ImageEncoderConfig
from ego3rt.model.dcn import ModulatedDeformConv2d
from ego3rt.model.decoder import DepthwiseFFN
from ego3rt.model.deformable_attention import DeformableAttention
from ego3rt.model.image_features import ImageFeatures, sine_position_embedding
from ego3rt.model.polar_attention import PolarAttention


def test_resnet50_caffe_dcn_backbone() -> None:
    backbone = Backbone(BackboneConfig(name="resnet50", dcn_stages=(3, 4), caffe_stride=True, frozen_stages=1, norm_eval=True))
    assert backbone.channels == (512, 1024, 2048) and backbone.strides == (8, 16, 32)
    first = backbone.stages[1][0]
    assert first.conv1.stride == (2, 2) and first.conv2.stride == (1, 1)  # caffe: stride on the 1x1
    assert isinstance(backbone.stages[2][0].conv2, ModulatedDeformConv2d)
    assert isinstance(backbone.stages[3][2].conv2, ModulatedDeformConv2d)
    assert not isinstance(backbone.stages[1][0].conv2, ModulatedDeformConv2d)
    assert not any(p.requires_grad for p in backbone.stem.parameters())
    assert not any(p.requires_grad for p in backbone.stages[0].parameters())
    assert all(p.requires_grad for p in backbone.stages[1].parameters())
    backbone.train()
    assert not any(m.training for m in backbone.modules() if isinstance(m, torch.nn.BatchNorm2d))
    maps = backbone(torch.zeros(1, 3, 64, 96))
    assert [tuple(m.shape[-2:]) for m in maps] == [(8, 12), (4, 6), (2, 3)]


@pytest.mark.parametrize("name, channels", [("efficientnet_b0", (40, 112, 320)), ("vovnet39", (512, 768, 1024)), ("resnet18", (128, 256, 512))])
def test_other_backbones(name: str, channels: tuple[int, ...]) -> None:
    backbone = Backbone(BackboneConfig(name=name, dcn_stages=(), frozen_stages=-1, norm_eval=False))
    assert backbone.channels == channels
    assert [tuple(m.shape[-2:]) for m in backbone(torch.zeros(1, 3, 64, 96))] == [(8, 12), (4, 6), (2, 3)]


def test_pretrained_from_local_file(tmp_path) -> None:
    import torchvision

    net = torchvision.models.resnet18(weights=None)
    path = tmp_path / "r18.pth"
    torch.save(net.state_dict(), path)
    backbone = Backbone(BackboneConfig(name="resnet18", pretrained=str(path), dcn_stages=(4,), frozen_stages=-1))
    assert torch.equal(backbone.stages[3][1].conv2.weight, net.layer4[1].conv2.weight)  # DCN keeps the weight
    assert torch.equal(backbone.stem[0].weight, net.conv1.weight)
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="pretrained"):
        Backbone(BackboneConfig(name="resnet18", pretrained=str(tmp_path / "junk.pth")))
    with pytest.raises(UserError, match="no such file"):
        Backbone(BackboneConfig(name="resnet18", pretrained=str(tmp_path / "missing.pth")))


def test_dcn_with_zero_offsets_is_half_the_plain_conv() -> None:
    conv = torch.nn.Conv2d(4, 6, 3, padding=1, stride=2)
    x = torch.randn(2, 4, 9, 11)
    assert torch.allclose(ModulatedDeformConv2d(conv)(x), 0.5 * (conv(x) - conv.bias[:, None, None]) + conv.bias[:, None, None], atol=1e-5)


def test_image_encoder_batched_over_cameras_equals_one_camera_at_a_time() -> None:
    torch.manual_seed(0)
    features = ImageFeatures(64, BackboneConfig(name="resnet18", dcn_stages=(), frozen_stages=-1, norm_eval=False),
                             ImageEncoderConfig(num_layers=2, heads=4, points=2, ffn_dim=64, dropout=0.0)).eval()
    with torch.no_grad():
        for layer in features.layers:  # make the sampling depend on the content
            layer.attention.sampling_offsets.weight.normal_(0, 0.1)
            layer.attention.attention_weights.weight.normal_(0, 0.1)
    images = torch.randn(2, 2, 3, 64, 96)
    valid = torch.tensor([[True, False], [True, True]])
    with torch.no_grad():
        batched = features(images, valid)
        for b in range(2):
            for n in range(2):
                single = features(images[b:b + 1, n:n + 1], torch.ones(1, 1, dtype=torch.bool))
                for level, one in zip(batched, single):
                    expected = one[0, 0] if valid[b, n] else torch.zeros_like(one[0, 0])
                    assert torch.allclose(level[b, n], expected, atol=1e-4)


def test_sine_position_embedding() -> None:
    pos = sine_position_embedding(3, 4, 8)
    assert pos.shape == (8, 3, 4)
    # Channel 0 is sin(y) with y the 1-based row index; channel 4 is sin(x).
    assert torch.allclose(pos[0, :, 0], torch.sin(torch.tensor([1.0, 2.0, 3.0])))
    assert torch.allclose(pos[4, 0], torch.sin(torch.tensor([1.0, 2.0, 3.0, 4.0])))
    assert torch.allclose(pos[1, :, 0], torch.cos(torch.tensor([1.0, 2.0, 3.0])))


def test_self_attention_wraps_the_seam() -> None:
    """Rolling the eyes along the rays rolls the output: no seam at theta = 0 (the authors' version has one)."""
    torch.manual_seed(0)
    attention = DeformableAttention(16, heads=2, levels=1, points=3)
    with torch.no_grad():
        attention.sampling_offsets.weight.normal_(0, 1.0)  # offsets of several rays, both signs
        attention.attention_weights.weight.normal_(0, 0.5)
    r, s = 4, 6
    value = torch.randn(1, 16, r, s)
    query = value.flatten(2).transpose(1, 2)
    rings = (torch.arange(r) + 0.5) / r
    rays = (torch.arange(s) + 0.5) / s
    yy, xx = torch.meshgrid(rings, rays, indexing="ij")
    reference = torch.stack([xx, yy], -1).view(1, -1, 2)
    out = attention(query, reference, [value], wrap_x=True).view(1, r, s, 16)
    rolled_value = value.roll(2, dims=-1)
    rolled = attention(rolled_value.flatten(2).transpose(1, 2), reference, [rolled_value], wrap_x=True).view(1, r, s, 16)
    assert torch.allclose(rolled, out.roll(2, dims=2), atol=1e-5)
    plain = attention(rolled_value.flatten(2).transpose(1, 2), reference, [rolled_value]).view(1, r, s, 16)
    assert not torch.allclose(plain, out.roll(2, dims=2), atol=1e-3)


def test_depthwise_ffn_wraps_the_seam() -> None:
    ffn = DepthwiseFFN(8, 16, wrap=True).eval()
    x = torch.randn(1, 8, 5, 7)
    assert torch.allclose(ffn(x.roll(3, -1)), ffn(x).roll(3, -1), atol=1e-5)


@torch.no_grad()
def test_polar_attention_matches_a_loop() -> None:
    torch.manual_seed(0)
    r, s, c = 5, 3, 12
    attention = PolarAttention(c, r, heads=2, qk_dim=4, v_dim=6)
    x = torch.randn(2, r, s, c)
    out = attention(x)
    h, dq, dv = 2, 4, 6
    for b in range(2):
        for ray in range(s):
            qkv = attention.qkv(x[b, :, ray]).view(r, h, 2 * dq + dv)
            heads = []
            for hi in range(h):
                q, k, v = qkv[:, hi, :dq], qkv[:, hi, dq:2 * dq], qkv[:, hi, 2 * dq:]
                rel = lambda d: attention.relative[d + r - 1]  # noqa: E731 - offset d = i - j
                logits = torch.tensor([[float(q[i] @ k[j] + q[i] @ rel(i - j)[:dq] + k[j] @ rel(j - i)[dq:2 * dq]) for j in range(r)] for i in range(r)]) / math.sqrt(dq)
                a = logits.softmax(-1)
                heads.append(torch.stack([sum(a[i, j] * (v[j] + rel(i - j)[2 * dq:]) for j in range(r)) for i in range(r)]))
            expected = attention.output_proj(torch.cat(heads, -1))
            assert torch.allclose(out[b, :, ray], expected, atol=1e-5)


def test_trace_back_visibility_on_the_real_rig() -> None:
    from dataclasses import replace

    from ego3rt.geometry.camera_rig import CameraRig
    from ego3rt.geometry.rig_file import load_rig
    from ego3rt.model.tracing import trace_back

    rig = load_rig().resized(160, 90)
    k = torch.tensor([c.intrinsic for c in rig.cameras], dtype=torch.float32)[None]
    e = torch.stack([c.ego_from_sensor() for c in rig.cameras]).float()[None]
    cameras = CameraRig(k, e, (96, 160), torch.ones(1, 6, dtype=torch.bool))  # padded below to 96 rows
    front = [c.channel for c in rig.cameras].index("CAM_FRONT")
    eyes = torch.tensor([[20.0, 0.0, 0.8], [0.0, 0.0, 40.0]])  # straight ahead; high above the roof
    reference, visible, attend, depth = trace_back(eyes, cameras)
    assert visible[0, :, 0].tolist() == [i == front for i in range(6)]
    assert abs(float(depth[0, front, 0]) - (20.0 - float(e[0, front, 0, 3]))) < 0.5  # camera z: ahead of the lens
    u, v = reference[0, front, 0] * torch.tensor([160.0, 96.0])
    assert abs(float(u) - float(k[0, front, 0, 2])) < 2.0  # on the optical axis, near the principal point
    assert not visible[0, :, 1].any() and attend[0, :, 1].all()  # seen nowhere: attends to every camera
    valid = cameras.valid.clone()
    valid[0, 3] = False
    _, visible, attend, _ = trace_back(eyes, replace(cameras, valid=valid))
    assert attend[0, :, 1].tolist() == [i != 3 for i in range(6)]  # ...but never to a padding camera
    assert torch.isfinite(reference).all() and (reference >= -2).all() and (reference <= 3).all()


def test_trace_back_of_a_pillar_is_each_height_traced_and_visible_at_any() -> None:
    from ego3rt.geometry.camera_rig import CameraRig
    from ego3rt.geometry.rig_file import load_rig
    from ego3rt.model.tracing import trace_back

    rig = load_rig().resized(160, 90)
    k = torch.tensor([c.intrinsic for c in rig.cameras], dtype=torch.float32)[None]
    e = torch.stack([c.ego_from_sensor() for c in rig.cameras]).float()[None]
    cameras = CameraRig(k, e, (96, 160), torch.ones(1, 6, dtype=torch.bool))
    front = [c.channel for c in rig.cameras].index("CAM_FRONT")
    xy = torch.tensor([[20.0, 0.0], [3.0, 0.0], [-30.0, 5.0]])  # ahead; so near ahead that only the ground is seen; behind
    heights = torch.tensor([0.0, 0.8, 40.0])
    pillar = torch.cat([xy[:, None].expand(-1, 3, -1), heights[None, :, None].expand(3, -1, -1)], -1)  # q z 3
    reference, visible, attend, _ = trace_back(pillar, cameras)
    assert reference.shape == (1, 6, 3, 3, 2)
    for z in range(3):
        one, seen, _, _ = trace_back(pillar[:, z], cameras)
        assert torch.equal(reference[:, :, :, z], one)
        assert not (seen & ~visible).any()  # visible at a height: visible
    assert visible[0, front, 0] and not trace_back(pillar[:, 2], cameras)[1][0, front, 0]  # 40 m up: out of view
    v_ground, v_eye = reference[0, front, 0, :2, 1] * 96
    f, cy, camera_height = float(k[0, front, 1, 1]), float(k[0, front, 1, 2]), float(e[0, front, 2, 3])
    assert abs(float(v_ground) - (cy + f * camera_height / (20 - float(e[0, front, 0, 3])))) < 2.0  # the ground lies lower (the rig pitches slightly)
    assert float(v_ground) > float(v_eye)
    assert torch.equal(attend, visible | ~visible.any(1, keepdim=True))
