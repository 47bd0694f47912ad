"""Two gloo processes: predictions and IoU counts gathered to rank 0, padding repeats counted once."""

from __future__ import annotations

import os
import socket

import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from ego3rt.eval.inference import gather_outputs
from ego3rt.eval.results import ResultsWriter
from ego3rt.eval.segmentation import SegmentationMeter
from ego3rt.train.distributed import DistInfo

TOKENS = ["s0", "s1", "s2"]  # 3 samples over 2 ranks: a DistributedSampler gives rank 1 a repeat of s0


def _sample(i: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(i)
    boxes = torch.cat([torch.rand(2, 3, generator=g) * 20, torch.rand(2, 3, generator=g) + 1, torch.zeros(2, 3)], 1)
    probs, target = torch.rand(1, 5, 6, 6, generator=g), torch.rand(1, 5, 6, 6, generator=g) > 0.5
    return boxes, probs, target


def _fill(writer: ResultsWriter, meter: SegmentationMeter, indices: list[int]) -> None:
    for i in indices:
        boxes, probs, target = _sample(i)
        writer.add(TOKENS[i], boxes, torch.tensor([0.9, 0.2]), torch.tensor([0, 5]), None, torch.eye(4, dtype=torch.float64))
        meter.update(probs, target, keys=[TOKENS[i]])


def _worker(rank: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=2)
    try:
        writer, meter = ResultsWriter(), SegmentationMeter()
        _fill(writer, meter, [0, 2] if rank == 0 else [1, 0])
        if gather_outputs(writer, meter, DistInfo(rank, 2, rank, torch.device("cpu"))):
            torch.save({"results": writer.results, "seg": meter.compute()}, out)
    finally:
        dist.destroy_process_group()


def test_gather_to_rank0_counts_each_sample_once(tmp_path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = str(tmp_path / "rank0.pt")
    mp.spawn(_worker, args=(port, out), nprocs=2, join=True)
    gathered = torch.load(out, weights_only=False)
    writer, meter = ResultsWriter(), SegmentationMeter()
    _fill(writer, meter, [0, 1, 2])
    assert gathered["results"] == writer.results
    assert gathered["seg"] == meter.compute()
