"""Filesystem conditions for tests: a folder nobody can write in (root included), a file-size limit as a full disk."""

from __future__ import annotations

import contextlib
import os
import resource
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest


@contextlib.contextmanager
def unwritable(folder: Path) -> Iterator[Path]:
    """``folder`` read-only for the duration: chattr +i as root (who ignores modes), chmod 0555 otherwise."""
    if os.geteuid() == 0:
        if not shutil.which("chattr") or subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode:
            pytest.skip("running as root without chattr +i: cannot make a folder unwritable")
        try:
            yield folder
        finally:
            subprocess.run(["chattr", "-i", str(folder)], check=True)
    else:
        mode = folder.stat().st_mode
        folder.chmod(0o555)
        try:
            yield folder
        finally:
            folder.chmod(mode)


def file_size_limit(limit_bytes: int):
    """A ``preexec_fn`` capping every file the child writes (writes beyond fail with EFBIG, as on a full disk).

    Python ignores SIGXFSZ, so the write returns an error instead of killing the process.
    """

    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return apply
