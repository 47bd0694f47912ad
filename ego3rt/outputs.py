r"""Where a command will write, checked before it does any work, and operating-system refusals as one line.

    check_output_dir(path, "--out")    a folder that exists or can be created, and can be written in
    check_output_file(path, "--out")   a file name (not a folder) whose folder can be written in
    os_refusal(error, path, "...")     an OSError as UserError "<path>: cannot <what> (<cause>)"
    remove_dead_temporaries(folder, r"...-(?P<pid>\d+)")   the folders there named after processes that are gone

Writability is probed by creating (and removing) an empty temporary file in the nearest folder
that exists, so a read-only or immutable folder, a read-only filesystem, or a path running
through a regular file is refused up front, whoever runs the command (root included).
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from pathlib import Path

from ego3rt.errors import UserError


def _cause(error: OSError) -> str:
    return error.strerror or str(error) or type(error).__name__


def os_refusal(error: OSError, path: str | Path, what: str) -> UserError:
    """``UserError("<path>: cannot <what> (<cause>)")`` for an OSError met while writing ``path``."""
    return UserError(f"{path}: cannot {what} ({_cause(error)})")


def _nearest_existing(path: Path, flag: str) -> Path:
    """The nearest ancestor of ``path`` (itself excluded) that exists; UserError if it is not a folder."""
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise UserError(f"{flag} {path}: {parent} is a file, not a folder")
            return parent
    raise UserError(f"{flag} {path}: no existing folder above it")  # unreachable on POSIX: / exists


def _probe(folder: Path, path: Path, flag: str) -> None:
    try:
        fd, name = tempfile.mkstemp(prefix=".ego3rt-write-test-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as error:
        raise UserError(f"{flag} {path}: cannot write in {folder} ({_cause(error)})") from None


def _non_empty(path: str | Path, flag: str) -> Path:
    if not str(path).strip():
        raise UserError(f"{flag}: expected a path, got an empty one")
    return Path(path)


def check_output_dir(path: str | Path, flag: str) -> Path:
    """``path`` as a folder to write into: it is one (or can be created) and it can be written in.

    Creates nothing. UserError naming ``flag``, the path and the cause otherwise.
    """
    path = _non_empty(path, flag)
    if path.exists():
        if not path.is_dir():
            raise UserError(f"{flag} {path}: exists and is not a folder")
        _probe(path, path, flag)
    else:
        _probe(_nearest_existing(path, flag), path, flag)
    return path


def check_output_file(path: str | Path, flag: str) -> Path:
    """``path`` as a file to (re)write: not a folder, and its folder can be written in. Creates nothing."""
    path = _non_empty(path, flag)
    if path.is_dir():
        raise UserError(f"{flag} {path}: is a folder; expected a file name (e.g. {path / 'results.json'})")
    if path.exists() and not path.is_file():
        raise UserError(f"{flag} {path}: exists and is not a regular file")
    parent = path.absolute().parent
    if parent.exists():
        if not parent.is_dir():
            raise UserError(f"{flag} {path}: {parent} is a file, not a folder")
        _probe(parent, path, flag)
    else:
        _probe(_nearest_existing(parent, flag), path, flag)
    return path


def contains_cwd(path: Path) -> bool:
    """Whether ``path`` is the current folder or one above it (replacing it would pull the floor away)."""
    here, target = Path.cwd().resolve(), path.resolve()
    return here == target or target in here.parents


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_dead_temporaries(folder: Path, pattern: str) -> list[Path]:
    """Remove the folders in ``folder`` whose whole name matches ``pattern`` (a regex with a group
    ``pid``) and whose process no longer runs on this machine: what a killed run left. Returns them."""
    removed = []
    if not folder.is_dir():
        return removed
    regex = re.compile(pattern)
    for path in folder.iterdir():
        match = regex.fullmatch(path.name)
        if match and path.is_dir() and not _alive(int(match["pid"])):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed
