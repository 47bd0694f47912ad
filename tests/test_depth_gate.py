"""The depth gate (``model.depth_head.gate``): against a slow reference, its meaning on a confident head,
MVAA's three paths and a loop with the gate, the model at inference, gradients, export, bad settings."""

from __future__ import annotations

import re

import pytest
import torch

from ego3rt.config import load_run_config
from ego3rt.errors import UserError
from ego3rt.inference.export import ExportableEgo3RT, example_inputs, export_program
from ego3rt.model import build_model
from ego3rt.model.config import DepthHeadConfig
from ego3rt.model.depth_gate import depth_gate
from ego3rt.model.graph import force_static
from tests.test_model import two_samples
from tests.test_mvaa import bilinear_loop, make_case, mvaa_loop

GATE = ["data.resize_hw=[64, 96]", "model.depth_head.gate=visible"]


def slow_gate(logits, reference, depth, spacing: float, cfg: DepthHeadConfig) -> torch.Tensor:
    """One eye at a time: the probabilities sampled bilinearly at its projection, each bin's mass spread
    evenly over [depth_min + k step, depth_min + (k + 1) step], integrated over [d - s/2, d + s/2]
    ("surface") or [d - s, infinity) ("visible")."""
    b, n, bins = logits.shape[:3]
    q = reference.shape[2]
    out = torch.zeros(b, n, q, dtype=torch.float64)
    for bi in range(b):
        for t in range(n):
            p = logits[bi, t].double().softmax(0)  # d h w
            for qi in range(q):
                at = bilinear_loop(p, float(reference[bi, t, qi, 0]), float(reference[bi, t, qi, 1]))  # d
                d = float(depth[bi, t, qi])
                lo, hi = (d - spacing / 2, d + spacing / 2) if cfg.gate == "surface" else (d - spacing, float("inf"))
                for k in range(bins):
                    start = cfg.depth_min + k * cfg.depth_step
                    overlap = max(0.0, min(hi, start + cfg.depth_step) - max(lo, start))
                    out[bi, t, qi] += at[k] * overlap / cfg.depth_step
    return out


@pytest.mark.parametrize("kind", ["surface", "visible"])
def test_gate_equals_the_slow_reference_inside_beside_and_outside_the_image_and_range(kind):
    cfg = DepthHeadConfig(enabled=True, gate=kind, depth_min=1.0, depth_max=11.0, depth_step=1.0)
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 3, cfg.bins, 5, 7, generator=g) * 2
    reference = torch.rand(2, 3, 9, 2, generator=g) * 1.4 - 0.2  # some outside the image, some on its border
    depth = torch.rand(2, 3, 9, generator=g) * 14 - 1.5  # some behind the camera, below depth_min, beyond depth_max
    for spacing in (0.6, 3.6):
        fast = depth_gate(logits, reference, depth, spacing, cfg)
        slow = slow_gate(logits, reference, depth, spacing, cfg)
        torch.testing.assert_close(fast.double(), slow, atol=1e-5, rtol=0)
        assert fast.dtype == torch.float32 and fast.min() >= 0 and fast.max() <= 1


@pytest.mark.parametrize("kind, expected", [("surface", [1.0, 1.0, 0.0, 0.0]), ("visible", [1.0, 1.0, 0.0, 1.0])])
def test_a_confident_head_closes_the_gate_behind_the_surface(kind, expected):
    """The head sure the surface is 7.5 m away everywhere, eyes 2 m apart along the ray: the eye at the
    surface and one just behind it read it ("surface": within half a spacing, 0.4 m; "visible": within
    a spacing, 1.5 m, as a car's centre stands behind its visible face); the one 4.5 m behind does not;
    the one 4.5 m in front (road before a car) does for "visible" only."""
    cfg = DepthHeadConfig(enabled=True, gate=kind, depth_min=1.0, depth_max=21.0, depth_step=1.0)
    logits = torch.full((1, 1, cfg.bins, 4, 4), -30.0)
    logits[:, :, 6] = 30.0  # bin [7, 8)
    reference = torch.full((1, 1, 4, 2), 0.5)
    depth = torch.tensor([[[7.5, 9.0, 12.0, 3.0]]]) if kind == "visible" else torch.tensor([[[7.5, 7.9, 12.0, 3.0]]])
    torch.testing.assert_close(depth_gate(logits, reference, depth, 2.0, cfg), torch.tensor([[expected]]))


