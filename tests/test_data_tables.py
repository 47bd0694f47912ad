"""Broken tables and images are one line naming the table, token or file: dangling links, bad JSON, truncated JPEGs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ego3rt.cli import main
from ego3rt.data import NuScenesDataset
from ego3rt.data.references import first_problem
from ego3rt.errors import UserError
from test_data_world import OVERRIDES, VERSION, handmade_config, make_world


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return make_world(tmp_path)


def _edit(root: Path, table: str, token: str, **fields) -> None:
    path = root / VERSION / f"{table}.json"
    rows = json.loads(path.read_text())
    for row in rows:
        if row["token"] == token:
            row.update(fields)
    path.write_text(json.dumps(rows))


def _error(root: Path) -> str:
    with pytest.raises(UserError) as info:
        NuScenesDataset(handmade_config(root), "hm_train", train=False)
    assert "\n" not in str(info.value)
    return str(info.value)


def test_unknown_log_token_names_the_scene(root: Path) -> None:
    _edit(root, "scene", "scene-0", log_token="log-nope")
    assert _error(root) == f"{root / VERSION}/scene.json: scene scene-0 has log_token 'log-nope', which is not in log.json"


def test_dangling_link_the_devkit_trips_over_is_named_too(root: Path) -> None:
    _edit(root, "instance", "inst-0-0", category_token="cat-nope")  # the devkit's reverse index raises KeyError here
    assert _error(root).endswith("instance.json: instance inst-0-0 has category_token 'cat-nope', which is not in category.json")


def test_invalid_json_names_the_table(root: Path) -> None:
    (root / VERSION / "ego_pose.json").write_text('[{"token": "a",')
    message = _error(root)
    assert message.startswith(f"{root / VERSION / 'ego_pose.json'}: not valid JSON (")


def test_eval_side_opening_names_the_table_too(root: Path) -> None:
    from ego3rt.eval.devkit import open_nuscenes

    (root / VERSION / "sample.json").write_text("{")
    with pytest.raises(UserError, match=r"sample\.json: not valid JSON"):
        open_nuscenes(root, VERSION)


def test_first_problem_on_plain_tables() -> None:
    tables = {"log": [{"token": "l"}], "map": [{"token": "m", "log_tokens": []}]}
    assert first_problem(tables) == "map.json: no map lists log l in its log_tokens"
    assert first_problem({"log": [{"name": "no token"}]}) == "log.json: expected a list of records, each with a string 'token'"


@pytest.mark.parametrize("kind", ["JPEG", "PNG"])
def test_truncated_image_is_caught_when_indexing(root: Path, kind: str) -> None:
    from PIL import Image

    path = root / "samples" / "CAM_FRONT" / "s00.jpg"
    with Image.open(path) as image:
        image.convert("RGB").save(path, format=kind)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 30])  # header intact, the end of the data gone
    assert _error(root) == f"{path}: truncated image (the {kind} data has no end marker)"


def test_index_decode_decodes_every_image(root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["index", "--data", str(root), "--set", f"data.cache_dir={root / 'cache'}",
            *[a for o in OVERRIDES for a in ("--set", o)], "--split", "hm_train"]
    assert main(argv) == 0
    assert "image headers checked, not decoded" in capsys.readouterr().out
    assert main([*argv, "--decode"]) == 0
    assert "6 images decoded" in capsys.readouterr().out
    path = root / "samples" / "CAM_BACK" / "s01.jpg"
    data = bytearray(path.read_bytes())
    data[200:-2] = b"\xff" * (len(data) - 202)  # the end marker survives, the data does not
    path.write_bytes(bytes(data))
    assert main([*argv, "--decode"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: corrupt image") and err.count("\n") == 1
