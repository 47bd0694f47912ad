"""Where ``ego3rt synth`` may write: only worlds are overwritten, stale temporaries go, the current folder stays."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from ego3rt.cli import main
from ego3rt.synth.target import MARKER, is_synth_root, remove_stale_temporaries

SMALL = ["--preset", "tiny", "--scenes", "2", "--samples-per-scene", "1", "--image-size", "32", "18"]


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_stale_partial_folders_of_dead_processes_are_removed(tmp_path: Path, capsys) -> None:
    dead, alive = tmp_path / f".w.partial-{_dead_pid()}", tmp_path / f".w.partial-{os.getpid()}0"
    other = tmp_path / f".x.partial-{_dead_pid()}"
    for folder in (dead, other):
        (folder / "samples").mkdir(parents=True)
    assert remove_stale_temporaries(tmp_path / "w") == [dead]
    assert not dead.exists() and other.exists()
    assert main(["synth", "--out", str(tmp_path / "x"), *SMALL]) == 0  # a run cleans up after a killed one
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]
    assert not alive.exists()


def test_worlds_written_before_the_marker_count_as_worlds(tmp_path: Path, capsys) -> None:
    out = tmp_path / "w"
    assert main(["synth", "--out", str(out), *SMALL]) == 0
    assert is_synth_root(out)
    (out / MARKER).unlink()
    (out / ".ego3rt_cache").mkdir()  # the index cache lives in the root by default
    assert is_synth_root(out)
    (out / "thesis.tex").write_text("years of work")
    assert not is_synth_root(out)
    assert main(["synth", "--out", str(out), *SMALL, "--overwrite"]) == 2
    assert (out / "thesis.tex").read_text() == "years of work"
    assert "replaces only a folder written by `ego3rt synth`" in capsys.readouterr().err


def test_the_current_folder_is_never_replaced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    out = tmp_path / "w"
    assert main(["synth", "--out", str(out), *SMALL]) == 0
    monkeypatch.chdir(out)
    assert main(["synth", "--out", ".", *SMALL, "--overwrite"]) == 2
    assert "--out .: is the current folder or holds it" in capsys.readouterr().err
    monkeypatch.chdir(out / "samples")
    assert main(["synth", "--out", str(out), *SMALL, "--overwrite"]) == 2
    assert (out / MARKER).is_file() and sorted(p.name for p in tmp_path.iterdir()) == ["w"]


def test_an_empty_validation_split_is_warned_about_in_one_line(tmp_path: Path, capsys) -> None:
    assert main(["synth", "--out", str(tmp_path / "w"), *SMALL[:2], "--scenes", "1", "--samples-per-scene", "1",
                 "--image-size", "32", "18"]) == 0
    err = capsys.readouterr().err
    assert err == ("warning: split synth_val: has no scenes (1 scenes, val_scenes=0); "
                   "training with evaluations on it will be refused\n")
