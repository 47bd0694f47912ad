"""The training loop: ``train(cfg, out_dir, resume=False) -> checkpoint``.

One process, or one per device under ``torchrun`` (DDP; gradients averaged over ranks).
Per optimiser step: ``accumulate`` micro-batches forward + backward (bf16 autocast where the
device has it, ``train.precision``; convolutions channels_last, ``train.channels_last``),
the losses averaged over ranks and checked for NaN, gradients clipped, AdamW, the schedule, and
(``train.ema_decay``) the moving average of the weights that checkpoints and evaluations hold.
Every ``log_every`` steps a record goes to ``RUN/log.jsonl`` and TensorBoard; every
``checkpoint_every`` steps and at each epoch end a checkpoint; every ``eval_every`` epochs an
evaluation of the epoch's checkpoint, saved *before* it runs (a failing evaluation loses no
training, and ``--resume`` runs it again), whose best result is kept as ``RUN/best``. The
evaluation settings and the validation split are checked before the first step.

Resuming is exact on the CPU, from ``RUN/last`` or, when that is missing or dangling, the
newest checkpoint that loads: the model, optimiser, schedule, sampler position and every
rank's RNG state come back, and the random state is reseeded at each epoch start, so
"2k steps" and "k steps, crash, resume, k steps" give identical weights, with any number of
loader workers: the data side draws its randomness from the seeds the training loader's
sampler hands out (:class:`ego3rt.data.loader.AugmentationSeeds`), never from a worker's RNG.
A mid-epoch resume skips the draws already trained on at the sampler (nothing is loaded for
them), so it takes as long at the end of an epoch as at its start.

Under torchrun, the data is prepared before any process group or CUDA work
(:attr:`TrainParts.prepare_data`: the training and validation indices built once, the ranks
taking turns on a lock, or required to exist with ``data.index_required``), so no rank waits in a
collective while another builds; the process group then waits ``train.dist_timeout`` seconds for
a slow rank (rank 0 scoring an evaluation with the devkit, the others at a barrier).
"""

from __future__ import annotations

import contextlib
import inspect
import math
import random
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ego3rt.errors import UserError
from ego3rt.model.backbone import weights_from_checkpoint
from ego3rt.precision import autocast, autocast_dtype, describe
from ego3rt.train import checkpoint as ckpt
from ego3rt.train.distributed import DistInfo, barrier, cleanup, gather_to_main, init_distributed, mean_over_ranks, unwrap, wrap_model
from ego3rt.train.ema import WeightAverage
from ego3rt.train.logging import RunLogger
from ego3rt.train.optim import build_optimizer, build_scheduler
from ego3rt.train.parts import TrainParts, ego3rt_parts
from ego3rt.train.pointers import holds_a_run, resolve_checkpoint
from ego3rt.train.weights import load_weights


def seed_everything(seed: int) -> None:
    seed %= 2**32
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _epoch_seed(seed: int, epoch: int, rank: int) -> int:
    return seed * 1_000_003 + epoch * 1_009 + rank + 1


def train(cfg: Any, out_dir: Path, resume: bool = False, parts: TrainParts | None = None) -> Path:
    """Train ``cfg`` into ``out_dir``; returns the best checkpoint (or the last one if there was no evaluation).

    ``resume``: continue exactly from ``out_dir/last``, else the newest checkpoint that loads (its
    config must match ``cfg``). Without it, ``out_dir`` must not hold a run already.
    """
    from ego3rt.pretrained import resolve_normalization

    run_dir = Path(out_dir)
    parts = parts or ego3rt_parts()
    cfg, saved = _saved_state(resolve_normalization(cfg), run_dir, resume)
    if parts.prepare_data is not None:  # before any process group and CUDA work (see the module docstring)
        parts.prepare_data(cfg, parts.evaluate is not None and cfg.train.eval_every > 0)
    info = init_distributed(cfg.train.device, cfg.train.dist_timeout)
    try:
        return _Trainer(cfg, run_dir, parts, info).run(saved)
    finally:
        cleanup()


def _saved_state(cfg: Any, run_dir: Path, resume: bool) -> tuple[Any, dict | None]:
    """(cfg, the checkpoint to resume or None): file checks only, before any data or process group work."""
    from dataclasses import replace

    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"--out {run_dir}: exists and is not a directory")
    if not resume:
        held = holds_a_run(run_dir) if run_dir.is_dir() else []
        if held:
            raise UserError(f"{run_dir}: already holds a run ({', '.join(held)}); "
                            f"pass --resume to continue it or choose another output directory")
        return cfg, None
    stored_cfg, saved = ckpt.load_for_resume(run_dir)
    if cfg.data.normalization == "auto":  # the weights file is gone: the run's own record
        cfg = replace(cfg, data=replace(cfg.data, normalization=stored_cfg.data.normalization))
    ckpt.check_config_matches(cfg, stored_cfg, saved["path"])
    return cfg, saved


