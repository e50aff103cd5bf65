"""Fuzz a live system (``handover up --headless``, realtime) with ``--messages`` schema-valid,
absurd and broken messages on every key its processes consume, and print what it sent and
found (handover/fuzz.py): messages, keys, how many were invalid by their model, how many the
sim counted on its keys, processes that died or were restarted, the clock after the run, and
whether the bodies stayed finite and in the room. Exits 1 when a check fails.

    python bench/fuzz.py --messages 10000
"""

from __future__ import annotations

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--messages", type=int, default=10000, help="how many (default %(default)s)")
    p.add_argument("--rate", type=float, default=400.0, metavar="HZ",
                   help="messages a second at most (default %(default)s)")
    p.add_argument("--log", default=None, metavar="FILE", help="write `up`'s output here")
    args = p.parse_args(argv)
    if args.messages < 1 or not args.rate > 0:
        p.error("--messages must be >= 1 and --rate > 0")
    from handover.fuzz import run_fuzz

    log = open(args.log, "w") if args.log else None  # noqa: SIM115 - closed below
    try:
        r = run_fuzz(args.messages, rate_hz=args.rate, log=log)
    finally:
        if log is not None:
            log.close()
    for line in r.lines():
        print(line)
    worst = sorted(r.per_key.items(), key=lambda kv: -kv[1][0])[:5]
    print("most fuzzed keys: " + ", ".join(f"{k} {n} ({bad} invalid)" for k, (n, bad) in worst))
    ok = not r.crashes and r.clock_advanced_s > 0.0 and r.bodies_ok and \
        r.sim_counted >= r.sim_expected
    print("result: " + ("every check passed" if ok else "FAILED"))
    for line in r.crashes[:10]:
        print("  " + line)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
