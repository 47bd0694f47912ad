"""Packaging: pins that satisfy the declared ranges, a licence form setuptools understands, the calibration's licence note."""

from __future__ import annotations

import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, version = line.split("==")
            pins[name.lower().replace("_", "-")] = version
    return pins


def _requirements() -> list[Requirement]:
    project = PROJECT["project"]
    return [Requirement(r) for r in [*project["dependencies"], *project["optional-dependencies"]["test"]]]


def test_every_requirement_is_pinned_within_its_range() -> None:
    pins = _pins()
    for requirement in _requirements():
        name = requirement.name.lower().replace("_", "-")
        assert name in pins, f"{name}: not pinned in constraints.txt"
        assert requirement.specifier.contains(pins[name], prereleases=True), f"{name}=={pins[name]} outside {requirement.specifier}"


def test_the_venv_made_by_make_holds_the_pins() -> None:
    if Path(sys.prefix).resolve() != (ROOT / ".venv").resolve():
        pytest.skip("not the repository's .venv (make venv installs it from constraints.txt)")
    pins = _pins()
    for requirement in _requirements():
        name = requirement.name.lower().replace("_", "-")
        installed = metadata.version(requirement.name).split("+")[0]
        assert installed == pins[name].split("+")[0], f"{name}: {installed} installed, {pins[name]} pinned"


def test_lower_bounds_and_licence_form() -> None:
    project = PROJECT["project"]
    torch = next(r for r in map(Requirement, project["dependencies"]) if r.name == "torch")
    assert not torch.specifier.contains("2.3.1") and torch.specifier.contains("2.4.1")  # 2.4.1 is the lowest tested
    assert any(Requirement(r).name == "setuptools" and Requirement(r).specifier.contains("77")
               and not Requirement(r).specifier.contains("76.1") for r in PROJECT["build-system"]["requires"])
    assert project["license"] == "Apache-2.0"  # an SPDX expression: setuptools >= 77
    assert not {"timm", "tensorboard"} & {Requirement(r).name for r in project["dependencies"]}  # optional extras
    assert {"timm", "tensorboard"} <= set(project["optional-dependencies"])


def test_the_bundled_calibration_says_where_it_comes_from() -> None:
    notice = ROOT / "ego3rt" / "assets" / "NOTICE.md"
    text = notice.read_text()
    assert "nuscenes_rig_n008.json" in text and "CC BY-NC-SA 4.0" in text
    assert "ego3rt/assets/NOTICE.md" in PROJECT["project"]["license-files"]
    assert "assets/*.md" in PROJECT["tool"]["setuptools"]["package-data"]["ego3rt"]


def test_training_logs_without_tensorboard(tmp_path: Path, monkeypatch) -> None:
    import builtins

    from ego3rt.train.logging import RunLogger

    real_import = builtins.__import__

    def no_tensorboard(name, *args, **kwargs):
        if name.startswith("torch.utils.tensorboard"):
            raise ImportError("No module named 'tensorboard'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    with pytest.warns(UserWarning, match=r"tensorboard is not installed \(pip install 'ego3rt\[tensorboard\]'\)"):
        logger = RunLogger(tmp_path)
    logger.log("train", 1, 0, {"loss": 1.0})
    logger.close()
    assert (tmp_path / "log.jsonl").read_text().count("\n") == 1 and not (tmp_path / "tensorboard").exists()
