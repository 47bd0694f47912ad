"""Forked pool workers after a multi-threaded parent (``ego3rt.forking``)."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ego3rt.forking import PARENT_POLL_S, init_forked_worker
from tests.processes import running, still_running

ROOT = Path(__file__).resolve().parents[1]


def _threaded_matmul(seed: int) -> float:
    square = torch.randn(600, 600, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    return float((square @ square).sum())  # large enough that MKL would use its OpenMP threads


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="no fork on this platform")
def test_forked_workers_compute_after_the_parent_used_its_threads() -> None:
    """Without the initializer the children's first matmul waits for ever on OpenMP threads that the
    fork did not copy (`ego3rt eval` hung so on a 90-sample split: the model's load had used them)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert _threaded_matmul(0) == _threaded_matmul(0)  # the parent's OpenMP pool now has its threads
        with multiprocessing.get_context("fork").Pool(2, initializer=init_forked_worker) as pool:
            results = pool.map_async(_threaded_matmul, range(4)).get(timeout=60)  # a hang fails, not blocks
    finally:
        torch.set_num_threads(threads)
    assert results == pytest.approx([_threaded_matmul(seed) for seed in range(4)], rel=1e-9)  # thread counts may reorder sums


_ORPHAN_SCRIPT = """
import multiprocessing, os, sys, time
from ego3rt.forking import init_forked_worker

def task(_):
    time.sleep(60)  # the parent is killed long before this returns
    return os.getpid()

pool = multiprocessing.get_context("fork").Pool(1, initializer=init_forked_worker)
pool.map_async(task, [0])
time.sleep(0.5)
print(*[child.pid for child in multiprocessing.active_children()], flush=True)
time.sleep(120)
"""


@pytest.mark.skipif(not Path("/proc/self/stat").is_file() or "fork" not in multiprocessing.get_all_start_methods(),
                    reason="needs fork and /proc")
def test_a_forked_worker_ends_at_once_and_silently_when_its_parent_is_killed(tmp_path) -> None:
    """SIGKILL (or an out-of-memory kill) of the parent: its pool workers would finish their task and
    then print a BrokenPipeError traceback each; they exit within the watch's poll instead."""
    stderr = tmp_path / "stderr"
    with stderr.open("w") as err:
        parent = subprocess.Popen([sys.executable, "-c", _ORPHAN_SCRIPT], stdout=subprocess.PIPE, stderr=err, text=True,
                                  cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        (worker,) = map(int, parent.stdout.readline().split())
        assert running(worker)
        parent.kill()
        parent.wait(timeout=30)
    assert not still_running([worker], 10 * PARENT_POLL_S + 5), "the orphaned worker is still running"
    assert stderr.read_text() == ""


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="no fork on this platform")
def test_a_forked_worker_takes_sigterm_by_default(tmp_path) -> None:
    """A pool's terminate() sends SIGTERM: the parent's ego3rt.interrupts handler, copied by the fork,
    would turn it into a KeyboardInterrupt and a traceback inside the task."""
    from ego3rt import interrupts

    previous = signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    interrupts.install()
    try:
        with multiprocessing.get_context("fork").Pool(1, initializer=init_forked_worker) as pool:
            assert pool.apply_async(_sigterm_disposition).get(timeout=60) == signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, previous)
        interrupts.reset()


def _sigterm_disposition():
    return signal.getsignal(signal.SIGTERM)


_MID_FORK_SCRIPT = """
import os, signal, sys
from ego3rt import interrupts
from ego3rt.forking import forked_pool

interrupts.install()
sent = []
def interrupt_once():  # Ctrl-C exactly while the pool forks (the parent's at-fork hook)
    if not sent:
        sent.append(1)
        os.kill(os.getpid(), signal.SIGINT)
os.register_at_fork(after_in_parent=interrupt_once)
try:
    with forked_pool(2) as pool:
        print("pool ran", pool.map(abs, [-1, -2]), flush=True)
except KeyboardInterrupt:
    print("stopped in the block", len(__import__("multiprocessing").active_children()), flush=True)
"""


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="no fork on this platform")
def test_a_ctrl_c_while_the_pool_forks_stops_the_block_without_a_traceback() -> None:
    """Unblocked, the signal would be raised inside the at-fork hook, printed as "Exception ignored" and
    lost to the code (the pool would run on)."""
    done = subprocess.run([sys.executable, "-c", _MID_FORK_SCRIPT], capture_output=True, text=True, timeout=120,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert (done.returncode, done.stdout, done.stderr) == (0, "stopped in the block 0\n", "")


def test_a_loader_worker_is_quiet_about_a_dropped_connection_only(monkeypatch, capsys) -> None:
    """The resource sharer's thread reports through sys.excepthook: silent for the main process going away."""
    import sys

    from ego3rt.forking import quiet_when_the_parent_goes

    monkeypatch.setattr(sys, "excepthook", sys.__excepthook__)
    quiet_when_the_parent_goes()
    for kind in (ConnectionResetError, BrokenPipeError, EOFError):
        sys.excepthook(kind, kind("gone"), None)
    assert capsys.readouterr().err == ""
    sys.excepthook(ValueError, ValueError("a real bug"), None)
    assert "ValueError: a real bug" in capsys.readouterr().err
