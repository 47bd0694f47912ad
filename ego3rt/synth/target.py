"""Where a synthetic world may be written: ``--out`` checks, the marker that allows ``--overwrite``, stale temporaries.

A world is generated into ``.<name>.partial-<pid>`` beside ``--out`` and renamed into place
(the previous world, with ``--overwrite``, goes to ``.<name>.old-<pid>`` first), so a process
killed mid-way leaves only such folders, which the next run removes once their process is gone.
"""

from __future__ import annotations

import re
from pathlib import Path

from ego3rt.errors import UserError
from ego3rt.outputs import check_output_dir, contains_cwd, remove_dead_temporaries

MARKER = ".ego3rt-synth.json"
# What `ego3rt synth` writes at the top of a root (and the index cache that may sit beside it).
_OURS = {"samples", "maps", "preview.png", ".ego3rt_cache", MARKER}


def is_synth_root(folder: Path) -> bool:
    """Whether ``folder`` was written by ``ego3rt synth``: it has the marker, or (older worlds) holds
    nothing but table folders and what synth writes."""
    if (folder / MARKER).is_file():
        return True
    entries = list(folder.iterdir())
    tables = [e for e in entries if e.is_dir() and (e / "scene.json").is_file()]
    return bool(tables) and all(e.name in _OURS or e in tables for e in entries)


def check_target(out_dir: Path, overwrite: bool) -> None:
    """UserError unless out_dir is absent, an empty folder, or (with overwrite) a folder synth wrote;
    its folder must be writable, and it must not be (or hold) the current folder."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"--out {out_dir}: exists and is not a directory")
    check_output_dir(out_dir, "--out")
    if out_dir.exists():
        if contains_cwd(out_dir):
            raise UserError(f"--out {out_dir}: is the current folder or holds it; the dataset replaces --out "
                            f"as a whole, so choose a folder elsewhere (e.g. --out world)")
        check_output_dir(out_dir.absolute().parent, "--out")  # the new root is renamed into place there
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise UserError(f"--out {out_dir}: directory is not empty (pass --overwrite to replace it)")
        if not is_synth_root(out_dir):
            raise UserError(f"--out {out_dir}: --overwrite replaces only a folder written by `ego3rt synth` "
                            f"(it has no {MARKER} and holds other files); remove it yourself or choose another folder")


def remove_stale_temporaries(out_dir: Path) -> list[Path]:
    """Remove ``.<name>.partial-<pid>`` / ``.old-<pid>`` folders beside ``out_dir`` whose process is gone."""
    pattern = rf"\.{re.escape(out_dir.name)}\.(?:partial|old)-(?P<pid>\d+)"
    return remove_dead_temporaries(out_dir.absolute().parent, pattern)
