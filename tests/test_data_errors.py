"""Bad input gives a one-line UserError naming the file or token; skip_bad skips with a warning and a count."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest

from ego3rt.data import NuScenesDataset
from ego3rt.errors import UserError
from test_data_world import LOCATION, OVERRIDES, VERSION, handmade_config, make_world


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return make_world(tmp_path)


def _edit_table(root: Path, table: str, token: str, **fields) -> None:
    path = root / VERSION / f"{table}.json"
    rows = json.loads(path.read_text())
    for row in rows:
        if row["token"] == token:
            row.update(fields)
    path.write_text(json.dumps(rows))


def _error(root: Path, *overrides: str, split: str = "hm_train") -> str:
    with pytest.raises(UserError) as info:
        NuScenesDataset(handmade_config(root, *overrides), split, train=False)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_missing_image(root: Path) -> None:
    (root / "samples" / "CAM_BACK" / "s01.jpg").unlink()
    message = _error(root)
    assert "samples/CAM_BACK/s01.jpg" in message and "missing image" in message
    assert not list((root / "cache").glob("*"))  # a failed build leaves nothing behind


def test_unreadable_image(root: Path) -> None:
    (root / "samples" / "CAM_FRONT" / "s00.jpg").write_bytes(b"not an image at all")
    message = _error(root)
    assert "samples/CAM_FRONT/s00.jpg" in message and "not a readable image" in message


def test_truncated_image_fails_when_loaded(root: Path) -> None:
    path = root / "samples" / "CAM_FRONT" / "s00.jpg"
    dataset = NuScenesDataset(handmade_config(root), "hm_train", train=False)  # the header is fine: indexed
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(UserError, match=r"samples/CAM_FRONT/s00\.jpg: corrupt image"):
        dataset[0]


def test_missing_table(root: Path) -> None:
    (root / VERSION / "ego_pose.json").unlink()
    assert "ego_pose.json: missing table file" in _error(root)


def test_corrupt_table(root: Path) -> None:
    (root / VERSION / "sample.json").write_text("[{")
    assert "not valid JSON" in _error(root)


def test_missing_map_file(root: Path) -> None:
    (root / "maps" / "expansion" / f"{LOCATION}.json").rename(root / "maps" / "expansion" / "elsewhere.json")
    message = _error(root)
    assert f"maps/expansion/{LOCATION}.json: missing map file" in message and "log-0" in message


def test_sample_without_a_configured_camera(root: Path) -> None:
    message = _error(root, "data.cameras=[CAM_FRONT, CAM_BACK_RIGHT]")
    assert "sample s00: has no CAM_BACK_RIGHT" in message


def test_image_size_disagreeing_with_sample_data(root: Path) -> None:
    _edit_table(root, "sample_data", "sd-s01-CAM_FRONT_LEFT", width=320)
    message = _error(root)
    assert "samples/CAM_FRONT_LEFT/s01.jpg: image is 160x90 but sample_data sd-s01-CAM_FRONT_LEFT says 320x90" in message


def test_calibration_that_is_not_a_rotation(root: Path) -> None:
    _edit_table(root, "calibrated_sensor", "calib-CAM_BACK", rotation=[1.0, 0.5, 0.0, 0.0])
    message = _error(root)
    assert "calibrated_sensor calib-CAM_BACK (CAM_BACK): rotation is not a rotation" in message


def test_unknown_split(root: Path) -> None:
    assert "no split 'nope'" in _error(root, split="nope")
    assert "needs a version ending in 'trainval'" in _error(root, split="train")


def test_skip_bad_skips_with_a_warning_and_a_count(root: Path) -> None:
    (root / "samples" / "CAM_BACK" / "s01.jpg").unlink()
    with pytest.warns(UserWarning, match=r"skipped 1 of 2 samples"):
        dataset = NuScenesDataset(handmade_config(root), "hm_train", train=False, skip_bad=True)
    assert len(dataset) == 1 and dataset[0].sample_token == "s00" and len(dataset.skipped) == 1
    # the cached index remembers the bad sample: without skip_bad it still fails, never skips silently
    assert "missing image" in _error(root)
    with pytest.warns(UserWarning, match=r"skipped 1 of 2 samples"):
        NuScenesDataset(handmade_config(root, "data.skip_bad=true"), "hm_train", train=False)


def test_skip_bad_replaces_an_undecodable_image_with_a_warning(root: Path) -> None:
    dataset = NuScenesDataset(handmade_config(root), "hm_train", train=False, skip_bad=True)
    path = root / "samples" / "CAM_FRONT" / "s00.jpg"
    path.write_bytes(path.read_bytes()[:200])
    with pytest.warns(UserWarning, match=r"corrupt image .* 1 bad loads"):
        sample = dataset[0]
    assert sample.sample_token == "s01" and dataset.bad_loads == 1


def test_index_command_builds_then_reuses(root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ego3rt.cli import main

    overrides = [a for o in OVERRIDES for a in ("--set", o)]
    argv = ["index", "--data", str(root), "--set", f"data.cache_dir={root / 'cache'}", *overrides]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to warn about on a good root
        assert main(argv) == 0
    first = capsys.readouterr().out.splitlines()
    assert first[0].startswith("hm_train: 2 samples, ") and "with map targets" in first[0] and "(built:" in first[0]
    assert first[1].startswith("hm_val: 2 samples, ")
    assert main([*argv, "--split", "hm_val"]) == 0
    assert "(cached:" in capsys.readouterr().out
    (root / VERSION / "log.json").unlink()
    assert main(argv) == 2
    assert "log.json: missing table file" in capsys.readouterr().err
