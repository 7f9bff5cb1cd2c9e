"""Two ``facecap process`` runs of one take into one folder, started a moment apart (issue 16).

Each pair runs ``facecap process TAKE -o OUT --force`` twice, the second started a random
0-``--stagger`` s after the first, both to the same folder; a run fails when its exit code is
not 0 (e.g. a temporary output removed by the other run's start-up clean-up). The table counts
failed runs per code tree: ``--baseline PATH`` (another checkout, e.g. the main branch) runs the
same pairs with the same delays, so the figures compare in one run. Afterwards every report
must be complete strict JSON and name every output it lists.

    python benchmarks/bench_concurrent.py [--pairs 16] [--stagger 1.5] [--seed 1]
        [--baseline /work/main]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def run_pairs(
    tree: Path, take: Path, delays: list[float], root: Path
) -> tuple[int, int, list[str]]:
    """Failed runs, runs, and the first errors, for `delays` (one pair each) with code `tree`."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    command = [sys.executable, "-m", "facecap.cli", "-q", "process", str(take), "--force"]
    failed, errors = 0, []
    for k, delay in enumerate(delays):
        out = root / f"{tree.name}-{k}"
        first = subprocess.Popen([*command, "-o", str(out)], env=env, stderr=subprocess.PIPE)
        time.sleep(delay)
        second = subprocess.Popen([*command, "-o", str(out)], env=env, stderr=subprocess.PIPE)
        for p in (first, second):
            _, err = p.communicate()
            if p.returncode != 0:
                failed += 1
                errors.append(err.decode(errors="replace").strip().splitlines()[-1:][0])
        try:
            report = json.loads((out / f"{take.stem}.report.json").read_text())
        except (OSError, ValueError) as e:
            errors.append(f"pair {k}: no readable report ({e})")
            continue
        missing = [n for n in report["outputs"] if not (out / n).is_file()]
        if missing:
            errors.append(f"pair {k}: report lists missing {missing}")
    return failed, 2 * len(delays), errors[:3]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=16)
    ap.add_argument("--stagger", type=float, default=1.5, help="Most delay between the two, s.")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--baseline", type=Path, help="Another checkout to compare with.")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE))
    from facecap.synth import SynthParams, synthesize

    rng = random.Random(args.seed)
    delays = [rng.uniform(0, args.stagger) for _ in range(args.pairs)]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        take = synthesize("speech", root / "t.mcap", SynthParams(seconds=2.0, seed=1)).session_path
        trees = [HERE] + ([args.baseline.resolve()] if args.baseline else [])
        print(f"{args.pairs} pairs, second run 0-{args.stagger:g} s after the first")
        print(f"{'code':<24} {'failed runs':>12} {'of':>4}  first errors")
        for tree in trees:
            failed, runs, errors = run_pairs(tree, take, delays, root)
            print(f"{tree!s:<24} {failed:>12} {runs:>4}  {' | '.join(errors)}")


if __name__ == "__main__":
    main()
