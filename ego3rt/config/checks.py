"""Range checks for the ``__post_init__`` of config dataclasses, in the one-line form the loader expects.

Each raises ``ValueError("<key>: expected <what>, got <value>")``; :func:`ego3rt.config.loader.from_dict`
turns that into ``config key '<section>.<key>': expected ..., got ...``.
"""

from __future__ import annotations

from collections.abc import Iterable


def at_least(minimum: int, **values: int) -> None:
    """Every integer ``values[key] >= minimum``."""
    for key, value in values.items():
        if value < minimum:
            what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
            raise ValueError(f"{key}: expected {what}, got {value}")


def in_range(low: float, high: float, *, low_open: bool = False, high_open: bool = False, **values: float) -> None:
    """Every number ``values[key]`` within [low, high] (``low_open`` / ``high_open``: that end excluded)."""
    for key, value in values.items():
        above = value > low if low_open else value >= low
        below = value < high if high_open else value <= high
        if not (above and below):
            interval = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
            raise ValueError(f"{key}: expected a number in {interval}, got {value}")


def non_negative(**values: float) -> None:
    """Every number ``values[key] >= 0``."""
    for key, value in values.items():
        if value < 0:
            raise ValueError(f"{key}: expected a number >= 0, got {value}")


def positive(**values: float) -> None:
    """Every number ``values[key] > 0``."""
    for key, value in values.items():
        if not value > 0:
            raise ValueError(f"{key}: expected a number > 0, got {value}")


def all_non_negative(key: str, values: Iterable[float]) -> None:
    """Every item of a list of numbers ``>= 0``."""
    values = list(values)
    if any(v < 0 for v in values):
        raise ValueError(f"{key}: expected numbers >= 0, got {values}")


def divides(key: str, heads: int, dim_key: str, dim: int) -> None:
    """``heads`` (>= 1) divides ``dim``."""
    if heads < 1 or dim % heads:
        raise ValueError(f"{key}: expected a divisor of {dim_key} = {dim}, got {heads}")
