"""Helpers shared by the training tests."""

from __future__ import annotations

from dataclasses import replace
from typing import Any


def crashing_at_step(parts: Any, step: int) -> Any:
    """``parts`` whose loss raises RuntimeError('killed') in optimiser step ``step`` (1-based): a kill mid-run."""
    calls = {"n": 0}

    def losses(model, batch, device, cfg):
        calls["n"] += 1
        if calls["n"] == step:
            raise RuntimeError("killed")
        return parts.losses(model, batch, device, cfg)

    return replace(parts, losses=losses)
