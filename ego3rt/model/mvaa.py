"""Multi-view multi-scale adaptive attention (MVAA, paper Eq. 2-5).

For eye q with feature y_q and visible views I_q (see :mod:`ego3rt.model.tracing`)::

    MVAA(y_q) = W_o concat_h sum_{l, t in I_q, k} A_hltk W'_h phi(x_l^(t), M^(t) r_q + dr_hltk)
    dr = W^(r) y_q + b^(r)   (|b_k| = k at init),   A = softmax over (t in I_q, l, k) per head h

Every (camera slot t, scale l) pair has its own offsets and weights, as in the official code
(6 x 3 = 18 "levels"). Offsets are in feature-map pixels of their level.

Heights apart (ours, ``groups`` = Z > 1; ``model.eyes.pillar: apart``): with the eye traced back at Z
heights, sampling point k reads around height k % Z and belongs to group z = k % Z. Each group has its
own softmax (per head, over its views, scales and points) and its own sum, so an eye gets Z readings,
one per height, as an OFT column does; they are concatenated (group-major: channel z C + c) and W_o
maps the Z C channels to C. With Z = 1 this is the equation above.

Depth gate (ours, ``model.depth_head.gate``): every weight A_hltk of the pair (q, t) times g_tq in
[0, 1], the depth head's probability that eye q is the surface camera t sees there
(:mod:`ego3rt.model.depth_gate`), after the softmax: an eye behind what it sees reads less of it.

Two implementations with identical results:

* :meth:`MVAA.forward` with ``dense=False`` (the default): offsets, weights and samples only for the
  visible (eye, view) pairs. Pairs are grouped per (sample, camera); each group reads its camera's
  maps through :func:`ego3rt.model.fused_sampling.sample_sum` (value projection and sampling one
  camera at a time, recomputed in the backward pass instead of stored); the softmax runs over each
  eye's pairs by scatter; results are added back to their eyes.
* ``dense=True``: the reference, every eye in every view with a masked softmax, sampled with plain
  autograd ``grid_sample`` (:func:`ego3rt.model.sampling.deformable_aggregate`).

The sparse path reads the pair counts on the host (``nonzero``, ``tolist``). Where the forward must
be a static graph (``torch.compile``, ``torch.export``, any GPU: :mod:`ego3rt.model.graph`) the
default instead runs the dense formulation through the same fused sampling, one fixed segment of
Q eyes per camera: no data-dependent shape, the same results (``tests/test_mvaa.py``).
"""

from __future__ import annotations

import itertools

import torch
from torch import Tensor, nn

from ego3rt.model.fused_sampling import sample_sum
from ego3rt.model.graph import static_shapes
from ego3rt.model.sampling import deformable_aggregate, offset_bias_pattern
from ego3rt.precision import at_least_fp32