def test_mvaa_with_a_gate_sparse_equals_dense_equals_static_equals_the_loop():
    m, query, reference, attend, features = make_case(seed=4)
    gate = torch.rand(attend.shape, generator=torch.Generator().manual_seed(1))
    sparse = m(query, reference, attend, features, gate=gate)
    dense = m(query, reference, attend, features, dense=True, gate=gate)
    static = m.output_proj(m._static(query, reference, attend, features, gate))
    with torch.no_grad():
        loop = mvaa_loop(m, query, reference, attend, features, gate=gate)
    for other in (dense, static, loop):
        torch.testing.assert_close(sparse, other, atol=1e-5, rtol=0)
    torch.testing.assert_close(m(query, reference, attend, features, gate=torch.ones_like(gate)), m(query, reference, attend, features))
    assert not torch.allclose(sparse, m(query, reference, attend, features), atol=1e-3)
    with pytest.raises(ValueError, match=r"gate: expected \(2, 3, 5\) like attend"):
        m(query, reference, attend, features, gate=gate[:, :2])


def test_mvaa_gate_gradients_sparse_equal_dense():
    m, query, reference, attend, features = make_case(seed=6)
    grads = []
    for dense in (False, True):
        gate = torch.rand(attend.shape, generator=torch.Generator().manual_seed(2)).requires_grad_()
        m.zero_grad()
        m(query, reference, attend, features, dense=dense, gate=gate).square().sum().backward()
        grads.append([gate.grad] + [p.grad.clone() for p in m.parameters()])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)
    assert grads[0][0][attend].abs().min() > 0 and grads[0][0][~attend].abs().max() == 0  # pairs not attended: no effect


def test_the_model_gates_at_inference_and_the_detection_loss_trains_the_depth_head():
    torch.manual_seed(0)
    model = build_model(load_run_config("tiny", GATE))
    images, cameras = two_samples()
    model.eval()
    with torch.no_grad():
        out = model(images, cameras)
    assert out.depth is None and out.gate.shape == (2, 6, 20 * 64) and 0 <= out.gate.min() and out.gate.max() <= 1
    assert out.gate.max() > 0
    model.train()
    out = model(images, cameras)
    assert out.depth is not None
    sum(task["heatmap"].sum() for task in out.det).backward()  # no depth loss: the gradient comes through the gate
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.depth_head.parameters())


def test_without_the_gate_nothing_is_gated():
    model = build_model(load_run_config("tiny", ["data.resize_hw=[64, 96]"])).eval()
    with torch.no_grad():
        assert model(*two_samples()).gate is None


def test_the_static_formulation_and_torch_export_equal_the_eager_one_with_the_gate():
    torch.manual_seed(0)
    model = build_model(load_run_config("tiny", ["model.depth_head.gate=surface"])).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    size = (96, 64)
    images, k, e, valid = example_inputs(6, size)
    wrapper = ExportableEgo3RT(model, (size[1], size[0]))
    with torch.no_grad():
        eager = wrapper(images, k, e, valid)
        with force_static():
            static = wrapper(images, k, e, valid)
    assert max(float((a - b).abs().max()) for a, b in zip(static, eager)) < 1e-4
    program, wrapper, inputs = export_program(model, load_run_config("tiny", ["model.depth_head.gate=surface"]), 6, size)
    with torch.no_grad():
        exported = program.module()(*inputs)
        assert max(float((a - b).abs().max()) for a, b in zip(exported, wrapper(*inputs))) < 1e-4


@pytest.mark.parametrize("overrides, message", [
    (["model.depth_head.enabled=false", "model.depth_head.gate=visible"],
     "'model.depth_head.gate': 'visible' needs model.depth_head.enabled true (the gate reads the depth head), got enabled false"),
    (["model.depth_head.gate=visible", "model.eyes.heights=[0.0, 0.8]"], "and eyes at one height (model.eyes.heights empty), got 'ego3rt' and heights [0.0, 0.8]"),
    (["model.depth_head.gate=surface", "model.view_transform=lss"], "'model.depth_head.gate': needs model.view_transform 'ego3rt' and eyes at one height (model.eyes.heights empty), got 'lss'"),
])
def test_bad_gate_settings_are_refused_when_loaded(overrides, message):
    """Also a value that is not a kind of gate."""
    with pytest.raises(UserError, match=re.escape(message)):
        load_run_config("tiny", overrides)
    with pytest.raises(UserError, match=re.escape("'model.depth_head.gate': expected one of 'none', 'surface', 'visible', got True")):
        load_run_config("tiny", ["model.depth_head.gate=true"])
