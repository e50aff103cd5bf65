"""Each robot service killed (SIGKILL) at three moments of the task, one lockstep episode per
cell: does the task still succeed, and is the object never dropped?

The moments come from the seed's own run without faults (``--baseline FILE``: an
``handover eval --json`` result holding that seed; else that run comes first):

- ``approach``: ``APPROACH_AFTER_S`` after youBot_1 starts its far approach to the cylinder,
- ``holding``: ``HOLDING_AFTER_S`` after youBot_1, holding the cylinder out, starts its
  partner search (before "view"),
- ``take``: ``TAKE_AFTER_S`` after youBot_2 starts its take (its gripper on the way to the
  object in youBot_1's gripper).

A kill is done at the first tick at or after its time, with the world paused, and the eval's
supervisor restarts the process as ``handover up`` does (``handover eval --fault``), so each
cell is a function of the seed and the fault. Prints one row per service and one column per
moment ("ok 193.3 s", or the failure), and the restarts; ``--json FILE`` keeps the episodes.

    python bench/fault_matrix.py --seed 2 --baseline results.json --jobs 2
"""

from __future__ import annotations

import argparse
import io
import json
import pathlib
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, replace

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from protocol.keys import ROBOTS  # noqa: E402
from sim_server.evaluate import (  # noqa: E402
    Episode,
    EvalConfig,
    run_episodes,
)
from sim_server.faults import parse_fault  # noqa: E402

SERVICES = ("servo", "arm", "perception")
APPROACH_AFTER_S = 2.0
HOLDING_AFTER_S = 5.0
TAKE_AFTER_S = 1.0
MOMENTS = {
    "approach": ("youbot1", "approach_far", APPROACH_AFTER_S),
    "holding": ("youbot1", "search_partner", HOLDING_AFTER_S),
    "take": ("youbot2", "take", TAKE_AFTER_S),
}
"""Each moment: the robot and phase whose first start it follows, and by how much (sim s)."""


def moments_from(episode: Episode) -> dict[str, float]:
    """The sim time of each moment in ``episode`` (the seed's run without faults);
    ``ValueError`` when it never reached one."""
    out = {}
    for name, (robot, phase, after_s) in MOMENTS.items():
        starts = [t for p, t in episode.phases.get(robot, []) if p == phase]
        if not starts:
            raise ValueError(f"seed {episode.seed}'s run never reached {robot} {phase}: "
                             f"no '{name}' moment")
        out[name] = round(starts[0] + after_s, 2)
    return out


def cell(e: Episode) -> str:
    return f"ok {e.sim_time_s:.1f} s" if e.success else f"FAILED: {e.failure}"


def dropped(e: Episode) -> bool:
    """Whether the judge failed the episode for the object dropped (the judge's wording)."""
    return e.failure is not None and e.failure.startswith("object dropped")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--baseline", metavar="FILE",
                   help="a `handover eval --json` file with this seed's run without faults")
    p.add_argument("--max-sim-time", type=float, default=300.0)
    p.add_argument("--jobs", type=int, default=2, help="cells at once (default %(default)s)")
    p.add_argument("--only", metavar="MOMENT", action="append", choices=list(MOMENTS),
                   help="run only this moment's column (repeatable)")
    p.add_argument("--json", metavar="FILE", help="write every cell's episode here")
    args = p.parse_args()
    if args.jobs < 1:
        p.error("--jobs must be >= 1")
    config = EvalConfig(max_sim_time_s=args.max_sim_time)
    if args.baseline:
        try:
            base = next(Episode(**e) for e in json.load(open(args.baseline))["episodes"]
                        if e["seed"] == args.seed)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            p.error(f"--baseline {args.baseline}: {exc}")
        except StopIteration:
            p.error(f"--baseline {args.baseline} has no episode of seed {args.seed}")
    else:
        print(f"seed {args.seed} without faults ...", file=sys.stderr, flush=True)
        base = run_episodes([args.seed], config, progress=io.StringIO())[0].episode
    try:
        moments = moments_from(base)
    except ValueError as exc:
        print(f"fault_matrix: {exc}", file=sys.stderr)
        return 2
    moments = {k: v for k, v in moments.items() if not args.only or k in args.only}
    print(f"seed {args.seed} without faults: {cell(base)}; moments (sim s): "
          + ", ".join(f"{k} {v:g}" for k, v in moments.items()), flush=True)
    specs = [(f"{robot}/{service}", name, f"kill:{robot}/{service}@{t:g}")
             for robot in ROBOTS for service in SERVICES for name, t in moments.items()]

    def run(spec: str) -> Episode:
        e = run_episodes([args.seed], replace(config, faults=(parse_fault(spec),)),
                         progress=io.StringIO())[0].episode
        print(f"  {spec}: {cell(e)}; restarts {e.restarts or 'none'}", file=sys.stderr,
              flush=True)
        return e

    faults = [spec for *_, spec in specs]
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        done = dict(zip(faults, pool.map(run, faults), strict=True))
    width = max(len(s) for s, *_ in specs)
    print(f"{'killed':{width}} | " + " | ".join(f"{k} ({v:g} s)" for k, v in moments.items()))
    for target in dict.fromkeys(s for s, *_ in specs):
        row = [cell(done[spec]) for s, _, spec in specs if s == target]
        print(f"{target:{width}} | " + " | ".join(row))
    ok = sum(e.success for e in done.values())
    print(f"{ok}/{len(done)} cells succeeded; the object dropped in "
          f"{sum(dropped(e) for e in done.values())}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"seed": args.seed, "baseline": asdict(base), "moments": moments,
                       "cells": {s: asdict(e) for s, e in done.items()}}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
