"""Real-time factor of whole headless lockstep episodes, a revision beside a baseline revision.

Runs ``handover eval`` (the sim and the six services as processes, lockstep) on one seed for
``--sim-seconds`` at each camera size, once with ``--baseline REV`` and once with
``--candidate REV`` (default HEAD), each checked out into a temporary git worktree (so edits
in the working tree cannot disturb the run), one after the other in the same run on the same
machine, and prints sim seconds per wall second: over the episode (from the sim's resume to
the judge's end, as ``handover eval`` reports it) and over the whole command (start-up and
shut-down of every process included).

    python bench/bench_rtf.py --baseline 9ab4af0 --candidate HEAD --seed 6 --sim-seconds 40
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def run_eval(tree: pathlib.Path, seed: int, sim_s: float, size: str) -> tuple[float, float]:
    """(episode RTF, whole-command RTF) of one eval of ``tree``'s code."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "r.json")
        env = dict(os.environ, PYTHONPATH=str(tree))
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-m", "handover", "eval", "--seeds", str(seed),
                        "--max-sim-time", str(sim_s), "--camera-size", size, "--json", out,
                        "--log", os.path.join(tmp, "log")], cwd=tree, env=env, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        whole = time.monotonic() - t0
        with open(out) as f:
            data = json.load(f)
    episodes = data["episodes"] if isinstance(data, dict) else data
    (e,) = episodes
    return e["sim_time_s"] / e["wall_time_s"], e["sim_time_s"] / whole


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", required=True, metavar="REV", help="git revision to compare")
    p.add_argument("--candidate", default="HEAD", metavar="REV",
                   help="the revision measured against it (default %(default)s)")
    p.add_argument("--seed", type=int, default=6)
    p.add_argument("--sim-seconds", type=float, default=40.0)
    p.add_argument("--sizes", default="320x240,640x480")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="handover-bench-") as tmp:
        trees = {}
        for label, rev in ((f"baseline {args.baseline}", args.baseline),
                           (f"candidate {args.candidate}", args.candidate)):
            tree = pathlib.Path(tmp) / label.split()[0]
            subprocess.run(["git", "worktree", "add", "--detach", str(tree), rev],
                           cwd=ROOT, check=True, capture_output=True)
            trees[label] = tree
        try:
            print(f"seed {args.seed}, {args.sim_seconds:g} s of sim time, headless lockstep, "
                  f"{os.cpu_count()} cores")
            print(f"{'size':<9} {'tree':<24} {'episode RTF':>12} {'whole-command RTF':>18}")
            for size in args.sizes.split(","):
                for label, tree in trees.items():
                    ep, whole = run_eval(tree, args.seed, args.sim_seconds, size)
                    print(f"{size:<9} {label:<24} {ep:12.2f} {whole:18.2f}", flush=True)
        finally:
            for tree in trees.values():
                subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT,
                               capture_output=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
