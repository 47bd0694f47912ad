"""MVAA: sparse == dense reference == a slow loop of the paper's equation; gradcheck; init pattern."""

from __future__ import annotations

import math

import pytest
import torch

from ego3rt.model.mvaa import MVAA
from ego3rt.model.sampling import offset_bias_pattern, sample_bilinear


def bilinear_loop(value: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """value (C, H, W) at unit (x, y): pixel centres at (i + 0.5) / W, zeros outside (slow, obvious)."""
    c, h, w = value.shape
    u, v = x * w - 0.5, y * h - 0.5
    u0, v0 = math.floor(u), math.floor(v)
    out = value.new_zeros(c)
    for du in (0, 1):
        for dv in (0, 1):
            i, j = u0 + du, v0 + dv
            weight = (1 - abs(u - i)) * (1 - abs(v - j))
            if 0 <= i < w and 0 <= j < h:
                out = out + weight * value[:, j, i]
    return out


def mvaa_loop(m: MVAA, query, reference, attend, features, gate=None) -> torch.Tensor:
    """Eq. 2 of the paper, one eye, head, view, scale and point at a time; with Z groups (heights kept
    apart) one softmax and one sum per group z of the points k % Z == z, written to channels z C + c;
    with a gate (B, N, Q) every weight of the pair (eye, view) times its gate after the softmax."""
    b, q, c = query.shape
    n = attend.shape[1]
    h, L, K, Z = m.heads, m.scales, m.points, m.groups
    ch = c // h
    out = query.new_zeros(b, q, Z * c)
    for bi in range(b):
        for qi in range(q):
            y = query[bi, qi]
            offsets = m._offsets(y).view(m.views, h, L, K, 2)
            logits = m._logits(y).view(m.views, h, L, K)
            views = [t for t in range(n) if attend[bi, t, qi]]
            for hi in range(h):
                for z in range(Z):
                    points = [k for k in range(K) if k % Z == z]
                    a = torch.softmax(torch.stack([logits[t, hi, l, k] for t in views for l in range(L) for k in points]), 0)
                    acc = query.new_zeros(ch)
                    idx = 0
                    for t in views:
                        for l in range(L):
                            f = features[l][bi, t]  # c h w
                            value = (m.value_proj.weight @ f.flatten(1) + m.value_proj.bias[:, None]).view(c, *f.shape[1:])
                            value = value[hi * ch:(hi + 1) * ch]
                            w_l, h_l = f.shape[-1], f.shape[-2]
                            for k in points:
                                # one reference per eye and view, or one per height: point k at height k % Z
                                ref = reference[bi, t, qi] if reference.dim() == 4 else reference[bi, t, qi, k % reference.shape[3]]
                                x = ref[0] + offsets[t, hi, l, k, 0] / w_l
                                yy = ref[1] + offsets[t, hi, l, k, 1] / h_l
                                g = 1.0 if gate is None else gate[bi, t, qi]
                                acc = acc + g * a[idx] * bilinear_loop(value, float(x), float(yy))
                                idx += 1
                    out[bi, qi, z * c + hi * ch:z * c + (hi + 1) * ch] = acc
    return out @ m.output_proj.weight.T + m.output_proj.bias


def make_case(dtype=torch.float32, adaptive=True, seed=0, heights=None, points=2, apart=False):
    """heights None: a reference (B, N, Q, 2) per eye and view; Z: (B, N, Q, Z, 2), one per height,
    kept apart (Z groups) when ``apart``."""
    g = torch.Generator().manual_seed(seed)
    b, q, n, c = 2, 5, 3, 8
    m = MVAA(c, heads=2, views=4, scales=2, points=points, adaptive_offsets=adaptive, groups=heights if apart else 1).to(dtype)
    with torch.no_grad():  # leave the zero init so that offsets and weights depend on the eye
        for p in m.parameters():
            p.add_(torch.randn(p.shape, generator=g, dtype=dtype) * 0.5)
    query = torch.randn(b, q, c, generator=g, dtype=dtype)
    reference = torch.rand(b, n, q, *([heights] if heights else []), 2, generator=g, dtype=dtype) * 1.2 - 0.1
    attend = torch.zeros(b, n, q, dtype=torch.bool)
    attend[0, 0, 0] = True                     # one view
    attend[0, 1, 1] = attend[0, 2, 1] = True   # two views
    attend[0, :, 2] = True                     # seen nowhere -> all views
    attend[0, 2, 3] = True
    attend[0, 0, 4] = attend[0, 1, 4] = True
    attend[1, :2, :] = True                    # sample 1 has only 2 valid cameras, all attended
    features = [torch.randn(b, n, c, 6, 7, generator=g, dtype=dtype), torch.randn(b, n, c, 3, 4, generator=g, dtype=dtype)]
    return m, query, reference, attend, features


@pytest.mark.parametrize("adaptive", [True, False])
def test_offset_scale_moves_the_initial_samples_toward_the_projection(adaptive: bool) -> None:
    """Untrained (zero weights on the eye), point k of head h samples at ref + scale * b[h, k] cells of each level."""
    heads, views, scales, points = 4, 3, 2, 2
    query = torch.randn(5, 8)
    pattern = offset_bias_pattern(heads, points)  # h k 2, |b_k|_inf = k
    for scale in (1.0, 0.25):
        m = MVAA(8, heads=heads, views=views, scales=scales, points=points, adaptive_offsets=adaptive, offset_scale=scale)
        offsets = m._offsets(query).reshape(5, views, heads, scales, points, 2)
        expected = (scale * pattern)[None, None, :, None].expand_as(offsets)
        assert torch.allclose(offsets, expected), scale


@pytest.mark.parametrize("adaptive", [True, False])
def test_sparse_equals_dense_equals_loop(adaptive: bool) -> None:
    m, query, reference, attend, features = make_case(adaptive=adaptive)
    sparse = m(query, reference, attend, features)
    dense = m(query, reference, attend, features, dense=True)
    with torch.no_grad():
        loop = mvaa_loop(m, query, reference, attend, features)
    assert torch.allclose(sparse, dense, atol=1e-5), (sparse - dense).abs().max()
    assert torch.allclose(sparse, loop, atol=1e-5), (sparse - loop).abs().max()


@pytest.mark.parametrize("heights, points, adaptive, apart", [
    (2, 3, True, False), (3, 3, True, False), (1, 2, True, False),  # summed: one softmax over all points
    (2, 2, True, True), (2, 4, True, True), (3, 3, False, True),  # apart: one softmax and one sum per height
])
def test_references_at_several_heights_sparse_equals_dense_equals_static_equals_loop(
        heights: int, points: int, adaptive: bool, apart: bool) -> None:
    m, query, reference, attend, features = make_case(heights=heights, points=points, seed=3, apart=apart, adaptive=adaptive)
    assert m.output_proj.in_features == (heights if apart else 1) * 8
    sparse = m(query, reference, attend, features)
    dense = m(query, reference, attend, features, dense=True)
    static = m.output_proj(m._static(query, reference, attend, features))
    with torch.no_grad():
        loop = mvaa_loop(m, query, reference, attend, features)
    for other in (dense, static, loop):
        assert torch.allclose(sparse, other, atol=1e-5), (sparse - other).abs().max()


def assert_sparse_gradients_equal_dense(m, query, reference, attend, features, inputs) -> None:
    """The gradients of ``inputs`` (tensors among query and features) and of every parameter of ``m``
    through the sparse path equal those through the dense path."""
    for x in inputs:
        x.requires_grad_(True)
    grads = []
    for dense in (False, True):
        m.zero_grad()
        for x in inputs:
            x.grad = None
        m(query, reference, attend, features, dense=dense).square().sum().backward()
        grads.append([x.grad.clone() for x in inputs] + [p.grad.clone() for p in m.parameters()])
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-4)


