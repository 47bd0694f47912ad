"""The main job (``make demo`` / ``ego3rt demo``): from nothing to official metrics and a report.

    RUN/world/            the synthetic nuScenes-format world (demo preset), reused when unchanged
    RUN/train/            checkpoints, log.jsonl, TensorBoard events of the tiny preset
    RUN/eval/             results.json + metrics.json of the trained model (official DetectionEval)
    RUN/eval_untrained/   the same for the same architecture untrained (the baseline)
    RUN/pictures/         BEV, cameras, 3D representation, statistics, curves
    RUN/report.md, RUN/report.html
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path
from typing import Any

import yaml

from ego3rt.config import load_run_config, to_dict
from ego3rt.errors import UserError

WORLD_STAMP = "world.yaml"


def _say(message: str) -> None:
    print(f"[ego3rt demo] {message}", flush=True)


def prepare_world(out: Path, synth_cfg: Any, preset: str, fresh: bool) -> Any:
    """Generate the world of ``synth_cfg`` into ``out/world`` unless the same one is already there."""
    from ego3rt.synth import generate
    from ego3rt.synth.generate import World

    wanted = yaml.safe_dump(to_dict(synth_cfg), sort_keys=True)
    stamp = out / WORLD_STAMP
    world_dir = out / "world"
    splits_file = world_dir / synth_cfg.version / "splits.json"
    if not fresh and stamp.is_file() and stamp.read_text() == wanted and splits_file.is_file():
        splits = json.loads(splits_file.read_text())
        _say(f"reusing the synthetic world in {world_dir}")
        return World(world_dir, synth_cfg.version, splits)
    _say(f"generating the synthetic world ({preset} preset) in {world_dir}")
    start = time.perf_counter()
    world = generate(world_dir, synth_cfg, overwrite=True)
    stamp.write_text(wanted)
    _say(f"world ready in {time.perf_counter() - start:.0f} s: {sum(len(s) for s in world.splits.values())} scenes")
    return world


def precision_line(cfg: Any) -> str:
    """What the training computes in, and why when a CPU falls back to fp32 (it then takes about 3x as long)."""
    from ego3rt.precision import autocast_dtype, bf16_supported, describe
    from ego3rt.train.distributed import pick_device

    device = pick_device(cfg.train.device, 0)
    dtype = autocast_dtype(cfg.train.precision, device)
    line = f"precision: {describe(dtype)} on {device.type}"
    if dtype is None and cfg.train.precision == "auto" and device.type == "cpu":
        line += f" (fast bf16 needs {bf16_supported(device)[1]}: training takes about 3x as long)"
    return line


def reuse_training_evaluation(train_dir: Path, state: dict[str, Any], split: str, version: str,
                              out_dir: Path) -> dict[str, Any] | None:
    """The training loop's own evaluation of the checkpoint ``state`` describes (``train_dir/eval/step_<step>``)
    copied to ``out_dir`` with the checkpoint named, and its metrics; None when there is none to reuse.

    The loop evaluates its last checkpoint on ``data.val_split`` with the same function and settings
    the demo would use (tests/test_demo.py: the two are equal), so the demo does not run the same
    evaluation twice. It is reused only when the checkpoint records it as done (``state["evaluation"]``,
    from :func:`ego3rt.train.checkpoint.load_checkpoint`), for this split, version and step."""
    from ego3rt.eval.results import write_json

    checkpoint, step = state["path"], state["step"]
    source = Path(train_dir) / "eval" / f"step_{step:08d}"
    if state.get("evaluation") != "done":
        return None
    try:
        metrics = json.loads((source / "metrics.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if (metrics.get("split"), metrics.get("version"), metrics.get("step")) != (split, version, step):
        return None
    _say(f"the training's own evaluation of {Path(checkpoint).name} on {split} is the trained model's: reused")
    try:
        if out_dir.exists():
            shutil.rmtree(out_dir)
        shutil.copytree(source, out_dir)
    except OSError as error:
        shutil.rmtree(out_dir, ignore_errors=True)
        raise UserError(f"{out_dir}: cannot copy the training's evaluation {source} there ({error.strerror or error})") from None
    metrics = {"split": split, "version": version, "checkpoint": str(checkpoint), "step": step,
               **{k: v for k, v in metrics.items() if k not in ("split", "version", "step")}}
    write_json(out_dir / "metrics.json", metrics)
    return metrics


def run_demo(out: Path, preset: str, overrides: list[str], world_preset: str, world_overrides: list[str],
             fresh: bool = False) -> Path:
    """Run the whole main job into ``out``; returns the path of ``report.md``."""
    import torch

    from ego3rt.eval.model_io import decoder_for, load_trained_model
    from ego3rt.eval.pipeline import evaluate_model, headline
    from ego3rt.eval.report import format_metrics
    from ego3rt.model import build_model
    from ego3rt.precision import autocast_dtype, describe
    from ego3rt.synth.config import load_synth_config
    from ego3rt.train.distributed import pick_device
    from ego3rt.train.loop import seed_everything, train
    from ego3rt.train.pointers import holds_a_run
    from ego3rt.viz.report import write_report
    from ego3rt.viz.visualize import visualize_checkpoint

    out = Path(out)
    job_start = time.perf_counter()
    synth_cfg = load_synth_config(world_preset, world_overrides)
    data = [f"data.dataroot={out / 'world'}", f"data.version={synth_cfg.version}",
            f"data.train_split={synth_cfg.train_split}", f"data.val_split={synth_cfg.val_split}"]
    cfg = load_run_config(preset, data + list(overrides))  # a bad override fails before any work
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    world = prepare_world(out, synth_cfg, world_preset, fresh)
    world_seconds = time.perf_counter() - start
    for split in (synth_cfg.train_split, synth_cfg.val_split):
        if not world.splits.get(split):
            raise UserError(f"--world {world_preset}: split '{split}' has no scenes (splits: {sorted(world.splits)})")
    train_dir = out / "train"
    if fresh and train_dir.exists():
        _say(f"--fresh: removing the previous training run {train_dir}")
        shutil.rmtree(train_dir)
    resume = bool(holds_a_run(train_dir))  # a finished run resumes to its end at once
    _say(precision_line(cfg))
    _say(f"training the {preset} preset in {train_dir}" + (" (resuming)" if resume else ""))
    start = time.perf_counter()
    checkpoint = train(cfg, train_dir, resume=resume)
    train_seconds = time.perf_counter() - start
    _say(f"training done in {train_seconds / 60:.1f} min: {checkpoint}")

    device = pick_device(cfg.train.device, 0)
    split = cfg.data.val_split
    start = time.perf_counter()
    model, cfg, state = load_trained_model(checkpoint, str(world.dataroot), device)
    trained = reuse_training_evaluation(train_dir, state, split, cfg.data.version, out / "eval")
    if trained is None:
        _say(f"evaluating the trained model on {split} with the nuScenes DetectionEval")
        trained = evaluate_model(model, cfg, split, out / "eval", device, decoder_for(cfg) if cfg.model.det_head else None,
                                 extra={"checkpoint": str(checkpoint), "step": state["step"]})
    _say("evaluating the same model untrained (the baseline)")
    seed_everything(cfg.train.seed)
    untrained_model = build_model(cfg).to(device).eval()
    untrained = evaluate_model(untrained_model, cfg, split, out / "eval_untrained", device,
                               decoder_for(cfg) if cfg.model.det_head else None, extra={"checkpoint": "untrained"})
    del untrained_model
    eval_seconds = time.perf_counter() - start

    _say("drawing the pictures")
    start = time.perf_counter()
    pictures = visualize_checkpoint(checkpoint, world.dataroot, out / "pictures", split=split, eval_dir=out / "eval")
    picture_seconds = time.perf_counter() - start
    minutes = {"world (generated or reused)": world_seconds, "training (this run)": train_seconds,
               "evaluation (trained + untrained)": eval_seconds, "pictures": picture_seconds,
               "total (without creating the venv)": time.perf_counter() - job_start}
    summary = {
        "split": split,
        "device": str(device),
        "torch_threads": torch.get_num_threads(),
        "precision": describe(autocast_dtype(cfg.train.precision, device)),
        **trained,
        "untrained baseline": headline(untrained),
        "wall time (minutes)": {key: round(value / 60, 2) for key, value in minutes.items()},
    }
    md, html = write_report(out, summary, list(pictures["pictures"].values()))
    print(format_metrics(trained))
    gained = headline(trained)
    baseline = headline(untrained)
    for key in ("mAP", "NDS", "mIoU"):
        if key in gained:
            _say(f"{key}: trained {gained[key]:.4f} vs untrained {baseline.get(key, float('nan')):.4f}")
    _say("wall time: " + ", ".join(f"{key} {value / 60:.1f} min" for key, value in minutes.items()))
    _say(f"report: {md} (and {html})")
    return md
