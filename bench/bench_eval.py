"""The whole task over many seeds, with a clean link and an impaired one, side by side.

Runs ``handover eval`` (lockstep: a run is a function of its seed) once per link setting, both
at once (a lockstep episode keeps about one core busy; the machine has two), and prints, per
setting, the success count, the median and worst sim time of the successes, the
median wall time, the real-time factor, the phase that took the most sim time (median over the
successful episodes) and every failure's reason.

    python bench/bench_eval.py --seeds 1-20 --impaired-loss 0.3 --impaired-delay 0.2
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from sim_server.evaluate import (  # noqa: E402
    Episode,
    evaluate,
    parse_seeds,
    phase_durations,
)


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def figures(episodes: list[Episode]) -> dict[str, object]:
    ok = [e for e in episodes if e.success]
    sims = [e.sim_time_s for e in ok]
    wall = sum(e.wall_time_s for e in episodes)
    per_phase: dict[str, list[float]] = {}
    for e in ok:
        for robot, d in phase_durations(e).items():
            for phase, s in d.items():
                per_phase.setdefault(f"{robot}:{phase}", []).append(s)
    top = sorted(((statistics.median(v), k) for k, v in per_phase.items()), reverse=True)[:4]
    return {
        "successes": f"{len(ok)}/{len(episodes)}",
        "sim median s": round(_median(sims), 1),
        "sim worst s": round(max(sims), 1) if sims else float("nan"),
        "wall median s": round(_median([e.wall_time_s for e in episodes]), 1),
        "real-time factor": round(sum(e.sim_time_s for e in episodes) / wall, 2) if wall else 0,
        "longest phases (median s)": ", ".join(f"{k} {v:.1f}" for v, k in top),
    }


class EpisodeLines:
    """A progress stream that passes on only each finished episode's line, labelled."""

    def __init__(self, label: str) -> None:
        self.label = label
        self._buf = ""

    _lock = threading.Lock()

    def write(self, text: str) -> None:
        self._buf += text
        while "\n" in self._buf:
            line, self._buf = self._buf.split("\n", 1)
            line = line.rsplit("\r", 1)[-1].replace("\x1b[K", "")
            if ": success" in line or ": FAILED" in line or line.startswith("eval: "):
                with self._lock:
                    print(f"[{self.label}] {line}", file=sys.stderr, flush=True)

    def flush(self) -> None:
        pass


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="1-20")
    p.add_argument("--impaired-loss", type=float, default=0.3)
    p.add_argument("--impaired-delay", type=float, default=0.2)
    p.add_argument("--max-sim-time", type=float, default=300.0)
    p.add_argument("--json", metavar="FILE", help="write both runs' episodes here")
    args = p.parse_args()
    seeds = parse_seeds(args.seeds)
    settings = (("clean link", 0.0, 0.0),
                (f"loss {args.impaired_loss:g}, delay {args.impaired_delay:g} s",
                 args.impaired_loss, args.impaired_delay))
    with ThreadPoolExecutor(max_workers=len(settings)) as pool:
        futures = {label: pool.submit(evaluate, seeds, max_sim_time_s=args.max_sim_time,
                                      link_loss=loss, link_delay_s=delay,
                                      progress=EpisodeLines(label))
                   for label, loss, delay in settings}
        runs = {label: f.result() for label, f in futures.items()}
    table = {label: figures(eps) for label, eps in runs.items()}
    rows = list(next(iter(table.values())))
    width = max(len(r) for r in rows)
    print(f"{'':{width}}  " + "  |  ".join(table))
    for r in rows:
        print(f"{r:{width}}  " + "  |  ".join(str(t[r]) for t in table.values()))
    for label, eps in runs.items():
        for e in eps:
            if not e.success:
                print(f"{label}: seed {e.seed}: {e.failure}")
    if args.json:
        from dataclasses import asdict

        with open(args.json, "w") as f:
            json.dump({k: [asdict(e) for e in v] for k, v in runs.items()}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
