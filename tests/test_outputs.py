"""Output paths are checked before any work: a file where a folder is expected, a path under a file, read-only folders."""

from __future__ import annotations

from pathlib import Path

import pytest

from ego3rt.errors import UserError
from ego3rt.outputs import check_output_dir, check_output_file, contains_cwd
from tests.fs_helpers import unwritable


def _refused(check, path, match: str) -> str:
    with pytest.raises(UserError, match=match) as info:
        check(path, "--out")
    assert "\n" not in str(info.value)
    return str(info.value)


def test_good_paths_pass_and_nothing_is_created(tmp_path: Path) -> None:
    assert check_output_dir(tmp_path / "a" / "b", "--out") == tmp_path / "a" / "b"
    assert check_output_file(tmp_path / "c" / "results.json", "--out") == tmp_path / "c" / "results.json"
    (tmp_path / "old.json").write_text("{}")
    check_output_file(tmp_path / "old.json", "--out")  # replaced later, atomically
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.json"]


def test_paths_through_or_onto_files(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    _refused(check_output_dir, tmp_path / "file", r"--out .*file: exists and is not a folder")
    _refused(check_output_dir, tmp_path / "file" / "run", r"--out .*file/run: .*file is a file, not a folder")
    _refused(check_output_file, tmp_path / "file" / "r.json", r"--out .*file/r\.json: .*file is a file, not a folder")
    _refused(check_output_file, tmp_path, r"--out .*: is a folder; expected a file name")
    _refused(check_output_dir, "", r"--out: expected a path, got an empty one")
    _refused(check_output_file, "", r"--out: expected a path, got an empty one")


def test_read_only_folders(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    with unwritable(folder):
        _refused(check_output_dir, folder, r"--out .*ro: cannot write in .*ro \(")
        _refused(check_output_dir, folder / "run", r"--out .*ro/run: cannot write in .*ro \(")
        _refused(check_output_file, folder / "results.json", r"cannot write in .*ro \(")
    assert list(folder.iterdir()) == []


def test_contains_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "a" / "b").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "a" / "b")
    assert contains_cwd(Path(".")) and contains_cwd(tmp_path / "a") and not contains_cwd(tmp_path / "a" / "b" / "c")
