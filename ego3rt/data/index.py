"""The dataset index: per-sample records and rasterised map masks, built once and cached.

Layout: ``<cache>/<version>_<split>_<fingerprint[:16]>/`` with ``index.pt`` (records, the
full fingerprint, skipped samples) and ``maps.npy`` ((S, 5, Hs, ceil(Ws / 8)) uint8, bits packed
along the last axis, memory-mapped by every worker). ``<cache>`` is ``data.cache_dir``, else
``$EGO3RT_CACHE``, else ``<dataroot>/.ego3rt_cache``.

The fingerprint covers the size and mtime of every table (and ``splits.json`` and the map
files), the dataroot, version, split, grid and cameras. A changed table or grid gives another
folder, so a stale index is never read; the fingerprint stored inside is checked again on load.
A folder appears only complete (written to a temporary name, then renamed). Processes that need
the same missing index (the ranks of ``torchrun``, two runs on one root) take turns on a lock
file beside it (``.<folder>.lock``, ``fcntl.flock``): one builds, the others then read it. With
``data.index_required`` a missing index is an error telling the user to run ``ego3rt index``
(which, on a cluster, runs once before the training job instead of inside it).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import re
import shutil
import socket
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ego3rt.classes import MAP_CLASSES
from ego3rt.data.maps import map_targets
from ego3rt.data.records import sample_record
from ego3rt.data.tables import map_folder, open_map, open_nuscenes, split_scenes, table_files
from ego3rt.errors import UserError
from ego3rt.forking import forked_pool
from ego3rt.interrupts import raise_if_interrupted
from ego3rt.outputs import remove_dead_temporaries

INDEX_FORMAT = 3  # 2: per-box visibility levels; 3: the key frame's lidar file and pose


@dataclass
class Index:
    """records: one dict per sample (see :func:`ego3rt.data.records.sample_record`); maps: packed masks or None."""

    records: list[dict[str, Any]]
    maps: np.ndarray | None
    map_hw: tuple[int, int]
    path: Path
    skipped: list[str]
    built: bool

    def __getstate__(self) -> dict[str, Any]:
        """Pickled (spawn / forkserver workers) without the memory map's data: it is reopened from ``path``."""
        state = dict(self.__dict__)
        state["maps"] = "memmap" if self.maps is not None else None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        if isinstance(state.get("maps"), str):
            state["maps"] = np.load(Path(state["path"]) / "maps.npy", mmap_mode="r")
        self.__dict__.update(state)

    def map_of(self, i: int) -> np.ndarray | None:
        """(5, Hs, Ws) uint8 in {0, 1} of record i, or None without maps."""
        if self.maps is None:
            return None
        return np.unpackbits(self.maps[i], axis=-1, count=self.map_hw[1])


def _stat(path: Path) -> list[Any]:
    st = path.stat()
    return [path.name, st.st_size, st.st_mtime_ns]


def fingerprint(cfg, split: str, allow_missing: bool = False) -> str:
    """sha256 over what the index depends on (see the module docstring) and, when set, ``allow_missing``."""
    root = Path(cfg.data.dataroot).resolve()
    maps_dir = map_folder(root)
    maps = sorted(_stat(p) for p in maps_dir.glob("*.json")) if cfg.data.maps and maps_dir.is_dir() else None
    content = {
        "format": INDEX_FORMAT,
        "dataroot": str(root),
        "version": cfg.data.version,
        "split": split,
        "tables": [_stat(p) for p in table_files(root, cfg.data.version)],
        "maps": maps,
        "grid": dataclasses.asdict(cfg.grid),
        "cameras": list(cfg.data.cameras),
    }
    if allow_missing:  # records with camera slots (sample_record(allow_missing=True)): another folder
        content["allow_missing_cameras"] = True
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def cache_root(cfg) -> Path:
    if cfg.data.cache_dir:
        return Path(cfg.data.cache_dir)
    if os.environ.get("EGO3RT_CACHE"):
        return Path(os.environ["EGO3RT_CACHE"])
    return Path(cfg.data.dataroot) / ".ego3rt_cache"