class MVAA(nn.Module):
    def __init__(self, dim: int, heads: int, views: int, scales: int, points: int, adaptive_offsets: bool = True,
                 groups: int = 1, offset_scale: float = 1.0) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim: expected a multiple of heads={heads}, got {dim}")
        if groups < 1 or points % groups:
            raise ValueError(f"groups: expected a divisor of points={points} (heights kept apart), got {groups}")
        self.dim, self.heads, self.views, self.scales, self.points = dim, heads, views, scales, points
        self.groups = groups
        per_view = heads * scales * points
        bias = offset_scale * offset_bias_pattern(heads, points)[None, :, None].expand(views, -1, scales, -1, -1)  # t h l k 2
        if adaptive_offsets:
            self.sampling_offsets = nn.Linear(dim, views * per_view * 2)
            nn.init.zeros_(self.sampling_offsets.weight)
            with torch.no_grad():
                self.sampling_offsets.bias.copy_(bias.reshape(-1))
        else:  # ablation "fixed offsets": dr = b, not conditioned on the eye
            self.sampling_offsets = None
            self.register_buffer("fixed_offsets", bias.reshape(views, per_view * 2).clone(), persistent=False)
        self.attention_weights = nn.Linear(dim, views * per_view)
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        self.value_proj = nn.Linear(dim, dim)
        self.output_proj = nn.Linear(groups * dim, dim)
        for layer in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)

    # ---- per-view linear maps -------------------------------------------------------------
    def _offsets(self, query: Tensor, view: int | None = None) -> Tensor:
        """query (..., C) -> offsets (..., T', H*L*K*2) for all views (view None) or one view."""
        per = self.heads * self.scales * self.points * 2
        if self.sampling_offsets is None:
            fixed = self.fixed_offsets if view is None else self.fixed_offsets[view]
            return fixed.to(query.dtype).expand(*query.shape[:-1], *fixed.shape)
        if view is None:
            return self.sampling_offsets(query).unflatten(-1, (self.views, per))
        sl = slice(view * per, (view + 1) * per)
        return nn.functional.linear(query, self.sampling_offsets.weight[sl], self.sampling_offsets.bias[sl])

    def _logits(self, query: Tensor, view: int | None = None) -> Tensor:
        per = self.heads * self.scales * self.points
        if view is None:
            return self.attention_weights(query).unflatten(-1, (self.views, per))
        sl = slice(view * per, (view + 1) * per)
        return nn.functional.linear(query, self.attention_weights.weight[sl], self.attention_weights.bias[sl])

    def _values(self, features: list[Tensor]) -> list[Tensor]:
        """L maps (B, N, C, H_l, W_l) -> L maps (B*N*heads, C/heads, H_l, W_l)."""
        out = []
        for f in features:
            b, n, c, hl, wl = f.shape
            flat = f.reshape(b * n, c, hl * wl)
            weight = self.value_proj.weight[None].expand(b * n, -1, -1)
            v = torch.baddbmm(self.value_proj.bias[None, :, None].expand(b * n, -1, -1), weight, flat)  # (b n) c (h w)
            out.append(v.view(b * n * self.heads, c // self.heads, hl, wl))
        return out

    def _sizes(self, features: list[Tensor], like: Tensor) -> Tensor:
        return torch.tensor([[f.shape[-1], f.shape[-2]] for f in features], dtype=at_least_fp32(like).dtype, device=like.device)  # l 2

    def _per_point(self, reference: Tensor) -> Tensor:
        """reference (B, N, Q, 2) or (B, N, Q, Z, 2) -> (B, N, Q, K, 2), point k around height k % Z,
        or (B, N, Q, 1, 2) for one height (the same reference for every point)."""
        if reference.dim() == 4:
            return reference[:, :, :, None]
        z = reference.shape[-2]
        if z == 1:
            return reference
        return reference[..., torch.arange(self.points, device=reference.device) % z, :]

    def _grouped(self, x: Tensor) -> Tensor:
        """(..., heads, L, K) -> (..., heads * Z, L * K / Z): the entries of each (head, group) together."""
        *lead, h, l, k = x.shape
        z = self.groups
        return x.unflatten(-1, (k // z, z)).movedim(-1, -3).reshape(*lead, h * z, l * (k // z))

    def _ungrouped(self, x: Tensor) -> Tensor:
        """The inverse of :meth:`_grouped`: (..., heads * Z, L * K / Z) -> (..., heads, L, K)."""
        *lead, hz, _ = x.shape
        z, l, k = self.groups, self.scales, self.points
        return x.reshape(*lead, hz // z, z, l, k // z).movedim(-3, -1).reshape(*lead, hz // z, l, k)

    def _group(self, x: Tensor, z: int, points_dim: int) -> Tensor:
        """The points of group z (k % Z == z) of ``x`` along ``points_dim`` (all of them for Z = 1)."""
        if self.groups == 1:
            return x
        return x.movedim(points_dim, 0)[z::self.groups].movedim(0, points_dim)

    def _check(self, query: Tensor, reference: Tensor, attend: Tensor, features: list[Tensor]) -> None:
        b, q, _ = query.shape
        n = attend.shape[1]
        heights = reference.shape[3] if reference.dim() == 5 else None
        if attend.shape != (b, n, q) or reference.shape not in ((b, n, q, 2), (b, n, q, heights, 2)):
            raise ValueError(f"reference/attend: expected ({b}, N, {q}, 2) or ({b}, N, {q}, Z, 2), and ({b}, N, {q}), "
                             f"got {tuple(reference.shape)} and {tuple(attend.shape)}")
        if heights is not None and not 1 <= heights <= self.points:
            raise ValueError(f"reference: expected 1 to {self.points} heights (one per sampling point), got {heights}")
        if self.groups > 1 and heights != self.groups:
            raise ValueError(f"reference: expected ({b}, N, {q}, {self.groups}, 2), one per height kept apart, got {tuple(reference.shape)}")
        if n > self.views:
            raise ValueError(f"attend: at most {self.views} cameras (model.decoder.max_views), got {n}")
        if len(features) != self.scales or any(f.shape[:3] != (b, n, self.dim) for f in features):
            raise ValueError(f"features: expected {self.scales} maps (B={b}, N={n}, C={self.dim}, H_l, W_l)")

    # ---- forward --------------------------------------------------------------------------
    def forward(self, query: Tensor, reference: Tensor, attend: Tensor, features: list[Tensor], dense: bool = False,
                gate: Tensor | None = None) -> Tensor:
        """query (B, Q, C) eye features (+ position); reference (B, N, Q, 2) unit image coordinates of
        each eye's projection, or (B, N, Q, Z, 2) of its projections at Z heights (sampling point k
        around height k % Z); attend (B, N, Q) bool, the views each eye attends to (at least one per
        eye); features: L maps (B, N, C, H_l, W_l); gate (B, N, Q) in [0, 1] or None (the depth gate).
        returns (B, Q, C). With Z groups (heights kept apart) the reference must be (B, N, Q, Z, 2)."""
        self._check(query, reference, attend, features)
        if gate is not None and gate.shape != attend.shape:
            raise ValueError(f"gate: expected {tuple(attend.shape)} like attend, got {tuple(gate.shape)}")
        if dense:
            out = self._dense(query, reference, attend, features, gate)
        elif static_shapes(query):
            out = self._static(query, reference, attend, features, gate)
        else:
            out = self._sparse(query, reference, attend, features, gate)
        return self.output_proj(out)

    def dense_weights(self, query: Tensor, attend: Tensor, gate: Tensor | None = None) -> Tensor:
        """(B, Q, N, heads, L, K): one softmax per (eye, head, group) over the attended views x scales x
        the group's points (per (eye, head) over all points for one group), times the gate (B, N, Q) if given."""
        b, q, _ = query.shape
        n = attend.shape[1]
        h, l, k, z = self.heads, self.scales, self.points, self.groups
        logits = at_least_fp32(self._logits(query)[:, :, :n]).view(b, q, n, h, l, k)  # softmax in fp32
        logits = self._grouped(logits)  # b q n (h z) (l k/z)
        mask = attend.permute(0, 2, 1)[..., None, None]  # b q n 1 1
        logits = logits.masked_fill(~mask, float("-inf"))
        weights = logits.transpose(2, 3).reshape(b, q, h * z, n * l * k // z).softmax(-1)
        weights = self._ungrouped(weights.view(b, q, h * z, n, l * k // z).transpose(2, 3))
        if gate is None:
            return weights
        return weights * gate.float().permute(0, 2, 1)[..., None, None, None]

    def dense_locations(self, query: Tensor, reference: Tensor, attend: Tensor, features: list[Tensor]) -> Tensor:
        """(B, Q, N, heads, L, K, 2) unit sampling locations of every eye in every view; reference as :meth:`forward`."""
        b, q, _ = query.shape
        n = attend.shape[1]
        offsets = self._offsets(query)[:, :, :n].reshape(b, q, n, self.heads, self.scales, self.points, 2)
        ref = self._per_point(reference).permute(0, 2, 1, 3, 4)[:, :, :, None, None]  # b q n 1 1 k|1 2
        return at_least_fp32(ref) + at_least_fp32(offsets) / self._sizes(features, query)[:, None, :]

    def _dense(self, query: Tensor, reference: Tensor, attend: Tensor, features: list[Tensor], gate: Tensor | None = None) -> Tensor:
        b, q, c = query.shape
        n = attend.shape[1]
        h, l, k = self.heads, self.scales, self.points
        locations = self.dense_locations(query, reference, attend, features)  # b q n h l k 2
        weights = self.dense_weights(query, attend, gate)  # b q n h l k
        locations = locations.permute(0, 2, 3, 1, 4, 5, 6).reshape(b * n * h, q, l, k, 2)
        weights = weights.permute(0, 2, 3, 1, 4, 5).reshape(b * n * h, q, l, k)
        values = self._values(features)
        out = [deformable_aggregate(values, self._group(locations, z, -2), self._group(weights, z, -1))  # (b n h) c' q
               for z in range(self.groups)]
        return torch.cat([o.view(b, n, c, q).sum(1).transpose(1, 2) for o in out], -1)  # b q (z c)

    def _static(self, query: Tensor, reference: Tensor, attend: Tensor, features: list[Tensor], gate: Tensor | None = None) -> Tensor:
        """The dense formulation through the fused sampling: every (sample, camera) is one segment of Q eyes."""
        b, q, c = query.shape
        n = attend.shape[1]
        h, l, k = self.heads, self.scales, self.points
        locations = self.dense_locations(query, reference, attend, features)  # b q n h l k 2
        weights = self.dense_weights(query, attend, gate)  # b q n h l k, 0 outside the attended views
        grids = (2 * locations - 1).permute(3, 0, 2, 1, 4, 5, 6).reshape(h, b * n * q, l, k, 2)  # h (b n q) l k 2
        weights = weights.permute(3, 0, 2, 1, 4, 5).reshape(h, b * n * q, l, k)  # h (b n q) l k
        segments = [(i * q, (i + 1) * q, i) for i in range(b * n)]  # camera i of the (b n) maps
        maps = [f.reshape(b * n, c, *f.shape[-2:]) for f in features]  # (b n) c h_l w_l
        sampled = self._sample_groups(maps, grids, weights, segments)  # (z c) (b n q)
        return sampled.view(-1, b, n, q).sum(2).permute(1, 2, 0)  # b q (z c)

    def _sample_groups(self, maps: list[Tensor], grids: Tensor, weights: Tensor, segments: list[tuple[int, int, int]]) -> Tensor:
        """grids (heads, P, L, K, 2), weights (heads, P, L, K), segments of P -> (Z C, P): each group's
        points summed on their own, in one pass (each camera's values projected once): group z of entry
        p becomes entry p Z + z, so every segment stays one range."""
        h, p, l, k, _ = grids.shape
        z = self.groups
        grids = grids.unflatten(3, (k // z, z)).permute(0, 1, 4, 2, 3, 5).reshape(h, p * z, l, k // z, 2)
        weights = weights.unflatten(3, (k // z, z)).permute(0, 1, 4, 2, 3).reshape(h, p * z, l, k // z)
        segments = [(start * z, stop * z, group) for start, stop, group in segments]
        projection = (self.value_proj.weight, self.value_proj.bias)
        sampled = sample_sum(maps, grids.contiguous(), weights.contiguous(), segments, projection)  # h c' (p z)
        return sampled.unflatten(2, (p, z)).permute(3, 0, 1, 2).reshape(z * self.dim, p)  # (z c) p

    def pairs(self, attend: Tensor) -> Tensor:
        """(P, 3) long (b, n, q) of every attended pair, sorted by (n, b, q): each view's and each camera's pairs are contiguous."""
        return attend.transpose(0, 1).nonzero()[:, [1, 0, 2]]

    def _per_view(self, linear, query: Tensor, pairs: Tensor, num_views: int) -> Tensor:
        """Apply ``linear(eye features, view)`` to the pairs (sorted as :meth:`pairs`), one matmul per view."""
        b, q, c = query.shape
        eyes = query.reshape(b * q, c).index_select(0, pairs[:, 0] * q + pairs[:, 2])  # p c
        counts = torch.bincount(pairs[:, 1], minlength=num_views).tolist()
        return torch.cat([linear(y, view) for view, y in enumerate(eyes.split(counts)) if y.shape[0]])

    def sparse_weights(self, query: Tensor, pairs: Tensor, num_views: int) -> Tensor:
        """(P, heads, L, K) weights of the pairs (b, n, q): one softmax per (eye, head, group) over its
        pairs x scales x the group's points."""
        b, q, _ = query.shape
        groups = self.heads * self.groups
        logits = at_least_fp32(self._per_view(self._logits, query, pairs, num_views))  # softmax in fp32
        logits = self._grouped(logits.view(-1, self.heads, self.scales, self.points))  # p (h z) (l k/z)
        eye = pairs[:, 0] * q + pairs[:, 2]  # p
        peak = logits.new_full((b * q, groups), float("-inf"))
        peak = peak.scatter_reduce(0, eye[:, None].expand(-1, groups), logits.detach().amax(-1), "amax")
        exp = (logits - peak[eye][..., None]).exp()  # p (h z) (l k/z)
        total = exp.new_zeros(b * q, groups).index_add(0, eye, exp.sum(-1))
        return self._ungrouped(exp / total[eye][..., None])

    def _sparse(self, query: Tensor, reference: Tensor, attend: Tensor, features: list[Tensor], gate: Tensor | None = None) -> Tensor:
        b, q, c = query.shape
        n = attend.shape[1]
        h, l, k = self.heads, self.scales, self.points
        pairs = self.pairs(attend)  # p 3 (b n q), sorted by camera (n, b)
        offsets = self._per_view(self._offsets, query, pairs, n)  # p (h l k 2)
        ref = self._per_point(reference)[pairs[:, 0], pairs[:, 1], pairs[:, 2]]  # p k|1 2
        locations = at_least_fp32(ref)[:, None, None] + at_least_fp32(offsets).view(-1, h, l, k, 2) / self._sizes(features, query)[:, None]  # p h l k 2
        weights = self.sparse_weights(query, pairs, n)  # p h l k
        if gate is not None:
            weights = weights * gate.float()[pairs[:, 0], pairs[:, 1], pairs[:, 2]][:, None, None, None]
        # Each camera's pairs read that camera's maps, projected and sampled one camera at a time.
        counts = torch.bincount(pairs[:, 1] * b + pairs[:, 0], minlength=b * n).tolist()  # groups in (n, b) order
        stops = list(itertools.accumulate(counts))
        segments = [(stop - count, stop, (group % b) * n + group // b) for group, (count, stop) in enumerate(zip(counts, stops))]
        maps = [f.reshape(b * n, c, *f.shape[-2:]) for f in features]  # (b n) c h_l w_l
        grids = (2 * locations - 1).transpose(0, 1)  # h p l k 2
        sampled = self._sample_groups(maps, grids, weights.transpose(0, 1), segments)  # (z c) p
        out = sampled.new_zeros(self.groups * c, b * q).index_add(1, pairs[:, 0] * q + pairs[:, 2], sampled)  # (z c) (b q)
        return out.T.view(b, q, self.groups * c)
