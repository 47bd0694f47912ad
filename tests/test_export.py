"""The forward without host synchronisation: static formulation == eager, ``torch.export`` strict, ONNX parity
under onnxruntime, ``torch.compile`` without graph breaks (inference and training), a CUDA sync check where
CUDA exists, and ``ego3rt export``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from ego3rt.cli import main
from ego3rt.config import load_run_config
from ego3rt.inference.export import ExportableEgo3RT, example_inputs, export_onnx, export_program, run_onnx
from ego3rt.model import build_model
from ego3rt.model.graph import force_static
from ego3rt.postprocess import decode_detections

SIZE = (96, 64)  # W, H


def trained_like(*overrides: str):
    """The tiny model with every weight perturbed, so that offsets, attention weights and views all matter."""
    torch.manual_seed(0)
    cfg = load_run_config("tiny", list(overrides))
    model = build_model(cfg).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.02)
    return model, cfg


@pytest.fixture(scope="module")
def exported():
    model, cfg = trained_like()
    program, wrapper, inputs = export_program(model, cfg, 6, SIZE)
    return model, cfg, program, wrapper, inputs


def max_diff(a, b) -> float:
    return max(float((torch.as_tensor(x) - y).abs().max()) for x, y in zip(a, b))


def test_static_formulation_equals_the_eager_one_with_padding_cameras() -> None:
    model, _ = trained_like()
    images, k, e, valid = example_inputs(6, SIZE)
    valid = valid.clone()
    valid[0, 3:5] = False  # padding slots in the middle
    wrapper = ExportableEgo3RT(model, (SIZE[1], SIZE[0]))
    with torch.no_grad():
        eager = wrapper(images, k, e, valid)
        with force_static():
            static = wrapper(images, k, e, valid)
    assert max_diff(static, eager) < 1e-4
    # and with autograd on (the fused sampling's autograd path): same values, gradients flow
    model.train()
    with force_static():
        out = wrapper(images, k, e, valid)
    sum(o.float().square().mean() for o in out).backward()
    assert model.decoder.layers[0].mvaa.attention_weights.weight.grad.abs().sum() > 0


def test_torch_export_strict_matches_eager(exported) -> None:
    model, _, program, wrapper, inputs = exported
    assert program.graph_signature is not None
    with torch.no_grad():
        eager = wrapper(*inputs)
        got = program.module()(*inputs)
        # another rig and other images through the same program: still the eager results
        images, k, e, valid = inputs
        valid = valid.clone()
        valid[0, 2] = False
        other = (torch.randn_like(images), k.flip(1), e.flip(1), valid)
        eager_other, got_other = wrapper(*other), program.module()(*other)
    assert max_diff(got, eager) < 1e-4 and max_diff(got_other, eager_other) < 1e-4
    nodes = {str(n.target) for n in program.graph.nodes if n.op == "call_function"}
    host_reads = ("aten.nonzero", "aten.item", "aten._local_scalar_dense", "aten.masked_select", "aten.unique")
    assert not [name for name in nodes if name.startswith(host_reads)]


def test_onnx_parity_with_onnxruntime(exported, tmp_path) -> None:
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    import onnx

    model, cfg, program, wrapper, inputs = exported
    path = export_onnx(program, wrapper, tmp_path / "tiny.onnx")
    proto = onnx.load(str(path))
    assert {o.domain: o.version for o in proto.opset_import}[""] == 18
    assert "GridSample" in {n.op_type for n in proto.graph.node} and "NonZero" not in {n.op_type for n in proto.graph.node}
    got = run_onnx(path, inputs)
    with torch.no_grad():
        eager = wrapper(*inputs)
    det_eager, seg_eager = wrapper.unflatten(eager)
    det_onnx, seg_onnx = wrapper.unflatten(got)
    heat = max(float((a["heatmap"] - b["heatmap"]).abs().max()) for a, b in zip(det_eager, det_onnx))
    assert heat <= 1e-3 and float((seg_eager - seg_onnx).abs().max()) <= 1e-3
    decode_cfg = replace(cfg.eval.decode, score_threshold=0.0)  # many boxes, so that the comparison means something
    a, b = decode_detections(det_eager, cfg.grid.det, decode_cfg)[0], decode_detections(det_onnx, cfg.grid.det, decode_cfg)[0]
    assert len(a.boxes) > 50 and len(a.boxes) == len(b.boxes)
    # the same boxes (the order of near-equal scores may differ): each has its twin of the same class
    same_class = a.labels[:, None] == b.labels[None, :]
    distance = torch.cdist(a.boxes.double(), b.boxes.double()).masked_fill(~same_class, float("inf"))
    twin = distance.argmin(1)
    assert len(set(twin.tolist())) == len(twin)
    np.testing.assert_allclose(a.boxes.numpy(), b.boxes[twin].numpy(), atol=1e-3)
    np.testing.assert_allclose(a.scores.numpy(), b.scores[twin].numpy(), atol=1e-4)


@pytest.mark.parametrize("train", [False, True], ids=["inference", "training"])
def test_compiles_without_graph_breaks(train: bool) -> None:
    import torch._dynamo

    model, _ = trained_like()
    model.train(train)
    wrapper = ExportableEgo3RT(model, (SIZE[1], SIZE[0]))
    inputs = example_inputs(6, SIZE)
    torch._dynamo.reset()
    with torch.set_grad_enabled(train):
        explanation = torch._dynamo.explain(wrapper)(*inputs)
    assert explanation.graph_break_count == 0 and explanation.graph_count == 1, explanation.break_reasons


@pytest.mark.slow
def test_compiled_training_step_matches_eager() -> None:
    import torch._dynamo

    model, _ = trained_like()
    model.train()
    wrapper = ExportableEgo3RT(model, (SIZE[1], SIZE[0]))
    inputs = example_inputs(6, SIZE)
    with force_static():
        eager = wrapper(*inputs)
    torch._dynamo.reset()
    compiled = torch.compile(wrapper, fullgraph=True)(*inputs)
    assert max_diff(compiled, eager) < 1e-3
    sum(o.square().mean() for o in compiled).backward()
    # every parameter but the depth and perspective heads': auxiliary training losses, not outputs of the exported forward
    without = {name for name, p in model.named_parameters() if p.requires_grad and p.grad is None}
    auxiliary = {name for name, _ in model.named_parameters() if name.startswith(("depth_head.", "perspective_head."))}
    assert auxiliary and without == auxiliary


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_forward_does_not_synchronise() -> None:
    model, _ = trained_like()
    model = model.cuda()
    wrapper = ExportableEgo3RT(model, (SIZE[1], SIZE[0]))
    inputs = [x.cuda() for x in example_inputs(6, SIZE)]
    with torch.no_grad():
        wrapper(*inputs)  # warm-up: lazy initialisation may synchronise once
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            wrapper(*inputs)
        finally:
            torch.cuda.set_sync_debug_mode("default")


def test_export_command(tiny_world, tmp_path, capsys) -> None:
    from inference_helpers import make_checkpoint

    run = make_checkpoint(tmp_path / "run", tiny_world)
    out = tmp_path / "tiny.pt2"
    assert main(["export", "--checkpoint", str(run), "--format", "torch-export", "--out", str(out), "--cameras", "2",
                 "--image-size", "64", "32"]) == 0
    printed = capsys.readouterr().out
    assert f"exported: {out}" in printed and "check: max |export - eager|" in printed
    program = torch.export.load(str(out))
    with torch.no_grad():
        outputs = program.module()(*example_inputs(2, (64, 32)))
    assert outputs[-1].shape[:2] == (1, 5)
    assert main(["export", "--checkpoint", str(run), "--format", "onnx", "--out", str(tmp_path / "x.onnx"), "--image-size", "100", "64"]) == 2
    err = capsys.readouterr().err
    assert "--image-size 100 64: expected W and H that are positive multiples of 32" in err and err.count("\n") == 1
    assert main(["export", "--checkpoint", str(run), "--format", "onnx", "--out", str(tmp_path / "x.onnx"), "--cameras", "7",
                 "--image-size", "64", "32"]) == 2
    assert "--cameras 7: expected 1..6" in capsys.readouterr().err
