"""The tiny preset end to end: shapes, gradients to every parameter, ablations, bad input, masked cameras."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from ego3rt.classes import MAP_CLASSES, TASK_GROUPS
from ego3rt.config import load_run_config
from ego3rt.geometry.camera_rig import CameraRig
from ego3rt.geometry.rig_file import load_rig
from ego3rt.model import Ego3RTOutput, build_model

H, W = 64, 96


def nuscenes_cameras(batch: int, cameras: int = 6) -> CameraRig:
    """The real n008 rig at H x W, repeated over the batch."""
    rig = load_rig().resized(W, H)
    k = torch.tensor([c.intrinsic for c in rig.cameras[:cameras]], dtype=torch.float32)
    e = torch.stack([c.ego_from_sensor() for c in rig.cameras[:cameras]]).float()
    return CameraRig(k.expand(batch, -1, -1, -1).clone(), e.expand(batch, -1, -1, -1).clone(), (H, W), torch.ones(batch, cameras, dtype=torch.bool))


def two_samples() -> tuple[torch.Tensor, CameraRig]:
    """Sample 0 with all 6 cameras, sample 1 with 4 (the last two are padding)."""
    cameras = nuscenes_cameras(2)
    valid = cameras.valid.clone()
    valid[1, 4:] = False
    return torch.randn(2, 6, 3, H, W, generator=torch.Generator().manual_seed(0)), replace(cameras, valid=valid)


def tiny(*overrides: str):
    torch.manual_seed(0)
    return build_model(load_run_config("tiny", list(overrides)))


def total_loss(out: Ego3RTOutput) -> torch.Tensor:
    loss = (out.polar if out.polar is not None else out.bev).square().mean()
    for task in out.det:
        loss = loss + sum(v.sin().mean() for v in task.values())
    if out.seg is not None:
        loss = loss + out.seg.sin().mean()
    if out.depth is not None:  # the tiny preset's auxiliary depth head (training mode)
        loss = loss + out.depth.sin().mean()
    if out.perspective is not None:  # the auxiliary perspective head (training mode)
        loss = loss + out.perspective.sin().mean()
    return loss


def assert_every_parameter_learns(model, images, cameras) -> None:
    # Offsets and attention weights start at exactly zero (official init), which zeroes the gradient of
    # what feeds them; after one optimiser step every parameter must receive a non-zero gradient.
    optimiser = torch.optim.SGD(model.parameters(), lr=0.1)
    for step in range(2):
        optimiser.zero_grad()
        out = model(images, cameras)
        loss = total_loss(out)
        assert torch.isfinite(loss)
        loss.backward()
        if step == 0:
            optimiser.step()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.abs().sum() > 0)]
    assert not missing, missing
    assert all(torch.isfinite(p.grad).all() for p in model.parameters() if p.grad is not None)


def test_tiny_forward_shapes() -> None:
    model = tiny("model.seg_head=true", "model.attr_head=true")
    cfg = load_run_config("tiny")
    images, cameras = two_samples()
    out = model(images, cameras)
    h, w = cfg.grid.det.shape
    c, rings, rays = cfg.model.embed_dim, cfg.model.eyes.rings, cfg.model.eyes.rays
    assert out.polar.shape == (2, c, rings, rays) and out.bev.shape == (2, c, h, w)
    assert len(out.det) == len(TASK_GROUPS)
    for group, task in zip(TASK_GROUPS, out.det):
        sizes = {k: v.shape[1] for k, v in task.items()}
        assert sizes == {"heatmap": len(group), "reg": 2, "height": 1, "dim": 3, "rot": 2, "vel": 2, "attr": 8}
        assert all(v.shape[2:] == (h, w) for v in task.values())
    assert out.seg.shape == (2, len(MAP_CLASSES), *cfg.grid.seg.shape)


def test_tiny_every_parameter_learns() -> None:
    images, cameras = two_samples()
    assert_every_parameter_learns(tiny("model.seg_head=true", "model.attr_head=true"), images, cameras)


@pytest.mark.parametrize("overrides", [
    ("model.eyes.layout=rect", "model.decoder.polar_attention=false"),
    ("model.decoder.adaptive_offsets=false",),
    ("model.decoder.polar_attention=false",),
    ("model.decoder.sparse=false",),
    ("model.eyes.heights=[0.0, 1.6]",),
    ("model.eyes.heights=[0.0, 1.6]", "model.eyes.pillar=apart"),
    ("model.depth_head.gate=visible",),
    ("model.heads.det_shared=false",),
], ids=["rect-grid", "fixed-offsets", "no-polar-attention", "dense-mvaa", "pillar-heights", "pillar-apart", "depth-gate",
        "det-input-per-group"])
def test_tiny_ablations_learn(overrides) -> None:
    images, cameras = two_samples()
    model = tiny(*overrides)
    assert_every_parameter_learns(model, images, cameras)
    if "model.decoder.adaptive_offsets=false" in overrides:
        assert model.decoder.layers[0].mvaa.sampling_offsets is None
    if "model.heads.det_shared=false" in overrides:
        assert model.det_head.shared is None and len(model.det_head.task_inputs) == len(TASK_GROUPS)


def test_sparse_and_dense_models_agree() -> None:
    images, cameras = two_samples()
    model = tiny().eval()
    dense = tiny("model.decoder.sparse=false").eval()
    dense.load_state_dict(model.state_dict())
    with torch.no_grad():
        for layer in model.decoder.layers:  # leave the zero init so that the views really differ
            layer.mvaa.attention_weights.weight.normal_(0, 0.5)
            layer.mvaa.sampling_offsets.weight.normal_(0, 0.5)
        dense.load_state_dict(model.state_dict())
        a, b = model(images, cameras), dense(images, cameras)
    assert torch.allclose(a.polar, b.polar, atol=1e-4)


def test_a_pillar_of_one_height_is_the_eyes_at_that_height() -> None:
    images, cameras = two_samples()
    model = tiny("model.eyes.height=0.3").eval()
    pillar = tiny("model.eyes.heights=[0.3]").eval()
    pillar.load_state_dict(model.state_dict())
    with torch.no_grad():
        assert torch.equal(model(images, cameras).polar, pillar(images, cameras).polar)
        two = tiny("model.eyes.heights=[0.3, 2.0]").eval()
        two.load_state_dict(model.state_dict())
        for layer in two.decoder.layers:  # leave the zero init so that the sampling points really differ
            layer.mvaa.sampling_offsets.weight.normal_(0, 0.5)
            layer.mvaa.attention_weights.weight.normal_(0, 0.5)
        assert not torch.allclose(two(images, cameras).polar, model(images, cameras).polar, atol=1e-3)


def test_heights_apart_in_the_model_sparse_equals_dense() -> None:
    images, cameras = two_samples()
    apart = tiny("model.eyes.heights=[0.0, 1.6]", "model.eyes.pillar=apart").eval()
    dense = tiny("model.eyes.heights=[0.0, 1.6]", "model.eyes.pillar=apart", "model.decoder.sparse=false").eval()
    assert all(layer.mvaa.groups == 2 and layer.mvaa.output_proj.in_features == 2 * 64 for layer in apart.decoder.layers)
    with torch.no_grad():
        for layer in apart.decoder.layers:  # leave the zero init so that the heights' weights differ
            layer.mvaa.attention_weights.weight.normal_(0, 0.5)
            layer.mvaa.sampling_offsets.weight.normal_(0, 0.5)
        dense.load_state_dict(apart.state_dict())
        assert torch.allclose(apart(images, cameras).polar, dense(images, cameras).polar, atol=1e-4)


def test_checkpointed_layers_give_the_same_outputs_and_gradients() -> None:
    """Encoder (with dropout, whose mask the recomputation must draw again) and decoder checkpointed == not."""
    images, cameras = two_samples()
    results = []
    for checkpoint in ("false", "true"):
        model = tiny("model.image_encoder.dropout=0.1", f"model.image_encoder.checkpoint={checkpoint}",
                     f"model.decoder.checkpoint={checkpoint}").train()
        with torch.no_grad():
            for layer in model.decoder.layers:
                layer.mvaa.attention_weights.weight.normal_(0, 0.5)
        torch.manual_seed(1)
        out = model(images, cameras)
        total_loss(out).backward()
        results.append([out.polar.detach()] + [p.grad.clone() for p in model.parameters() if p.grad is not None])
    assert len(results[0]) == len(results[1])
    for a, b in zip(*results):
        assert torch.allclose(a, b, atol=1e-5), (a - b).abs().max()


def test_masked_camera_is_ignored() -> None:
    images, cameras = two_samples()
    model = tiny().eval()
    changed = images.clone()
    changed[1, 4:] = 1e3  # the padding cameras of sample 1
    with torch.no_grad():
        a, b = model(images, cameras), model(changed, cameras)
    assert torch.equal(a.polar, b.polar)
    # Dropping a real camera at inference time still runs and changes only what it saw.
    valid = cameras.valid.clone()
    valid[0, 0] = False
    with torch.no_grad():
        c = model(images, replace(cameras, valid=valid))
    assert torch.isfinite(c.polar).all()


def test_bev_augmentation_warp() -> None:
    images, cameras = two_samples()
    model = tiny().eval()
    identity = torch.eye(3).expand(2, 3, 3)
    with torch.no_grad():
        plain, warped = model(images, cameras), model(images, cameras, bev_from_aug=identity)
    assert torch.allclose(plain.bev, warped.bev, atol=1e-5)
    with pytest.raises(ValueError, match="bev_from_aug"):
        model(images, cameras, bev_from_aug=torch.eye(3)[None])


def test_bad_input() -> None:
    images, cameras = two_samples()
    model = tiny().eval()
    with pytest.raises(ValueError, match="images"):
        model(images[:, :5], cameras)
    with pytest.raises(ValueError, match="images"):
        model(images[..., :32, :], cameras)
    with pytest.raises(ValueError, match="valid"):
        model(images, replace(cameras, valid=torch.zeros_like(cameras.valid).index_fill(1, torch.tensor([0]), True).logical_and(torch.tensor([[True], [False]]))))
    bad = cameras.ego_from_cam.clone()
    bad[0, 1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="ego_from_cam"):
        model(images, replace(cameras, ego_from_cam=bad))
    k = cameras.intrinsics.clone()
    k[0, 2] = 0
    with pytest.raises(ValueError, match="intrinsics"):
        model(images, replace(cameras, intrinsics=k))


def test_config_rejects_polar_attention_on_rect_grid() -> None:
    from ego3rt.errors import UserError

    with pytest.raises(UserError, match="polar_attention"):
        load_run_config("tiny", ["model.eyes.layout=rect"])


def test_parameter_groups() -> None:
    model = tiny()
    backbone, other = model.backbone_parameters(), model.other_parameters()
    assert {id(p) for p in backbone}.isdisjoint({id(p) for p in other})
    assert len(backbone) + len(other) == sum(1 for p in model.parameters() if p.requires_grad)
    modules = model.representation_modules()
    assert model.image_features in modules and model.decoder in modules and model.det_head not in modules


def test_segmentation_only_model() -> None:
    images, cameras = two_samples()
    model = tiny("model.det_head=false", "model.seg_head=true").eval()
    assert model.det_head is None
    with torch.no_grad():
        out = model(images, cameras)
    assert out.det == [] and out.seg.shape[:2] == (2, len(MAP_CLASSES))


def test_geometric_eye_positions_share_one_map_over_all_eyes():
    """position learned+sine: the position embedding gets a linear map of a sine encoding of (x, y);
    its gradient collects every eye's, and the model trains every parameter."""
    images, cameras = two_samples()
    model = tiny("model.eyes.position=learned+sine")
    content, pos = model.eyes.content_and_position()
    torch.testing.assert_close(pos, model.eyes.embedding[:, 64:] + model.eyes.geometry(model.eyes.sine))
    assert model.eyes.sine.shape == (20 * 64, 32) and model.eyes.sine.abs().max() <= 1
    assert_every_parameter_learns(model, images, cameras)
