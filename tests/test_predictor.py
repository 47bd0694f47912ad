"""``ego3rt.Predictor``: the same boxes as ``ego3rt predict`` from every form of calibration; fewer and shuffled
cameras; one-line errors for input that does not fit; ``ego3rt predict --images``; the README's snippet runs."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import ego3rt
from ego3rt import CameraRig, Predictor, UserError
from ego3rt.cli import main
from ego3rt.eval.devkit import open_nuscenes, split_sample_tokens
from ego3rt.geometry.transforms import quaternion_from_matrix
from inference_helpers import VAL, assert_same_results, make_checkpoint, sample_images, sample_record_of

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def checkpoint(tiny_world, tmp_path_factory) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("predictor_run"), tiny_world)


@pytest.fixture(scope="module")
def predictor(checkpoint) -> Predictor:
    return Predictor.from_checkpoint(checkpoint, device="cpu")


@pytest.fixture(scope="module")
def predicted(tiny_world, checkpoint, tmp_path_factory) -> dict:
    """``ego3rt predict`` on the validation split: {sample token: result boxes}."""
    out = tmp_path_factory.mktemp("predicted") / "results.json"
    assert main(["predict", "--checkpoint", str(checkpoint), "--data", str(tiny_world.dataroot), "--split", VAL, "--out", str(out)]) == 0
    return json.loads(out.read_text())["results"]


@pytest.fixture(scope="module")
def sample(tiny_world, predictor):
    """(token, index record, images) of the first validation sample."""
    token = split_sample_tokens(open_nuscenes(tiny_world.dataroot, tiny_world.version), VAL)[0]
    record = sample_record_of(tiny_world.dataroot, tiny_world.version, token, predictor)
    return token, record, sample_images(tiny_world.dataroot, record)


def write_rig(path: Path, record: dict, scale: int = 2) -> Path:
    """A rig JSON of the sample's own calibration (ego_from_cam = its bev_from_cam), intrinsics for images ``scale`` x larger."""
    cameras = {}
    for cam in record["images"]:
        k = (cam["intrinsic"] * torch.tensor([scale, scale, 1.0], dtype=torch.float64)[:, None]).tolist()
        pose = cam["bev_from_cam"]
        cameras[cam["channel"]] = {"translation": pose[:3, 3].tolist(), "rotation": quaternion_from_matrix(pose[:3, :3]).tolist(),
                                   "camera_intrinsic": k}
    h, w = record["images"][0]["hw"]
    rig = {"image_size_wh": [w * scale, h * scale], "cameras": cameras, "LIDAR_TOP": {"translation": [0, 0, 1.8], "rotation": [1, 0, 0, 0]}}
    path.write_text(json.dumps(rig))
    return path


def camera_rig(record: dict) -> CameraRig:
    k = torch.stack([cam["intrinsic"] for cam in record["images"]]).float()[None]
    e = torch.stack([cam["bev_from_cam"] for cam in record["images"]]).float()[None]
    return CameraRig(k, e, tuple(record["images"][0]["hw"]), torch.ones(1, k.shape[1], dtype=torch.bool))


def test_package_root_exports_the_front_door() -> None:
    from importlib.metadata import version

    assert ego3rt.__version__ == version("ego3rt")
    assert {"Predictor", "CameraRig", "load_rig", "load_run_config", "build_model"} <= set(ego3rt.__all__)
    assert ego3rt.Predictor is Predictor and ego3rt.load_rig().cameras


def test_from_nuscenes_equals_the_predict_command(tiny_world, predictor, predicted, sample) -> None:
    token, _, _ = sample
    prediction = predictor.from_nuscenes(tiny_world.dataroot, token)
    assert prediction.sample_token == token and prediction.frame == "ego" and len(prediction) > 0
    assert_same_results(prediction.to_nuscenes_json(), predicted[token])
    assert prediction.map_probabilities.shape == (5, *predictor.cfg.grid.seg.shape)
    assert ((prediction.map_probabilities >= 0) & (prediction.map_probabilities <= 1)).all()
    # to_global moves the boxes exactly as the results writer does
    world = prediction.to_global()
    np.testing.assert_allclose(world.boxes[:, :3].numpy(), [b["translation"] for b in predicted[token]], atol=1e-3, rtol=0)


