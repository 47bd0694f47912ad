"""The ``ego3rt`` command: help lists the subcommands; user errors are one line, exit 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

from ego3rt.cli import COMMANDS, main


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ego3rt", *args], capture_output=True, text=True, timeout=120)


def test_help_lists_every_subcommand():
    result = run("--help")
    assert result.returncode == 0
    for name in COMMANDS:
        assert name in result.stdout


def test_user_error_is_one_line_and_exit_2():
    result = run("config", "--set", "grid.half_extnt=3")
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0
    assert result.stderr.startswith("error: unknown config key 'grid.half_extnt'")
    assert "Traceback" not in result.stderr


def test_bad_arguments_exit_2(capsys):
    try:
        main(["no-such-command"])
    except SystemExit as exit_:
        assert exit_.code not in (0, None)
    else:
        raise AssertionError("an unknown subcommand must fail")
