"""bf16 autocast on the CPU: which precision a setting resolves to, and that bf16 computes what fp32 does."""

from __future__ import annotations

import pytest
import torch

import ego3rt.precision as precision
from ego3rt.errors import UserError
from ego3rt.model.fused_sampling import sample_sum
from tests.test_model import assert_every_parameter_learns, tiny, two_samples


@pytest.fixture
def cpu_without_bf16(monkeypatch: pytest.MonkeyPatch):
    precision.cpu_bf16_features.cache_clear()
    monkeypatch.setattr(precision.torch.cpu, "_is_amx_tile_supported", lambda: False, raising=False)  # absent from older torch (2.4)
    monkeypatch.setattr(precision.torch.cpu, "_is_avx512_bf16_supported", lambda: False, raising=False)
    yield
    precision.cpu_bf16_features.cache_clear()


def test_settings_resolve(cpu_without_bf16) -> None:
    cpu = torch.device("cpu")
    assert precision.autocast_dtype("fp32", cpu) is None
    assert precision.autocast_dtype("auto", cpu) is None  # falls back to fp32
    with pytest.raises(UserError, match=r"^eval.precision: bf16 needs a CPU with AMX-BF16 or AVX512-BF16 instructions \(this CPU has neither\)"):
        precision.autocast_dtype("bf16", cpu, "eval.precision")
    with pytest.raises(UserError, match="expected one of auto, fp32, bf16, got 'fp16'"):
        precision.autocast_dtype("fp16", cpu)


def test_auto_is_bf16_where_the_cpu_has_the_units(monkeypatch: pytest.MonkeyPatch) -> None:
    precision.cpu_bf16_features.cache_clear()
    monkeypatch.setattr(precision.torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)  # absent from older torch (2.4)
    try:
        assert precision.cpu_bf16_features()[0] == "amx_bf16"
        assert precision.autocast_dtype("auto", "cpu") is torch.bfloat16
        assert precision.autocast_dtype("bf16", "cpu") is torch.bfloat16
    finally:
        precision.cpu_bf16_features.cache_clear()


def test_fused_sampling_runs_in_fp32_under_autocast() -> None:
    """bf16 inputs: the sums are fp32 and equal fp32 inputs' sums; gradients come back in each input's dtype."""
    g = torch.Generator().manual_seed(0)
    maps = [torch.randn(2, 8, 5, 7, generator=g).bfloat16().requires_grad_()]
    grids = (torch.rand(2, 6, 1, 3, 2, generator=g) * 2 - 1).requires_grad_()
    weights = torch.rand(2, 6, 1, 3, generator=g).bfloat16().requires_grad_()
    proj = (torch.randn(8, 8, generator=g).requires_grad_(), torch.randn(8, generator=g).requires_grad_())
    segments = [(0, 4, 0), (4, 6, 1)]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = sample_sum(maps, grids, weights, segments, proj)
    assert out.dtype == torch.float32
    reference = sample_sum([maps[0].float()], grids, weights.float(), segments, proj)
    torch.testing.assert_close(out, reference)
    out.square().sum().backward()
    assert maps[0].grad.dtype == torch.bfloat16 and weights.grad.dtype == torch.bfloat16
    assert grids.grad.dtype == torch.float32 and torch.isfinite(grids.grad).all()


def test_bf16_outputs_match_fp32_within_tolerance() -> None:
    """The tiny model on one batch at random init: every output of bf16 autocast is within 1 % of its
    value plus 10 % of the output's spread (bf16 rounds to 0.4 % of the O(1) activations feeding
    outputs whose spread is ~0.03 here), correlates > 0.99 with fp32, and is returned in fp32."""
    images, cameras = two_samples()
    model = tiny().eval()
    with torch.no_grad():
        full = model(images, cameras)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            half = model(images, cameras)
    pairs = [(full.polar, half.polar), (full.seg, half.seg)]
    pairs += [(f[name], h[name]) for f, h in zip(full.det, half.det) for name in f]
    for a, b in pairs:
        assert b.dtype == torch.float32
        excess = (a - b).abs() - (0.01 * a.abs() + 0.1 * a.std())
        assert excess.max() <= 0, ((a - b).abs().max().item(), a.std().item())
        assert torch.corrcoef(torch.stack([a.flatten(), b.flatten()]))[0, 1] > 0.99


def test_bf16_training_step_reaches_every_parameter() -> None:
    images, cameras = two_samples()
    model = tiny()

    class Autocast(torch.nn.Module):  # the same model, its forward under bf16 autocast
        def __init__(self) -> None:
            super().__init__()
            self.inner = model

        def forward(self, *args):
            with torch.autocast("cpu", dtype=torch.bfloat16):
                return self.inner(*args)

    assert_every_parameter_learns(Autocast().to(memory_format=torch.channels_last), images, cameras)