class _Trainer:
    def __init__(self, cfg: Any, run_dir: Path, parts: TrainParts, info: DistInfo) -> None:
        self.cfg, self.tc, self.run_dir, self.parts, self.info = cfg, cfg.train, run_dir, parts, info
        self.dtype = autocast_dtype(self.tc.precision, info.device, "train.precision")  # bf16 or None (fp32)

    # ----------------------------------------------------------------------------- setup
    def _build(self, saved: dict | None) -> None:
        tc, info = self.tc, self.info
        seed_everything(tc.seed)  # identical initial weights on every rank
        with weights_from_checkpoint() if saved is not None else contextlib.nullcontext():  # resumed: no weights file
            model = self.parts.build_model(self.cfg)
        self.pretrained = _pretrained_report(model) if saved is None else saved["train"].get("pretrained")
        if tc.init_from and saved is None:
            _load_init(model, tc.init_from)
        self.parts.freeze(model, tc.mode)
        backbone = list(self.parts.backbone_parameters(model))
        averaged = saved is not None and "live_model" in saved["train"]  # the weights file holds the average
        if saved is not None:
            live = saved["train"]["live_model"] if averaged else saved["model"]
            load_weights(model, live, str(saved["path"]))
        model = model.to(info.device)
        if tc.channels_last:
            model = model.to(memory_format=torch.channels_last)
        self.ema = WeightAverage(model, tc.ema_decay) if tc.ema_decay > 0 else None
        if self.ema is not None and averaged:
            self.ema.load(saved["model"], saved["train"]["step"], str(saved["path"]))
        self.model = wrap_model(model, info, tc.sync_bn)
        self.loader = self.parts.build_loader(self.cfg, self.cfg.data.train_split, True, tc.batch_size, tc.workers, info.enabled)
        if self._evaluates() and self.parts.check_evaluation is not None:  # a bad eval setting fails before step 1
            self.parts.check_evaluation(self.cfg, info)
        self.micro_per_epoch = len(self.loader)
        if self.micro_per_epoch == 0:
            raise UserError(f"data: split '{self.cfg.data.train_split}' gives no training batches of {tc.batch_size}")
        self.steps_per_epoch = math.ceil(self.micro_per_epoch / tc.accumulate)
        self.total_steps = tc.total_steps(self.steps_per_epoch)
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
            if saved["best_score"] is not None:  # evaluated after this checkpoint's training state was written
                self.best_score = saved["best_score"]
            self.resume_rng = state["rng"][info.rank]
            if info.is_main:  # one line, not one per rank
                _warn_on_other_precision(state.get("precision"), describe(self.dtype), saved["path"], tc.precision)

    def _evaluates(self) -> bool:
        return self.parts.evaluate is not None and self.tc.eval_every > 0

    # ----------------------------------------------------------------------------- loop
    def run(self, saved: dict | None) -> Path:
        self._build(saved)
        info = self.info
        self.logger = RunLogger(self.run_dir, info.is_main, resume_step=self.step if saved else None)
        self.last_path: Path | None = saved["path"] if saved else None
        # The bar only where someone watches it (a terminal), so that a failure reads as one line anywhere.
        shown = info.is_main and self.tc.progress and sys.stderr.isatty()
        bar = tqdm(total=self.total_steps, initial=self.step, disable=not shown, desc="train", unit="step",
                   dynamic_ncols=True)
        try:
            if saved is not None and saved["evaluation"] == "pending" and self._evaluates():
                self._evaluate(self.epoch - 1)  # saved, then stopped during (or before) its evaluation
            while self.step < self.total_steps:
                self._run_epoch(bar)
        except BaseException:
            bar.leave = False  # cleared: the error is the last thing on the screen
            raise
        finally:
            bar.close()
            self.logger.close()
        return resolve_checkpoint(self.run_dir, prefer="best")

    def _batches(self):
        """This epoch's micro-batches, from where the run stands (skipping those already trained on)."""
        sampler = getattr(self.loader, "sampler", None)
        if hasattr(sampler, "set_epoch"):
            sampler.set_epoch(self.epoch)
        seed = _epoch_seed(self.tc.seed, self.epoch, self.info.rank)
        seed_everything(seed)
        generator = getattr(self.loader, "generator", None)  # worker seeds, when the loader has a generator
        if generator is not None:
            generator.manual_seed(seed)
        done = self.step - self.epoch * self.steps_per_epoch
        skip = done * self.tc.accumulate  # micro-batches of this epoch already trained on
        if skip and hasattr(sampler, "set_epoch") and "start" in inspect.signature(sampler.set_epoch).parameters:
            sampler.set_epoch(self.epoch, start=skip * self.tc.batch_size)  # skipped at the sampler, never loaded
            skip = 0
        batches = iter(self.loader)
        for _ in range(skip):  # a loader without a skipping sampler: replay the data side, without training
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
        if self.ema is not None:
            self.ema.update(unwrap(self.model))
        return means

    def _stop(self, why: str) -> None:
        last = self.last_path or "none (no checkpoint was written yet)"
        raise UserError(f"step {self.step + 1}: {why}; training stopped, weights not updated; "
                        f"the last good checkpoint is {last}")

    def _end_epoch(self) -> None:
        """Save the epoch's checkpoint, then (every ``eval_every`` epochs and at the end) evaluate it."""
        finished = self.step >= self.total_steps
        evaluate = self._evaluates() and ((self.epoch + 1) % self.tc.eval_every == 0 or finished)
        self.epoch += 1
        self._save(self.epoch, evaluation="pending" if evaluate else "none")
        if evaluate:
            self._evaluate(self.epoch - 1)

    def _evaluate(self, epoch: int) -> None:
        """Evaluate the model as saved in ``self.last_path`` (the checkpoint of epoch ``epoch``) and record the result."""
        metrics = self.parts.evaluate(self._weights_model(), self.cfg, self.info, self.run_dir, self.step)
        self._train_mode()
        if metrics is not None and self.info.is_main:
            score = self.parts.score(metrics) if self.parts.score else -math.inf
            best = score > self.best_score
            self.best_score = max(score, self.best_score)
            ckpt.record_evaluation(self.run_dir, self.last_path, metrics, best, self.best_score)
            self.logger.log("eval", self.step, epoch, metrics)
        barrier(self.info)

    def _weights_model(self) -> torch.nn.Module:
        """The model a checkpoint's weights and an evaluation hold: the average when there is one."""
        return self.ema.module if self.ema is not None else unwrap(self.model)

    def _save(self, epoch: int, evaluation: str = "none") -> None:
        rngs = gather_to_main(ckpt.capture_rng(), self.info)
        if self.info.is_main:
            live = {} if self.ema is None else {"live_model": unwrap(self.model).state_dict()}
            state = {**live, "step": self.step, "epoch": epoch, "best_score": self.best_score, "rng": rngs,
                     "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                     "steps_per_epoch": self.steps_per_epoch, "world_size": self.info.world_size,
                     "pretrained": self.pretrained, "precision": describe(self.dtype),
                     "sampler": {"epoch": epoch, "micro_batches_done": (self.step - epoch * self.steps_per_epoch) * self.tc.accumulate}}
            self.last_path = ckpt.save_checkpoint(self.run_dir, self._weights_model().state_dict(), state, self.cfg,
                                                  step=self.step, epoch=epoch, keep=self.tc.keep_checkpoints,
                                                  evaluation=evaluation)
        barrier(self.info)


def _warn_on_other_precision(trained: str | None, here: str, path: Path, setting: str) -> None:
    """A warning when a run resumes in another precision than it trained in (``auto`` on another kind of machine)."""
    if trained is not None and trained != here:
        warnings.warn(f"{path}: trained in {trained}, resumes in {here} here (train.precision={setting}); "
                      f"the result will not be bit-identical to an uninterrupted run")


def _pretrained_report(model: torch.nn.Module) -> dict | None:
    """What the backbone's weights file gave (:class:`ego3rt.pretrained.LoadReport`), recorded in every checkpoint."""
    for module in model.modules():
        report = getattr(module, "pretrained", None)
        if hasattr(report, "as_dict"):
            return report.as_dict()
    return None


def _load_init(model: torch.nn.Module, source: str) -> None:
    """Start from another checkpoint's weights (e.g. the detection stage before ``seg_frozen``)."""
    try:
        _, state = ckpt.load_checkpoint(source, with_train_state=False)
    except UserError as error:
        raise UserError(f"train.init_from: {error}") from None
    if not set(state["model"]) & set(model.state_dict()):
        raise UserError(f"train.init_from: {source} shares no weights with this model")
    load_weights(model, state["model"], f"train.init_from: {state['path']}", allow_missing=True)
