"""Safe, resumable checkpoints.

A run directory holds immutable step checkpoints and two pointer files (:mod:`ego3rt.train.pointers`)::

    RUN/checkpoints/step_00000120/model.safetensors   weights (no pickled code)
                                  state.pt            optimiser, scheduler, RNG, sampler, step
                                                      (plain tensors and numbers: torch.load(weights_only=True))
                                  config.yaml         the resolved run configuration
                                  ego3rt.json         marker: format, version, step, epoch, metrics,
                                                      sha256 and size of both tensor files
    RUN/last    "checkpoints/step_00000120"           small text files, replaced atomically
    RUN/best    "checkpoints/step_00000100"

A checkpoint is serialised in memory, written into a temporary directory (fsync'd) and renamed
into place, then the pointer is replaced with ``os.replace``: a crash mid-save leaves ``last``
naming the previous complete checkpoint, and a failed save (disk full, read-only folder) removes
its temporary directory and says so in one line. Loading refuses anything without the marker,
tensor files whose checksum differs from the marker's, and non-finite weights.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import warnings
from pathlib import Path
from typing import Any

import torch
import yaml
from safetensors import SafetensorError
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from ego3rt.config.loader import from_dict, to_dict
from ego3rt.errors import UserError
from ego3rt.interrupts import raise_if_interrupted
from ego3rt.train.pointers import MARKER, last_checkpoint, read_pointer, resolve_checkpoint, step_folders, write_pointer
from ego3rt.train.rng import capture_rng, restore_rng

__all__ = ["capture_rng", "check_config_matches", "config_differences", "load_checkpoint", "load_for_resume",
           "record_evaluation", "resolve_checkpoint", "restore_rng", "save_checkpoint"]

FORMAT = "ego3rt-checkpoint"
VERSION = 2  # 2: checksums of the tensor files in the marker; version 1 (without them) is still read
READABLE_VERSIONS = (1, 2)
WEIGHTS, STATE, CONFIG = "model.safetensors", "state.pt", "config.yaml"
# Keys that may change between a run and its resumption without changing what is learned.
RESUME_MAY_DIFFER = ("data.dataroot", "train.workers", "train.log_every", "train.progress", "train.device",
                     "train.checkpoint_every", "train.keep_checkpoints", "train.eval_every",
                     "model.image_encoder.checkpoint", "model.decoder.checkpoint",  # recomputation, same maths
                     "data.cache_dir", "data.index_workers", "data.index_required", "train.dist_timeout",
                     # the weights come from the checkpoint on resume: the start file is not read again
                     "model.backbone.pretrained", "model.backbone.prefix", "model.backbone.allow_partial")


def _fsync_write(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file (mode 0666 less the umask) and flush it to the disk."""
    with open(path, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())


