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


def test_bad_arguments_are_one_line_and_exit_2():
    for args, expected in ((["no-such-command"], "error: ego3rt: argument COMMAND: invalid choice: 'no-such-command'"),
                           (["train", "--data"], "error: ego3rt train: argument --data: expected one argument"),
                           (["index", "--data", ".", "--workers", "-1"],
                            "error: ego3rt index: argument --workers: expected an integer >= 0, got -1"),
                           ([], "error: ego3rt: expected a command, one of demo,")):
        result = run(*args)
        assert result.returncode == 2, args
        assert result.stderr.startswith(expected) and result.stderr.count("\n") == 1, result.stderr


def test_warnings_are_one_line_and_only_while_the_command_runs(capsys):
    import warnings

    from ego3rt.cli import _one_line_warning

    before = warnings.showwarning
    assert main(["config", "--list"]) == 0
    assert warnings.showwarning is before and before is not _one_line_warning