def test_rig_json_and_camera_rig_give_the_predict_command_boxes(predictor, predicted, sample, tmp_path) -> None:
    token, record, images = sample
    pose = record["global_from_bev"]
    # a rig JSON whose intrinsics are for images twice as large: scaled to the images' size, as `ego3rt synth` does
    from_json = predictor(images, write_rig(tmp_path / "rig.json", record))
    assert_same_results(from_json.to_nuscenes_json(token, pose), predicted[token])
    # a CameraRig in the training order
    from_rig = predictor(list(images.values()), camera_rig(record))
    assert_same_results(from_rig.to_nuscenes_json(token, pose), predicted[token])
    # per-camera matrices
    mapping = {cam["channel"]: {"intrinsics": cam["intrinsic"].numpy(), "ego_from_camera": cam["bev_from_cam"].tolist()}
               for cam in record["images"]}
    assert torch.equal(predictor(images, mapping).boxes, from_rig.boxes)


def test_shuffled_and_fewer_cameras(predictor, sample, tmp_path) -> None:
    _, record, images = sample
    rig = write_rig(tmp_path / "rig.json", record)
    reference = predictor(images, rig)
    shuffled = {name: images[name] for name in reversed(list(images))}
    data = json.loads(rig.read_text())
    data["cameras"] = {name: data["cameras"][name] for name in reversed(list(data["cameras"]))}
    (tmp_path / "shuffled.json").write_text(json.dumps(data))
    again = predictor(shuffled, tmp_path / "shuffled.json")
    assert torch.equal(again.boxes, reference.boxes) and torch.equal(again.scores, reference.scores)
    assert torch.equal(again.map_probabilities, reference.map_probabilities)
    # one camera removed: it runs, its slot is masked, and the predictions change only somewhat
    fewer = predictor({n: im for n, im in images.items() if n != "CAM_BACK"}, rig)
    assert "CAM_BACK" not in fewer.cameras and len(fewer.cameras) == 5
    assert torch.isfinite(fewer.boxes).all() and not torch.equal(fewer.map_probabilities, reference.map_probabilities)
    # a single camera still runs
    assert torch.isfinite(predictor({"CAM_FRONT": images["CAM_FRONT"]}, rig).map_probabilities).all()


def test_bad_input_is_one_line(predictor, sample, tmp_path, tiny_world) -> None:
    _, record, images = sample
    rig = write_rig(tmp_path / "rig.json", record)

    def error(*args, **kwargs) -> str:
        with pytest.raises(UserError) as info:
            predictor(*args, **kwargs)
        assert "\n" not in str(info.value)
        return str(info.value)

    assert "5 images for the 6 cameras" in error(list(images.values())[:5], rig)
    assert "another aspect ratio" in error({"CAM_FRONT": np.zeros((200, 200, 3), np.uint8)}, rig)
    assert "uint8" in error({"CAM_FRONT": images["CAM_FRONT"].astype(np.float32)}, rig)
    assert "CameraRig's image_size" in error([im[:, :100] for im in images.values()], camera_rig(record))
    data = json.loads(rig.read_text())
    data["cameras"]["CAM_TOP"] = data["cameras"].pop("CAM_BACK")
    (tmp_path / "unknown.json").write_text(json.dumps(data))
    renamed = dict(images, CAM_TOP=images["CAM_BACK"])
    del renamed["CAM_BACK"]
    assert "camera 'CAM_TOP': the checkpoint never saw it" in error(renamed, tmp_path / "unknown.json")
    del data["cameras"]["CAM_FRONT"]["camera_intrinsic"]
    (tmp_path / "no_k.json").write_text(json.dumps(data))
    assert "cameras.CAM_FRONT: missing field 'camera_intrinsic'" in error(images, tmp_path / "no_k.json")
    mapping = {"CAM_FRONT": {"ego_from_camera": np.eye(4)}}
    assert "rig['CAM_FRONT']: missing 'intrinsics'" in error({"CAM_FRONT": images["CAM_FRONT"]}, mapping)
    bad_pose = {"CAM_FRONT": {"intrinsics": record["images"][0]["intrinsic"], "ego_from_camera": 2 * np.eye(4)}}
    assert "ego_from_camera of CAM_FRONT" in error({"CAM_FRONT": images["CAM_FRONT"]}, bad_pose)
    with pytest.raises(UserError, match="precision: expected one of"):
        Predictor.from_checkpoint(tmp_path, precision="fp16")