def test_heights_apart_weights_sum_to_one_per_height_and_their_gradients_equal_dense() -> None:
    m, query, reference, attend, features = make_case(heights=2, points=4, seed=6, apart=True)
    dense = m.dense_weights(query, attend)  # b q n h l k
    per_height = dense.unflatten(-1, (2, 2)).sum(dim=(2, 4, 5))  # b q h z: points k = 2 j + z
    assert torch.allclose(per_height, torch.ones_like(per_height))
    pairs = m.pairs(attend)
    assert torch.allclose(m.sparse_weights(query, pairs, attend.shape[1]), dense[pairs[:, 0], pairs[:, 2], pairs[:, 1]])
    assert_sparse_gradients_equal_dense(m, query, reference, attend, features, [query, features[0]])


def test_heights_apart_read_each_height_on_its_own() -> None:
    """Moving height 1's references changes only the channels W_o reads from group 1."""
    m, query, reference, attend, features = make_case(heights=2, points=2, seed=7, apart=True)
    with torch.no_grad():
        before = m._sparse(query, reference, attend, features)  # b q (z c)
        moved = reference.clone()
        moved[:, :, :, 1] = moved[:, :, :, 1].flip(-1)
        after = m._sparse(query, moved, attend, features)
    assert torch.equal(before[..., :8], after[..., :8])
    assert not torch.allclose(before[..., 8:], after[..., 8:], atol=1e-3)


def test_heights_apart_need_a_reference_per_height_and_points_per_height() -> None:
    m, query, reference, attend, features = make_case(heights=2, points=2, apart=True)
    with pytest.raises(ValueError, match=r"one per height kept apart"):
        m(query, reference[:, :, :, 0], attend, features)
    with pytest.raises(ValueError, match="groups: expected a divisor of points=3"):
        MVAA(8, heads=2, views=4, scales=2, points=3, groups=2)


def test_one_height_is_the_reference_per_eye_and_the_heights_matter() -> None:
    m, query, reference, attend, features = make_case(heights=2, points=2, seed=4)
    one = m(query, reference[:, :, :, 0], attend, features)
    assert torch.allclose(m(query, reference[:, :, :, :1], attend, features), one, atol=1e-6)
    assert torch.allclose(m(query, reference[:, :, :, [0, 0]], attend, features), one, atol=1e-6)
    assert not torch.allclose(m(query, reference, attend, features), one, atol=1e-3)  # point 1 reads height 1


