"""``handover compare A.json B.json``: what changed, per seed, between two eval results.

Prints each seed's outcome and sim time in A and in B and what changed (success -> FAILURE,
failure -> success, faster or slower, identical), the totals, and how the two runs' provenance
differs (revision, configuration, link, machine, packages). The last line says "the episodes
are identical" exactly when every seed is in both files with the same episode (wall time
aside): an ablation, or a check that ``--jobs`` changes nothing, is one command.
"""

from __future__ import annotations

import argparse

from .results import compare, format_comparison, load_results


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("a", metavar="A.json", help="a results file of `handover eval --json`")
    p.add_argument("b", metavar="B.json", help="another one")
    p.add_argument("--label-a", default=None, metavar="LABEL",
                   help="in a bench_eval.py file with several runs, the run to take from A")
    p.add_argument("--label-b", default=None, metavar="LABEL", help="likewise for B")


def run(args: argparse.Namespace) -> int:
    try:
        a = load_results(args.a, label=args.label_a)
        b = load_results(args.b, label=args.label_b)
    except ValueError as exc:
        raise SystemExit(f"handover compare: {exc}") from None
    c = compare(a, b)
    print(format_comparison(c))
    return 0 if c.identical else 1