def test_a_checkpoint_without_detection_head_has_no_boxes(tiny_world, sample, tmp_path, capsys) -> None:
    run = make_checkpoint(tmp_path / "seg_only", tiny_world, "model.det_head=false")
    prediction = Predictor.from_checkpoint(run, device="cpu").from_nuscenes(tiny_world.dataroot, sample[0])
    assert prediction.map_probabilities is not None and len(prediction) == 0
    with pytest.raises(UserError, match="no detection head"):
        prediction.boxes  # noqa: B018
    folder = tmp_path / "frame"
    folder.mkdir()
    for name, image in sample[2].items():
        shutil.copy(Path(tiny_world.dataroot) / next(c["filename"] for c in sample[1]["images"] if c["channel"] == name), folder / f"{name}.jpg")
    rig = write_rig(tmp_path / "rig.json", sample[1])
    assert main(["predict", "--checkpoint", str(run), "--images", str(folder), "--rig", str(rig), "--out", str(tmp_path / "o")]) == 2
    assert "no detection head" in capsys.readouterr().err


def test_predict_command_on_a_folder_of_images(tiny_world, checkpoint, predictor, sample, tmp_path, capsys) -> None:
    token, record, images = sample
    folder = tmp_path / "images"
    for cam in record["images"]:  # DIR/<CAMERA>/<frame>.jpg, CAM_BACK_LEFT missing
        if cam["channel"] != "CAM_BACK_LEFT":
            (folder / cam["channel"]).mkdir(parents=True)
            shutil.copy(Path(tiny_world.dataroot) / cam["filename"], folder / cam["channel"] / "frame0.jpg")
    rig = write_rig(tmp_path / "rig.json", record)
    out = tmp_path / "out"
    assert main(["predict", "--checkpoint", str(checkpoint), "--images", str(folder), "--rig", str(rig), "--out", str(out), "--bev"]) == 0
    captured = capsys.readouterr()
    assert "1 frames" in captured.out and "lack camera(s) CAM_BACK_LEFT" in captured.err
    written = json.loads((out / "frame0.json").read_text())
    expected = predictor({n: im for n, im in images.items() if n != "CAM_BACK_LEFT"}, rig).to_dict()
    assert written["frame"] == "frame0" and written["boxes_frame"] == "ego" and written["boxes"] == expected["boxes"]
    assert (out / "frame0_bev.png").stat().st_size > 0
    # bad combinations are one line
    assert main(["predict", "--checkpoint", str(checkpoint), "--images", str(folder), "--out", str(out)]) == 2
    assert "--rig: required with --images" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(checkpoint), "--images", str(tmp_path / "nope"), "--rig", str(rig), "--out", str(out)]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_readme_snippet_runs(tiny_world, checkpoint, sample, tmp_path, monkeypatch) -> None:
    """The README's "Use it in your own code" snippet, run as written in a folder laid out as it assumes."""
    text = README.read_text()
    section = text.split("## Use it in your own code", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    _, record, _ = sample
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "tiny").symlink_to(checkpoint, target_is_directory=True)
    (tmp_path / "frame").mkdir()
    for cam in record["images"]:
        shutil.copy(Path(tiny_world.dataroot) / cam["filename"], tmp_path / "frame" / f"{cam['channel']}.jpg")
    write_rig(tmp_path / "rig.json", record)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)  # noqa: S102 - the README's own code
    assert len(namespace["prediction"]) > 0


def test_model_readme_snippet_runs() -> None:
    """ego3rt/model/README.md's snippet defines every name it uses and runs."""
    text = (README.parent / "ego3rt" / "model" / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "ego3rt/model/README.md", "exec"), namespace)  # noqa: S102 - the README's own code
    assert namespace["out"].seg.shape[:2] == (1, 5) and namespace["optim_groups"][0]["params"]