def _report_skipped(skipped: list[str], total: int, skip_bad: bool, where: Path) -> None:
    if not skipped:
        return
    if not skip_bad:
        raise UserError(skipped[0])
    warnings.warn(f"skip_bad: skipped {len(skipped)} of {total} samples with bad input (first: {skipped[0]}); index {where}", stacklevel=3)


_LOADED: dict[tuple[str, str], tuple[Any, Index]] = {}  # (folder, fingerprint) -> (index.pt's stat, index)


def _load(path: Path, expected: str) -> Index | None:
    """The index in ``path`` if it is complete and of ``expected``; read once per process (then shared,
    read-only: the training and validation datasets of every evaluation reuse it)."""
    file = path / "index.pt"
    try:
        st = file.stat()
    except OSError:
        return None
    stamp = (st.st_size, st.st_mtime_ns, st.st_ino)
    key = (str(path), expected)
    if key in _LOADED and _LOADED[key][0] == stamp:
        return _LOADED[key][1]
    try:
        data = torch.load(file, weights_only=True)
    except Exception:  # noqa: BLE001 - an unreadable cache is rebuilt, never trusted
        return None
    if data.get("fingerprint") != expected or data.get("format") != INDEX_FORMAT:
        return None
    maps = np.load(path / "maps.npy", mmap_mode="r") if data["has_maps"] else None
    index = Index(data["records"], maps, tuple(data["map_hw"]), path, list(data["skipped"]), built=False)
    _LOADED.pop(key, None)
    _LOADED[key] = (stamp, index)
    while len(_LOADED) > 4:  # the latest few only (training and validation): a session over many roots does not grow
        _LOADED.pop(next(iter(_LOADED)))
    return index


_POOL_STATE: dict[str, Any] = {}  # what forked index workers inherit (see _index_samples)


