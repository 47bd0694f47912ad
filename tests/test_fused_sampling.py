"""sample_sum (projection + sampling fused, recomputing backward) == the plain autograd composition."""

from __future__ import annotations

import pytest
import torch

from ego3rt.model.deformable_attention import DeformableAttention
from ego3rt.model.fused_sampling import sample_sum
from ego3rt.model.sampling import deformable_aggregate

SEGMENTS = [(0, 3, 2), (3, 3, 0), (3, 7, 1), (7, 9, 2)]  # an empty one, and group 2 read twice


@pytest.fixture(autouse=True, params=["kept", "recomputed"])
def backward_mode(request, monkeypatch):
    """Every test twice: the values and samples kept by the forward pass, and recomputed in the backward pass."""
    from ego3rt.model import fused_sampling

    if request.param == "recomputed":
        monkeypatch.setattr(fused_sampling, "KEEP_BYTES", 0)
    return request.param


def reference_sum(maps, locations, weights, segments, projection, wrap_x):
    """The same sum written with plain autograd ops: project the maps, then deformable_aggregate per segment."""
    m = locations.shape[0]
    out = []
    for start, stop, group in segments:
        values = []
        for f in maps:
            c, h, w = f.shape[1:]
            x = f[group].reshape(c, h * w)
            if projection is not None:
                x = projection[0] @ x + projection[1][:, None]
            values.append(x.reshape(m, c // m, h, w))
        out.append(deformable_aggregate(values, locations[:, start:stop], weights[:, start:stop], wrap_x))
    return torch.cat(out, -1)


def grid_of(locations, maps, wrap_x):
    """Unit locations -> the grid_sample coordinates sample_sum takes (as the model computes them)."""
    from ego3rt.model.sampling import wrapped_locations

    if wrap_x:
        locations = torch.stack([wrapped_locations(locations[:, :, i], f.shape[-1]) for i, f in enumerate(maps)], 2)
    return 2 * locations - 1


def make(dtype, seed=0):
    g = torch.Generator().manual_seed(seed)
    groups, c, m, p, k = 3, 4, 2, 9, 3
    maps = [torch.randn(groups, c, 4, 5, generator=g, dtype=dtype), torch.randn(groups, c, 2, 3, generator=g, dtype=dtype)]
    locations = torch.rand(m, p, 2, k, 2, generator=g, dtype=dtype) * 1.4 - 0.2  # some outside the maps
    weights = torch.rand(m, p, 2, k, generator=g, dtype=dtype)
    projection = (torch.randn(c, c, generator=g, dtype=dtype), torch.randn(c, generator=g, dtype=dtype))
    return maps, locations, weights, projection


@pytest.mark.parametrize("project", [True, False])
@pytest.mark.parametrize("wrap_x", [False, True])
def test_values_and_gradients_equal_plain_autograd(project: bool, wrap_x: bool) -> None:
    maps, locations, weights, projection = make(torch.float32)
    projection = projection if project else None
    leaves = [*maps, locations, weights, *(projection or ())]
    results = []
    for fused in (True, False):
        for x in leaves:
            x.requires_grad_(True)
            x.grad = None
        if fused:
            out = sample_sum(maps, grid_of(locations, maps, wrap_x), weights, SEGMENTS, projection, wrap_x)
        else:
            out = reference_sum(maps, locations, weights, SEGMENTS, projection, wrap_x)
        (out * torch.linspace(-1, 2, out.numel()).view(out.shape)).sum().backward()
        results.append([out.detach()] + [x.grad.clone() for x in leaves])
    for name, a, b in zip(["out", "map0", "map1", "locations", "weights", "proj_w", "proj_b"], *results):
        assert torch.allclose(a, b, atol=1e-5), (name, (a - b).abs().max())


def test_gradcheck_float64_with_projection_and_wrap() -> None:
    maps, locations, weights, projection = make(torch.float64)
    inputs = [x.requires_grad_(True) for x in (*maps, locations, weights, *projection)]

    def fused(m0, m1, loc, w, pw, pb):
        return sample_sum([m0, m1], grid_of(loc, [m0, m1], True), w, SEGMENTS, (pw, pb), wrap_x=True)

    assert torch.autograd.gradcheck(fused, inputs)


def test_only_some_inputs_need_gradients() -> None:
    maps, locations, weights, projection = make(torch.float32)
    maps[1].requires_grad_(True)
    sample_sum(maps, 2 * locations - 1, weights, SEGMENTS).sum().backward()
    expected = maps[1].detach().clone().requires_grad_(True)
    reference_sum([maps[0], expected], locations, weights, SEGMENTS, None, False).sum().backward()
    assert maps[0].grad is None and torch.allclose(maps[1].grad, expected.grad, atol=1e-5)


def test_bad_segments_and_shapes_are_named() -> None:
    maps, locations, weights, _ = make(torch.float32)
    with pytest.raises(ValueError, match="segments"):
        sample_sum(maps, 2 * locations - 1, weights, [(0, 4, 0), (5, 9, 1)])
    with pytest.raises(ValueError, match="segments"):
        sample_sum(maps, 2 * locations - 1, weights, [(0, 8, 0)])
    with pytest.raises(ValueError, match="weights"):
        sample_sum(maps, 2 * locations - 1, weights[:, :5], [(0, 9, 0)])


@pytest.mark.parametrize("wrap_x", [False, True])
def test_deformable_attention_equals_plain_autograd(wrap_x: bool) -> None:
    """The module (fused) against the same attention written with deformable_aggregate, values and gradients."""
    torch.manual_seed(0)
    attention = DeformableAttention(16, heads=2, levels=2, points=3)
    with torch.no_grad():
        attention.sampling_offsets.weight.normal_(0, 1.0)
        attention.attention_weights.weight.normal_(0, 0.5)
    b, q, h, c = 2, 7, 2, 16
    values = [torch.randn(b, c, 4, 6, requires_grad=True), torch.randn(b, c, 2, 3, requires_grad=True)]
    query = torch.randn(b, q, c, requires_grad=True)
    reference = torch.rand(b, q, 2)

    def plain():
        a = attention
        sizes = torch.tensor([[v.shape[-1], v.shape[-2]] for v in values], dtype=torch.float32)
        offsets = a.sampling_offsets(query).view(b, q, h, 2, 3, 2)
        locations = reference[:, :, None, None, None] + offsets / sizes[:, None]
        weights = a.attention_weights(query).view(b, q, h, 6).softmax(-1).view(b, q, h, 2, 3)
        heads = [(a.value_proj.weight @ v.flatten(2) + a.value_proj.bias[:, None]).view(b * h, c // h, *v.shape[-2:]) for v in values]
        out = deformable_aggregate(heads, locations.permute(0, 2, 1, 3, 4, 5).reshape(b * h, q, 2, 3, 2),
                                   weights.permute(0, 2, 1, 3, 4).reshape(b * h, q, 2, 3), wrap_x)
        return a.output_proj(out.view(b, c, q).transpose(1, 2))

    results = []
    for run in (lambda: attention(query, reference, values, wrap_x), plain):
        attention.zero_grad()
        for x in (query, *values):
            x.grad = None
        out = run()
        out.square().sum().backward()
        results.append([out.detach(), query.grad.clone(), *[v.grad.clone() for v in values],
                        *[p.grad.clone() for p in attention.parameters()]])
    for a, b_ in zip(*results):
        assert torch.allclose(a, b_, atol=1e-4), (a - b_).abs().max()


def test_backward_samples_again_only_when_the_forward_kept_nothing(backward_mode, monkeypatch) -> None:
    """Within KEEP_BYTES the backward pass reuses the forward's samples (no grid_sample); at 0 it samples again."""
    from ego3rt.model import fused_sampling

    maps, locations, weights, projection = make(torch.float32)
    for x in (*maps, locations, weights):
        x.requires_grad_(True)
    out = sample_sum(maps, 2 * locations - 1, weights, SEGMENTS, projection)
    calls = []
    real = fused_sampling.F.grid_sample
    monkeypatch.setattr(fused_sampling.F, "grid_sample", lambda *a, **k: calls.append(1) or real(*a, **k))
    out.sum().backward()
    non_empty = sum(stop > start for start, stop, _ in SEGMENTS)
    assert len(calls) == (0 if backward_mode == "kept" else non_empty * len(maps))
