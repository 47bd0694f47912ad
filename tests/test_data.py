"""The dataset against the devkit: projections, map targets, augmentations, collate, loader (the index cache: test_data_index.py)."""

from __future__ import annotations

import random
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from shapely.geometry import Point, box as shapely_box

from ego3rt.classes import MAP_CLASSES
from ego3rt.data import Batch, NuScenesDataset, build_loader, collate
from ego3rt.data.images import CAFFE_BGR_MEAN
from ego3rt.data.maps import map_patch
from ego3rt.geometry.boxes import box_corners
from ego3rt.geometry.transforms import transform_points
from test_data_world import CAMERAS, LOCATION, MARKER_CAM, OBJECTS, VERSION, bev_map_features, handmade_config, make_world


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_world(tmp_path_factory.mktemp("handmade"))


@pytest.fixture(scope="module")
def nusc(world: Path):
    from nuscenes.nuscenes import NuScenes

    return NuScenes(VERSION, str(world), verbose=False)


AUGMENTATIONS = {
    "identity": [],
    "default_scale": ["data.resize_hw=null"],  # resize_scale (0.9375, 1): 160x90 -> 150x90
    "nonuniform_resize": ["data.resize_hw=[90, 150]"],  # the official 1600 -> 1500 kind of resize
    "upscale_crop": ["data.resize_hw=[135, 240]", "data.crop_hw=[100, 200]"],
    "random_crop": ["data.resize_hw=[120, 200]", "data.crop_hw=[96, 160]", "data.random_crop=true"],
    "flip": ["data.flip_prob=1.0"],
    "crop_flip": ["data.resize_hw=[120, 200]", "data.crop_hw=[96, 160]", "data.random_crop=true", "data.flip_prob=1.0"],
    "jitter_up": ["data.resize_jitter=[1.1, 1.25]"],  # resized up, cut back at a random offset
    "jitter_down": ["data.resize_jitter=[0.7, 0.9]"],  # resized down, padded back
    "crop_jitter_flip": ["data.resize_hw=[120, 200]", "data.crop_hw=[96, 160]", "data.resize_jitter=[0.75, 1.3]",
                         "data.flip_prob=1.0"],
    # cut to a multiple of 32 instead of padded: 100x170 -> 96x160 (4 rows off the top, 5 columns off each side)
    "crop_to_divisor": ["data.resize_hw=[100, 170]", "data.to_divisor=crop"],
    "crop_to_divisor_random_flip": ["data.resize_hw=[100, 170]", "data.to_divisor=crop", "data.random_crop=true",
                                    "data.flip_prob=1.0"],
}


def _resized_hw(cfg) -> tuple[int, int]:
    """What the handmade 160x90 images are resized to under cfg (independent of ego3rt.data.images)."""
    if cfg.data.resize_hw is not None:
        return tuple(cfg.data.resize_hw)
    sx, sy = cfg.data.resize_scale
    return round(90 * sy), round(160 * sx)


def _kept_hw(cfg) -> tuple[int, int]:
    """The (H, W) of the image that is kept after resizing and cropping (before any padding)."""
    h, w = cfg.data.crop_hw or _resized_hw(cfg)
    if cfg.data.to_divisor == "crop":
        d = cfg.data.pad_divisor
        return h // d * d, w // d * d
    return h, w


