"""Processes seen through Linux /proc, for tests of what a command leaves running."""

from __future__ import annotations

import time
from pathlib import Path


def running(pid: int) -> bool:
    """Running (not a zombie waiting for a reaper that a container's init may never be)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def children(pid: int) -> list[int]:
    """The child processes of ``pid`` (empty where /proc has none)."""
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        found += [int(child) for child in task.read_text().split()]
    return found


def still_running(pids: list[int], timeout: float) -> list[int]:
    """Those of ``pids`` that still run after waiting up to ``timeout`` seconds for all to end."""
    deadline = time.monotonic() + timeout
    while any(running(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [pid for pid in pids if running(pid)]
