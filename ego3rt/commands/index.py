"""``ego3rt index``: build (or check) the cached dataset index of a split, with its map targets."""

from __future__ import annotations

import argparse
from pathlib import Path

from ego3rt.commands.arguments import non_negative_int
from ego3rt.commands.config import add_config_arguments

HELP = "build the cached index (sample records + BEV map targets) of a nuScenes-format root's split"
# What indexing checks of every image: its header (format, size) and, for a JPEG, that the file
# holds its end marker (not truncated); --decode decodes every image too.


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, metavar="DIR", help="dataroot holding <version>/*.json (and maps/expansion)")
    parser.add_argument("--split", action="append", default=None, metavar="S",
                        help="split name (built-in or from <version>/splits.json; repeatable); default: data.train_split and data.val_split")
    add_config_arguments(parser)
    parser.add_argument("--rebuild", action="store_true", help="rebuild even when a valid cached index exists")
    parser.add_argument("--workers", type=non_negative_int, default=None, metavar="N", help="processes rasterising map targets (default data.index_workers)")
    parser.add_argument("--skip-bad", action="store_true", help="leave out samples with bad input (warned and counted) instead of failing")
    parser.add_argument("--decode", action="store_true",
                        help="also decode every image of the split (indexing reads headers and checks JPEG end markers only)")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from ego3rt.config import load_run_config
    from ego3rt.data.index import load_index

    extra = [f"data.index_workers={args.workers}"] if args.workers is not None else []
    overrides = [*args.overrides, f"data.dataroot={args.data}", *extra]
    cfg = load_run_config(args.config, overrides)
    chosen = any(item.strip().startswith("data.version=") for item in args.overrides)
    if not chosen and not (Path(args.data) / cfg.data.version).is_dir():  # e.g. a synthetic world's v1.0-synth
        from ego3rt.eval.devkit import guess_version

        cfg = load_run_config(args.config, [*overrides, f"data.version={guess_version(args.data)}"])
    cfg = replace(cfg, data=replace(cfg.data, index_required=False))  # this command is how the index comes to be
    splits = args.split or [cfg.data.train_split, cfg.data.val_split]
    for split in splits:
        # Training needs every camera of every sample; other splits are indexed as evaluation reads
        # them, a sample lacking cameras keeping their slots masked.
        index = load_index(cfg, split, skip_bad=args.skip_bad or cfg.data.skip_bad, rebuild=args.rebuild,
                           allow_missing=split != cfg.data.train_split)
        boxes = sum(len(r["boxes"]) for r in index.records)
        state = "built" if index.built else "cached"
        maps = "with map targets" if index.maps is not None else "without map targets"
        skipped = f", {len(index.skipped)} bad samples skipped" if index.skipped else ""
        images = f"{decode_all(cfg, index.records)} images decoded" if args.decode else "image headers checked, not decoded"
        print(f"{split}: {len(index.records)} samples, {boxes} boxes, {maps}{skipped}, {images} ({state}: {index.path})")
    return 0


def decode_all(cfg, records: list[dict]) -> int:
    """Decode every image of ``records`` (UserError naming the first that fails); returns how many."""
    from pathlib import Path

    from ego3rt.data.images import read_image

    root = Path(cfg.data.dataroot)
    count = 0
    for record in records:
        for camera in record["images"]:
            read_image(root / camera["filename"], camera["hw"])
            count += 1
    return count
