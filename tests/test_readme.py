"""The README's commands work in a fresh clone, in the order it gives them.

The walk-through (its ``sh`` block) and the Python example (its ``python`` block) run in a
temporary folder laid out as a clone — the README and ``examples/`` (the data they need) and
nothing beside it, so no ``../shared`` — with `facecap` run as ``python -m facecap.cli`` from this
checkout. The two set-up commands are `.ci/run`'s (a test checks they are the same text). The
commands that take more than a few seconds (a real-time recording) carry the ``slow`` mark:
``pytest -m "not slow"`` leaves them out.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
#: Commands that run in real time or process a take, seconds each: marked slow.
SLOW = ("facecap record", "facecap process", "facecap report")


def _blocks(language: str) -> list[str]:
    return re.findall(rf"^```{language}\n(.*?)^```$", README, flags=re.MULTILINE | re.DOTALL)


def _walkthrough() -> list[str]:
    (block,) = _blocks("sh")
    return [line for line in block.splitlines() if line.strip() and not line.startswith("#")]


def _setup_commands() -> list[str]:
    section = README.split("## Set-up", 1)[1].split("\n## ", 1)[0]
    return [line.strip() for line in section.splitlines() if line.startswith("    ")]


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder laid out as a fresh clone: the README and the examples, nothing else."""
    folder = tmp_path_factory.mktemp("clone") / "facecap"
    folder.mkdir()
    shutil.copy(ROOT / "README.md", folder / "README.md")
    shutil.copytree(ROOT / "examples", folder / "examples")
    return folder


def _run(line: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    words = shlex.split(line, comments=True)
    if words[0] == "facecap":
        words = [sys.executable, "-m", "facecap.cli", *words[1:]]
    elif words[0] == "python":
        words = [sys.executable, *words[1:]]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(words, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_the_setup_commands_are_what_ci_runs() -> None:
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").replace(" --quiet", "")
    assert _setup_commands() == [
        "pip install -e . && facecap demo",
        "pip install -e '.[test]' && pytest",
    ]
    for command in _setup_commands():
        assert command in ci


def test_no_command_needs_files_outside_the_clone() -> None:
    assert "../shared" not in README
    for line in _walkthrough():
        for word in shlex.split(line, comments=True):
            if "/" in word and not word.startswith("-"):
                assert (ROOT / word).exists() or word.startswith(("out/", "take")), word


@pytest.mark.parametrize(
    "line",
    [
        pytest.param(line, marks=[pytest.mark.slow] if line.startswith(SLOW) else [])
        for line in _walkthrough()
    ],
)
def test_each_walkthrough_command_runs(line: str, clone: Path) -> None:
    # In the README's order (pytest keeps parametrize order): each may use what the ones
    # before it wrote.
    result = _run(line, clone)
    assert result.returncode == 0, f"{line}\n{result.stdout}\n{result.stderr}"
    assert "Traceback" not in result.stderr


@pytest.mark.slow
def test_the_python_example_loads_the_walkthroughs_take(clone: Path) -> None:
    (code,) = _blocks("python")
    if not (clone / "out" / "take.report.json").exists():  # run alone: make the take first
        for line in _walkthrough()[:3]:
            assert _run(line, clone).returncode == 0
    check = code + "\nassert jaw.shape == chin_y_mm.shape == (take.faps.shape[0],)\n"
    check += "assert audio.shape[0] > 0 and take.fap_names[0]\nprint(len(jaw))\n"
    result = subprocess.run(
        [sys.executable, "-c", check],
        cwd=clone,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert int(result.stdout) == 120  # 4 s at 30 fps, every frame tracked
    tables = sorted((clone / "out").glob("*.csv"))
    assert len(tables) == 4  # summary, tracks, faps, head: every CSV ends its lines with LF
    assert not [t.name for t in tables if b"\r" in t.read_bytes()]


#: Pages other branches write; linked already, checked once they are here.
PENDING = {"devices.md", "errors.md", "integrity.md", "live.md", "sync.md"}


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


@pytest.mark.parametrize(
    "page", [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))], ids=lambda p: p.name
)
def test_links_between_pages_resolve(page: Path) -> None:
    text = page.read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if target.startswith(("http://", "https://")):
            continue
        file, _, anchor = target.partition("#")
        path = (page.parent / file).resolve() if file else page
        if not path.exists() and path.name in PENDING:
            continue
        assert path.exists(), f"{page.name}: {target}"
        if anchor and path.suffix == ".md":
            headings = re.findall(r"^#+ (.*)$", path.read_text(encoding="utf-8"), re.MULTILINE)
            assert anchor in {_slug(h) for h in headings}, f"{page.name}: {target}"
