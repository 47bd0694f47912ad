"""Forked pool workers after a multi-threaded parent (``ego3rt.forking``)."""

from __future__ import annotations

import multiprocessing

import pytest
import torch

from ego3rt.forking import init_forked_worker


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
