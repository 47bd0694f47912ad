"""Images into the model: the photometric distortion (mmdet's steps, CPU and GPU kernels), normalisation styles, raw uint8 images."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from ego3rt.data import NuScenesDataset, collate
from test_data_world import handmade_config, make_world


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_world(tmp_path_factory.mktemp("handmade"))


def test_photometric_distortion_changes_pixels_not_geometry(world: Path) -> None:
    random.seed(1)  # the distortion draws from Python's generator, seeded per loader worker
    cfg = handmade_config(world)
    plain = NuScenesDataset(cfg, "hm_train", train=False)[0]
    distorted = NuScenesDataset(cfg, "hm_train", train=True)[0]
    assert not torch.equal(plain.images, distorted.images)
    assert distorted.images.shape == plain.images.shape and (distorted.images[:, :, 90:] == 0).all()
    torch.testing.assert_close(plain.cameras.intrinsics, distorted.cameras.intrinsics)
    off = NuScenesDataset(handmade_config(world, "data.photometric=false"), "hm_train", train=True)[0]
    assert torch.equal(plain.images, off.images)


def test_normalisation_styles(world: Path) -> None:
    caffe = NuScenesDataset(handmade_config(world), "hm_train", train=False)[0].images
    imagenet = NuScenesDataset(handmade_config(world, "data.normalization=imagenet"), "hm_train", train=False)[0].images
    # background grey 60 (R = G = B): caffe gives 60 - BGR mean, imagenet (60/255 - mean) / std (RGB)
    torch.testing.assert_close(caffe[0, :, 0, 0], torch.tensor([60 - 103.53, 60 - 116.28, 60 - 123.675]), atol=1.0, rtol=0)
    expected = (60 / 255 - torch.tensor([0.485, 0.456, 0.406])) / torch.tensor([0.229, 0.224, 0.225])
    torch.testing.assert_close(imagenet[0, :, 0, 0], expected, atol=0.02, rtol=0)
    assert (caffe[:, :, 90:] == 0).all()  # padding rows 90..95 are zero


def test_photometric_steps_follow_mmdet() -> None:
    """Brightness alone adds a constant; hue alone keeps grey pixels grey and rotates a red one; all stay in [0, 255]."""
    from types import SimpleNamespace

    from ego3rt.data.raw_images import draw_photometric, photometric

    image = torch.tensor([[[255.0, 128.0]], [[0.0, 128.0]], [[0.0, 128.0]]])  # 3 h w RGB: a red and a grey pixel
    cfg = SimpleNamespace(brightness=32.0, contrast=0.5, saturation=0.5, hue=18.0)

    class Draws(random.Random):
        """random() answers in order (< 0.5 means 'apply'); uniform() returns the top of the range."""

        def __init__(self, answers):
            super().__init__(0)
            self.answers = list(answers)

        def random(self):
            return self.answers.pop(0)

        def uniform(self, a, b):
            return b

    def distort(answers, rgb: bool = True) -> torch.Tensor:
        params = torch.tensor([[draw_photometric(cfg, Draws(answers))]])  # 1 1 5
        x = image if rgb else image.flip(0)
        out = photometric(x[None, None], params, rgb_order=rgb)[0, 0]
        return out if rgb else out.flip(0)

    brighter = distort([0.1, 0.9, 0.9, 0.9, 0.9])  # brightness only (+32)
    torch.testing.assert_close(brighter[:, 0, 1], torch.full((3,), 160.0))
    hue = distort([0.9, 0.9, 0.9, 0.1, 0.9])  # hue only (+18 deg), contrast last: no
    torch.testing.assert_close(hue[:, 0, 1], torch.full((3,), 128.0))
    r, g, b = hue[:, 0, 0].tolist()
    assert r == pytest.approx(255) and b == pytest.approx(0, abs=1e-4) and g == pytest.approx(255 * 18 / 60)
    torch.testing.assert_close(distort([0.9, 0.9, 0.9, 0.1, 0.9], rgb=False), hue)  # the same in BGR
    both = distort([0.1, 0.1, 0.1, 0.9, 0.9])  # brightness + 32 then contrast * 1.5, saturating
    torch.testing.assert_close(both[:, 0, 1], torch.full((3,), 240.0))
    torch.testing.assert_close(both[:, 0, 0], torch.tensor([255.0, 48.0, 48.0]))
    untouched = distort([0.9, 0.9, 0.9, 0.9, 0.9])
    assert torch.equal(untouched, image)  # no HSV round trip when no HSV step is drawn
    for seed in range(8):
        params = torch.tensor([[draw_photometric(cfg, random.Random(seed))]])
        out = photometric(image[None, None], params, rgb_order=True)
        assert out.shape == (1, 1, 3, 1, 2) and out.min() >= 0 and out.max() <= 255


def test_hsv_round_trip_is_the_identity() -> None:
    from ego3rt.data.raw_images import hsv_to_rgb, rgb_to_hsv

    rgb = torch.randint(0, 256, (2, 3, 17, 19)).float()
    rgb[0, :, 0, 0] = torch.tensor([255.0, 0.0, 0.0])
    rgb[0, :, 0, 1] = 77.0  # grey: no hue
    torch.testing.assert_close(hsv_to_rgb(*rgb_to_hsv(rgb)), rgb, atol=1e-3, rtol=0)


@pytest.mark.parametrize("style", ["caffe", "imagenet"])
def test_the_gpu_and_cpu_kernels_of_the_photometric_distortion_agree(style: str) -> None:
    from types import SimpleNamespace

    from ego3rt.data.raw_images import RawImages, draw_photometric

    cfg = SimpleNamespace(brightness=32.0, contrast=0.5, saturation=0.5, hue=18.0)
    generator = torch.Generator().manual_seed(0)
    pixels = torch.randint(0, 256, (2, 3, 20, 24, 3), dtype=torch.uint8, generator=generator)
    pixels[1, 2] = 0  # a missing camera
    content = torch.tensor([[[20, 24], [17, 24], [20, 19]], [[20, 24], [11, 13], [0, 0]]])
    for b in range(2):
        for n in range(3):
            h, w = content[b, n].tolist()
            pixels[b, n, h:] = 0
            pixels[b, n, :, w:] = 0
    params = torch.tensor([[draw_photometric(cfg, random.Random(10 * b + n)) for n in range(3)] for b in range(2)])
    raw = RawImages(pixels, content, params, style)
    gpu, cpu = raw.finish("torch"), raw.finish("opencv")
    assert gpu.shape == cpu.shape == (2, 3, 3, 20, 24) and (cpu[1, 2] == 0).all() and (cpu[0, 1, :, 17:] == 0).all()
    tolerance = 1e-2 if style == "caffe" else 1e-4  # a hundredth of a grey level
    torch.testing.assert_close(gpu, cpu, atol=tolerance, rtol=0)


def test_raw_images_finished_on_the_device_equal_the_finished_samples(world: Path) -> None:
    """Without photometric draws, uint8 images finished by Batch.to are the float images of a plain dataset, bit for bit."""
    for extra in (("data.photometric=false",), ("data.normalization=imagenet", "data.photometric=false")):
        cfg = handmade_config(world, *extra)
        plain = NuScenesDataset(cfg, "hm_train", train=True)
        raw = NuScenesDataset(cfg, "hm_train", train=True, raw_images=True)
        a = collate([plain[(0, 7)], plain[(1, 8)]])
        b = collate([raw[(0, 7)], raw[(1, 8)]])
        assert b.images is None and b.raw.pixels.dtype == torch.uint8
        assert torch.equal(b.to("cpu").images, a.images)
    cfg = handmade_config(world)  # photometric on: the same draws give the same images either way
    assert torch.equal(NuScenesDataset(cfg, "hm_train", train=True, raw_images=True)[(0, 7)].to("cpu").images,
                       NuScenesDataset(cfg, "hm_train", train=True)[(0, 7)].images)


def test_normalize_into_equals_normalize() -> None:
    from ego3rt.data.images import normalize, normalize_into

    image = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    for style in ("caffe", "imagenet"):
        out = torch.zeros(3, 8, 9)
        normalize_into(out, image, style)
        torch.testing.assert_close(out[:, :5, :7], normalize(torch.from_numpy(image).permute(2, 0, 1), style))
        assert (out[:, 5:] == 0).all() and (out[:, :, 7:] == 0).all()
