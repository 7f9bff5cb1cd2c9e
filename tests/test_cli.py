"""The command line is consistent: one flag per meaning in every command, usage errors exit 2.

Checked on every command the group holds, so a command added later is held to the same rules.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from facecap.cli import main

#: Former spellings that still parse but are no longer shown.
OLD_SPELLINGS = ("--out", "--duration", "--channels")


def _commands(group: click.Group = main, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    found = []
    for name, command in sorted(group.commands.items()):
        if isinstance(command, click.Group):
            found += _commands(command, (*prefix, name))
        else:
            found.append((*prefix, name))
    return found


def _command(path: tuple[str, ...]) -> click.Command:
    command: click.Command = main
    for name in path:
        assert isinstance(command, click.Group)
        command = command.commands[name]
    return command


def _minimal_args(command: click.Command, tmp: Path) -> list[str]:
    """Arguments that satisfy the command's required parameters (files that do not exist)."""
    args: list[str] = []
    for p in command.params:
        if isinstance(p, click.Option) and p.required:
            args += [p.opts[0], str(tmp / "out")]
    for p in command.params:
        if isinstance(p, click.Argument) and p.required:
            args.append(str(tmp / "missing.mcap"))
    return args


COMMANDS = _commands()


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_help_names_the_shared_flags_one_way(path: tuple[str, ...]) -> None:
    result = CliRunner().invoke(main, [*path, "--help"])
    assert result.exit_code == 0, result.output
    shown = result.output
    for old in OLD_SPELLINGS:
        assert f"{old} " not in shown and f"{old}," not in shown, f"{path}: shows {old}"
    command = _command(path)
    names = {o for p in command.params if isinstance(p, click.Option) for o in p.opts}
    writes = any(p.name in ("output", "out_dir") for p in command.params)
    if writes:
        assert {"-o", "--output"} <= names, f"{path}: writes, so -o/--output"
    assert "--duration" not in names or "--seconds" in names
    assert "--force" not in names or path == ("process",), "--force is process's (redo takes)"
    if "--overwrite" in names:
        assert "Replace" in shown, f"{path}: --overwrite says what it replaces"


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_a_bad_choice_is_a_usage_error(path: tuple[str, ...], tmp_path: Path) -> None:
    command = _command(path)
    options = [p for p in command.params if isinstance(p, click.Option)]
    choices = [p for p in options if isinstance(p.type, click.Choice)]
    base = _minimal_args(command, tmp_path)
    for option in choices:
        result = CliRunner().invoke(main, [*path, *base, option.opts[-1], "bogus"])
        assert result.exit_code == 2, (path, option.opts, result.output)
        assert "bogus" in result.output


@pytest.mark.parametrize(
    "args",
    [
        ["demo", "--scenario", "foo"],
        ["demo", "--seconds", "1"],
        ["synth", "foo", "-o", "x.mcap"],
        ["synth", "speech", "-o", "x.mcap", "--seconds", "-1"],
        ["synth", "speech", "-o", "x.mcap", "--audio-channels", "5"],
        ["record", "-o", "x.mcap", "--seconds", "0"],
        ["process", "x.mcap", "-o", "out", "--set", "detect.threshold"],
        ["process", "x.mcap", "-o", "out", "--rectify", "affine"],
        ["process", "x.mcap", "-o", "out", "--formats", "bogus"],
        ["process", "x.mcap", "-o", "out", "--set", "detect.threshold=300"],
        ["process", "x.mcap", "-o", "out", "--neutral-frame", "-1"],
        ["record", "-o", "x.mcap", "--source", "synthetic:speech", "--preview", "p.gif"],
        ["frames", "x.mcap", "-o", "frames", "--start", "5", "--stop", "2"],
    ],
    ids=lambda a: " ".join(a),
)
def test_usage_errors_exit_2_before_any_work(
    args: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2, result.output
    assert "Error:" in result.output and "Traceback" not in result.output
    assert not any(tmp_path.iterdir()), "nothing is written"


def test_former_spellings_still_parse(tmp_path: Path) -> None:
    # Each reaches the command (exit 1: the input is missing), not a usage error (2).
    missing = str(tmp_path / "missing.mcap")
    for args in (
        ["frames", missing, "--out", str(tmp_path / "f")],
        ["synth", "speech", "-o", str(tmp_path / "s.mcap"), "--channels", "9"],
    ):
        result = CliRunner().invoke(main, args)
        assert result.exit_code in (1, 2), result.output
        assert "No such option" not in result.output
    frames = CliRunner().invoke(main, ["frames", missing, "--out", str(tmp_path / "f")])
    assert frames.exit_code == 1 and "missing.mcap" in frames.output


def test_an_existing_output_needs_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "camera.json"
    out.write_text("{}")
    for args in (
        ["calibrate", str(tmp_path / "board.mcap"), "-o", str(out)],
        ["subject", str(tmp_path / "take.mcap"), "-o", str(out)],
    ):
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 1 and "pass --overwrite" in result.output, result.output
    assert out.read_text() == "{}"


def test_group_help_says_what_each_flag_means() -> None:
    shown = CliRunner().invoke(main, ["--help"]).output
    for flag in ("-o/--output", "--overwrite", "--force", "--seconds", "--audio-channels"):
        assert flag in shown
    assert "exits with code 2" in shown


def test_verbose_shows_the_parameters(tmp_path: Path) -> None:
    # In its own process: the group configures logging, which pytest's own handlers would hide.
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    args = ["-v", "process", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "out")]
    args += ["--set", "detect.threshold=110"]
    run = subprocess.run(
        [sys.executable, "-m", "facecap.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert run.returncode == 1  # the take is missing; the parameters were shown first
    assert "parameter detect.threshold = 110 (--set detect.threshold=110)" in run.stderr
