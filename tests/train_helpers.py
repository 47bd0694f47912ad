"""Helpers shared by the training tests."""

from __future__ import annotations

import subprocess
import time
from dataclasses import replace
from pathlib import Path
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


def start_until_checkpoint(command: list[str], env: dict[str, str], run: Path, step: int, timeout: float) -> subprocess.Popen:
    """Start ``command`` (its own session, stderr piped) and return once checkpoint ``step`` of ``run`` is complete."""
    marker = run / "checkpoints" / f"step_{step:08d}" / "ego3rt.json"
    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + timeout
    while not marker.exists():
        if process.poll() is not None:
            raise AssertionError(f"training ended before step {step}: {process.stderr.read().decode()[-2000:]}")
        assert time.monotonic() < deadline, "no checkpoint in time"
        time.sleep(0.01)
    return process
