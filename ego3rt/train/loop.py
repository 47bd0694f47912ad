"""The training loop: ``train(cfg, out_dir, resume=False) -> checkpoint``.

One process, or one per device under ``torchrun`` (DDP; gradients averaged over ranks).
Per optimiser step: ``accumulate`` micro-batches forward + backward (bf16 autocast where the
device has it, ``train.precision``; convolutions channels_last, ``train.channels_last``),
the losses averaged over ranks and checked for NaN, gradients clipped, AdamW, the schedule.
Every ``log_every`` steps a record goes to ``RUN/log.jsonl`` and TensorBoard; every
``checkpoint_every`` steps and at each epoch end a checkpoint; every ``eval_every`` epochs an
evaluation whose best result is kept as ``RUN/best``.

Resuming is exact on the CPU: the model, optimiser, schedule, sampler position and every
rank's RNG state come back, and the random state is reseeded at each epoch start, so
"2k steps" and "k steps, crash, resume, k steps" give identical weights, with any number of
loader workers: the data side draws its randomness from the seeds the training loader's
sampler hands out (:class:`ego3rt.data.loader.AugmentationSeeds`), never from a worker's RNG.
"""

from __future__ import annotations

import contextlib
import math
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ego3rt.errors import UserError
from ego3rt.precision import autocast, autocast_dtype
from ego3rt.train import checkpoint as ckpt
from ego3rt.train.distributed import DistInfo, barrier, cleanup, gather_to_main, init_distributed, mean_over_ranks, unwrap, wrap_model
from ego3rt.train.logging import RunLogger
from ego3rt.train.optim import build_optimizer, build_scheduler
from ego3rt.train.parts import TrainParts, ego3rt_parts


def seed_everything(seed: int) -> None:
    seed %= 2**32
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _epoch_seed(seed: int, epoch: int, rank: int) -> int:
    return seed * 1_000_003 + epoch * 1_009 + rank + 1


def train(cfg: Any, out_dir: Path, resume: bool = False, parts: TrainParts | None = None) -> Path:
    """Train ``cfg`` into ``out_dir``; returns the best checkpoint (or the last one if there was no evaluation).

    ``resume``: continue exactly from ``out_dir/last`` (its config must match ``cfg``).
    """
    info = init_distributed(cfg.train.device)
    try:
        return _Trainer(cfg, Path(out_dir), parts or ego3rt_parts(), info).run(resume)
    finally:
        cleanup()


