"""A first run says that numba is compiling; a run on a warm cache says nothing."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numba
import numpy as np

from facecap.compiling import STARTING, compile_notices
from facecap.process.batch import BatchEvent, EventKind
from facecap.progress import BatchDisplay


def test_a_compile_is_announced_and_counted_once() -> None:
    @numba.njit
    def inner(x: np.ndarray) -> float:
        return float(x.sum())

    @numba.njit
    def outer(x: np.ndarray) -> float:
        return inner(x) * 2.0

    lines: list[str] = []
    with compile_notices(lines.append, period_s=0.0) as counter:
        assert outer(np.ones(3)) == 6.0
        assert outer(np.ones(4)) == 8.0  # same types: no compile
    assert counter.compiled == 1  # the callee is part of its caller's compile
    assert lines[0] == STARTING
    assert lines[-1].startswith("compiled 1 kernel in ") and "cached for later runs" in lines[-1]
    quiet: list[str] = []
    with compile_notices(quiet.append):
        outer(np.ones(5))
    assert quiet == []


def test_the_cache_makes_a_second_process_silent(tmp_path: Path) -> None:
    (tmp_path / "kern.py").write_text(
        textwrap.dedent(
            """
            import numba

            @numba.njit(cache=True)
            def twice(x):
                return 2 * x
            """
        )
    )
    script = (
        "from facecap.compiling import compile_notices\n"
        "import kern\n"
        "with compile_notices(print):\n"
        "    assert kern.twice(21) == 42\n"
    )
    root = Path(__file__).resolve().parents[1]
    env = {
        **os.environ,
        "PYTHONPATH": f"{root}{os.pathsep}{tmp_path}",
        "NUMBA_CACHE_DIR": str(tmp_path / "cache"),
    }
    runs = [
        subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120
        )
        for _ in range(2)
    ]
    assert runs[0].returncode == 0, runs[0].stderr
    assert runs[0].stdout.splitlines()[0] == STARTING
    assert runs[1].returncode == 0 and runs[1].stdout == ""


def test_a_workers_note_is_shown_on_stderr_and_as_json() -> None:
    import io

    out, err = io.StringIO(), io.StringIO()
    note = BatchEvent(EventKind.NOTE, take="t1.mcap", message=STARTING)
    BatchDisplay("out", out=out, err=err, tty=False)(note)
    assert err.getvalue() == f"t1.mcap: {STARTING}\n" and out.getvalue() == ""
    assert note.to_dict() == {"event": "note", "take": "t1.mcap", "message": STARTING}