def test_more_heights_than_points_is_refused() -> None:
    m, query, reference, attend, features = make_case(heights=3, points=2)
    with pytest.raises(ValueError, match="1 to 2 heights"):
        m(query, reference, attend, features)


def test_sparse_gradients_equal_dense() -> None:
    m, query, reference, attend, features = make_case()
    assert_sparse_gradients_equal_dense(m, query, reference, attend, features, [query, *features])


def test_gradcheck_float64() -> None:
    m, query, reference, attend, features = make_case(dtype=torch.float64)
    query = query[:, :3].clone().requires_grad_(True)
    reference, attend = reference[:, :, :3], attend[:, :, :3]
    features = [f[..., :4, :4].clone().requires_grad_(True) for f in features]
    assert torch.autograd.gradcheck(lambda y, f0, f1: m(y, reference, attend, [f0, f1]), (query, *features))
    assert torch.autograd.gradcheck(lambda y, f0, f1: m(y, reference, attend, [f0, f1], dense=True), (query, *features))


def test_weights_sum_to_one_over_attended_entries_only() -> None:
    m, query, reference, attend, features = make_case()
    dense = m.dense_weights(query, attend)  # b q n h l k
    total = dense.sum(dim=(2, 4, 5))
    assert torch.allclose(total, torch.ones_like(total))
    assert (dense.permute(0, 2, 1, 3, 4, 5)[~attend] == 0).all()
    pairs = m.pairs(attend)
    sparse = m.sparse_weights(query, pairs, attend.shape[1])  # p h l k
    eye = pairs[:, 0] * query.shape[1] + pairs[:, 2]
    per_eye = torch.zeros(query.shape[0] * query.shape[1], m.heads).index_add(0, eye, sparse.sum((2, 3)))
    assert torch.allclose(per_eye, torch.ones_like(per_eye))
    assert torch.allclose(sparse, dense[pairs[:, 0], pairs[:, 2], pairs[:, 1]])
    assert attend[pairs[:, 0], pairs[:, 1], pairs[:, 2]].all() and len(pairs) == attend.sum()


def test_offset_init_pattern() -> None:
    pattern = offset_bias_pattern(heads=8, points=3)  # h k 2
    assert torch.allclose(pattern.abs().amax(-1), torch.tensor([1.0, 2.0, 3.0]).expand(8, 3))
    angles = torch.atan2(pattern[:, 0, 1], pattern[:, 0, 0]) % (2 * math.pi)
    assert torch.allclose(angles, torch.arange(8) * (2 * math.pi / 8), atol=1e-6)
    m = MVAA(16, heads=8, views=6, scales=3, points=3)
    assert (m.sampling_offsets.weight == 0).all() and (m.attention_weights.weight == 0).all()
    bias = m.sampling_offsets.bias.view(6, 8, 3, 3, 2)
    assert torch.equal(bias, pattern[None, :, None].expand(6, -1, 3, -1, -1))


def test_sample_bilinear_matches_loop_and_wraps() -> None:
    g = torch.Generator().manual_seed(1)
    value = torch.randn(1, 3, 4, 5, generator=g)
    loc = torch.rand(1, 6, 2, 2, generator=g) * 1.4 - 0.2
    out = sample_bilinear(value, loc)
    for p in range(6):
        for k in range(2):
            assert torch.allclose(out[0, :, p, k], bilinear_loop(value[0], float(loc[0, p, k, 0]), float(loc[0, p, k, 1])), atol=1e-6)
    # Periodic columns: x and x + 1 read the same; between the last and first column it interpolates.
    wrapped = sample_bilinear(value, loc.clamp(0.2, 0.8), wrap_x=True)
    shifted = sample_bilinear(value, loc.clamp(0.2, 0.8) + torch.tensor([1.0, 0.0]), wrap_x=True)
    assert torch.allclose(wrapped, shifted, atol=1e-6)
    seam = torch.tensor([[[[1.0, 0.5 / 4]]]])  # x = 1.0 is half way from the last column centre to the first one's
    got = sample_bilinear(value, seam, wrap_x=True)[0, :, 0, 0]
    assert torch.allclose(got, 0.5 * (value[0, :, 0, 0] + value[0, :, 0, -1]), atol=1e-6)


def test_aggregate_same_with_and_without_autograd() -> None:
    from ego3rt.model.sampling import deformable_aggregate

    g = torch.Generator().manual_seed(3)
    values = [torch.randn(2, 4, 5, 6, generator=g), torch.randn(2, 4, 3, 3, generator=g)]
    locations = torch.rand(2, 7, 2, 3, 2, generator=g)
    weights = torch.rand(2, 7, 2, 3, generator=g)
    with torch.no_grad():
        plain = deformable_aggregate(values, locations, weights)
    tracked = deformable_aggregate(values, locations, weights.requires_grad_(True))
    assert torch.allclose(plain, tracked, atol=1e-6)