class _Trainer:
    def __init__(self, cfg: Any, run_dir: Path, parts: TrainParts, info: DistInfo) -> None:
        self.cfg, self.tc, self.run_dir, self.parts, self.info = cfg, cfg.train, run_dir, parts, info
        self.dtype = autocast_dtype(self.tc.precision, info.device, "train.precision")  # bf16 or None (fp32)

    # ----------------------------------------------------------------------------- setup
    def _build(self, saved: dict | None) -> None:
        tc, info = self.tc, self.info
        seed_everything(tc.seed)  # identical initial weights on every rank
        model = self.parts.build_model(self.cfg)
        if tc.init_from and saved is None:
            _load_init(model, tc.init_from)
        self.parts.freeze(model, tc.mode)
        backbone = list(self.parts.backbone_parameters(model))
        if saved is not None:
            model.load_state_dict(saved["model"])
        model = model.to(info.device)
        if tc.channels_last:
            model = model.to(memory_format=torch.channels_last)
        self.model = wrap_model(model, info, tc.sync_bn)
        if not info.is_main:  # rank 0 first: it may build caches (the data index) the others then read
            barrier(info)
        self.loader = self.parts.build_loader(self.cfg, self.cfg.data.train_split, True, tc.batch_size, tc.workers, info.enabled)
        if info.is_main:
            barrier(info)
        self.micro_per_epoch = len(self.loader)
        if self.micro_per_epoch == 0:
            raise UserError(f"data: split '{self.cfg.data.train_split}' gives no training batches of {tc.batch_size}")
        self.steps_per_epoch = math.ceil(self.micro_per_epoch / tc.accumulate)
        self.total_steps = tc.max_steps or tc.epochs * self.steps_per_epoch
        self.epochs = math.ceil(self.total_steps / self.steps_per_epoch)
        self.optimizer = build_optimizer(model, backbone, tc)
        self.scheduler = build_scheduler(self.optimizer, self.total_steps, tc)
        self.step, self.epoch, self.best_score, self.resume_rng = 0, 0, -math.inf, None
        if saved is not None:
            state = saved["train"]
            if state["steps_per_epoch"] != self.steps_per_epoch or state["world_size"] != info.world_size:
                raise UserError(f"{saved['path']}: trained with {state['world_size']} process(es) and "
                                f"{state['steps_per_epoch']} steps per epoch, now {info.world_size} and "
                                f"{self.steps_per_epoch}; resume with the same number of processes and data")
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
            self.step, self.epoch, self.best_score = state["step"], state["epoch"], state["best_score"]
            self.resume_rng = state["rng"][info.rank]

    def _saved_state(self, resume: bool) -> dict | None:
        last = self.run_dir / "last"
        if not resume:
            if last.exists():
                raise UserError(f"{self.run_dir}: already holds a run (checkpoints/, last); "
                                f"pass --resume to continue it or choose another output directory")
            return None
        if not last.exists():
            raise UserError(f"{self.run_dir}: nothing to resume (no 'last' checkpoint)")
        stored_cfg, saved = ckpt.load_checkpoint(last, prefer="last")
        ckpt.check_config_matches(self.cfg, stored_cfg, saved["path"])
        return saved

    # ----------------------------------------------------------------------------- loop
    def run(self, resume: bool) -> Path:
        saved = self._saved_state(resume)
        self._build(saved)
        info = self.info
        self.logger = RunLogger(self.run_dir, info.is_main, resume_step=self.step if saved else None)
        self.last_path: Path | None = saved["path"] if saved else None
        bar = tqdm(total=self.total_steps, initial=self.step, disable=not (info.is_main and self.tc.progress),
                   desc="train", unit="step", dynamic_ncols=True)
        try:
            while self.step < self.total_steps:
                self._run_epoch(bar)
        finally:
            bar.close()
            self.logger.close()
        best = self.run_dir / "best"
        return (best if best.exists() else self.run_dir / "last").resolve()

    def _batches(self):
        """This epoch's micro-batches, from where the run stands (skipping those already trained on)."""
        sampler = getattr(self.loader, "sampler", None)
        if hasattr(sampler, "set_epoch"):
            sampler.set_epoch(self.epoch)
        seed = _epoch_seed(self.tc.seed, self.epoch, self.info.rank)
        seed_everything(seed)
        generator = getattr(self.loader, "generator", None)  # shuffling and worker seeds, when the loader has one
        if generator is not None:
            generator.manual_seed(seed)
        batches = iter(self.loader)
        done = self.step - self.epoch * self.steps_per_epoch
        for _ in range(done * self.tc.accumulate):  # replays the data side exactly, without training
            next(batches)
        if self.resume_rng is not None:
            if done > 0:
                ckpt.restore_rng(self.resume_rng)
            self.resume_rng = None
        return batches, done

    def _run_epoch(self, bar: tqdm) -> None:
        tc = self.tc
        batches, done = self._batches()
        self._train_mode()
        for step_in_epoch in range(done, self.steps_per_epoch):
            first = step_in_epoch * tc.accumulate
            group = min(tc.accumulate, self.micro_per_epoch - first)
            started = time.perf_counter()
            lr = self.optimizer.param_groups[-1]["lr"]  # this step's lr (the base group's)
            losses = self._optimiser_step([next(batches) for _ in range(group)])
            self.step += 1
            rate = group * tc.batch_size * self.info.world_size / max(time.perf_counter() - started, 1e-9)
            bar.update(1)
            bar.set_postfix(loss=f"{losses['loss']:.4f}", samples_per_s=f"{rate:.2f}")
            if tc.log_every and (self.step % tc.log_every == 0 or self.step == 1):
                self.logger.log("train", self.step, self.epoch, {"lr": lr, **losses, "samples_per_s": rate})
            end_of_epoch = step_in_epoch == self.steps_per_epoch - 1 or self.step == self.total_steps
            if end_of_epoch:
                break
            if tc.checkpoint_every and self.step % tc.checkpoint_every == 0:
                self._save(self.epoch)
        self._end_epoch()

    def _train_mode(self) -> None:
        if self.parts.train_mode is not None:
            self.parts.train_mode(self.model, self.tc.mode)
        else:
            self.model.train()

    def _optimiser_step(self, micro_batches: list[Any]) -> dict[str, float]:
        sums: dict[str, torch.Tensor] = {}
        for index, batch in enumerate(micro_batches):
            sync = index == len(micro_batches) - 1
            no_sync = self.model.no_sync() if (self.info.enabled and not sync) else contextlib.nullcontext()
            with no_sync:
                with autocast(self.info.device, self.dtype):
                    named = self.parts.losses(self.model, batch, self.info.device, self.cfg)
                total = sum(named.values())
                (total / len(micro_batches)).backward()
            for name, value in {"loss": total, **named}.items():
                sums[name] = sums.get(name, 0.0) + value.detach().float() / len(micro_batches)
        means = mean_over_ranks(sums, self.info)
        bad = [name for name, value in means.items() if not math.isfinite(value)]
        if bad:
            self._stop(f"loss is not finite ({', '.join(f'{n}={means[n]}' for n in bad)})")
        if self.tc.grad_clip > 0:
            norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.tc.grad_clip)
            if not torch.isfinite(norm):
                self._stop(f"gradient norm is not finite ({norm.item()})")
            means["grad_norm"] = norm.item()
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.scheduler.step()
        return means

    def _stop(self, why: str) -> None:
        last = self.last_path or "none (no checkpoint was written yet)"
        raise UserError(f"step {self.step + 1}: {why}; training stopped, weights not updated; "
                        f"the last good checkpoint is {last}")

    def _end_epoch(self) -> None:
        finished = self.step >= self.total_steps
        every = self.tc.eval_every
        metrics = None
        if self.parts.evaluate is not None and every and ((self.epoch + 1) % every == 0 or finished):
            metrics = self.parts.evaluate(unwrap(self.model), self.cfg, self.info, self.run_dir, self.step)
            self._train_mode()
        self.epoch += 1
        best = False
        if metrics is not None and self.info.is_main:
            self.logger.log("eval", self.step, self.epoch - 1, metrics)
            score = self.parts.score(metrics) if self.parts.score else -math.inf
            best = score > self.best_score
            self.best_score = max(score, self.best_score)
        self._save(self.epoch, metrics, best)

    def _save(self, epoch: int, metrics: dict[str, float] | None = None, best: bool = False) -> None:
        rngs = gather_to_main(ckpt.capture_rng(), self.info)
        if self.info.is_main:
            state = {"step": self.step, "epoch": epoch, "best_score": self.best_score, "rng": rngs,
                     "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                     "steps_per_epoch": self.steps_per_epoch, "world_size": self.info.world_size,
                     "sampler": {"epoch": epoch, "micro_batches_done": (self.step - epoch * self.steps_per_epoch) * self.tc.accumulate}}
            self.last_path = ckpt.save_checkpoint(self.run_dir, unwrap(self.model).state_dict(), state, self.cfg,
                                                  step=self.step, epoch=epoch, metrics=metrics, best=best,
                                                  keep=self.tc.keep_checkpoints)
        barrier(self.info)


def _load_init(model: torch.nn.Module, source: str) -> None:
    """Start from another checkpoint's weights (e.g. the detection stage before ``seg_frozen``)."""
    _, state = ckpt.load_checkpoint(source, with_train_state=False)
    result = model.load_state_dict(state["model"], strict=False)
    if len(result.missing_keys) == len(model.state_dict()):
        raise UserError(f"train.init_from: {source} shares no weights with this model")
    if result.unexpected_keys:
        raise UserError(f"train.init_from: {source} has weights this model lacks: {', '.join(result.unexpected_keys[:5])}")