def _plain(value: Any) -> Any:
    """Tensors as NumPy arrays, recursively (a worker's record travels back as plain pickles, no shared memory)."""
    if isinstance(value, torch.Tensor):
        return ("tensor", value.numpy())
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def _tensors(value: Any) -> Any:
    if isinstance(value, tuple) and len(value) == 2 and value[0] == "tensor":
        return torch.from_numpy(value[1])
    if isinstance(value, dict):
        return {k: _tensors(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_tensors(v) for v in value]
    return value


def _index_one(token: str) -> tuple[str, Any, np.ndarray | None]:
    """("ok", record, packed map masks or None) or ("bad", message, None) of one sample."""
    state = _POOL_STATE
    try:
        record = sample_record(state["nusc"], token, state["cameras"], state["det_grid"], state["allow_missing"])
        packed = None
        if state["maps"] is not None:
            nusc_map = state["maps"][record["location"]]
            if isinstance(nusc_map, UserError):
                raise nusc_map
            packed = np.packbits(map_targets(nusc_map, record["global_from_bev"].numpy(), state["seg_grid"]), axis=-1)
        return "ok", _plain(record) if state["forked"] else record, packed
    except UserError as error:
        return "bad", str(error), None


def _index_samples(tokens: list[str], workers: int, desc: str, **state: Any):
    """(status, record or message, packed maps) of every token, in order; in forked processes when many.

    The workers inherit the devkit's tables and the maps (copy on write; ``gc.freeze`` keeps the
    children's garbage collector from touching, hence copying, the parent's objects) and send
    back plain records. ``workers``: ``data.index_workers`` (0: one per CPU, at most 16).
    """
    import gc
    import multiprocessing

    from tqdm import tqdm

    workers = workers or min(16, os.cpu_count() or 1)
    forked = workers > 1 and len(tokens) >= 64 and "fork" in multiprocessing.get_all_start_methods()
    _POOL_STATE.update(state, forked=forked)
    progress = dict(total=len(tokens), desc=desc, disable=len(tokens) < 200, leave=False)
    try:
        if not forked:
            yield from tqdm(map(_index_one, tokens), **progress)
            return
        gc.collect()
        gc.freeze()
        try:
            with forked_pool(workers) as pool:
                for status, value, packed in tqdm(pool.imap(_index_one, tokens, chunksize=8), **progress):
                    yield status, _tensors(value) if status == "ok" else value, packed
        finally:
            gc.unfreeze()
    finally:
        _POOL_STATE.clear()


def build_index(cfg, split: str, skip_bad: bool = False, replace: bool = False, allow_missing: bool = False) -> Index:
    """Read every sample of ``split`` with the devkit, rasterise the maps, and write the cache folder.

    replace: overwrite a valid index of the same fingerprint (``--rebuild``); otherwise one that
    another process finished first is kept. allow_missing: samples lacking some of
    ``data.cameras`` are indexed with those camera slots missing (see :func:`sample_record`).
    """
    root = cfg.data.dataroot
    if not root:
        raise UserError("data.dataroot: not set (expected the folder holding the nuScenes-format tables)")
    expected = fingerprint(cfg, split, allow_missing)
    final = cache_root(cfg) / f"{cfg.data.version}_{split}_{expected[:16]}"
    # <index>.tmp-<host>-<pid>: a cache shared by several machines must not lose another host's build
    host = socket.gethostname()
    tmp = final.with_name(f"{final.name}.tmp-{host}-{os.getpid()}")
    remove_dead_temporaries(final.parent, rf"{re.escape(final.name)}\.tmp-{re.escape(host)}-(?P<pid>\d+)")
    try:
        skipped, total = _write(cfg, split, skip_bad, expected, tmp, allow_missing)
        raise_if_interrupted()
        try:
            os.rename(tmp, final)
        except OSError:  # another process finished the same index first, or a stale folder is in the way
            if replace or _load(final, expected) is None:
                shutil.rmtree(final, ignore_errors=True)
                os.rename(tmp, final)
    except OSError as error:  # a full disk or a read-only cache folder, while writing it
        raise UserError(f"{final}: cannot write the index cache ({error.strerror or error}); "
                        f"set data.cache_dir or $EGO3RT_CACHE") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    index = _load(final, expected)
    if index is None:
        raise UserError(f"{final}: the index just written cannot be read back")
    index = dataclasses.replace(index, built=True)
    _report_skipped(skipped, total, skip_bad, final)
    return index


def _write(cfg, split: str, skip_bad: bool, expected: str, tmp: Path, allow_missing: bool = False) -> tuple[list[str], int]:
    """Write index.pt (and maps.npy) of ``split`` into the folder ``tmp``; returns (skipped messages, samples)."""
    root = cfg.data.dataroot
    nusc = open_nuscenes(root, cfg.data.version)
    names = set(split_scenes(nusc, split))
    known = {s["name"] for s in nusc.scene}
    missing = sorted(names - known)
    if missing:
        raise UserError(f"split '{split}': scenes {', '.join(missing[:5])} are not in {Path(root) / cfg.data.version}/scene.json")
    tokens = [s["token"] for s in nusc.sample if nusc.get("scene", s["scene_token"])["name"] in names]
    if not tokens:
        raise UserError(f"split '{split}': has no samples in {Path(root) / cfg.data.version}")
    use_maps = cfg.data.maps and map_folder(root).is_dir()
    if cfg.data.maps and not use_maps:
        warnings.warn(f"{map_folder(root)}: no map expansion, so the batches carry no map targets", stacklevel=2)
    grid = cfg.grid.seg
    map_hw = grid.shape
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
    except OSError as error:
        raise UserError(f"{tmp.parent}: cannot create the index cache ({error.strerror}); set data.cache_dir or $EGO3RT_CACHE") from None
    maps = None
    if use_maps:
        shape = (len(tokens), len(MAP_CLASSES), map_hw[0], (map_hw[1] + 7) // 8)
        maps = np.lib.format.open_memmap(tmp / "maps.npy", mode="w+", dtype=np.uint8, shape=shape)
    map_apis: dict[str, Any] | None = None
    if use_maps:  # every location of the split's logs, opened before the workers fork (a failure: those samples)
        map_apis = {}
        for token in tokens:
            log = nusc.get("log", nusc.get("scene", nusc.get("sample", token)["scene_token"])["log_token"])
            if log["location"] not in map_apis:
                try:
                    map_apis[log["location"]] = open_map(root, log["location"], log["token"])
                except UserError as error:
                    map_apis[log["location"]] = error
    records, skipped = [], []
    samples = _index_samples(tokens, cfg.data.index_workers, f"index {split}", nusc=nusc, maps=map_apis,
                             cameras=cfg.data.cameras, det_grid=cfg.grid.det, seg_grid=grid, allow_missing=allow_missing)
    for status, value, packed in samples:
        if status == "bad":
            if not skip_bad:
                samples.close()  # stops the workers
                raise UserError(value)
            skipped.append(value)
            continue
        if maps is not None:
            maps[len(records)] = packed
        records.append(value)
    if maps is not None:
        maps.flush()
        del maps
    data = {"format": INDEX_FORMAT, "fingerprint": expected, "records": records, "skipped": skipped,
            "has_maps": use_maps, "map_hw": list(map_hw)}
    buffer = io.BytesIO()  # serialised in memory: a full disk is an OSError, not torch's RuntimeError
    torch.save(data, buffer)
    (tmp / "index.pt").write_bytes(buffer.getvalue())
    return skipped, len(tokens)


@contextlib.contextmanager
def _locked(path: Path):
    """Hold an exclusive lock on ``.<path.name>.lock`` beside ``path`` (no lock where the file system has none).

    The file is removed before the lock is released: a waiting process then holds the lock of a
    removed file and finds the index built; a newcomer may build beside it, which the index's
    rename tolerates. So nothing is left in the cache but complete indices.
    """
    lock = path.with_name(f".{path.name}.lock")
    handle = None
    try:
        import fcntl

        lock.parent.mkdir(parents=True, exist_ok=True)
        handle = open(lock, "a+")
        fcntl.flock(handle, fcntl.LOCK_EX)
    except (OSError, ImportError):  # read-only cache (the build then says so), no flock: build unlocked
        if handle is not None:
            handle.close()
        handle = None
    try:
        yield
    finally:
        if handle is not None:
            lock.unlink(missing_ok=True)
            handle.close()  # releases the lock


def index_path(cfg, split: str, allow_missing: bool = False) -> Path:
    """The cache folder of (dataset, split, grid, cameras)."""
    return cache_root(cfg) / f"{cfg.data.version}_{split}_{fingerprint(cfg, split, allow_missing)[:16]}"


def find_index(cfg, split: str, allow_missing: bool = False) -> Index | None:
    """The valid cached index, or None. With ``allow_missing``, an index built without it serves too
    (every sample then had every camera)."""
    if allow_missing:
        strict = find_index(cfg, split)
        if strict is not None:
            return strict
    return _load(index_path(cfg, split, allow_missing), fingerprint(cfg, split, allow_missing))


def missing_index_error(cfg, split: str) -> UserError:
    return UserError(f"data.index_required: no index of split '{split}' of {cfg.data.dataroot} ({cfg.data.version}) "
                     f"in {cache_root(cfg)}; build it first: ego3rt index --data {cfg.data.dataroot} --split {split} "
                     f"with this run's --config and --set options")


def load_index(cfg, split: str, skip_bad: bool = False, rebuild: bool = False, allow_missing: bool = False) -> Index:
    """The cached index of (dataset, split, grid, cameras), built first when missing or stale.

    allow_missing: index samples that lack some of ``data.cameras`` with those slots missing
    (evaluation and inference) instead of raising UserError (training). Concurrent callers
    build a missing index once (see the module docstring); ``data.index_required``: never here.
    """
    if not cfg.data.dataroot:
        raise UserError("data.dataroot: not set (expected the folder holding the nuScenes-format tables)")
    index = None if rebuild else find_index(cfg, split, allow_missing)
    if index is None:
        if cfg.data.index_required and not rebuild:
            raise missing_index_error(cfg, split)
        with _locked(index_path(cfg, split, allow_missing)):
            index = None if rebuild else find_index(cfg, split, allow_missing)  # another process built it meanwhile
            if index is None:
                return build_index(cfg, split, skip_bad, replace=rebuild, allow_missing=allow_missing)
    _report_skipped(index.skipped, len(index.records) + len(index.skipped), skip_bad, index.path)
    return index
