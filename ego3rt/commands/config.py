"""``ego3rt config``: print the resolved run configuration, or list the presets."""

from __future__ import annotations

import argparse

HELP = "print the resolved configuration of a preset with --set overrides (or list presets)"


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """--config and --set, shared by every command that takes a run configuration."""
    parser.add_argument("--config", default=None, metavar="PRESET", help="preset name (see `ego3rt config --list`) or YAML path")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="dotted override, e.g. --set model.decoder.num_layers=2 (repeatable)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--list", action="store_true", help="list the bundled presets")


def run(args: argparse.Namespace) -> int:
    import yaml

    from ego3rt.config import load_run_config, preset_names, to_dict

    if args.list:
        print("\n".join(preset_names()))
        return 0
    print(yaml.safe_dump(to_dict(load_run_config(args.config, args.overrides)), sort_keys=False), end="")
    return 0
