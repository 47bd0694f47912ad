"""The training loader: epochs do not depend on the workers or on a restart; a worker's bad input is one line."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from ego3rt.config import load_run_config
from ego3rt.data import build_loader
from ego3rt.errors import UserError


def _config(world, *overrides: str):
    return load_run_config("tiny", [f"data.dataroot={world.dataroot}", f"data.version={world.version}",
                                    "data.cameras=[CAM_FRONT]", "data.resize_hw=[56, 100]", "data.photometric=true",
                                    *overrides])


def _epoch(loader, epoch: int) -> list[tuple[list[str], torch.Tensor]]:
    """One epoch as the training loop draws it (set_epoch, then the loader's generator reseeded)."""
    loader.sampler.set_epoch(epoch)
    loader.generator.manual_seed(1000 + epoch)
    return [(batch.sample_tokens, batch.images) for batch in loader]


def _same(a, b) -> bool:
    return len(a) == len(b) and all(ta == tb and torch.equal(ia, ib) for (ta, ia), (tb, ib) in zip(a, b))


@pytest.mark.parametrize("workers", [0, 1, 2])
def test_a_fresh_loader_at_epoch_k_gives_what_a_persistent_one_gives(tiny_world, workers: int) -> None:
    """What a resumed process sees in epoch k (a new loader) is what the uninterrupted one saw (its loader's k-th epoch),
    every random draw of the images (photometric, resize jitter, mirror) included."""
    cfg = _config(tiny_world, "data.resize_jitter=[0.8, 1.25]", "data.flip_prob=0.5")
    straight = build_loader(cfg, "synth_train", train=True, batch_size=1, workers=workers, seed=3)
    epochs = [_epoch(straight, epoch) for epoch in range(3)]
    for epoch in (1, 2):
        fresh = build_loader(cfg, "synth_train", train=True, batch_size=1, workers=workers, seed=3)
        assert _same(_epoch(fresh, epoch), epochs[epoch]), f"epoch {epoch} differs after a restart"
    serial = build_loader(cfg, "synth_train", train=True, batch_size=1, workers=0, seed=3)
    assert all(_same(_epoch(serial, epoch), epochs[epoch]) for epoch in range(3))  # and the workers do not matter
    assert len({tuple(t for tokens, _ in epoch for t in tokens) for epoch in epochs}) > 1  # epochs are shuffled anew


@pytest.mark.parametrize("train", [True, False])
def test_bad_image_loaded_by_a_subprocess_is_one_line(tiny_world, tmp_path: Path, train: bool) -> None:
    import shutil

    root = tmp_path / "world"
    shutil.copytree(tiny_world.dataroot, root, ignore=shutil.ignore_patterns(".ego3rt_cache"))
    cfg = load_run_config("tiny", [f"data.dataroot={root}", f"data.version={tiny_world.version}",
                                   "data.cameras=[CAM_FRONT]", "data.resize_hw=[56, 100]"])
    loader = build_loader(cfg, "synth_train", train=train, batch_size=2, workers=1)
    image = sorted((root / "samples" / "CAM_FRONT").glob("*.jpg"))[0]
    image.write_bytes(image.read_bytes()[:600])  # after indexing: the header is fine, the data is cut
    with pytest.raises(UserError) as info:
        for _ in loader:
            pass
    message = str(info.value)
    assert "\n" not in message and "Traceback" not in message and "DataLoader" not in message
    assert message.startswith(f"{image}: corrupt image")


def test_a_worker_gets_everything_pickled(tiny_world) -> None:
    """Workers started with spawn / forkserver (macOS's default, or under a spawned parent) receive the
    dataset, collate and init functions pickled: none may be a closure."""
    import pickle

    loader = build_loader(_config(tiny_world), "synth_train", train=True, batch_size=2, workers=1)
    for part in (loader.dataset, loader.collate_fn, loader.worker_init_fn):
        pickle.loads(pickle.dumps(part))
