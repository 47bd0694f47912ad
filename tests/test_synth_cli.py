"""``ego3rt synth``: bad input gives a one-line error naming the argument, exit 2, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ego3rt.cli import main

SMALL = ["--preset", "tiny", "--scenes", "1", "--samples-per-scene", "2", "--image-size", "48", "27"]


def _run(capsys, *argv: str) -> tuple[int, str]:
    code = main(["synth", *argv])
    err = capsys.readouterr().err.strip()
    return code, err


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir())


@pytest.mark.parametrize(
    "argv, named",
    [
        (["--scenes", "0"], "--scenes"),
        (["--samples-per-scene", "-3"], "--samples-per-scene"),
        (["--image-size", "0", "90"], "--image-size"),
        (["--preset", "nonexistent"], "preset"),
        (["--set", "blocks=[1, 1]"], "blocks"),
    ],
)
def test_bad_counts_and_sizes(tmp_path, capsys, argv, named):
    code, err = _run(capsys, "--out", str(tmp_path / "w"), *argv)
    assert code == 2 and named in err and len(err.splitlines()) == 1
    assert _leftovers(tmp_path) == []


def _rig(rig_file: Path, tmp_path: Path, edit) -> Path:
    data = json.loads(rig_file.read_text())
    edit(data)
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    "edit, named",
    [
        (lambda d: d["cameras"]["CAM_FRONT"].pop("camera_intrinsic"), "camera_intrinsic"),
        (lambda d: d["cameras"]["CAM_BACK"].__setitem__("rotation", [1.0, 0.5, 0.0, 0.0]), "unit quaternion"),
        (lambda d: d.pop("LIDAR_TOP"), "LIDAR_TOP"),
    ],
)
def test_malformed_rig(tmp_path, capsys, rig_file, edit, named):
    rig = _rig(rig_file, tmp_path, edit)
    code, err = _run(capsys, "--out", str(tmp_path / "w"), "--rig", str(rig), *SMALL)
    assert code == 2 and err.startswith("error: --rig") and named in err and len(err.splitlines()) == 1
    assert _leftovers(tmp_path) == ["rig.json"]


def test_out_is_a_file_and_bad_version(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    code, err = _run(capsys, "--out", str(tmp_path / "file"), *SMALL)
    assert code == 2 and "--out" in err and "not a directory" in err
    code, err = _run(capsys, "--out", str(tmp_path / "w"), "--version", "a/b", *SMALL)
    assert code == 2 and "--version" in err
    assert _leftovers(tmp_path) == ["file"]


def test_unreadable_rig(tmp_path, capsys):
    code, err = _run(capsys, "--out", str(tmp_path / "w"), "--rig", str(tmp_path / "missing.json"), *SMALL)
    assert code == 2 and "--rig" in err and "missing.json" in err


def test_non_empty_out_is_kept_and_overwrite_replaces_only_a_world(tmp_path, capsys):
    out = tmp_path / "w"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code, err = _run(capsys, "--out", str(out), *SMALL)
    assert code == 2 and "--out" in err and "--overwrite" in err
    code, err = _run(capsys, "--out", str(out), *SMALL, "--overwrite")  # not a folder ego3rt wrote: refused
    assert code == 2 and "replaces only a folder written by `ego3rt synth`" in err and len(err.splitlines()) == 1
    assert _leftovers(out) == ["keep.txt"] and _leftovers(tmp_path) == ["w"]
    (out / "keep.txt").unlink()
    code, _ = _run(capsys, "--out", str(out), *SMALL, "--preview")
    assert code == 0
    code, _ = _run(capsys, "--out", str(out), *SMALL, "--overwrite", "--seed", "3")  # a world: replaced
    assert code == 0 and ".ego3rt-synth.json" in _leftovers(out) and "preview.png" not in _leftovers(out)
    assert _leftovers(tmp_path) == ["w"]  # no temporary folders left behind


def test_interrupted_run_leaves_nothing(tmp_path, monkeypatch):
    import importlib

    from ego3rt.synth.config import load_synth_config

    gen = importlib.import_module("ego3rt.synth.generate")  # the module (the package exports the function)

    calls = []

    def failing_lidar(*args, **kwargs):
        calls.append(1)
        raise KeyboardInterrupt

    monkeypatch.setattr(gen, "scan", failing_lidar)
    with pytest.raises(KeyboardInterrupt):
        gen.generate(tmp_path / "w", load_synth_config("tiny", ["scenes=1", "val_scenes=0", "samples_per_scene=2", "image_size=[32, 18]"]))
    assert calls and _leftovers(tmp_path) == []
