"""The configuration system: presets, overrides and one-line errors."""

from __future__ import annotations

import pytest

from ego3rt.config import load_run_config, to_dict
from ego3rt.config.loader import from_dict, read_preset
from ego3rt.config.schema import Config
from ego3rt.errors import UserError


def test_defaults_are_the_paper_resolutions_on_a_grid_covering_the_devkit_range():
    cfg = load_run_config()
    assert cfg.grid.det.shape == (170, 170) and cfg.grid.seg.shape == (510, 510)  # 0.6 m and 0.2 m over [-51, 51] m
    assert round(cfg.grid.rho_max, 4) == 72.1249


def test_overrides_apply_and_keep_other_defaults():
    cfg = load_run_config(None, ["grid.half_extent=48", "data.cameras=[CAM_FRONT, CAM_BACK]", "train.lr=1e-3"])
    assert cfg.grid.half_extent == 48.0 and cfg.grid.det.shape == (160, 160)
    assert cfg.data.cameras == ("CAM_FRONT", "CAM_BACK")
    assert cfg.train.lr == 1e-3
    assert cfg.grid.seg_resolution == Config().grid.seg_resolution


def test_round_trip_through_plain_dict():
    cfg = load_run_config(None, ["grid.half_extent=51"])
    assert from_dict(Config, to_dict(cfg)) == cfg


def test_unknown_key_names_the_closest_valid_one():
    with pytest.raises(UserError) as info:
        load_run_config(None, ["grid.half_extnt=40"])
    message = str(info.value)
    assert "grid.half_extnt" in message and "did you mean 'grid.half_extent'" in message
    assert "\n" not in message


def test_wrong_type_names_the_key():
    with pytest.raises(UserError, match=r"config key 'grid.half_extent': expected a number, got 'far'") as info:
        load_run_config(None, ["grid.half_extent=far"])
    assert "\n" not in str(info.value)
    with pytest.raises(UserError, match="'data.cameras': expected a list"):
        load_run_config(None, ["data.cameras=3"])


def test_invalid_grid_is_a_user_error():
    with pytest.raises(UserError, match="not a whole number"):
        load_run_config(None, ["grid.half_extent=50.05"])


def test_preset_files_with_base(tmp_path):
    (tmp_path / "a.yaml").write_text("grid:\n  half_extent: 51\n  det_resolution: 0.6\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\ngrid:\n  det_resolution: 1.2\n")
    assert read_preset(tmp_path / "b.yaml") == {"grid": {"half_extent": 51, "det_resolution": 1.2}}
    with pytest.raises(UserError, match="unknown preset 'nope'"):
        load_run_config("nope")
    (tmp_path / "bad.yaml").write_text("grid: [1, 2\n")
    with pytest.raises(UserError, match="not valid YAML"):
        load_run_config(tmp_path / "bad.yaml")


def test_a_folder_named_like_a_preset_does_not_hide_it(tmp_path, monkeypatch):
    """`ego3rt synth --preset demo` run where an earlier `--out demo` left a folder ./demo."""
    from ego3rt.synth.config import load_synth_config

    monkeypatch.chdir(tmp_path)
    (tmp_path / "demo").mkdir()
    (tmp_path / "tiny").mkdir()
    assert load_synth_config("demo").scenes == read_preset("demo", folder="synth")["scenes"]
    assert load_run_config("tiny").train.epochs == read_preset("tiny")["train"]["epochs"]
    (tmp_path / "mine").write_text("grid:\n  half_extent: 48\n")  # a file is a config, whatever its name
    assert load_run_config("mine").grid.half_extent == 48
