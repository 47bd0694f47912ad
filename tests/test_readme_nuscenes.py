"""Every command of the README's "Training on nuScenes", run as written on a synthetic root named and split like v1.0-mini.

What changes from the README: the root, the run and checkpoint paths, ``--nproc_per_node=2`` (two
gloo processes on the CPU) instead of 8, the mini splits (``mini_train`` / ``mini_val`` instead
of ``train`` / ``val`` and ``test``, v1.0-mini instead of v1.0-test), and ``--set`` options
appended to the commands that take a ``--config``, which shrink the model to the tiny preset's
and the run to two steps. The backbone checkpoint is an mmdetection-style file (``meta``,
``state_dict``, ``backbone.`` prefix) of the shrunk backbone.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    """The section's shell commands (``ego3rt ...`` and ``torchrun ...``), continuation lines joined."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Training on nuScenes", 1)[1].split("\n## ", 1)[0]
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", section, re.DOTALL):
        for command in block.replace("\\\n", " ").splitlines():
            command = command.split("  #")[0].strip()
            if command.startswith(("ego3rt ", "torchrun ")):
                commands.append(" ".join(command.split()))
    return commands


def _flat(prefix: str, value) -> list[str]:
    if isinstance(value, dict):
        return [item for key, v in value.items() for item in _flat(f"{prefix}.{key}", v)]
    if isinstance(value, list):
        return [f"{prefix}=[{', '.join(map(str, value))}]"]
    return [f"{prefix}={str(value).lower() if isinstance(value, bool) else value}"]


def shrink(cache: Path) -> list[str]:
    """--set items: the tiny preset's model and grid (heads as in main), small images, two steps, the mini splits."""
    from ego3rt.config import read_preset

    tiny = read_preset("tiny")
    model = {k: v for k, v in tiny["model"].items() if k not in ("det_head", "attr_head", "seg_head")}
    items = [*_flat("model", model), *_flat("grid", tiny["grid"]), "eval.decode.local_maximum=false",
             "data.resize_hw=[56, 96]", "data.train_split=mini_train", "data.val_split=mini_val",
             f"data.cache_dir={cache}", "train.max_steps=2", "train.eval_every=1", "train.workers=0",
             "train.progress=false", "train.log_every=1", "train.warmup_steps=1", "train.precision=fp32", "eval.precision=fp32"]
    return [a for item in items for a in ("--set", item)]


@pytest.fixture(scope="module")
def mini(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from ego3rt.synth import generate, load_synth_config

    root = tmp_path_factory.mktemp("nuscenes") / "nuscenes"
    cfg = load_synth_config("tiny", ["version=v1.0-mini", "scene_names=mini", "scenes=10", "val_scenes=2",
                                     "samples_per_scene=2", "image_size=[96, 54]", "train_split=mini_train",
                                     "val_split=mini_val"])
    generate(root, cfg)
    return root


def fcos3d_like_checkpoint(path: Path) -> Path:
    """An mmdet3d-style checkpoint of the shrunk backbone: meta with a caffe img_norm_cfg, state_dict, backbone. prefix."""
    import torchvision

    torch.manual_seed(0)
    weights = torchvision.models.resnet18(weights=None).state_dict()
    torch.save({"meta": {"config": "img_norm_cfg = dict(mean=[103.530, 116.280, 123.675], std=[1.0, 1.0, 1.0], to_rgb=False)"},
                "state_dict": {**{f"backbone.{k}": v for k, v in weights.items() if not k.startswith("fc.")},
                               "bbox_head.conv_cls.weight": torch.zeros(10, 64, 3, 3)}}, path)
    return path


def localise(command: str, root: Path, work: Path, checkpoint: Path) -> list[str]:
    command = command.replace("/data/nuscenes", str(root)).replace("/ckpt/fcos3d_r101_dcn.pth", str(checkpoint))
    command = command.replace("runs/", f"{work}/runs/").replace("--nproc_per_node=8", "--nproc_per_node=2")
    command = command.replace("v1.0-test", "v1.0-mini").replace("--split test", "--split mini_val")
    command = command.replace("--split val", "--split mini_val")
    argv = shlex.split(command)
    if argv[0] == "torchrun":
        argv = [sys.executable, "-m", "torch.distributed.run", "--standalone", *argv[1:]]
    else:
        argv = [sys.executable, "-m", *argv]
    if "--config" in argv:
        argv += shrink(work / "cache")
    return argv


def test_every_command_of_the_section_runs(mini: Path, tmp_path: Path) -> None:
    commands = readme_commands()
    kinds = [c.split(" -m ")[-1].split()[1] if c.startswith("torchrun") else c.split()[1] for c in commands]
    assert kinds == ["index", "train", "train", "eval", "index", "predict"], kinds
    checkpoint = fcos3d_like_checkpoint(tmp_path / "fcos3d_r101_dcn.pth")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    outputs = []
    for command in commands:
        argv = localise(command, mini, tmp_path, checkpoint)
        done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=1200, cwd=tmp_path)
        assert done.returncode == 0, f"{command}\n{done.stderr[-3000:]}"
        outputs.append(done.stdout)
    assert "mini_train: 16 samples" in outputs[0] and "mini_val: 4 samples" in outputs[0]
    loaded = re.search(r"model.backbone.pretrained: loaded (\d+) of (\d+) backbone tensors .*expects caffe input", outputs[1])
    assert loaded and loaded.group(1) == loaded.group(2) == "100"  # resnet18: 20 convs + 20 BatchNorms x 4
    run = tmp_path / "runs" / "r101"
    from ego3rt.train.checkpoint import load_checkpoint

    cfg, state = load_checkpoint(run, prefer="last")
    assert state["step"] == 2 and cfg.data.normalization == "caffe" and cfg.model.backbone.weights_normalization == "caffe"
    assert state["train"]["pretrained"]["loaded"] == 100
    metrics = json.loads((run / "val" / "metrics.json").read_text())
    assert metrics["split"] == "mini_val" and "NDS" in metrics["detection"]
    results = json.loads((run / "results_test.json").read_text())
    assert results["meta"]["use_camera"] is True and len(results["results"]) == 4
