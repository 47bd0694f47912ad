"""Polar attention: self-attention among the eyes of one ray (length R), Axial-DeepLab style.

With relative position embeddings r^q, r^k, r^v (one per offset i - j in -(R-1)..R-1)::

    logit_ij = (q_i . k_j + q_i . r^q_{i-j} + k_j . r^k_{j-i}) / sqrt(d_qk)
    out_i    = sum_j softmax_j(logit_ij) (v_j + r^v_{i-j})
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ego3rt.precision import at_least_fp32


class PolarAttention(nn.Module):
    def __init__(self, dim: int, length: int, heads: int = 8, qk_dim: int = 16, v_dim: int = 32) -> None:
        super().__init__()
        self.heads, self.qk_dim, self.v_dim, self.length = heads, qk_dim, v_dim, length
        self.qkv = nn.Linear(dim, heads * (2 * qk_dim + v_dim))
        self.relative = nn.Parameter(torch.randn(2 * length - 1, 2 * qk_dim + v_dim) * (1.0 / math.sqrt(qk_dim)))
        self.output_proj = nn.Linear(heads * v_dim, dim)
        offsets = torch.arange(length)[:, None] - torch.arange(length)[None, :]  # i - j
        self.register_buffer("index", offsets + length - 1, persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        """x (B, R, S, C) eyes (ring, ray) -> (B, R, S, C); attention runs along R for every ray."""
        b, r, s, c = x.shape
        if r != self.length:
            raise ValueError(f"x: expected (B, {self.length}, S, C), got {tuple(x.shape)}")
        h, dq, dv = self.heads, self.qk_dim, self.v_dim
        qkv = self.qkv(x).permute(0, 2, 1, 3).reshape(b * s, r, h, 2 * dq + dv)  # (b s) r h d
        q, k, v = qkv.split([dq, dq, dv], -1)
        table = self.relative[self.index]  # i j d, entry (i, j) is offset i - j
        rq, rk, rv = table.split([dq, dq, dv], -1)
        logits = (
            torch.einsum("nihd,njhd->nhij", q, k)
            + torch.einsum("nihd,ijd->nhij", q, rq)
            + torch.einsum("njhd,ijd->nhij", k, rk.transpose(0, 1))
        ) / math.sqrt(dq)
        attn = at_least_fp32(logits).softmax(-1).to(v.dtype)  # n h i j, softmax in fp32
        out = torch.einsum("nhij,njhd->nihd", attn, v) + torch.einsum("nhij,ijd->nihd", attn, rv)
        out = self.output_proj(out.reshape(b, s, r, h * dv)).permute(0, 2, 1, 3)
        return out