def test_default_input_geometry_is_the_official_one() -> None:
    from ego3rt.config.schema import Config
    from ego3rt.data.images import plan_geometry

    geometry = plan_geometry((900, 1600), Config().data, train=False)
    assert geometry.resized_hw == (900, 1500) and geometry.padded_hw == (928, 1504) and (geometry.left, geometry.top) == (0, 0)
    k = torch.tensor([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(geometry.intrinsics(k), torch.tensor([[1266.4 * 0.9375, 0.0, 816.3 * 0.9375], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]], dtype=torch.float64))


def _pixels_and_depth(batch: Batch, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    pixels, depth, _ = batch.cameras.project(points[None].float())
    return pixels[0].double(), depth[0].double()


@pytest.mark.parametrize("name", ["identity", "default_scale", "nonuniform_resize", "upscale_crop", "crop_to_divisor"])
def test_gt_corners_project_like_the_devkit(world: Path, nusc, name: str) -> None:
    """Corners of the batch's boxes through the batch's CameraRig == devkit get_sample_data + view_points (1e-3 px)."""
    from nuscenes.utils.geometry_utils import BoxVisibility, view_points

    cfg = handmade_config(world, *AUGMENTATIONS[name])
    dataset = NuScenesDataset(cfg, "hm_train", train=False)
    assert len(dataset) == 2
    for i in range(len(dataset)):
        batch = collate([dataset[i]])
        record = dataset.records[i]
        corners = box_corners(batch.boxes[0].double()).reshape(-1, 3)  # m*8 3
        ours, depth = _pixels_and_depth(batch, corners)  # n m*8 2
        h, w = batch.cameras.image_size
        checked = 0
        for c, cam in enumerate(record["images"]):
            _, boxes, k = nusc.get_sample_data(cam["sample_data_token"], box_vis_level=BoxVisibility.NONE,
                                               selected_anntokens=record["annotation_tokens"])
            ref = np.concatenate([view_points(b.corners(), k, normalize=True)[:2].T for b in boxes])  # m*8 2
            ref_depth = np.concatenate([b.corners()[2] for b in boxes])
            geometry_ref = ref.copy()
            resized = _resized_hw(cfg)
            sx, sy = resized[1] / 160, resized[0] / 90
            crop = _kept_hw(cfg)
            top, left = resized[0] - crop[0], (resized[1] - crop[1]) // 2
            geometry_ref[:, 0] = ref[:, 0] * sx - left
            geometry_ref[:, 1] = ref[:, 1] * sy - top
            # in front of the camera and not absurdly far outside the image (float32 rig: relative error ~1e-7)
            front = (ref_depth > 0.1) & (np.abs(geometry_ref[:, 0] - w / 2) < 1.5 * w) & (np.abs(geometry_ref[:, 1] - h / 2) < 1.5 * h)
            checked += int(front.sum())
            np.testing.assert_allclose(depth[c].numpy()[front], ref_depth[front], atol=1e-4)
            np.testing.assert_allclose(ours[c].numpy()[front], geometry_ref[front], atol=1e-3)
        assert checked >= 16, "the cameras should see some boxes"
        assert (h, w) == (-(-crop[0] // 32) * 32, -(-crop[1] // 32) * 32)


def test_boxes_are_filtered_and_labelled_as_the_devkit(world: Path) -> None:
    from nuscenes.eval.detection.utils import category_to_detection_name

    from ego3rt.classes import ATTRIBUTE_INDEX, CLASS_INDEX

    dataset = NuScenesDataset(handmade_config(world), "hm_train", train=False)
    sample = dataset[0]
    kept = [o for o in OBJECTS if o[7]]
    assert sample.boxes.shape == (len(kept), 9) and sample.boxes.dtype == torch.float32
    assert sample.labels.tolist() == [CLASS_INDEX[category_to_detection_name(o[0])] for o in kept]
    assert sample.attributes.tolist() == [ATTRIBUTE_INDEX[o[4]] if o[4] else -1 for o in kept]
    # Sample 0's BEV frame is the frame the objects were placed in: positions, (l, w, h), yaw read back exactly.
    expected = torch.tensor([[*o[1], o[2][1], o[2][0], o[2][2], o[3]] for o in kept], dtype=torch.float32)
    torch.testing.assert_close(sample.boxes[:, :7], expected, atol=1e-4, rtol=0)
    velocity = sample.boxes[:, 7:]
    assert torch.isnan(velocity[2]).all()  # the barrier has one annotation: the devkit gives NaN
    torch.testing.assert_close(velocity[0].norm(), torch.tensor(2.0), atol=1e-4, rtol=0)
    torch.testing.assert_close(velocity[1], torch.zeros(2), atol=1e-5, rtol=0)


def test_map_targets_equal_get_map_mask_and_the_drawn_geometry(world: Path) -> None:
    from nuscenes.map_expansion.map_api import NuScenesMap

    cfg = handmade_config(world)
    dataset = NuScenesDataset(cfg, "hm_train", train=False)
    sample = dataset[0]  # its BEV frame is the frame the map was drawn in
    grid = cfg.grid.seg
    assert sample.maps.shape == (len(MAP_CLASSES), *grid.shape)
    assert set(sample.maps.unique().tolist()) <= {0.0, 1.0}
    # 1. The devkit's get_map_mask on the documented patch: ego yaw, centred half a cell forward-left.
    pose = sample.global_from_bev.numpy()
    yaw = np.degrees(np.arctan2(pose[1, 0], pose[0, 0]))
    centre = pose[:2, :2] @ np.array([grid.resolution / 2, grid.resolution / 2]) + pose[:2, 3]
    patch = (centre[0], centre[1], grid.y_max - grid.y_min, grid.x_max - grid.x_min)
    used_patch, used_angle = map_patch(pose, grid)
    np.testing.assert_allclose(used_patch, patch, atol=1e-9)
    np.testing.assert_allclose(used_angle, yaw, atol=1e-9)
    patch = used_patch  # bit-identical, so that edges exactly on a pixel centre round the same way
    nusc_map = NuScenesMap(str(world), LOCATION)
    polygons = nusc_map.get_map_mask(patch, yaw, ["drivable_area", "ped_crossing", "walkway", "carpark_area"], canvas_size=grid.shape)
    assert torch.equal(sample.maps[:4], torch.from_numpy(polygons).float())
    # 2. The drawing itself: a cell centre well inside (outside) a polygon is 1 (0), in [iy, ix] order.
    features = bev_map_features()
    centres = grid.cell_centres().numpy()
    for c, name in enumerate(MAP_CLASSES[:4]):
        shape = shapely_box(*features[name][0]) if len(features[name]) == 1 else shapely_box(*features[name][0]).union(shapely_box(*features[name][1]))
        checked = 0
        for iy in range(0, grid.shape[0], 3):
            for ix in range(0, grid.shape[1], 3):
                x, y = centres[iy, ix]
                point = Point(x, y)
                if shape.boundary.distance(point) > grid.resolution:
                    assert sample.maps[c, iy, ix] == float(shape.contains(point)), (name, x, y)
                    checked += 1
        assert checked > 100
    # 3. Dividers: every piece of the road divider clipped in two (the shapely-2 crash case) is drawn.
    dividers = sample.maps[4]
    try:
        reference = nusc_map.get_map_mask(patch, yaw, ["road_divider", "lane_divider"], canvas_size=grid.shape).max(0)
    except TypeError:  # devkit 1.2.0 + shapely 2: 'MultiLineString' object is not iterable
        reference = None
    if reference is not None:
        assert torch.equal(dividers, torch.from_numpy(reference).float())
    lane = nusc_map.get_map_mask(patch, yaw, ["lane_divider"], canvas_size=grid.shape)[0]
    assert (dividers >= torch.from_numpy(lane).float()).all() and lane.sum() > 0
    col_of = lambda x: int((x - grid.x_min) / grid.resolution)  # noqa: E731
    row_of = lambda y: int((y - grid.y_min) / grid.resolution)  # noqa: E731
    for x in (-10.0, 10.0):
        for y in (4.0, 8.0, 12.0, 15.0):
            assert dividers[row_of(y) - 1:row_of(y) + 2, col_of(x) - 1:col_of(x) + 2].max() == 1, (x, y)
    assert dividers[row_of(-12.0), col_of(0.0)] == 0 and dividers[row_of(12.0), col_of(0.0)] == 0


def _marker_centroid(image: torch.Tensor, normalization: str, hw: tuple[int, int]) -> tuple[float, float]:
    """(u, v) centroid of the bright disc above the background in a normalised (3, H, W) image (centres at i + 0.5)."""
    gray = (image + torch.tensor(CAFFE_BGR_MEAN)[:, None, None]).mean(0) if normalization == "caffe" else image.mean(0)
    gray = gray[: hw[0], : hw[1]]  # the padding is not part of the picture
    content = (image[:, : hw[0], : hw[1]] != 0).any(0)  # an image resized down (jitter) is padded inside hw
    gray = gray[: int(content.any(1).sum()), : int(content.any(0).sum())]
    h, w = gray.shape
    background = gray.median()
    weight = (gray - background).clamp(min=0)
    weight[weight < 0.02 * weight.max()] = 0  # JPEG-free PNG, but photometric noise
    v, u = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
    return float((weight * u).sum() / weight.sum()), float((weight * v).sum() / weight.sum())


@pytest.mark.parametrize("name", list(AUGMENTATIONS))
@pytest.mark.parametrize("train", [False, True])
def test_images_boxes_and_maps_stay_consistent_under_augmentation(world: Path, name: str, train: bool) -> None:
    """The marker seen in the augmented image sits where the batch's rig projects it; BEV targets are untouched."""
    random.seed(0)
    cfg = handmade_config(world, *AUGMENTATIONS[name])
    reference = NuScenesDataset(handmade_config(world), "hm_train", train=False)[1]
    sample = NuScenesDataset(cfg, "hm_train", train=train)[1]
    batch = collate([sample])
    marker = torch.tensor(MARKER_CAM, dtype=torch.float32)
    for c in range(len(CAMERAS)):
        marker_bev = transform_points(batch.cameras.ego_from_cam[0, c], marker[None])  # 1 3
        pixels, _, visible = batch.cameras.project(marker_bev[None])
        assert visible[0, c, 0]
        u, v = _marker_centroid(batch.images[0, c], cfg.data.normalization, _kept_hw(cfg))
        assert abs(u - float(pixels[0, c, 0, 0])) < 0.1 and abs(v - float(pixels[0, c, 0, 1])) < 0.1, (c, u, v, pixels[0, c, 0])
    torch.testing.assert_close(sample.boxes, reference.boxes, equal_nan=True)
    assert torch.equal(sample.maps, reference.maps)
    torch.testing.assert_close(sample.cameras.ego_from_cam, reference.cameras.ego_from_cam)
    mirrored = train and "data.flip_prob=1.0" in AUGMENTATIONS[name]
    assert bool((batch.cameras.intrinsics[0, :, 0, 0] < 0).all()) == mirrored  # mirrored images have fx < 0


def test_to_divisor_crop_cuts_instead_of_padding() -> None:
    """"crop" keeps the largest multiple of pad_divisor inside the image, bottom centre, and pads nothing."""
    from ego3rt.config.schema import Config
    from ego3rt.data.images import plan_geometry

    demo = replace(Config().data, resize_scale=(1.0, 1.0), to_divisor="crop")
    geometry = plan_geometry((198, 352), demo, train=False)  # the synthetic demo world's images
    assert (geometry.cropped_hw, geometry.padded_hw, geometry.top, geometry.left) == ((192, 352), (192, 352), 6, 0)
    padded = plan_geometry((198, 352), replace(demo, to_divisor="pad"), train=False)
    assert (padded.cropped_hw, padded.padded_hw, padded.top) == ((198, 352), (224, 352), 0)
    official = plan_geometry((900, 1600), replace(Config().data, to_divisor="crop"), train=False)  # 1500x900, cut
    assert (official.cropped_hw, official.padded_hw, official.top, official.left) == ((896, 1472), (896, 1472), 4, 14)
    k = torch.tensor([[276.0, 0.0, 176.0], [0.0, 276.0, 99.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    torch.testing.assert_close(geometry.intrinsics(k)[1, 2], torch.tensor(93.0, dtype=torch.float64))  # cy - 6 rows
    with pytest.raises(ValueError, match="to_divisor: crop needs an image of at least pad_divisor"):
        replace(demo, resize_hw=(20, 300))
    from ego3rt.errors import UserError

    with pytest.raises(UserError, match=r"data.to_divisor: crop: the image \[20, 37\] \(H, W\) is smaller than data.pad_divisor 32"):
        plan_geometry((20, 37), demo, train=False)


def test_flip_mirrors_the_pixels_and_draws_only_when_on(world: Path) -> None:
    """A mirrored training image is the unmirrored one reversed left-right; flip_prob 0 draws nothing from the rng."""
    from ego3rt.data.images import plan_geometry

    cfg = handmade_config(world, "data.photometric=false", "data.resize_hw=[90, 150]")  # padded to 96x160
    plain = NuScenesDataset(cfg, "hm_train", train=True)[1]
    flipped = NuScenesDataset(handmade_config(world, "data.photometric=false", "data.resize_hw=[90, 150]",
                                              "data.flip_prob=1.0"), "hm_train", train=True)[1]
    w = _resized_hw(cfg)[1]
    assert plain.images.shape[-1] > w  # padded on the right: the padding stays where it is
    assert torch.equal(flipped.images[..., w:], plain.images[..., w:])
    assert torch.equal(flipped.images[..., :w], plain.images[..., :w].flip(-1))
    cfg = handmade_config(world, "data.flip_prob=0.3").data
    rng = random.Random(3)
    draws = [plan_geometry((90, 160), cfg, train=True, rng=rng).flip for _ in range(4000)]
    assert abs(np.mean(draws) - 0.3) < 0.03
    assert not any(plan_geometry((90, 160), cfg, train=False, rng=rng).flip for _ in range(100))
    off, rng = handmade_config(world).data, random.Random(3)
    plan_geometry((90, 160), off, train=True, rng=rng)
    assert rng.random() == random.Random(3).random()  # nothing drawn: runs without the flip stay bit-identical


def test_resize_jitter_draws_a_scale_per_image_keeps_the_shapes_and_draws_only_when_on(world: Path) -> None:
    """Each training image gets its own s ~ U(low, high) (the intrinsics' fx is s times evaluation's),
    the batch shape is evaluation's whatever the draw, and an image resized down is padded with zeros."""
    from ego3rt.data.images import plan_geometry

    base = handmade_config(world, "data.photometric=false")
    cfg = handmade_config(world, "data.photometric=false", "data.resize_jitter=[0.7, 1.3]")
    plain = NuScenesDataset(base, "hm_train", train=False)[1]
    random.seed(5)
    scales = []
    for _ in range(6):
        sample = NuScenesDataset(cfg, "hm_train", train=True)[1]
        assert sample.images.shape == plain.images.shape
        scales += (sample.cameras.intrinsics[0, :, 0, 0] / plain.cameras.intrinsics[0, :, 0, 0]).tolist()
    assert min(scales) >= 0.69 and max(scales) <= 1.31 and max(scales) - min(scales) > 0.3
    assert len({round(s, 3) for s in scales}) > len(scales) // 2  # drawn per image, not per sample
    rng = random.Random(2)
    geometries = [plan_geometry((90, 160), cfg.data, train=True, rng=rng) for _ in range(2000)]
    factors = np.array([g.resized_hw[1] / 160 for g in geometries])
    assert abs(factors.mean() - 1.0) < 0.01 and abs(np.mean(factors < 0.85) - 0.25) < 0.04
    assert all(g.padded_hw == (96, 160) and g.cropped_hw == (min(90, g.resized_hw[0]), min(160, g.resized_hw[1]))
               for g in geometries)
    small = next(g for g in geometries if g.resized_hw[1] < 150)
    image = np.full((90, 160, 3), 200, np.uint8)
    out = small.apply(image)
    assert out.shape[:2] == small.resized_hw and (out == 200).all()
    assert plan_geometry((90, 160), cfg.data, train=False, rng=rng).resized_hw == (90, 160)  # evaluation: never
    rng = random.Random(3)
    plan_geometry((90, 160), base.data, train=True, rng=rng)
    assert rng.random() == random.Random(3).random()  # off: nothing drawn, runs without it stay bit-identical


def test_collate_pads_different_camera_counts_with_the_mask(world: Path) -> None:
    three = NuScenesDataset(handmade_config(world), "hm_train", train=False)[0]
    two = NuScenesDataset(handmade_config(world, "data.cameras=[CAM_BACK, CAM_FRONT]"), "hm_val", train=False)[1]
    batch = collate([two, three])
    assert batch.images.shape == (2, 3, 3, 96, 160)
    assert batch.cameras.valid.tolist() == [[True, True, False], [True, True, True]]
    assert (batch.images[0, 2] == 0).all() and torch.equal(batch.images[0, :2], two.images)
    assert torch.equal(batch.cameras.intrinsics[0, 2], torch.eye(3)) and torch.equal(batch.cameras.ego_from_cam[0, 2], torch.eye(4))
    assert batch.camera_names == [["CAM_BACK", "CAM_FRONT"], list(CAMERAS)]
    assert batch.sample_tokens == [two.sample_token, three.sample_token] and batch.global_from_bev.dtype == torch.float64
    assert [len(b) for b in batch.boxes] == [len(two.boxes), len(three.boxes)]
    _, _, visible = batch.cameras.project(torch.tensor([[[0.0, 0.0, 10.0]]] * 2))
    assert not visible[0, 2].any()
    moved = batch.to("cpu")
    assert isinstance(moved, Batch) and moved.maps.shape == (2, 5, 80, 80)


def test_loader_batches_every_sample_once_with_workers(world: Path) -> None:
    cfg = handmade_config(world)
    loader = build_loader(cfg, "hm_val", train=False, batch_size=2, workers=2)
    tokens = [t for batch in loader for t in batch.sample_tokens]
    assert sorted(tokens) == ["s10", "s11"]
    train = build_loader(cfg, "hm_train", train=True, batch_size=1, workers=0, seed=3)
    again = build_loader(cfg, "hm_train", train=True, batch_size=1, workers=0, seed=3)
    assert [b.sample_tokens for b in train] == [b.sample_tokens for b in again]
    from ego3rt.data.loader import EpochShuffle

    assert isinstance(train.sampler.sampler, EpochShuffle)  # no distributed group here: shuffled per (seed, epoch)


def test_root_without_maps_gives_no_map_targets(tmp_path: Path) -> None:
    import shutil

    root = make_world(tmp_path)
    shutil.rmtree(root / "maps" / "expansion")
    with pytest.warns(UserWarning, match="no map expansion"):
        dataset = NuScenesDataset(handmade_config(root), "hm_train", train=False)
    assert dataset[0].maps is None and collate([dataset[0], dataset[1]]).maps is None


def test_workers_are_seeded_so_training_batches_repeat(world: Path) -> None:
    """Same seed, same photometric draws in the workers; another seed, other draws."""
    cfg = handmade_config(world)

    def images(seed: int) -> list[torch.Tensor]:
        return [b.images for b in build_loader(cfg, "hm_train", train=True, batch_size=1, workers=1, seed=seed)]

    first, again, other = images(5), images(5), images(6)
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    assert not all(torch.equal(a, b) for a, b in zip(first, other))


def test_augmentation_does_not_depend_on_the_workers(world: Path) -> None:
    """0 workers, or 2 persistent ones: the same crops and photometric draws per epoch; a new epoch draws anew."""
    cfg = handmade_config(world, "data.crop_hw=[80, 144]", "data.random_crop=true", "data.photometric=true")

    def epochs(workers: int) -> list[list[torch.Tensor]]:
        loader = build_loader(cfg, "hm_train", train=True, batch_size=1, workers=workers, seed=5)
        out = []
        for epoch in range(2):
            loader.sampler.set_epoch(epoch)
            out.append([torch.cat([b.images.flatten(), b.cameras.intrinsics.flatten()]) for b in loader])
        return out

    serial, parallel = epochs(0), epochs(2)
    for a, b in zip(serial, parallel):
        assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not all(torch.equal(x, y) for x, y in zip(*serial))


def test_distributed_sampler_under_an_initialised_group(world: Path) -> None:
    import socket

    import torch.distributed as dist
    from torch.utils.data import DistributedSampler

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=0, world_size=1)
    try:
        loader = build_loader(handmade_config(world), "hm_train", train=True, batch_size=1, workers=0, distributed=True)
        assert isinstance(loader.sampler.sampler, DistributedSampler)  # inside AugmentationSeeds
        loader.sampler.set_epoch(1)
        assert sorted(t for b in loader for t in b.sample_tokens) == ["s00", "s01"]
    finally:
        dist.destroy_process_group()
    from ego3rt.errors import UserError

    with pytest.raises(UserError, match="not initialised"):
        build_loader(handmade_config(world), "hm_train", train=True, batch_size=1, distributed=True)


def test_collate_pads_different_image_sizes(world: Path) -> None:
    small = NuScenesDataset(handmade_config(world), "hm_train", train=False)[0]  # 96 x 160
    large = NuScenesDataset(handmade_config(world, "data.pad_divisor=64"), "hm_train", train=False)[1]  # 128 x 192
    batch = collate([small, large])
    assert batch.images.shape == (2, 3, 3, 128, 192) and batch.cameras.image_size == (128, 192)
    assert torch.equal(batch.images[0, :, :, :96, :160], small.images)
    assert (batch.images[0, :, :, 96:] == 0).all() and (batch.images[0, :, :, :, 160:] == 0).all()
    torch.testing.assert_close(batch.cameras.intrinsics[0], small.cameras.intrinsics[0])  # padding keeps the intrinsics
    single = collate([small])
    assert single.images.shape == (1, 3, 3, 96, 160) and torch.equal(single.images[0], small.images)


def test_dataset_pickles_without_the_map_data(world: Path) -> None:
    """spawn / forkserver workers receive the dataset pickled: the masks are reopened, not copied."""
    import pickle

    dataset = NuScenesDataset(handmade_config(world), "hm_train", train=False)
    again = pickle.loads(pickle.dumps(dataset))
    assert isinstance(again.index.maps, np.memmap) and again.index.maps.filename == dataset.index.maps.filename
    assert torch.equal(again[1].maps, dataset[1].maps) and torch.equal(again[1].images, dataset[1].images)


def test_min_train_visibility_leaves_out_hidden_boxes_in_training_only(tiny_world, tmp_path: Path) -> None:
    from ego3rt.config import load_run_config
    from ego3rt.data.tables import open_nuscenes

    base = [f"data.dataroot={tiny_world.dataroot}", f"data.version={tiny_world.version}", f"data.cache_dir={tmp_path}"]
    nusc = open_nuscenes(tiny_world.dataroot, tiny_world.version)
    rank = {v["token"]: ["v0-40", "v40-60", "v60-80", "v80-100"].index(v["level"]) + 1 for v in nusc.visibility}
    everything = NuScenesDataset(load_run_config("tiny", base), "synth_train", train=False)
    levels = []
    for i in range(len(everything)):
        record = everything.index.records[i]
        expected = [rank[nusc.get("sample_annotation", t)["visibility_token"]] for t in record["annotation_tokens"]]
        assert record["visibility"].tolist() == expected  # the levels of the devkit's tables, box by box
        levels += expected
    assert min(levels) == 1 and max(levels) == 4  # the tiny world has hidden and fully visible boxes
    strict = load_run_config("tiny", [*base, "data.min_train_visibility=3", "data.photometric=false"])
    train = NuScenesDataset(strict, "synth_train", train=True)
    val = NuScenesDataset(strict, "synth_train", train=False)
    for i in range(len(train)):
        visible = everything.index.records[i]["visibility"] >= 3
        torch.testing.assert_close(train[i].boxes, everything[i].boxes[visible])
        assert torch.equal(train[i].labels, everything[i].labels[visible])
        torch.testing.assert_close(val[i].boxes, everything[i].boxes)  # evaluation keeps every box
