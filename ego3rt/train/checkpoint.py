"""Safe, resumable checkpoints.

A run directory holds immutable step checkpoints and two pointers::

    RUN/checkpoints/step_00000120/model.safetensors   weights (no pickled code)
                                  state.pt            optimiser, scheduler, RNG, sampler, step
                                                      (plain tensors and numbers: torch.load(weights_only=True))
                                  config.yaml         the resolved run configuration
                                  ego3rt.json         marker: format, version, step, epoch, metrics
    RUN/last -> checkpoints/step_00000120             symlinks, replaced atomically
    RUN/best -> checkpoints/step_00000100

A checkpoint is written into a temporary directory and renamed into place, then the
pointer is replaced with ``os.replace``: a crash mid-save leaves ``last`` pointing at the
previous complete checkpoint. Anything without the marker is refused.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch
import yaml
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ego3rt.config.loader import from_dict, to_dict
from ego3rt.errors import UserError

FORMAT = "ego3rt-checkpoint"
VERSION = 1
MARKER, WEIGHTS, STATE, CONFIG = "ego3rt.json", "model.safetensors", "state.pt", "config.yaml"
# Keys that may change between a run and its resumption without changing what is learned.
RESUME_MAY_DIFFER = ("data.dataroot", "train.workers", "train.log_every", "train.progress", "train.device",
                     "train.checkpoint_every", "train.keep_checkpoints", "train.eval_every",
                     "model.image_encoder.checkpoint", "model.decoder.checkpoint")  # recomputation, same maths


def _fsync_write(path: Path, data: bytes) -> None:
    with open(path, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())


def _point(run_dir: Path, name: str, target: Path) -> None:
    """Atomically make ``run_dir/name`` a relative symlink to ``target``."""
    temporary = run_dir / f".{name}.tmp-{os.getpid()}"
    temporary.unlink(missing_ok=True)
    os.symlink(os.path.relpath(target, run_dir), temporary)
    os.replace(temporary, run_dir / name)


def save_checkpoint(run_dir: Path, model_state: dict[str, torch.Tensor], train_state: dict[str, Any], cfg: Any,
                    *, step: int, epoch: int, metrics: dict[str, float] | None = None, best: bool = False,
                    keep: int = 2) -> Path:
    """Write ``RUN/checkpoints/step_<step>`` atomically, point ``last`` (and ``best``) at it, prune old ones.

    ``model_state``: the (unwrapped) model's state_dict. ``train_state``: everything else needed to
    resume, made of tensors, numbers, strings, lists, tuples and dicts only. Returns the checkpoint.
    """
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    for stale in root.glob(".tmp-*"):  # left by a crash mid-save
        shutil.rmtree(stale, ignore_errors=True)
    final = root / f"step_{step:08d}"
    temporary = root / f".tmp-{final.name}-{os.getpid()}"
    temporary.mkdir()
    # Clones break storage sharing (tied weights), which safetensors refuses.
    tensors = {k: v.detach().to("cpu", copy=True).contiguous() for k, v in model_state.items()}
    save_file(tensors, str(temporary / WEIGHTS), metadata={"format": FORMAT, "step": str(step)})
    torch.save(train_state, temporary / STATE)
    _fsync_write(temporary / CONFIG, yaml.safe_dump(to_dict(cfg), sort_keys=False).encode())
    marker = {"format": FORMAT, "version": VERSION, "step": step, "epoch": epoch, "metrics": metrics or {}}
    _fsync_write(temporary / MARKER, json.dumps(marker, indent=1).encode())  # written last: marks completeness
    if final.exists():  # the same step saved again (e.g. to mark it best): swap it
        trash = root / f".tmp-old-{final.name}-{os.getpid()}"
        os.rename(final, trash)
        os.rename(temporary, final)
        shutil.rmtree(trash)
    else:
        os.rename(temporary, final)
    run_dir = Path(run_dir)
    _point(run_dir, "last", final)
    if best:
        _point(run_dir, "best", final)
    _prune(run_dir, keep)
    return final


def _prune(run_dir: Path, keep: int) -> None:
    steps = sorted((run_dir / "checkpoints").glob("step_*"))
    protected = {(run_dir / name).resolve() for name in ("last", "best") if (run_dir / name).exists()}
    for old in steps[:-keep]:
        if old.resolve() not in protected:
            shutil.rmtree(old, ignore_errors=True)


def resolve_checkpoint(path: str | Path, prefer: str = "best") -> Path:
    """The checkpoint directory named by ``path``: a checkpoint, a file inside one, or a run directory.

    For a run directory, ``prefer`` ("best" or "last") is used when it exists, else the other one.
    """
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: checkpoint not found")
    if path.is_file():
        if (path.parent / MARKER).is_file():
            return path.parent.resolve()
        raise UserError(f"{path}: not an ego3rt checkpoint (expected a directory written by `ego3rt train`, with {MARKER})")
    if (path / MARKER).is_file():
        return path.resolve()
    order = (prefer, "last" if prefer == "best" else "best")
    for name in order:
        if (path / name / MARKER).is_file():
            return (path / name).resolve()
    raise UserError(f"{path}: not an ego3rt checkpoint or run directory (no {MARKER}, no 'best' or 'last')")


def _read_marker(folder: Path) -> dict[str, Any]:
    try:
        marker = json.loads((folder / MARKER).read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise UserError(f"{folder / MARKER}: unreadable checkpoint marker ({error})") from None
    if not isinstance(marker, dict) or marker.get("format") != FORMAT:
        raise UserError(f"{folder}: not an ego3rt checkpoint ({MARKER} has no format '{FORMAT}')")
    if marker.get("version") != VERSION:
        raise UserError(f"{folder}: checkpoint format version {marker.get('version')}, this ego3rt reads version {VERSION}")
    return marker


def load_checkpoint(path: str | Path, *, with_train_state: bool = True, prefer: str = "best") -> tuple[Any, dict[str, Any]]:
    """``(cfg, state)`` of a checkpoint (see :func:`resolve_checkpoint` for ``path``).

    ``cfg`` is the run :class:`~ego3rt.config.schema.Config` it was trained with. ``state`` has
    ``model`` (state_dict on the CPU), ``step``, ``epoch``, ``metrics``, ``path`` and, with
    ``with_train_state``, ``train`` (optimiser/scheduler/RNG/sampler state). Nothing pickled is executed.
    """
    from ego3rt.config.schema import Config

    folder = resolve_checkpoint(path, prefer)
    marker = _read_marker(folder)
    try:
        stored = yaml.safe_load((folder / CONFIG).read_text())
    except (OSError, yaml.YAMLError) as error:
        raise UserError(f"{folder / CONFIG}: unreadable stored config ({error})") from None
    try:
        cfg = from_dict(Config, stored or {})
    except UserError as error:
        raise UserError(f"{folder / CONFIG}: stored config does not fit this ego3rt: {error}") from None
    try:
        weights = load_file(str(folder / WEIGHTS), device="cpu")
    except (OSError, SafetensorError) as error:
        raise UserError(f"{folder / WEIGHTS}: unreadable weights ({error})") from None
    state: dict[str, Any] = {"model": weights, "step": marker["step"], "epoch": marker["epoch"],
                             "metrics": marker.get("metrics", {}), "path": folder}
    if with_train_state:
        try:
            state["train"] = torch.load(folder / STATE, map_location="cpu", weights_only=True)
        except Exception as error:  # noqa: BLE001 - the unpickler raises several types
            raise UserError(f"{folder / STATE}: unreadable training state ({str(error).splitlines()[0]})") from None
    return cfg, state


def _flatten(data: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(data, dict):
        out: dict[str, Any] = {}
        for key, value in data.items():
            out.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: data}


def config_differences(cfg: Any, stored: Any, may_differ: tuple[str, ...] = RESUME_MAY_DIFFER) -> list[str]:
    """Dotted keys whose values differ between two configs, ignoring ``may_differ``."""
    a, b = _flatten(to_dict(cfg)), _flatten(to_dict(stored))
    return sorted(k for k in set(a) | set(b) if k not in may_differ and a.get(k) != b.get(k))


def check_config_matches(cfg: Any, stored: Any, where: Path) -> None:
    """Raise a UserError naming the keys (with both values) where ``cfg`` differs from the checkpoint's."""
    keys = config_differences(cfg, stored)
    if keys:
        a, b = _flatten(to_dict(cfg)), _flatten(to_dict(stored))
        shown = "; ".join(f"{k}: {a.get(k)!r} here, {b.get(k)!r} in the checkpoint" for k in keys[:6])
        more = f" (and {len(keys) - 6} more)" if len(keys) > 6 else ""
        raise UserError(f"{where}: config does not match the checkpoint: {shown}{more}; "
                        f"resume with the same config or start a new run directory")


def capture_rng() -> dict[str, Any]:
    """This process's random state (torch CPU and CUDA, numpy, Python) as weights_only-loadable values."""
    import random

    import numpy as np

    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "gauss": float(gauss)},
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    import random

    import numpy as np

    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
