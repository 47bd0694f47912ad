"""Open a nuScenes-format root with the devkit, checking what the devkit does not check itself."""

from __future__ import annotations

import contextlib
import functools
import io
import json
from pathlib import Path

from ego3rt.errors import UserError

TABLES = (
    "category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor",
    "ego_pose", "log", "scene", "sample", "sample_data", "sample_annotation", "map",
)
MAP_LOCATIONS = ("singapore-onenorth", "singapore-hollandvillage", "singapore-queenstown", "boston-seaport")


def table_files(dataroot: str | Path, version: str) -> list[Path]:
    """The 13 table files of a root, plus ``splits.json`` when present; UserError if a table is missing."""
    folder = Path(dataroot) / version
    if not folder.is_dir():
        raise UserError(f"{folder}: no such folder (expected the tables of version '{version}' under the dataroot)")
    files = []
    for name in TABLES:
        path = folder / f"{name}.json"
        if not path.is_file():
            raise UserError(f"{path}: missing table file (a nuScenes root needs all of {', '.join(TABLES)})")
        files.append(path)
    if (folder / "splits.json").is_file():
        files.append(folder / "splits.json")
    return files


def map_folder(dataroot: str | Path) -> Path:
    return Path(dataroot) / "maps" / "expansion"


def _invalid_json(folder: Path) -> str:
    """Which table of ``folder`` is not valid JSON (read again, only after the devkit failed on one)."""
    for name in TABLES:
        path = folder / f"{name}.json"
        try:
            json.loads(path.read_text())
        except json.JSONDecodeError as error:
            return f"{path}: not valid JSON ({error.msg} at line {error.lineno})"
        except (OSError, UnicodeDecodeError) as error:
            return f"{path}: unreadable table ({error})"
    return f"{folder}: a table is not valid JSON"


def _raw_tables(folder: Path) -> dict:
    return {name: json.loads((folder / f"{name}.json").read_text()) for name in TABLES}


def open_nuscenes(dataroot: str | Path, version: str):
    """``NuScenes(version, dataroot)``, quietly; UserError naming the table that is missing, not valid JSON,
    or links to a token that does not exist (:mod:`ego3rt.data.references`)."""
    from nuscenes.nuscenes import NuScenes

    from ego3rt.data.fields import first_field_problem
    from ego3rt.data.references import first_problem

    table_files(dataroot, version)
    folder = Path(dataroot) / version
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            nusc = NuScenes(version=version, dataroot=str(dataroot), verbose=False)
    except json.JSONDecodeError:
        raise UserError(_invalid_json(folder)) from None
    except UnicodeDecodeError as error:
        raise UserError(f"{folder}: a table is not UTF-8 text ({error.reason})") from None
    except Exception as error:  # noqa: BLE001 - the devkit's reverse index raises KeyError, TypeError, IndexError, Exception
        raw = _raw_tables(folder)
        problem = first_problem(raw) or first_field_problem(raw)
        raise UserError(f"{folder}/{problem}" if problem else
                        f"{folder}: tables are inconsistent ({type(error).__name__}: {error})") from None
    tables = {name: getattr(nusc, name) for name in TABLES}
    problem = first_problem(tables) or first_field_problem(tables)
    if problem:
        raise UserError(f"{folder}/{problem}")
    return nusc


def split_scenes(nusc, split: str) -> list[str]:
    """Scene names of a built-in split (train, val, mini_train, ...) or one from ``<version>/splits.json``."""
    from nuscenes.utils.splits import create_splits_scenes, get_scenes_of_custom_split, is_predefined_split

    if is_predefined_split(split):
        suffix = {"train": "trainval", "val": "trainval", "mini_train": "mini", "mini_val": "mini", "test": "test"}.get(split)
        if suffix and not nusc.version.endswith(suffix):
            raise UserError(f"split '{split}': needs a version ending in '{suffix}', got '{nusc.version}'")
        return list(create_splits_scenes()[split])
    path = Path(nusc.dataroot) / nusc.version / "splits.json"
    if not path.is_file():
        raise UserError(f"split '{split}': not a built-in split and {path} does not exist")
    try:
        names = get_scenes_of_custom_split(split, nusc)
    except json.JSONDecodeError as error:
        raise UserError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None
    except (ValueError, AssertionError):
        raise UserError(f"{path}: no split '{split}' (expected a list of scene names under that key)") from None
    return list(names)


def open_map(dataroot: str | Path, location: str, log_token: str):
    """``NuScenesMap`` of a log's location; UserError when the file is missing or malformed."""
    from nuscenes.map_expansion.map_api import NuScenesMap

    path = map_folder(dataroot) / f"{location}.json"
    if location not in MAP_LOCATIONS:
        raise UserError(f"log {log_token}: location '{location}' is not a nuScenes map (expected one of {', '.join(MAP_LOCATIONS)})")
    if not path.is_file():
        raise UserError(f"{path}: missing map file for log {log_token} (location '{location}')")
    try:
        nusc_map = NuScenesMap(dataroot=str(dataroot), map_name=location)
    except json.JSONDecodeError as error:
        raise UserError(f"{path}: not valid JSON ({error.msg} at line {error.lineno})") from None
    except (KeyError, AssertionError, TypeError) as error:
        raise UserError(f"{path}: not a map expansion file ({type(error).__name__}: {error})") from None
    # The devkit rebuilds every polygon and line from its nodes on every query; memoise them on
    # this instance (same shapely objects, built once), which makes indexing a real map much faster.
    nusc_map.extract_polygon = functools.lru_cache(maxsize=None)(nusc_map.extract_polygon)
    nusc_map.extract_line = functools.lru_cache(maxsize=None)(nusc_map.extract_line)
    # And intersect each patch only with the records near it (ego3rt.data.map_query: the same masks).
    from ego3rt.classes import MAP_LAYERS
    from ego3rt.data.map_query import spatially_indexed

    return spatially_indexed(nusc_map, tuple(layer for layers in MAP_LAYERS.values() for layer in layers))
