"""The dataset index: per-sample records and rasterised map masks, built once and cached.

Layout: ``<cache>/<version>_<split>_<fingerprint[:16]>/`` with ``index.pt`` (records, the
full fingerprint, skipped samples) and ``maps.npy`` ((S, 5, Hs, ceil(Ws / 8)) uint8, bits packed
along the last axis, memory-mapped by every worker). ``<cache>`` is ``data.cache_dir``, else
``$EGO3RT_CACHE``, else ``<dataroot>/.ego3rt_cache``.

The fingerprint covers the size and mtime of every table (and ``splits.json`` and the map
files), the dataroot, version, split, grid and cameras. A changed table or grid gives another
folder, so a stale index is never read; the fingerprint stored inside is checked again on load.
A folder appears only complete (written to a temporary name, then renamed).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import shutil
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

INDEX_FORMAT = 1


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


def _load(path: Path, expected: str) -> Index | None:
    file = path / "index.pt"
    if not file.is_file():
        return None
    try:
        data = torch.load(file, weights_only=True)
    except Exception:  # noqa: BLE001 - an unreadable cache is rebuilt, never trusted
        return None
    if data.get("fingerprint") != expected or data.get("format") != INDEX_FORMAT:
        return None
    maps = np.load(path / "maps.npy", mmap_mode="r") if data["has_maps"] else None
    return Index(data["records"], maps, tuple(data["map_hw"]), path, list(data["skipped"]), built=False)


_POOL_STATE: dict[str, Any] = {}  # what forked map workers inherit: {"maps": {location: NuScenesMap}, "grid": BevGrid}


def _rasterise(job: tuple[str, np.ndarray]) -> np.ndarray:
    location, pose = job
    return np.packbits(map_targets(_POOL_STATE["maps"][location], pose, _POOL_STATE["grid"]), axis=-1)


def _ignore_interrupts() -> None:
    """Ctrl-C reaches the whole process group: the main process stops the pool, workers print nothing."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _rasterise_all(map_apis: dict, jobs: list[tuple[str, np.ndarray]], grid, workers: int):
    """Packed map masks of every (location, global_from_bev) job, in order; in forked processes when many."""
    import multiprocessing

    from tqdm import tqdm

    workers = workers or min(16, os.cpu_count() or 1)
    _POOL_STATE.update(maps=map_apis, grid=grid)
    progress = dict(total=len(jobs), desc="map targets", disable=len(jobs) < 200, leave=False)
    try:
        if workers <= 1 or len(jobs) < 64 or "fork" not in multiprocessing.get_all_start_methods():
            yield from tqdm(map(_rasterise, jobs), **progress)
            return
        with multiprocessing.get_context("fork").Pool(workers, initializer=_ignore_interrupts) as pool:
            yield from tqdm(pool.imap(_rasterise, jobs, chunksize=4), **progress)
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
    tmp = final.with_name(f"{final.name}.tmp-{os.getpid()}")
    try:
        skipped, total = _write(cfg, split, skip_bad, expected, tmp, allow_missing)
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
    index.built = True
    _report_skipped(skipped, total, skip_bad, final)
    return index


def _write(cfg, split: str, skip_bad: bool, expected: str, tmp: Path, allow_missing: bool = False) -> tuple[list[str], int]:
    """Write index.pt (and maps.npy) of ``split`` into the folder ``tmp``; returns (skipped messages, samples)."""
    from tqdm import tqdm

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
    records, skipped, map_apis = [], [], {}
    for token in tqdm(tokens, desc=f"index {split}", disable=len(tokens) < 200, leave=False):
        try:
            record = sample_record(nusc, token, cfg.data.cameras, cfg.grid.det, allow_missing)
            if maps is not None and record["location"] not in map_apis:
                map_apis[record["location"]] = open_map(root, record["location"], record["log_token"])
        except UserError as error:
            if not skip_bad:
                raise
            skipped.append(str(error))
            continue
        records.append(record)
    if maps is not None:
        jobs = [(r["location"], r["global_from_bev"].numpy()) for r in records]
        for i, packed in enumerate(_rasterise_all(map_apis, jobs, grid, cfg.data.index_workers)):
            maps[i] = packed
    if maps is not None:
        maps.flush()
        del maps
    data = {"format": INDEX_FORMAT, "fingerprint": expected, "records": records, "skipped": skipped,
            "has_maps": use_maps, "map_hw": list(map_hw)}
    buffer = io.BytesIO()  # serialised in memory: a full disk is an OSError, not torch's RuntimeError
    torch.save(data, buffer)
    (tmp / "index.pt").write_bytes(buffer.getvalue())
    return skipped, len(tokens)


def load_index(cfg, split: str, skip_bad: bool = False, rebuild: bool = False, allow_missing: bool = False) -> Index:
    """The cached index of (dataset, split, grid, cameras), built first when missing or stale.

    allow_missing: index samples that lack some of ``data.cameras`` with those slots missing
    (evaluation and inference) instead of raising UserError (training).
    """
    if not cfg.data.dataroot:
        raise UserError("data.dataroot: not set (expected the folder holding the nuScenes-format tables)")
    expected = fingerprint(cfg, split, allow_missing)
    path = cache_root(cfg) / f"{cfg.data.version}_{split}_{expected[:16]}"
    index = None if rebuild else _load(path, expected)
    if index is None:
        return build_index(cfg, split, skip_bad, replace=rebuild, allow_missing=allow_missing)
    _report_skipped(index.skipped, len(index.records) + len(index.skipped), skip_bad, path)
    return index
