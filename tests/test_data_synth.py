"""The dataset on the tiny synthetic world (fixture ``tiny_world``): the devkit as referee."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ego3rt.data import NuScenesDataset, build_loader, collate
from ego3rt.data.maps import map_patch
from ego3rt.geometry.boxes import box_corners


def _config(world, *extra: str):
    from ego3rt.config import load_run_config

    train, val = sorted(world.splits)  # synth_train, synth_val
    return load_run_config("tiny", [f"data.dataroot={world.dataroot}", f"data.version={world.version}",
                                    f"data.train_split={train}", f"data.val_split={val}", "data.resize_hw=[112, 190]", *extra])


@pytest.fixture(scope="module")
def nusc(tiny_world):
    from nuscenes.nuscenes import NuScenes

    return NuScenes(tiny_world.version, str(tiny_world.dataroot), verbose=False)


def test_synthetic_corners_project_like_the_devkit(tiny_world, nusc) -> None:
    from nuscenes.utils.geometry_utils import BoxVisibility, view_points

    cfg = _config(tiny_world)
    dataset = NuScenesDataset(cfg, cfg.data.train_split, train=False)
    sx = 190 / 200
    checked = 0
    for i in (0, len(dataset) - 1):
        batch = collate([dataset[i]])
        record = dataset.records[i]
        assert len(record["annotation_tokens"]) == len(batch.boxes[0]) > 0
        corners = box_corners(batch.boxes[0].double()).reshape(-1, 3)
        pixels, depth, _ = batch.cameras.project(corners[None].float())
        for c, cam in enumerate(record["images"]):
            _, boxes, k = nusc.get_sample_data(cam["sample_data_token"], box_vis_level=BoxVisibility.NONE,
                                               selected_anntokens=record["annotation_tokens"])
            ref = np.concatenate([view_points(b.corners(), k, normalize=True)[:2].T for b in boxes]) * [sx, 1.0]
            ref_depth = np.concatenate([b.corners()[2] for b in boxes])
            near = (ref_depth > 0.1) & (np.abs(ref[:, 0] - 95) < 300) & (np.abs(ref[:, 1] - 56) < 170)
            np.testing.assert_allclose(pixels[0, c].double().numpy()[near], ref[near], atol=1e-3)
            np.testing.assert_allclose(depth[0, c].double().numpy()[near], ref_depth[near], atol=1e-4)
            checked += int(near.sum())
    assert checked > 100


def test_synthetic_map_targets_equal_get_map_mask(tiny_world) -> None:
    from nuscenes.map_expansion.map_api import NuScenesMap

    cfg = _config(tiny_world)
    dataset = NuScenesDataset(cfg, cfg.data.val_split, train=False)
    grid = cfg.grid.seg
    record = dataset.records[1]
    nusc_map = NuScenesMap(str(tiny_world.dataroot), record["location"])
    patch, angle = map_patch(record["global_from_bev"].numpy(), grid)
    layers = ["drivable_area", "ped_crossing", "walkway", "carpark_area", "road_divider", "lane_divider"]
    ref = nusc_map.get_map_mask(patch, angle, layers, canvas_size=grid.shape)  # straight dividers: no crash here
    expected = torch.from_numpy(np.concatenate([ref[:4], ref[4:].max(0, keepdims=True)])).float()
    maps = dataset[1].maps
    assert torch.equal(maps, expected)
    assert all(maps[c].sum() > 0 for c in range(5)), "every class should appear around the ego"


def test_synthetic_loader_batches(tiny_world) -> None:
    cfg = _config(tiny_world)
    loader = build_loader(cfg, cfg.data.train_split, train=True, batch_size=2, workers=0)
    batches = list(loader)
    assert len(batches) == 2  # 4 key frames, batch 2
    batch = batches[0]
    assert batch.images.shape == (2, 6, 3, 128, 192) and batch.cameras.valid.all()
    assert batch.maps.shape == (2, 5, *cfg.grid.seg.shape)
    assert all(b.shape[1] == 9 and len(b) == len(l) == len(a) for b, l, a in zip(batch.boxes, batch.labels, batch.attributes))
    assert torch.isfinite(batch.images).all() and batch.global_from_bev.shape == (2, 4, 4)
