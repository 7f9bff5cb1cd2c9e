"""Every output file of `process_session`, this code against another checkout: byte for byte.

For a change meant to make processing faster without changing what it writes. Synthetic takes
(``speech``, ``turn30``, ``mixed`` by default, 3 s each, made with the other checkout's
`facecap synth`) and any sessions given are processed by both codes, each in a fresh Python
process, into folders of their own; then every file is compared: ``X.report.json`` without its
``timings_s``, every other file byte for byte. Files that differ are listed, with the first
differing lines of a CSV. Exit status 1 if any differs.

    python benchmarks/compare_outputs.py --before /tmp/before [--formats all]
        [--scenarios speech,turn30,mixed] [--seconds 3] [--work DIR] [SESSION ...]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(code: Path, args: list[str]) -> None:
    """``python ARGS`` with the facecap at `code`."""
    env = dict(os.environ, PYTHONPATH=str(code))
    done = subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(args[:3])} with {code} failed:\n{done.stderr}")


def process(code: Path, session: Path, out: Path, formats: str | None) -> None:
    script = (
        "import sys; from facecap.process.pipeline import ProcessParams, process_session; "
        "process_session(sys.argv[1], sys.argv[2], ProcessParams(formats=sys.argv[3] or None))"
    )
    run(code, ["-W", "ignore", "-c", script, str(session), str(out), formats or ""])


def differences(a: Path, b: Path) -> list[str]:
    """What differs between output folders `a` and `b`, one line each."""
    lines = []
    for name in sorted({p.name for p in a.iterdir()} | {p.name for p in b.iterdir()}):
        pa, pb = a / name, b / name
        if not (pa.exists() and pb.exists()):
            lines.append(f"{name}: only in {'this code' if pa.exists() else 'before'}")
            continue
        if name.endswith(".report.json"):
            ja, jb = json.loads(pa.read_text()), json.loads(pb.read_text())
            ja.pop("timings_s", None)
            jb.pop("timings_s", None)
            same = ja == jb
        else:
            same = pa.read_bytes() == pb.read_bytes()
        if same:
            continue
        lines.append(f"{name}: differs ({pa.stat().st_size} and {pb.stat().st_size} bytes)")
        if name.endswith(".csv"):
            la, lb = pa.read_text().splitlines(), pb.read_text().splitlines()
            diff = [(i, x, y) for i, (x, y) in enumerate(zip(la, lb, strict=False)) if x != y]
            for i, x, y in diff[:3]:
                lines.append(f"    line {i + 1}: {x!r}\n    before:  {y!r}")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sessions", nargs="*", type=Path, help="more sessions to compare on")
    ap.add_argument("--before", type=Path, required=True, help="the other facecap checkout")
    ap.add_argument("--scenarios", default="speech,turn30,mixed")
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--formats", help="as --formats of facecap process (default: the default)")
    ap.add_argument("--work", type=Path, help="keep takes and outputs here")
    args = ap.parse_args()
    before = args.before.resolve()
    with tempfile.TemporaryDirectory() as tmp_name:
        work = args.work or Path(tmp_name)
        work.mkdir(parents=True, exist_ok=True)
        sessions = list(args.sessions)
        for scenario in filter(None, args.scenarios.split(",")):
            take = work / f"{scenario}.mcap"
            if not take.exists():
                opts = ["--seconds", str(args.seconds), "--seed", str(args.seed)]
                run(before, ["-m", "facecap.cli", "synth", scenario, "-o", str(take), *opts])
            sessions.append(take)
        failed = 0
        for session in sessions:
            outs = [work / "out" / who / session.stem for who in ("this", "before")]
            for out in outs:
                shutil.rmtree(out, ignore_errors=True)
            process(ROOT, session, outs[0], args.formats)
            process(before, session, outs[1], args.formats)
            lines = differences(*outs)
            files = len(list(outs[0].iterdir()))
            print(f"{session.name}: {files} files, {'all the same' if not lines else 'DIFFER'}")
            for line in lines:
                print("  " + line)
            failed += bool(lines)
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
