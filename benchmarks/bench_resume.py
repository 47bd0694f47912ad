"""Resume time against the position in the epoch: skipping at the sampler vs replaying the skipped batches.

    .venv/bin/python benchmarks/bench_resume.py [--samples-per-scene 32] [--workers 1] [--out runs/bench/resume.json]

A synthetic world's training split (one scene of ``samples_per_scene`` key frames, 6 cameras at
352x198), the tiny preset's training loader, batch 1. For a resume at draw k of the epoch, the
time until the first batch to train on arrives:

    sampler skip   AugmentationSeeds.set_epoch(epoch, start=k), then the first batch (what
                   ego3rt.train.loop does now: nothing is loaded for the k draws)
    replay         the first k batches loaded and dropped, then the next (the loop before issue 13)

Both give the same batch (checked). The skip's time should not depend on k; the replay's grows with k.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def first_batch(cfg, split: str, workers: int, start: int, replay: bool):
    """(seconds from a fresh loader to the batch at draw ``start``, that batch's sample token)."""
    from ego3rt.data import build_loader

    begin = time.perf_counter()
    loader = build_loader(cfg, split, train=True, batch_size=1, workers=workers, seed=3)
    loader.sampler.set_epoch(1, start=0 if replay else start)
    batches = iter(loader)
    for _ in range(start if replay else 0):
        next(batches)
    batch = next(batches)
    seconds = time.perf_counter() - begin
    del batches, loader
    return seconds, batch.sample_tokens[0]


def main() -> int:
    import torch

    from ego3rt.config import load_run_config
    from ego3rt.eval.results import finite_json, write_json
    from ego3rt.synth import generate, load_synth_config

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples-per-scene", type=int, default=32)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--out", default=str(ROOT / "runs" / "bench" / "resume.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_resume_"))
    try:
        synth = load_synth_config("demo", ["scenes=2", "val_scenes=1", f"samples_per_scene={args.samples_per_scene}", "workers=1"])
        world = generate(tmp / "world", synth)
        cfg = load_run_config("tiny", [f"data.dataroot={world.dataroot}", f"data.version={world.version}"])
        n = args.samples_per_scene
        positions = sorted({0, n // 4, n // 2, n - 1})
        first_batch(cfg, synth.train_split, args.workers, 0, False)  # the index, built once, untimed
        rows = []
        for k in positions:
            skip, token_skip = first_batch(cfg, synth.train_split, args.workers, k, replay=False)
            replay, token_replay = first_batch(cfg, synth.train_split, args.workers, k, replay=True)
            assert token_skip == token_replay, "the skip and the replay reach different batches"
            rows.append({"position": k, "epoch_draws": n, "sampler_skip_s": skip, "replay_s": replay})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"{'resume at draw':>15} {'of':>4} {'sampler skip s':>15} {'replay s':>9}")
    for r in rows:
        print(f"{r['position']:>15} {r['epoch_draws']:>4} {r['sampler_skip_s']:>15.2f} {r['replay_s']:>9.2f}")
    print(f"wrote {write_json(args.out, finite_json({'benchmark': 'resume', 'workers': args.workers, 'rows': rows}), indent=2)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
