"""Frozen dataclasses <- YAML presets + dotted command-line overrides, strictly type-checked.

    cfg = load_config("tiny", ["model.decoder.num_layers=2"])

A preset is ``ego3rt/configs/<name>.yaml`` or a path to a YAML file; it may name a
``base:`` preset whose values it overrides. Unknown keys, wrong types, non-finite numbers and
values a dataclass's ``__post_init__`` refuses raise a one-line UserError that names the key
(``config key 'train.lr': expected ..., got ...``) and, for unknown ones, the closest valid key.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import types
import typing
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import yaml

from ego3rt.errors import UserError

T = TypeVar("T")
BASE_KEY = "base"


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against type ``tp`` (converting lists to tuples and ints to floats)."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise UserError(f"config key '{key}': expected a mapping of {tp.__name__} fields, got {value!r}")
        return from_dict(tp, value, key)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and type(None) in options:
            return None
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(value, option, key)
            except UserError:
                pass
        raise UserError(f"config key '{key}': expected {' or '.join(_type_name(o) for o in options)}, got {value!r}")
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            options = [str(c) for c in typing.get_args(tp)]
            close = difflib.get_close_matches(str(value), options, n=1, cutoff=0.5)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise UserError(f"config key '{key}': expected one of {', '.join(map(repr, options))}, got {value!r}{hint}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise UserError(f"config key '{key}': expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise UserError(f"config key '{key}': expected a list of {len(args)} items, got {value!r}")
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if tp is bool:
        if not isinstance(value, bool):
            raise UserError(f"config key '{key}': expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"config key '{key}': expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-3" (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"config key '{key}': expected a number, got {value!r}")
        if not math.isfinite(value):
            raise UserError(f"config key '{key}': expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise UserError(f"config key '{key}': expected a string, got {value!r}")
        return value
    if tp is Any:
        return value
    raise TypeError(f"config key '{key}': unsupported field type {tp!r}")


def _unknown_key(key: str, valid: list[str]) -> UserError:
    close = difflib.get_close_matches(key.rsplit(".", 1)[-1], valid, n=1, cutoff=0.4)
    hint = f"; did you mean '{key.rsplit('.', 1)[0] + '.' if '.' in key else ''}{close[0]}'?" if close else ""
    return UserError(f"unknown config key '{key}'{hint} (valid: {', '.join(valid)})")


def from_dict(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    """Build dataclass ``cls`` from a (partial) mapping; missing fields keep their defaults."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    kwargs = {}
    for key, value in data.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in names:
            raise _unknown_key(full, names)
        kwargs[key] = _convert(value, hints[key], full)
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as error:
        raise UserError(_refusal(str(error), prefix, names, cls.__name__)) from None


_KEYED = re.compile(r"([A-Za-z_][\w.\[\]]*): (.*)", re.DOTALL)


def _refusal(message: str, prefix: str, names: list[str], owner: str) -> str:
    """A ``__post_init__`` refusal as ``config key '<full key>': <what>`` when it starts with a key.

    The key may be relative to the dataclass ("lr: expected ...") or already full
    ("train.lr: expected ..."); other messages are prefixed with the section.
    """
    keyed = _KEYED.fullmatch(message)
    if keyed:
        key, rest = keyed.groups()
        if key.split(".")[0].split("[")[0] in names:
            return f"config key '{prefix + '.' if prefix else ''}{key}': {rest}"
        if prefix and (key == prefix or key.startswith(prefix + ".")):
            return f"config key '{key}': {rest}"
    return f"config '{prefix or owner}': {message}"


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain nested dict (tuples as lists) of a config dataclass, suitable for YAML/JSON."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, (list, tuple)):
            return [plain(v) for v in value]
        return value

    return plain(cfg)


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def preset_names(folder: str = "") -> list[str]:
    """Names of the bundled presets in ``ego3rt/configs/<folder>``."""
    root = resources.files("ego3rt.configs")
    if folder:
        root = root.joinpath(folder)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def read_preset(preset: str | Path, folder: str = "", _seen: tuple[str, ...] = ()) -> dict[str, Any]:
    """The merged mapping of a preset name or YAML path, following ``base:`` chains."""
    path = Path(preset)
    # A file is a config; a folder of that name (say the ./demo a run wrote) does not hide the preset.
    if path.suffix in (".yaml", ".yml") or path.is_file():
        try:
            text = path.read_text()
        except OSError as error:
            raise UserError(f"{path}: cannot read config ({error.strerror})") from None
        where = str(path)
    else:
        root = resources.files("ego3rt.configs")
        if folder:
            root = root.joinpath(folder)
        file = root.joinpath(f"{preset}.yaml")
        if not file.is_file():
            names = preset_names(folder)
            close = difflib.get_close_matches(str(preset), names, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise UserError(f"unknown preset '{preset}'{hint} (presets: {', '.join(names)})")
        text = file.read_text()
        where = f"preset '{preset}'"
    if where in _seen:
        raise UserError(f"{where}: 'base' chain loops ({' -> '.join(_seen + (where,))})")
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as error:
        raise UserError(f"{where}: not valid YAML ({str(error).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise UserError(f"{where}: expected a mapping at the top level")
    base = data.pop(BASE_KEY, None)
    if base is not None:
        base_ref = base
        if isinstance(base, str) and not Path(base).is_absolute() and path.suffix in (".yaml", ".yml") and (path.parent / base).exists():
            base_ref = path.parent / base
        data = _merge(read_preset(base_ref, folder, _seen + (where,)), data)
    return data


def parse_override(item: str) -> tuple[list[str], Any]:
    """'a.b.c=value' -> (['a', 'b', 'c'], value parsed as YAML)."""
    if "=" not in item:
        raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. model.decoder.num_layers=2")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key:
        raise UserError(f"--set {item!r}: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Merge dotted overrides into a nested mapping (keys are checked later by from_dict)."""
    out = data
    for item in overrides:
        path, value = parse_override(item)
        update: dict[str, Any] = {path[-1]: value}
        for part in reversed(path[:-1]):
            update = {part: update}
        out = _merge(out, update)
    return out


def load_config(cls: type[T], preset: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (), folder: str = "") -> T:
    """Defaults of ``cls`` <- preset (if any) <- overrides, validated."""
    data = read_preset(preset, folder) if preset is not None else {}
    return from_dict(cls, apply_overrides(data, overrides))

