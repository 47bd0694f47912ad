"""The ``ego3rt`` command: one subcommand per module in :mod:`ego3rt.commands`.

Each command module defines ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``, and imports heavy libraries inside ``run`` so that
``ego3rt --help`` stays fast. Errors meant for users are :class:`UserError`: they
print as one line and exit 2; so do bad arguments (argparse) and an operating-system
refusal that no command turned into a UserError (naming the path and the cause). Ctrl-C
prints one line and exits 130. Anything else is a bug: it prints one line too (set
``EGO3RT_DEBUG=1`` for the traceback) and exits 1. Warnings print as one ``warning:`` line.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback
import warnings

from ego3rt import interrupts
from ego3rt.errors import UserError

# Subcommand name -> module. Keep in the order a user meets them.
COMMANDS = {
    "demo": "ego3rt.commands.demo",
    "config": "ego3rt.commands.config",
    "synth": "ego3rt.commands.synth",
    "index": "ego3rt.commands.index",
    "train": "ego3rt.commands.train",
    "eval": "ego3rt.commands.eval",
    "predict": "ego3rt.commands.predict",
    "visualize": "ego3rt.commands.visualize",
    "export": "ego3rt.commands.export",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other user error
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ego3rt", description="Ego3RT: camera-only 3D detection and BEV map segmentation.")
    parser.add_argument("--version", action="version", version=f"ego3rt {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        command = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        command.set_defaults(_run=module.run)
    return parser


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ego3rt")
    except PackageNotFoundError:
        return "unknown"


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    text = " ".join(str(message).split())
    print(f"warning: {text}", file=file or sys.stderr)


def main(argv: list[str] | None = None) -> int:
    shown = warnings.showwarning
    warnings.showwarning = _one_line_warning
    try:
        return _main(argv)
    finally:
        warnings.showwarning = shown


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        print(f"error: ego3rt: expected a command, one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    interrupts.install()
    try:
        return int(args._run(args) or 0)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return error.exit_code
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM through ego3rt.interrupts
        message, code = interrupts.exit_status()
        print(f"error: {message}", file=sys.stderr)
        return code
    except OSError as error:  # the disk or the filesystem refused: not a bug of ours
        if os.environ.get("EGO3RT_DEBUG"):
            traceback.print_exc()
        where = f"{error.filename}: " if error.filename else ""
        print(f"error: {where}{error.strerror or error}", file=sys.stderr)
        return 2
    except Exception as error:  # noqa: BLE001 - the last line of defence against a bare traceback
        if os.environ.get("EGO3RT_DEBUG"):
            traceback.print_exc()
        message = str(error).splitlines()[0] if str(error) else ""
        print(f"error: internal error: {type(error).__name__}: {message} (set EGO3RT_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
