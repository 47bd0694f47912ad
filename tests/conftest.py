"""Shared fixtures. Tests run on the CPU with tiny shapes; ``-m slow`` selects the slow ones."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)  # tiny ops: threads only add synchronisation cost

RIG_FILE = Path(__file__).resolve().parents[1] / "ego3rt" / "assets" / "nuscenes_rig_n008.json"


@pytest.fixture(scope="session")
def rig_file() -> Path:
    """The real nuScenes n008 calibration (a copy ships in the package)."""
    return RIG_FILE


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory):
    """A tiny synthetic nuScenes-format dataset, generated once per test session.

    Returns the :class:`ego3rt.synth.World` summary of ``ego3rt.synth.generate`` (dataroot, version, splits).
    """
    from ego3rt.synth import generate
    from ego3rt.synth.config import load_synth_config

    out = tmp_path_factory.mktemp("synth") / "tiny"
    return generate(out, load_synth_config("tiny"))
