"""``build_loader``: a DataLoader over NuScenesDataset with workers, pinned memory, seeded augmentation, DDP.

Everything random about a training epoch (the order, each draw's augmentation seed) is a
function of (seed, rank, epoch) alone, drawn in the main process: never of the DataLoader's
generator, whose state differs between a fresh iterator and a reused persistent one, nor of
the worker that loads a sample. So 0, 1 or 2 workers, and a resumed run, see the same batches.
"""

from __future__ import annotations

import itertools
import os
import random

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, Sampler, SequentialSampler

from ego3rt.data.batch import collate
from ego3rt.data.dataset import NuScenesDataset
from ego3rt.data.worker_errors import ReportingLoader, WorkerSafe, collate_or_failure
from ego3rt.errors import UserError
from ego3rt.forking import exit_quietly_on_sigterm, quiet_when_the_parent_goes


def init_worker(worker_id: int) -> None:
    """Seed Python's and NumPy's generators from the worker's torch seed (base seed + worker id); a
    SIGTERM ends the worker quietly (:func:`ego3rt.forking.exit_quietly_on_sigterm`), and so does a main
    process that went away (:func:`ego3rt.forking.quiet_when_the_parent_goes`)."""
    exit_quietly_on_sigterm()
    quiet_when_the_parent_goes()
    seed = torch.initial_seed() % 2**32
    random.seed(seed)
    np.random.seed(seed)


class EpochShuffle(Sampler):
    """A random permutation of ``range(size)`` per epoch, drawn from its own generator seeded with (seed, rank, epoch).

    Unlike ``RandomSampler(generator=...)`` it does not depend on what else drew from a shared
    generator before (a new DataLoader iterator draws a worker seed from it, a reused persistent
    one does not), so a resumed process shuffles epoch k exactly as the uninterrupted one did.
    """

    def __init__(self, size: int, seed: int, rank: int = 0) -> None:
        self.size, self.seed, self.rank, self.epoch = size, seed, rank, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.size

    def __iter__(self):
        words = np.random.SeedSequence([self.seed % 2**32, self.rank, self.epoch, 0x5EED]).generate_state(2, np.uint32)
        generator = torch.Generator().manual_seed(int(words[0]) << 32 | int(words[1]))
        return iter(torch.randperm(self.size, generator=generator).tolist())


class AugmentationSeeds(Sampler):
    """The wrapped sampler's indices, each paired with a seed for that draw's augmentation: (index, seed).

    The seeds are drawn here, in the main process, from (seed, rank, epoch) and the draw's position,
    so a sample's random crop and photometric distortion depend neither on the number of workers
    nor on which worker loads it, and a resumed run replays them exactly. Call ``set_epoch`` every
    epoch (forwarded to a DistributedSampler).
    """

    def __init__(self, sampler: Sampler, seed: int, rank: int = 0) -> None:
        self.sampler, self.seed, self.rank, self.epoch, self.start = sampler, seed, rank, 0, 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        """Epoch ``epoch``; its next iteration begins at draw ``start`` (a resumed run: the draws it
        trained on are skipped here, never loaded), later ones at 0."""
        self.epoch, self.start = epoch, start
        if hasattr(self.sampler, "set_epoch"):
            self.sampler.set_epoch(epoch)

    def __len__(self) -> int:
        return len(self.sampler)

    def __iter__(self):
        seeds = np.random.SeedSequence([self.seed, self.rank, self.epoch]).generate_state(len(self.sampler), np.uint64)
        start, self.start = self.start, 0
        pairs = zip(self.sampler, seeds)  # the epoch's order and seeds, whatever the start
        return ((index, int(seed)) for index, seed in itertools.islice(pairs, start, None))


def default_workers() -> int:
    """Loader workers per process when ``train.workers`` is -1: this process's share of the CPUs
    (``sched_getaffinity`` over torchrun's LOCAL_WORLD_SIZE), less one for the main process, 1 to 8."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    per_rank = cpus // max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    return max(1, min(8, per_rank - 1))


def build_loader(cfg, split: str, train: bool, batch_size: int, workers: int = 0, distributed: bool = False,
                 seed: int = 0, dataset: NuScenesDataset | None = None, raw_images: bool = False) -> DataLoader:
    """DataLoader of :class:`~ego3rt.data.batch.Batch` for ``split``.

    Shuffled (and last partial batch dropped) when ``train``. Under an initialised
    torch.distributed group (or ``distributed=True``, which requires one) a DistributedSampler
    splits the data over ranks; call ``loader.sampler.set_epoch(epoch)`` every epoch (a no-op
    helper ``set_epoch`` is not needed for the other samplers: check ``hasattr``). Training
    loaders shuffle with :class:`EpochShuffle` and draw every sample's augmentation seed in the
    main process (:class:`AugmentationSeeds`, whose ``set_epoch(epoch, start)`` also skips the
    draws a resumed run already trained on, without loading them); workers are seeded
    from ``seed`` (and the rank). So a run is reproducible, whatever the number of workers, and
    a fresh loader set to epoch k gives what a persistent one gives in its k-th epoch. A
    UserError in a worker is raised in the main process as the same one line
    (:mod:`ego3rt.data.worker_errors`). ``raw_images``: batches carry uint8 images that
    ``batch.to(device)`` finishes on the device (:mod:`ego3rt.data.raw_images`; the training loop
    and evaluation do), a quarter of the bytes through shared memory and the float work off the
    workers. ``workers=-1``: :func:`default_workers`.
    """
    if batch_size <= 0:
        raise UserError(f"batch_size: expected a positive integer, got {batch_size}")
    if workers < -1:
        raise UserError(f"workers: expected 0 or more (-1: one per CPU of this process, at most 8), got {workers}")
    workers = default_workers() if workers == -1 else workers
    dataset = dataset or NuScenesDataset(cfg, split, train, raw_images=raw_images)
    ddp = dist.is_available() and dist.is_initialized()
    if distributed and not ddp:
        raise UserError("distributed: torch.distributed is not initialised (launch with torchrun)")
    rank = dist.get_rank() if ddp else 0
    generator = torch.Generator().manual_seed(seed + 1000 * rank)
    if ddp:
        sampler = DistributedSampler(dataset, shuffle=train, seed=seed, drop_last=train)
    elif train:
        sampler = EpochShuffle(len(dataset), seed, rank)
    else:
        sampler = SequentialSampler(dataset)
    if train:
        sampler = AugmentationSeeds(sampler, seed, rank)
    return ReportingLoader(  # a worker's UserError arrives as one line, as without workers
        WorkerSafe(dataset),
        batch_size=batch_size,
        sampler=sampler,
        num_workers=workers,
        collate_fn=collate_or_failure(collate),
        pin_memory=torch.cuda.is_available(),
        drop_last=train,
        worker_init_fn=init_worker,
        generator=generator,
        persistent_workers=workers > 0,
    )
