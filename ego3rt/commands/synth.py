"""``ego3rt synth``: generate a synthetic town dataset in the nuScenes on-disk format."""

from __future__ import annotations

import argparse

HELP = "generate a synthetic nuScenes-format dataset (procedural town, 6 cameras, lidar, map)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR", help="dataset root to create (absent or empty)")
    parser.add_argument("--preset", default="demo", metavar="NAME", help="synth preset (tiny, demo) or YAML path (default: demo)")
    parser.add_argument("--scenes", type=int, default=None, metavar="N", help="number of scenes")
    parser.add_argument("--samples-per-scene", type=int, default=None, metavar="M", help="key frames (2 Hz) per scene")
    parser.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("W", "H"), help="image width and height")
    parser.add_argument("--seed", type=int, default=None, metavar="S", help="random seed (same seed, same bytes)")
    parser.add_argument("--rig", default=None, metavar="RIG.json", help="sensor rig file (default: the bundled nuScenes n008 rig)")
    parser.add_argument("--version", default=None, metavar="NAME", help="dataset version folder (default: v1.0-synth)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="any other SynthConfig field, e.g. --set blocks=[4,4] (repeatable)")
    parser.add_argument("--overwrite", action="store_true", help="replace a non-empty --out written by `ego3rt synth`")
    parser.add_argument("--preview", nargs="?", const="", default=None, metavar="PNG",
                        help="also write a preview picture (default path: DIR/preview.png)")


def _check_positive(name: str, value: int | None) -> None:
    from ego3rt.errors import UserError

    if value is not None and value <= 0:
        raise UserError(f"{name}: expected a positive integer, got {value}")


def config_from_args(args: argparse.Namespace):
    """The SynthConfig of the parsed arguments (UserError naming the argument on bad input)."""
    from ego3rt.errors import UserError
    from ego3rt.geometry.rig_file import load_rig
    from ego3rt.synth.config import load_synth_config

    _check_positive("--scenes", args.scenes)
    _check_positive("--samples-per-scene", args.samples_per_scene)
    if args.image_size is not None and min(args.image_size) < 8:
        raise UserError(f"--image-size: expected W H of at least 8 pixels each, got {args.image_size[0]} {args.image_size[1]}")
    overrides = []
    if args.scenes is not None:  # keep at least one training scene, unless --set says otherwise
        preset_val = load_synth_config(args.preset).val_scenes
        overrides += [f"val_scenes={min(preset_val, args.scenes - 1)}", f"scenes={args.scenes}"]
    overrides += list(args.overrides)
    if args.samples_per_scene is not None:
        overrides.append(f"samples_per_scene={args.samples_per_scene}")
    if args.image_size is not None:
        overrides.append(f"image_size=[{args.image_size[0]}, {args.image_size[1]}]")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.version is not None:
        if not args.version or "/" in args.version:
            raise UserError(f"--version: expected a folder name such as v1.0-synth, got {args.version!r}")
        overrides.append(f"version={args.version}")
    if args.rig is not None:
        try:
            load_rig(args.rig)
        except UserError as error:
            raise UserError(f"--rig {error}") from None
        overrides.append(f"rig={args.rig}")
    return load_synth_config(args.preset, overrides)


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from ego3rt.synth.generate import check_target, generate

    from ego3rt.outputs import check_output_file

    out = Path(args.out)
    check_target(out, args.overwrite)
    cfg = config_from_args(args)
    if args.preview:  # the default, DIR/preview.png, lands in the checked --out
        check_output_file(args.preview, "--preview")
    start = time.perf_counter()
    world = generate(out, cfg, overwrite=args.overwrite)
    seconds = time.perf_counter() - start
    samples = cfg.scenes * cfg.samples_per_scene
    print(f"wrote {world.dataroot} ({world.version}): {cfg.scenes} scenes, {samples} samples in {seconds:.1f} s; "
          f"splits {', '.join(f'{k} ({len(v)} scenes)' for k, v in world.splits.items())}")
    if args.preview is not None:
        from ego3rt.synth.preview import write_preview

        path = Path(args.preview) if args.preview else out / "preview.png"
        write_preview(world, path)
        print(f"preview: {path}")
    return 0
