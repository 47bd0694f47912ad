"""Which checkpoint of a run directory is ``last`` and which is ``best``: pointer files, with a scan as fallback.

    RUN/last    a small text file: "checkpoints/step_00000120"   (replaced atomically)
    RUN/best    the same, for the best evaluated checkpoint
    RUN/checkpoints/step_<step>/ego3rt.json   the marker of every complete checkpoint

Pointers are plain files, not symlinks, so a run directory works on filesystems without links
and a dangling pointer is told apart from a missing one. A pointer that is missing, unreadable
or names an incomplete checkpoint is never trusted: the newest complete checkpoint found by
scanning ``RUN/checkpoints`` stands in for ``last``. Run directories written by older versions
(symlinks) are read too.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

from ego3rt.errors import UserError

MARKER = "ego3rt.json"
POINTERS = ("last", "best")
_STEP = re.compile(r"step_(\d+)")
_MAX_POINTER_BYTES = 4096


def is_checkpoint(folder: Path) -> bool:
    """A complete checkpoint folder: it holds the marker, written last."""
    return (folder / MARKER).is_file()


def step_folders(run_dir: Path) -> list[Path]:
    """The complete ``RUN/checkpoints/step_*`` folders, oldest step first."""
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in root.iterdir() if (m := _STEP.fullmatch(p.name)) and is_checkpoint(p)]
    return [p for _, p in sorted(found)]


def read_pointer(run_dir: Path, name: str) -> Path | None:
    """The complete checkpoint ``RUN/<name>`` points at, or None (missing, dangling or not a pointer)."""
    path = Path(run_dir) / name
    if path.is_symlink():  # a run directory of an older ego3rt
        target = path.resolve()
        return target if target.is_dir() and is_checkpoint(target) else None
    if not path.is_file():
        return None
    try:
        with open(path, "rb") as handle:
            text = handle.read(_MAX_POINTER_BYTES + 1).decode().strip()
    except (OSError, UnicodeDecodeError):
        return None
    relative = Path(text)
    if len(text) > _MAX_POINTER_BYTES or relative.is_absolute() or ".." in relative.parts or not relative.parts:
        return None
    target = Path(run_dir) / relative
    return target if target.is_dir() and is_checkpoint(target) else None


def write_pointer(run_dir: Path, name: str, target: Path) -> None:
    """Atomically make ``RUN/<name>`` point at the checkpoint folder ``target`` (inside RUN)."""
    run_dir = Path(run_dir)
    temporary = run_dir / f".{name}.tmp-{os.getpid()}"
    try:
        with open(temporary, "w") as handle:
            handle.write(os.path.relpath(target, run_dir) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, run_dir / name)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def holds_a_run(run_dir: Path) -> list[str]:
    """What of a training run ``run_dir`` holds (checkpoints, pointers, and then its log); empty when no
    checkpoint or pointer is there (a run that failed before its first checkpoint may be started again)."""
    run_dir = Path(run_dir)
    found = [name for name in POINTERS if os.path.lexists(run_dir / name)]
    root = run_dir / "checkpoints"
    if root.is_dir() and any(_STEP.fullmatch(p.name) for p in root.iterdir()):
        found.insert(0, "checkpoints/")
    if found and (run_dir / "log.jsonl").exists():
        found.append("log.jsonl")
    return found


def _step(folder: Path) -> int:
    match = _STEP.fullmatch(folder.name)
    return int(match.group(1)) if match else -1


def last_checkpoint(run_dir: Path) -> Path | None:
    """The newest complete checkpoint of a run: ``RUN/last``, unless a complete checkpoint of a later step
    exists (the process died between renaming it into place and moving the pointer); without a
    usable pointer the newest complete checkpoint, with a warning; None when there is none."""
    pointed = read_pointer(run_dir, "last")
    folders = step_folders(run_dir)
    if pointed is not None and (not folders or _step(pointed) >= _step(folders[-1])):
        return pointed
    if not folders:
        return None
    if pointed is None and os.path.lexists(Path(run_dir) / "last"):
        warnings.warn(f"{Path(run_dir) / 'last'}: does not name a complete checkpoint; using the newest one, "
                      f"{folders[-1]}", stacklevel=2)
    return folders[-1]


def run_checkpoint(run_dir: Path, prefer: str = "best") -> Path | None:
    """The checkpoint a run directory stands for: ``prefer`` ("best" or "last"), else the other, else the newest."""
    if prefer not in POINTERS:
        raise ValueError(f"prefer: expected 'best' or 'last', got {prefer!r}")
    if prefer == "best" and (best := read_pointer(run_dir, "best")) is not None:
        return best
    last = last_checkpoint(run_dir)
    if last is not None or prefer == "best":
        return last
    return read_pointer(run_dir, "best")


def resolve_checkpoint(path: str | Path, prefer: str = "best") -> Path:
    """The checkpoint folder named by ``path``: a checkpoint, a file inside one, a pointer file, or a run directory."""
    path = Path(path)
    if not path.exists():
        if path.name in POINTERS and (found := run_checkpoint(path.parent, path.name)) is not None:
            return found.resolve()  # RUN/last removed: the newest complete checkpoint stands in
        raise UserError(f"{path}: checkpoint not found")
    if path.is_file():
        if is_checkpoint(path.parent):
            return path.parent.resolve()
        if path.name in POINTERS and (found := run_checkpoint(path.parent, path.name)) is not None:
            return found.resolve()
        raise UserError(f"{path}: not an ego3rt checkpoint (expected a directory written by `ego3rt train`, with {MARKER})")
    if is_checkpoint(path):
        return path.resolve()
    found = run_checkpoint(path, prefer)
    if found is None:
        raise UserError(f"{path}: not an ego3rt checkpoint or run directory (no {MARKER}, no 'best' or 'last', "
                        f"no complete checkpoints/step_*)")
    return found.resolve()
