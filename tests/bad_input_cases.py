"""The table of bad inputs that tests/test_bad_inputs.py feeds to every command, and how each case is set up.

A :class:`Case` is an argv (with {w}, {c}, {d} for the shared world, the shared checkpoint and the case's
folder), the text its one stderr line must contain, an optional setup that breaks something in the case's
folder, and an optional check of what must hold afterwards.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CAMERAS = "data.cameras=[CAM_FRONT, CAM_BACK]"
SMALL = [CAMERAS, "data.resize_hw=[56, 100]"]
TRAIN = ["--config", "tiny", *[a for s in [*SMALL, "train.progress=false", "train.max_steps=1", "train.eval_every=0",
                                           "train.workers=0", "train.precision=fp32"] for a in ("--set", s)]]
TEMPORARY = ("*.tmp-*", ".tmp-*", "*.partial-*", "*.old-*", ".ego3rt-write-test-*", ".*.json.*")


@dataclass
class Env:
    world: Path  # shared, never changed
    ckpt: Path  # shared run directory with one (untrained) checkpoint, never changed
    case: Path  # this case's folder and working directory
    cache: Path  # $EGO3RT_CACHE of the processes

    def fill(self, text: str) -> str:
        return text.format(w=self.world, c=self.ckpt, d=self.case)


@dataclass(frozen=True)
class Case:
    id: str
    argv: tuple[str, ...]  # {w}: the world, {c}: the checkpoint's run, {d}: the case folder
    named: str  # in the one stderr line
    setup: Callable[[Env], None] | None = None
    code: int = 2
    allowed: tuple[str, ...] = ()  # globs (relative to the case folder) of what may appear
    check: Callable[[Env], None] | None = None  # more about what must hold afterwards
    limit_bytes: int | None = None  # largest file the process may write (a full disk)
    fast: bool = False


# ----------------------------------------------------------------------------- setups
def world_copy(env: Env) -> Path:
    shutil.copytree(env.world, env.case / "w", ignore=shutil.ignore_patterns(".ego3rt_cache"))
    return env.case / "w"


def ckpt_copy(env: Env) -> Path:
    shutil.copytree(env.ckpt, env.case / "c")
    return env.case / "c"


def _edit_rows(path: Path, edit: Callable[[list[dict]], None]) -> None:
    rows = json.loads(path.read_text())
    edit(rows)
    path.write_text(json.dumps(rows))


def _first_image(root: Path, split_scene: str = "synth-0000") -> Path:
    return sorted((root / "samples" / "CAM_FRONT").glob(f"*{split_scene}__*.jpg"))[0]


def bad_table_json(env: Env) -> None:
    (world_copy(env) / "v1.0-synth" / "scene.json").write_text('[{"token": ')


def unknown_log_token(env: Env) -> None:
    _edit_rows(world_copy(env) / "v1.0-synth" / "scene.json", lambda rows: rows[0].update(log_token="nope"))


def zero_box_size(env: Env) -> None:
    _edit_rows(world_copy(env) / "v1.0-synth" / "sample_annotation.json", lambda rows: rows[-1].update(size=[0, 1.8, 1.5]))


def text_timestamp(env: Env) -> None:
    _edit_rows(world_copy(env) / "v1.0-synth" / "sample.json", lambda rows: rows[0].update(timestamp="yesterday"))


def missing_table(env: Env) -> None:
    (world_copy(env) / "v1.0-synth" / "ego_pose.json").unlink()


def truncated_jpeg(env: Env) -> None:
    path = _first_image(world_copy(env))
    path.write_bytes(path.read_bytes()[:3000])


def _break_scan(path: Path) -> None:
    """Header and end marker intact, the scan unreadable (its first component is not the frame's): found only by decoding."""
    data = bytearray(path.read_bytes())
    scan = data.find(b"\xff\xda")
    data[scan + 5] = 0x09
    path.write_bytes(bytes(data))


def corrupt_val_image_data(env: Env) -> None:
    _break_scan(_first_image(world_copy(env), "synth-0001"))


def corrupt_train_image_data(env: Env) -> None:
    _break_scan(_first_image(world_copy(env), "synth-0000"))


def a_file(env: Env) -> None:
    (env.case / "file").write_text("not a folder")


def user_folder(env: Env) -> None:
    (env.case / "mine").mkdir()
    (env.case / "mine" / "thesis.tex").write_text("years of work")


def results_folder(env: Env) -> None:
    (env.case / "results").mkdir()


def bad_yaml(env: Env) -> None:
    (env.case / "bad.yaml").write_text("train: [1, 2\n")


def bad_results(env: Env) -> None:
    (env.case / "results.json").write_text('{"meta": {}, "results": ')


def random_bytes_in_weights(env: Env) -> None:
    folder = next((ckpt_copy(env) / "checkpoints").iterdir())
    data = bytearray((folder / "model.safetensors").read_bytes())
    data[len(data) // 2:len(data) // 2 + 4096] = os.urandom(4096)
    (folder / "model.safetensors").write_bytes(bytes(data))


def nan_weights(env: Env) -> None:
    """NaN in the weights with a matching checksum (as if trained into NaN by another tool)."""
    from safetensors.torch import load, save

    folder = next((ckpt_copy(env) / "checkpoints").iterdir())
    weights = load((folder / "model.safetensors").read_bytes())
    key = sorted(k for k, v in weights.items() if v.is_floating_point())[0]
    weights[key].view(-1)[0] = float("nan")
    data = save(weights, metadata={"format": "ego3rt-checkpoint"})
    (folder / "model.safetensors").write_bytes(data)
    marker = json.loads((folder / "ego3rt.json").read_text())
    marker["files"]["model.safetensors"] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    (folder / "ego3rt.json").write_text(json.dumps(marker))


def edited_config(env: Env) -> None:
    folder = next((ckpt_copy(env) / "checkpoints").iterdir())
    text = (folder / "config.yaml").read_text()
    assert "det_channels: 32" in text
    (folder / "config.yaml").write_text(text.replace("det_channels: 32", "det_channels: 16"))


def empty_run(env: Env) -> None:
    (env.case / "run").mkdir()


def immutable(env: Env) -> None:
    (env.case / "ro").mkdir()


def world_cwd(env: Env) -> None:
    world_copy(env)


# ----------------------------------------------------------------------------- checks after the run
def eval_checkpoint_kept(env: Env) -> None:
    from ego3rt.train.checkpoint import load_checkpoint

    _, state = load_checkpoint(env.case / "run", prefer="last", with_train_state=False)
    assert state["step"] == 2 and state["evaluation"] == "pending"  # the epoch's training is not lost


def nothing_in(relative: str) -> Callable[[Env], None]:
    def check(env: Env) -> None:
        assert not (env.case / relative).exists() or not any((env.case / relative).iterdir()), relative
    return check


CASES = [
    # config
    Case("config-unknown-key", ("config", "--set", "grid.half_extnt=3"), "unknown config key 'grid.half_extnt'", fast=True),
    Case("config-lr-inf", ("config", "--set", "train.lr=inf"), "config key 'train.lr': expected a finite number"),
    Case("config-heads", ("config", "--config", "tiny", "--set", "model.image_encoder.heads=3"), "model.image_encoder.heads"),
    Case("config-zero-layers", ("config", "--set", "model.decoder.num_layers=0"), "model.decoder.num_layers"),
    Case("config-dropout", ("config", "--set", "model.decoder.dropout=1.5"), "model.decoder.dropout"),
    Case("config-eval-batch", ("config", "--set", "eval.batch_size=0"), "eval.batch_size"),
    Case("config-weight-decay", ("config", "--set", "train.weight_decay=-1"), "train.weight_decay"),
    Case("config-preset", ("config", "--config", "nope"), "unknown preset 'nope'"),
    Case("config-yaml", ("config", "--config", "{d}/bad.yaml"), "bad.yaml: not valid YAML", bad_yaml),
    Case("config-set-syntax", ("config", "--set", "train.lr"), "--set 'train.lr': expected KEY=VALUE"),
    Case("config-argparse", ("config", "--bogus"), "unrecognized arguments: --bogus", fast=True),
    # synth
    Case("synth-scenes", ("synth", "--out", "{d}/w", "--scenes", "0"), "--scenes: expected a positive integer", fast=True),
    Case("synth-scenes-text", ("synth", "--out", "{d}/w", "--scenes", "two"), "argument --scenes: invalid int value"),
    Case("synth-out-file", ("synth", "--preset", "tiny", "--out", "{d}/file"), "--out {d}/file: exists and is not a directory", a_file),
    Case("synth-overwrite-user-folder", ("synth", "--preset", "tiny", "--out", "{d}/mine", "--overwrite"),
         "replaces only a folder written by `ego3rt synth`", user_folder),
    Case("synth-under-file", ("synth", "--preset", "tiny", "--out", "{d}/file/w"), "is a file, not a folder", a_file),
    Case("synth-read-only", ("synth", "--preset", "tiny", "--out", "{d}/ro/w"), "--out {d}/ro/w: cannot write in", immutable),
    Case("synth-out-dot", ("synth", "--preset", "tiny", "--out", ".", "--overwrite"), "--out .: is the current folder",
         world_cwd),
    Case("synth-rig", ("synth", "--out", "{d}/w", "--rig", "{d}/rig.json"), "--rig"),
    Case("synth-image-size", ("synth", "--out", "{d}/w", "--image-size", "4", "4"), "--image-size"),
    Case("synth-seed", ("synth", "--out", "{d}/w", "--seed", "-1"), "config key 'seed': expected an integer >= 0"),
    Case("synth-preview-folder", ("synth", "--preset", "tiny", "--out", "{d}/w", "--preview", "{d}/mine"),
         "--preview {d}/mine: is a folder", user_folder),
    Case("synth-disk-full", ("synth", "--preset", "tiny", "--out", "{d}/w"), "{d}/w: cannot write the dataset (File too large)",
         limit_bytes=60_000),
    # index
    Case("index-data-missing", ("index", "--data", "{d}/nowhere", "--config", "tiny"), "--data {d}/nowhere: not a directory",
         fast=True),
    Case("index-version", ("index", "--data", "{w}", "--config", "tiny", "--set", "data.version=v9"), "{w}/v9: no such folder"),
    Case("index-workers", ("index", "--data", "{w}", "--workers", "-1"), "argument --workers: expected an integer >= 0"),
    Case("index-bad-json", ("index", "--data", "{d}/w", "--config", "tiny"), "scene.json: not valid JSON", bad_table_json),
    Case("index-log-token", ("index", "--data", "{d}/w", "--config", "tiny"), "has log_token 'nope', which is not in log.json",
         unknown_log_token),
    Case("index-box-size", ("index", "--data", "{d}/w", "--config", "tiny"),
         "has size [0, 1.8, 1.5] (expected 3 finite numbers > 0, w l h in metres)", zero_box_size),
    Case("eval-text-timestamp", ("eval", "--checkpoint", "{c}", "--data", "{d}/w", "--split", "synth_val"),
         "has timestamp 'yesterday' (expected an integer, microseconds)", text_timestamp),
    Case("index-missing-table", ("index", "--data", "{d}/w", "--config", "tiny"), "ego_pose.json: missing table file",
         missing_table),
    Case("index-truncated-jpeg", ("index", "--data", "{d}/w", "--config", "tiny"), "truncated image", truncated_jpeg),
    Case("index-split", ("index", "--data", "{w}", "--config", "tiny", "--split", "nope"), "no split 'nope'"),
    # train, refused before any training
    Case("train-out-empty", ("train", *TRAIN, "--data", "{w}", "--out", ""), "--out: expected a path, got an empty one",
         fast=True),
    Case("train-out-file", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/file"), "--out {d}/file: exists and is not a folder",
         a_file),
    Case("train-out-read-only", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/ro/run"), "cannot write in", immutable),
    Case("train-holds-a-run", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/c"), "already holds a run", ckpt_copy),
    Case("train-nothing-to-resume", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/run", "--resume"), "nothing to resume",
         empty_run),
    Case("train-data-missing", ("train", *TRAIN, "--data", "{d}/nowhere", "--out", "{d}/run"), "--data {d}/nowhere: not a directory"),
    Case("train-val-split", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/run", "--set", "train.eval_every=1",
                             "--set", "data.val_split=nope"), "data.val_split nope: not a split of"),
    Case("train-init-from-shapes", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/run", "--set", "train.init_from={c}",
                                    "--set", "model.heads.det_channels=16"),
         "weights do not fit the model of the config: "),
    Case("train-crop-with-the-progress-bar", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/run", "--set", "train.progress=true",
                                              "--set", "data.resize_hw=null", "--set", "data.crop_hw=[200, 200]"),
         "data.crop_hw: [200, 200] is larger than the resized image"),  # found when the dataset is built: nothing written
    Case("train-to-divisor-crop-too-small", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/run", "--set", "data.resize_hw=null",
                                             "--set", "data.resize_scale=[0.1, 0.1]", "--set", "data.to_divisor=crop",
                                             "--set", "train.workers=2"),
         "data.to_divisor: crop: the image [11, 20] (H, W) is smaller than data.pad_divisor 32"),
    Case("train-resume-other-config", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/c", "--resume", "--set", "train.lr=0.5"),
         "train.lr: 0.5 here, 0.001 in the checkpoint", ckpt_copy),
    # eval
    Case("eval-neither", ("eval", "--data", "{w}", "--split", "synth_val"), "give exactly one of --checkpoint", fast=True),
    Case("eval-split", ("eval", "--checkpoint", "{c}", "--data", "{w}", "--split", "nope"), "--split nope: not a split of"),
    Case("eval-results-json", ("eval", "--results", "{d}/results.json", "--data", "{w}", "--split", "synth_val"),
         "results.json: not a JSON file", bad_results),
    Case("eval-out-file", ("eval", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/file"), "--out {d}/file: exists and is not a folder",
         a_file),
    Case("eval-random-bytes", ("eval", "--checkpoint", "{d}/c", "--data", "{w}", "--out", "{d}/e"),
         "model.safetensors: corrupted", random_bytes_in_weights, fast=True),
    Case("eval-edited-config", ("eval", "--checkpoint", "{d}/c", "--data", "{w}", "--out", "{d}/e"),
         "shape(s) differ: det_head.task_inputs.0.0.weight is (32, 64, 3, 3) in the checkpoint, (16, 64, 3, 3) in the model",
         edited_config),
    Case("eval-not-a-checkpoint", ("eval", "--checkpoint", "{d}/mine", "--data", "{w}"), "not an ego3rt checkpoint", user_folder),
    Case("eval-batch-size", ("eval", "--checkpoint", "{c}", "--data", "{w}", "--batch-size", "0"),
         "argument --batch-size: expected a positive integer"),
    Case("eval-set-model-key", ("eval", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/e", "--set", "model.embed_dim=32"),
         "--set model.embed_dim=32: expected an eval.* key", fast=True),
    Case("eval-set-bad-decode", ("eval", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/e",
                                 "--set", "eval.decode.local_maximum=[pedestrain]"),
         "config key 'eval.decode.local_maximum': expected true, false or a list of task groups", fast=True),
    Case("eval-set-with-results", ("eval", "--results", "{d}/results.json", "--data", "{w}", "--split", "synth_val",
                                   "--set", "eval.decode.score_threshold=0.2"), "--set: only with --checkpoint", fast=True),
    Case("predict-set-bad-value", ("predict", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/r.json",
                                   "--set", "eval.decode.score_threshold=2"),
         "config key 'eval.decode.score_threshold': expected a number in [0, 1), got 2.0", fast=True),
    # predict
    Case("predict-out-folder", ("predict", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/results"),
         "--out {d}/results: is a folder", results_folder, fast=True),
    Case("predict-out-under-file", ("predict", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/file/r.json"),
         "is a file, not a folder", a_file),
    Case("predict-out-read-only", ("predict", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/ro/r.json"),
         "cannot write in", immutable),
    Case("predict-workers", ("predict", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/r.json", "--workers", "-1"),
         "argument --workers: expected an integer >= 0"),
    Case("predict-nan-weights", ("predict", "--checkpoint", "{d}/c", "--data", "{w}", "--out", "{d}/r.json"),
         "holds NaN or infinite values", nan_weights),
    # visualize
    Case("visualize-out-file", ("visualize", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/file"),
         "--out {d}/file: exists and is not a folder", a_file, fast=True),
    Case("visualize-index", ("visualize", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/p", "--index", "99"),
         "--index 99: expected 0..3"),
    Case("visualize-threshold", ("visualize", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/p", "--score-threshold", "2"),
         "--score-threshold: expected a score in [0, 1]"),
    Case("visualize-sample", ("visualize", "--checkpoint", "{c}", "--data", "{w}", "--out", "{d}/p", "--sample", "nope"),
         "--sample nope: not a sample of split synth_val"),
    # export
    Case("export-cameras", ("export", "--checkpoint", "{c}", "--format", "onnx", "--out", "{d}/m.onnx", "--cameras", "0"),
         "argument --cameras: expected a positive integer, got 0", fast=True),
    Case("export-image-size", ("export", "--checkpoint", "{c}", "--format", "onnx", "--out", "{d}/m.onnx",
                               "--image-size", "100", "33"), "--image-size 100 33: expected W and H that are positive multiples of 32"),
    Case("export-out-under-file", ("export", "--checkpoint", "{c}", "--format", "torch-export", "--out", "{d}/file/m.pt2"),
         "is a file, not a folder", a_file),
    Case("export-not-a-checkpoint", ("export", "--checkpoint", "{d}/mine", "--format", "onnx", "--out", "{d}/m.onnx"),
         "not an ego3rt checkpoint", user_folder),
    Case("export-format", ("export", "--checkpoint", "{c}", "--format", "tflite", "--out", "{d}/m.tflite"),
         "argument --format"),
    # demo
    Case("demo-out-file", ("demo", "--out", "{d}/file"), "--out {d}/file: exists and is not a folder", a_file, fast=True),
    Case("demo-config", ("demo", "--out", "{d}/demo", "--set", "train.lr=-1"), "config key 'train.lr'"),
    Case("demo-world", ("demo", "--out", "{d}/demo", "--world-set", "scenes=0"), "config key 'scenes'"),
]

# Cases that train or run the model before failing: slow on any machine.
SLOW_CASES = [
    Case("train-corrupt-image-in-a-worker", ("train", *TRAIN, "--data", "{d}/w", "--out", "{d}/run", "--set", "train.workers=1"),
         "corrupt image", corrupt_train_image_data, allowed=("run", "run/log.jsonl", "run/tensorboard", "run/tensorboard/*"),
         check=nothing_in("run/checkpoints")),
    Case("train-failing-evaluation-keeps-the-epoch",
         ("train", *TRAIN, "--data", "{d}/w", "--out", "{d}/run", "--set", "train.max_steps=2", "--set", "train.eval_every=1",
          "--set", "train.batch_size=2", "--set", "train.workers=1"),
         "corrupt image", corrupt_val_image_data, allowed=("run", "run/*", "run/**"), check=eval_checkpoint_kept),
    Case("train-disk-full-at-the-checkpoint", ("train", *TRAIN, "--data", "{w}", "--out", "{d}/run"),
         "cannot save the checkpoint (File too large); the previous checkpoints are kept",
         allowed=("run", "run/log.jsonl", "run/tensorboard", "run/tensorboard/*", "run/checkpoints"),
         limit_bytes=8_000_000, check=nothing_in("run/checkpoints")),
    Case("predict-corrupt-image-in-a-worker", ("predict", "--checkpoint", "{c}", "--data", "{d}/w", "--out", "{d}/r.json",
                                               "--workers", "1"), "corrupt image", corrupt_val_image_data),
]
