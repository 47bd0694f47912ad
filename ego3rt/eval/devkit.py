"""Opening a nuScenes data root and resolving a split, with one-line errors instead of devkit asserts."""

from __future__ import annotations

import functools
import json
from pathlib import Path

from ego3rt.errors import UserError

TABLES = (
    "category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor",
    "ego_pose", "log", "scene", "sample", "sample_data", "sample_annotation", "map",
)
# Built-in split names of the devkit and the version suffix each requires.
_SPLIT_SUFFIX = {
    "train": "trainval", "val": "trainval", "train_detect": "trainval", "train_track": "trainval",
    "mini_train": "mini", "mini_val": "mini", "test": "test",
}


def open_nuscenes(dataroot: str | Path, version: str):
    """``NuScenes(version, dataroot)`` quietly; UserError naming the folder or table that is missing.

    The last database opened is kept (loading the real trainval tables takes half a minute), so
    checking the split, writing the results and scoring them load it once; a changed table file
    is re-read.
    """
    tables = Path(dataroot) / version
    if not tables.is_dir():
        raise UserError(f"--data {dataroot}: no folder {version}/ with the nuScenes tables (wrong --data or version?)")
    missing = [name for name in TABLES if not (tables / f"{name}.json").is_file()]
    if missing:
        raise UserError(f"{tables}: missing table {missing[0]}.json ({len(missing)} of {len(TABLES)} missing)")
    stamp = tuple((tables / f"{name}.json").stat().st_mtime_ns for name in TABLES)
    return _open_cached(str(Path(dataroot).resolve()), version, stamp)


def release() -> None:
    """Let the kept database go (training: between evaluations no process holds it)."""
    import gc

    _open_cached.cache_clear()
    gc.collect()


@functools.lru_cache(maxsize=1)
def _open_cached(dataroot: str, version: str, stamp: tuple[int, ...]):
    from ego3rt.data.tables import open_nuscenes as open_checked  # one-line errors naming the bad table

    return open_checked(dataroot, version)


def guess_version(dataroot: str | Path) -> str:
    """The only table folder under ``dataroot`` (one holding sample.json); UserError if none or several."""
    root = Path(dataroot)
    if not root.is_dir():
        raise UserError(f"--data {dataroot}: not a directory")
    found = sorted(p.name for p in root.iterdir() if (p / "sample.json").is_file())
    if len(found) != 1:
        what = "no table folder" if not found else f"several table folders ({', '.join(found)})"
        raise UserError(f"--data {dataroot}: {what}; pass --version")
    return found[0]


def version_for(dataroot: str | Path, trained: str, asked: str | None = None) -> str:
    """The table folder to read under ``dataroot``: ``asked`` when given, else the run's own version
    ``trained`` when ``dataroot`` has that folder, else the only one there (:func:`guess_version`)."""
    if asked:
        return asked
    return trained if (Path(dataroot) / trained).is_dir() else guess_version(dataroot)


def available_splits(nusc) -> list[str]:
    """Split names usable with this data root: built-in ones matching the version, plus splits.json."""
    names = [name for name, suffix in _SPLIT_SUFFIX.items() if nusc.version.endswith(suffix)]
    path = Path(nusc.dataroot) / nusc.version / "splits.json"
    if path.is_file():
        names += list(_read_splits_file(path))
    return names


def split_scene_names(nusc, split: str, name: str = "--split") -> list[str]:
    """The scene names of ``split``: the devkit's lists for built-in names, else ``splits.json``.

    ``name``: what the user called the split (an argument or a config key), for the messages.
    """
    from nuscenes.utils.splits import create_splits_scenes, is_predefined_split

    if is_predefined_split(split):
        suffix = _SPLIT_SUFFIX.get(split)
        if suffix and not nusc.version.endswith(suffix):
            raise UserError(f"{name} {split}: needs a version ending in '{suffix}', the data is {nusc.version}")
        return list(create_splits_scenes()[split])
    path = Path(nusc.dataroot) / nusc.version / "splits.json"
    splits = _read_splits_file(path) if path.is_file() else {}
    if split not in splits:
        choices = ", ".join(available_splits(nusc)) or "none"
        raise UserError(f"{name} {split}: not a split of {Path(nusc.dataroot) / nusc.version} (available: {choices})")
    return list(splits[split])


def split_sample_tokens(nusc, split: str, name: str = "--split") -> list[str]:
    """Sample tokens of ``split`` in table order; UserError if the data root holds none of them (``name``: as above)."""
    scenes = set(split_scene_names(nusc, split, name))
    tokens = [s["token"] for s in nusc.sample if nusc.get("scene", s["scene_token"])["name"] in scenes]
    if not tokens:
        raise UserError(f"{name} {split}: {Path(nusc.dataroot) / nusc.version} has no samples of this split")
    return tokens


def _read_splits_file(path: Path) -> dict[str, list[str]]:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise UserError(f"{path}: not a JSON file ({error})") from None
    if not isinstance(data, dict) or not all(isinstance(v, list) for v in data.values()):
        raise UserError(f"{path}: expected {{\"split name\": [scene names]}}")
    return data