def _digest(data: bytes) -> dict[str, Any]:
    return {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def _cause(error: OSError) -> str:
    return error.strerror or str(error) or type(error).__name__


def save_checkpoint(run_dir: Path, model_state: dict[str, torch.Tensor], train_state: dict[str, Any], cfg: Any,
                    *, step: int, epoch: int, metrics: dict[str, float] | None = None, best: bool = False,
                    keep: int = 2, evaluation: str = "none") -> Path:
    """Write ``RUN/checkpoints/step_<step>`` atomically, point ``last`` (and ``best``) at it, prune old ones.

    ``model_state``: the (unwrapped) model's state_dict. ``train_state``: everything else needed to
    resume, made of tensors, numbers, strings, lists, tuples and dicts only. ``evaluation``: "none",
    or "pending" when an evaluation of this checkpoint follows (see :func:`record_evaluation`).
    Returns the checkpoint. UserError naming the folder and the cause when the disk refuses
    (nothing of the failed checkpoint is left).
    """
    run_dir = Path(run_dir)
    root = run_dir / "checkpoints"
    final = root / f"step_{step:08d}"
    # Clones break storage sharing (tied weights), which safetensors refuses.
    tensors = {k: v.detach().to("cpu", copy=True).contiguous() for k, v in model_state.items()}
    weights = save_safetensors(tensors, metadata={"format": FORMAT, "step": str(step)})
    buffer = io.BytesIO()
    torch.save(train_state, buffer)
    state = buffer.getvalue()
    marker = {"format": FORMAT, "version": VERSION, "step": step, "epoch": epoch, "metrics": metrics or {},
              "evaluation": evaluation, "files": {WEIGHTS: _digest(weights), STATE: _digest(state)}}
    temporary = root / f".tmp-{final.name}-{os.getpid()}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        for stale in root.glob(".tmp-*"):  # left by a crash mid-save
            shutil.rmtree(stale, ignore_errors=True)
        temporary.mkdir()
        _fsync_write(temporary / WEIGHTS, weights)
        _fsync_write(temporary / STATE, state)
        _fsync_write(temporary / CONFIG, yaml.safe_dump(to_dict(cfg), sort_keys=False).encode())
        _fsync_write(temporary / MARKER, json.dumps(marker, indent=1).encode())  # written last: marks completeness
        raise_if_interrupted()
        if final.exists():  # the same step saved again: swap it
            trash = root / f".tmp-old-{final.name}-{os.getpid()}"
            os.rename(final, trash)
            os.rename(temporary, final)
            shutil.rmtree(trash)
        else:
            os.rename(temporary, final)
        write_pointer(run_dir, "last", final)
        if best:
            write_pointer(run_dir, "best", final)
    except OSError as error:
        shutil.rmtree(temporary, ignore_errors=True)
        raise UserError(f"{final}: cannot save the checkpoint ({_cause(error)}); the previous checkpoints are kept") from None
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    _prune(run_dir, keep)
    return final


def record_evaluation(run_dir: Path, folder: Path, metrics: dict[str, float] | None, best: bool, best_score: float) -> None:
    """Write the evaluation of checkpoint ``folder`` into its marker (atomically); point ``best`` at it if it is."""
    marker = _read_marker(folder)
    marker.update(metrics=metrics or {}, evaluation="done", best_score=best_score)
    temporary = folder / f".{MARKER}.tmp-{os.getpid()}"
    try:
        _fsync_write(temporary, json.dumps(marker, indent=1).encode())
        os.replace(temporary, folder / MARKER)
        if best:
            write_pointer(Path(run_dir), "best", folder)
    except OSError as error:
        temporary.unlink(missing_ok=True)
        raise UserError(f"{folder / MARKER}: cannot record the evaluation ({_cause(error)})") from None


def _prune(run_dir: Path, keep: int) -> None:
    protected = {p.resolve() for name in ("last", "best") if (p := read_pointer(run_dir, name)) is not None}
    for old in step_folders(run_dir)[:-keep]:
        if old.resolve() not in protected:
            shutil.rmtree(old, ignore_errors=True)


def _read_marker(folder: Path) -> dict[str, Any]:
    try:
        marker = json.loads((folder / MARKER).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise UserError(f"{folder / MARKER}: unreadable checkpoint marker ({error})") from None
    if not isinstance(marker, dict) or marker.get("format") != FORMAT:
        raise UserError(f"{folder}: not an ego3rt checkpoint ({MARKER} has no format '{FORMAT}')")
    if marker.get("version") not in READABLE_VERSIONS:
        raise UserError(f"{folder}: checkpoint format version {marker.get('version')}, this ego3rt reads versions "
                        f"{', '.join(map(str, READABLE_VERSIONS))}")
    if not isinstance(marker.get("step"), int) or not isinstance(marker.get("epoch"), int):
        raise UserError(f"{folder / MARKER}: expected integer 'step' and 'epoch'")
    if marker["version"] >= 2 and not isinstance(marker.get("files"), dict):
        raise UserError(f"{folder / MARKER}: has no checksums of the tensor files ('files')")
    return marker


def _read_verified(folder: Path, name: str, marker: dict[str, Any]) -> bytes:
    """The bytes of ``folder/name``, checked against the marker's sha256 and size (version 2)."""
    path = folder / name
    try:
        data = path.read_bytes()
    except OSError as error:
        raise UserError(f"{path}: cannot read ({_cause(error)})") from None
    if marker["version"] >= 2:
        expected = marker["files"].get(name)
        if not isinstance(expected, dict) or _digest(data) != {"sha256": expected.get("sha256"), "bytes": expected.get("bytes")}:
            raise UserError(f"{path}: corrupted (its sha256 or size differs from the one {MARKER} recorded at saving)")
    return data


def _check_finite(weights: dict[str, torch.Tensor], path: Path) -> None:
    for key, tensor in weights.items():
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise UserError(f"{path}: weight {key} holds NaN or infinite values; refusing to use these weights")


def load_checkpoint(path: str | Path, *, with_train_state: bool = True, prefer: str = "best") -> tuple[Any, dict[str, Any]]:
    """``(cfg, state)`` of a checkpoint (see :func:`ego3rt.train.pointers.resolve_checkpoint` for ``path``).

    ``cfg`` is the run :class:`~ego3rt.config.schema.Config` it was trained with. ``state`` has
    ``model`` (state_dict on the CPU), ``step``, ``epoch``, ``metrics``, ``evaluation`` ("none",
    "pending" or "done"), ``best_score`` (when evaluated), ``path`` and, with ``with_train_state``,
    ``train`` (optimiser/scheduler/RNG/sampler state). Nothing pickled is executed; corrupted
    files and non-finite weights are refused.
    """
    from ego3rt.config.schema import Config

    folder = resolve_checkpoint(path, prefer)
    marker = _read_marker(folder)
    try:
        stored = yaml.safe_load((folder / CONFIG).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise UserError(f"{folder / CONFIG}: unreadable stored config ({str(error).splitlines()[0]})") from None
    if not isinstance(stored, (dict, type(None))):
        raise UserError(f"{folder / CONFIG}: expected a mapping of config sections")
    try:
        cfg = from_dict(Config, stored or {})
    except UserError as error:
        raise UserError(f"{folder / CONFIG}: stored config does not fit this ego3rt: {error}") from None
    data = _read_verified(folder, WEIGHTS, marker)
    try:
        weights = load_safetensors(data)
    except (SafetensorError, ValueError, RuntimeError) as error:
        raise UserError(f"{folder / WEIGHTS}: unreadable weights ({str(error).splitlines()[0] if str(error) else type(error).__name__})") from None
    _check_finite(weights, folder / WEIGHTS)
    state: dict[str, Any] = {"model": weights, "step": marker["step"], "epoch": marker["epoch"],
                             "metrics": marker.get("metrics") or {}, "evaluation": marker.get("evaluation", "none"),
                             "best_score": marker.get("best_score"), "path": folder}
    if with_train_state:
        data = _read_verified(folder, STATE, marker)
        try:
            state["train"] = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
        except Exception:  # noqa: BLE001 - the unpickler raises several types; its message suggests weights_only=False
            raise UserError(f"{folder / STATE}: unreadable training state (not made of plain tensors and numbers; "
                            f"nothing in it was run)") from None
    return cfg, state


def load_for_resume(run_dir: Path) -> tuple[Any, dict[str, Any]]:
    """``(cfg, state)`` of the checkpoint to resume ``run_dir`` from: ``last``, else the newest one that loads.

    A dangling or removed ``last`` and checkpoints that fail to load (corrupted) are passed over
    with a warning; UserError when no checkpoint loads.
    """
    run_dir = Path(run_dir)
    first = last_checkpoint(run_dir)
    candidates = ([first] if first is not None else []) + [p for p in reversed(step_folders(run_dir)) if p != first]
    if not candidates:
        raise UserError(f"{run_dir}: nothing to resume (no complete checkpoint in {run_dir / 'checkpoints'})")
    failures = []
    for folder in candidates:
        try:
            loaded = load_checkpoint(folder)
        except UserError as error:
            failures.append(str(error))
            continue
        if failures:
            warnings.warn(f"resuming from {folder}: {len(failures)} newer checkpoint(s) do not load (first: {failures[0]})",
                          stacklevel=2)
        return loaded
    raise UserError(f"{run_dir}: nothing to resume, no checkpoint loads ({failures[0]})")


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
