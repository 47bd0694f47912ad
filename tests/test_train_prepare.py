"""Before training starts: indices built once (or required), no devkit database held; resume skips at the sampler."""

from __future__ import annotations

import multiprocessing
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tests.train_helpers import crashing_at_step
import torch
from torch.utils.data import DistributedSampler

from ego3rt.config import load_run_config
from ego3rt.data.dataset import NuScenesDataset
from ego3rt.data.index import find_index, load_index
from ego3rt.data.loader import AugmentationSeeds, EpochShuffle, default_workers
from ego3rt.errors import UserError
from tests.test_data_world import OVERRIDES, make_world
from tests.test_train_real import SMALL


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_world(tmp_path_factory.mktemp("handmade"))


def _cfg(world: Path, cache: Path, *extra: str):
    return load_run_config("tiny", [*SMALL, f"data.dataroot={world}", f"data.cache_dir={cache}", *extra])


class _Sized:
    def __init__(self, n: int) -> None:
        self.n = n

    def __len__(self) -> int:
        return self.n


@pytest.mark.parametrize("inner", ["shuffle", "distributed"])
def test_a_start_skips_draws_without_changing_the_order_or_the_seeds(inner: str) -> None:
    def sampler():
        if inner == "shuffle":
            return EpochShuffle(11, seed=5)
        return DistributedSampler(_Sized(11), num_replicas=2, rank=1, shuffle=True, seed=5, drop_last=True)

    full, skipped = AugmentationSeeds(sampler(), seed=5, rank=1), AugmentationSeeds(sampler(), seed=5, rank=1)
    full.set_epoch(3)
    skipped.set_epoch(3, start=4)
    everything = list(full)
    assert list(skipped) == everything[4:]  # the same (index, seed) pairs at the same positions
    assert list(skipped) == everything  # the start holds for one iteration only


def test_resume_loads_only_the_samples_still_to_train(world: Path, tmp_path: Path, monkeypatch) -> None:
    """3 steps of 1 sample over a 2-sample split; stopped after step 3's checkpoint (mid epoch 1): the
    resumed run loads the one remaining sample of epoch 1, not the one it trained on, and ends identical."""
    from ego3rt.train.checkpoint import load_checkpoint
    from ego3rt.train.loop import train
    from ego3rt.train.parts import ego3rt_parts

    cfg = _cfg(world, tmp_path / "cache", "train.max_steps=4", "train.checkpoint_every=1", "train.eval_every=0",
               "data.photometric=true", "train.augment.enabled=true")
    train(cfg, tmp_path / "straight")
    parts = ego3rt_parts()
    with pytest.raises(RuntimeError, match="killed"):
        train(cfg, tmp_path / "resumed", parts=crashing_at_step(parts, 4))
    assert load_checkpoint(tmp_path / "resumed" / "last")[1]["step"] == 3
    loaded = []
    original = NuScenesDataset.load
    monkeypatch.setattr(NuScenesDataset, "load", lambda self, i, rng=None: loaded.append(i) or original(self, i, rng))
    train(cfg, tmp_path / "resumed", resume=True)
    assert len(loaded) == 1  # step 4 only: the sample of step 3 is skipped at the sampler
    a = load_checkpoint(tmp_path / "straight" / "last")[1]["model"]
    b = load_checkpoint(tmp_path / "resumed" / "last")[1]["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def _build(args: tuple[str, str]) -> bool:
    world, cache = args
    torch.set_num_threads(1)
    return load_index(_cfg(Path(world), Path(cache)), "hm_train").built


def test_processes_needing_the_same_index_build_it_once(world: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    with multiprocessing.get_context("fork").Pool(3) as pool:
        built = pool.map(_build, [(str(world), str(cache))] * 3)
    assert sorted(built) == [False, False, True]
    assert [p.name for p in cache.iterdir()] == [load_index(_cfg(world, cache), "hm_train").path.name]  # no lock left


def test_index_required_names_the_command_to_run(world: Path, tmp_path: Path, capsys) -> None:
    from ego3rt.cli import main

    cache = tmp_path / "cache"
    cfg = _cfg(world, cache, "data.index_required=true")
    with pytest.raises(UserError) as caught:
        load_index(cfg, "hm_train")
    message = str(caught.value)
    assert message.startswith("data.index_required: no index of split 'hm_train'") and "ego3rt index --data" in message
    sets = [a for item in [*SMALL, f"data.cache_dir={cache}", "train.max_steps=1", "train.eval_every=1"] for a in ("--set", item)]
    train = ["train", "--config", "tiny", "--data", str(world), "--out", str(tmp_path / "run"), *sets]
    assert main([*train, "--set", "data.index_required=true"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: data.index_required: no index of split 'hm_train'") and "\n" not in err
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir())
    index_sets = [a for item in [*OVERRIDES, "data.resize_hw=[64, 112]", "grid.det_resolution=2.0",
                                 "grid.seg_resolution=1.0", f"data.cache_dir={cache}"] for a in ("--set", item)]
    assert main(["index", "--data", str(world), "--config", "tiny", *index_sets]) == 0
    assert "hm_train: 2 samples" in capsys.readouterr().out
    assert find_index(cfg, "hm_val", allow_missing=True) is not None  # the index evaluation reads
    assert main([*train, "--set", "data.index_required=true"]) == 0


def test_preparing_and_checking_never_open_the_devkit_database(world: Path, tmp_path: Path, monkeypatch) -> None:
    from ego3rt.data.prepare import prepare_training_data
    from ego3rt.eval import devkit
    from ego3rt.eval.pipeline import check_evaluation, evaluate_for_training
    from ego3rt.model import build_model
    from ego3rt.train.distributed import DistInfo

    from ego3rt.data import tables

    opened = []
    original = tables.open_nuscenes
    monkeypatch.setattr(tables, "open_nuscenes", lambda *a: opened.append(a) or original(*a))  # what devkit.open_nuscenes opens
    cfg = _cfg(world, tmp_path / "cache")
    info = DistInfo(0, 1, 0, torch.device("cpu"))
    prepare_training_data(cfg, True)
    check_evaluation(cfg, info)
    assert opened == []
    with pytest.raises(UserError, match="data.val_split nope: not a split of"):
        prepare_training_data(replace(cfg, data=replace(cfg.data, val_split="nope")), True)
    torch.manual_seed(0)
    metrics = evaluate_for_training(build_model(cfg), cfg, info, tmp_path / "run", step=1)
    assert "NDS" in metrics and opened  # rank 0 scores with the devkit...
    assert devkit._open_cached.cache_info().currsize == 0  # ...and lets the database go


def test_default_workers_share_the_cpus_between_ranks(monkeypatch) -> None:
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: set(range(32)))
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "8")
    assert default_workers() == 3
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "1")
    assert default_workers() == 8
    monkeypatch.setattr("os.sched_getaffinity", lambda pid: {0, 1})
    assert default_workers() == 1
    assert np.isscalar(default_workers())
