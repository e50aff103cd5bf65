"""Reading ``handover eval`` result files: load, summarise, compare, and an HTML report.

Pure Python (no Zenoh, no pybullet). A result file is JSON in one of three shapes:

- the current one, ``{"format": "youbot-handover-eval/1", "provenance": {...},
  "episodes": [...]}``;
- an old bare list of episodes (no provenance);
- a bench file, ``{"<label>": [episodes], ...}``, one run per link setting: pick one with
  ``label``.

An episode is the dict ``handover eval`` writes (see :mod:`sim_server.evaluate`): ``seed``,
``success``, ``sim_time_s``, ``wall_time_s``, ``failure``, ``milestones``, ``words``,
``final_distance_m``, ``final_tilt_deg``, ``phases`` and ``trace_file``; only ``seed`` is
required here, the rest is read with defaults.

The public API: :func:`load_results` -> :class:`Results`; :func:`wilson_interval`;
:func:`failure_group`; :func:`phase_durations`; :func:`compare` -> :class:`Comparison` and
:func:`format_comparison`; :func:`write_html`.
"""

from __future__ import annotations

import html
import json
import math
import os
import pathlib
import re
import statistics
import urllib.parse
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

FORMAT = "youbot-handover-eval/1"
"""The ``format`` field of the current result file."""

IGNORED_IN_IDENTITY = ("wall_time_s", "trace_file")
"""Episode fields that do not count when deciding whether two episodes are identical."""

SAME_TIME_S = 1e-9
"""Sim times closer than this are equal."""

MAX_PROVENANCE_LINES = 20
"""At most this many lines of provenance differences in :func:`format_comparison`."""

ABSENT = "(absent)"
"""Stands for a provenance key one file lacks, in :attr:`Comparison.provenance_changes`."""


# -- loading ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Results:
    """One run of ``handover eval``: its provenance (``{}`` for old files) and its episodes."""

    provenance: dict[str, Any]
    episodes: list[dict[str, Any]]
    source: str = ""
    """Where it came from (the path, and the label of a bench file), for messages."""


def load_results(path: str | os.PathLike[str], label: str | None = None) -> Results:
    """Read a result file (current, bare-list or bench format; see the module docstring).

    ``label`` picks one run of a bench file; it is an error for the other formats. Raises
    :class:`ValueError` with a message naming ``path`` for a missing or unreadable file, bad
    JSON, an unknown format, a bench file without (or with an unknown) ``label``, or an
    episode that is not a dict with a ``"seed"``.
    """
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{p}: cannot read it ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not valid JSON ({exc})") from None

    source = str(p)
    provenance: dict[str, Any] = {}
    if isinstance(data, list):
        episodes = data
        if label is not None:
            raise ValueError(f"{p}: a plain list of episodes has no labels (got {label!r})")
    elif isinstance(data, dict) and "format" in data:
        if data["format"] != FORMAT:
            raise ValueError(f"{p}: unknown format {data['format']!r} (expected {FORMAT!r})")
        if label is not None:
            raise ValueError(f"{p}: a {FORMAT} file has no labels (got {label!r})")
        episodes = data.get("episodes")
        if not isinstance(episodes, list):
            raise ValueError(f"{p}: 'episodes' is missing or not a list")
        provenance = data.get("provenance") or {}
        if not isinstance(provenance, dict):
            raise ValueError(f"{p}: 'provenance' is not an object")
    elif isinstance(data, dict) and data and all(isinstance(v, list) for v in data.values()):
        labels = ", ".join(repr(k) for k in data)
        if label is None:
            raise ValueError(f"{p}: a bench file with several runs ({labels}); pick one by its "
                             "label")
        if label not in data:
            raise ValueError(f"{p}: no run labelled {label!r} (the labels: {labels})")
        episodes = data[label]
        source = f"{p} [{label}]"
    else:
        raise ValueError(f"{p}: unknown format: expected an object with \"format\": "
                         f"{FORMAT!r}, a list of episodes, or a bench file (label -> episodes)")

    for i, e in enumerate(episodes):
        if not isinstance(e, dict) or "seed" not in e:
            raise ValueError(f"{source}: episode {i} has no 'seed' (not an episode?)")
    return Results(provenance=provenance, episodes=list(episodes), source=source)


# -- statistics ---------------------------------------------------------------------------------
def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval (``lo``, ``hi``) of a success rate (default 95 %, z = 1.96).

    ``n == 0`` gives ``(0.0, 1.0)``: nothing is known.
    """
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


_NUMBER = re.compile(r"(?<![\w.])[-+]?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
_ROBOT_PHASE = re.compile(r"(\w+) (\w+): (.*)", re.DOTALL)
_WORD_SAID = re.compile(r"'(\w+)' said by (\w+) to (\w+)")
_WAITING_FOR = re.compile(r"waiting for ([^(]*?)\s*(?:\(|$)")
_TOUCHED = re.compile(r"object touched (.*?) at [-+]?\d")


def _numbers_to_n(text: str) -> str:
    """``text`` with each number (not one inside a word, like ``youbot1``) replaced by ``N``."""
    return _NUMBER.sub("N", text).strip()


def _drop_details(text: str) -> str:
    """``text`` without a trailing parenthesised part (the details: phases, contacts)."""
    return re.sub(r"\s*\([^()]*\)\s*$", "", text).strip()


def failure_group(failure: str) -> tuple[str, str]:
    """The grouping key (where, reason) of an episode's ``failure`` text.

    Tried in this order:

    - ``"timeout: ... waiting for X (...)"`` -> ``("timeout", "waiting for X")``;
    - ``"object dropped at ..."`` -> ``("object", "dropped")``;
    - ``"object touched X at ..."`` -> ``("object", "touched X")``;
    - ``"object fell over ..."`` -> ``("object", "fell over after the set-down")``;
    - ``"placed at ... but R"`` -> ``("placed", R)``;
    - ``"view_sent: R (...)"`` -> ``("view_sent", R)``, without the parenthesised details;
    - ``"'W' said by A to B ..."`` (a word on the wrong link) -> ``("W_sent", "said by A to
      B")``, e.g. ``("view_sent", ...)``;
    - ``"<robot> <phase>: R"`` (a service's own failure) -> ``("<robot> <phase>", R)``;
    - anything else -> ``("other", text)``.

    In every reason each number is replaced by ``N`` (``"timeout after N s"``), so that
    failures that differ only in their times or distances fall in one group.
    """
    text = failure.strip()
    if text.startswith("timeout:"):
        m = _WAITING_FOR.search(text)
        if m:
            return "timeout", f"waiting for {m.group(1).strip()}"
        return "timeout", _numbers_to_n(_drop_details(text[len("timeout:"):]))
    if text.startswith("object dropped"):
        return "object", "dropped"
    if text.startswith("object touched"):
        m = _TOUCHED.match(text)
        return "object", f"touched {m.group(1)}" if m else _numbers_to_n(text[len("object "):])
    if text.startswith("object fell over"):
        return "object", "fell over after the set-down"
    if text.startswith("placed at") and " but " in text:
        return "placed", _numbers_to_n(text.split(" but ", 1)[1])
    if text.startswith("view_sent:"):
        return "view_sent", _numbers_to_n(_drop_details(text[len("view_sent:"):]))
    m = _WORD_SAID.match(text)
    if m:
        return f"{m.group(1)}_sent", f"said by {m.group(2)} to {m.group(3)}"
    if text.startswith("'view'"):
        return "view_sent", _numbers_to_n(text[len("'view'"):])
    m = _ROBOT_PHASE.fullmatch(text)
    if m:
        return f"{m.group(1)} {m.group(2)}", _numbers_to_n(m.group(3))
    return "other", _numbers_to_n(text)


def phase_durations(episode: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """Per robot, the sim time (s) spent in each phase of ``episode``.

    A phase lasts from its start until the next phase's start, the last one until the
    episode's ``sim_time_s``; a phase entered more than once gets the sum. Phases are in the
    order they were first entered; an episode without ``phases`` gives ``{}``.
    """
    end_s = float(episode.get("sim_time_s") or 0.0)
    out: dict[str, dict[str, float]] = {}
    for robot, entered in (episode.get("phases") or {}).items():
        d = out.setdefault(robot, {})
        for (phase, start_s), end in zip(entered, [t for _, t in entered[1:]] + [end_s],
                                         strict=True):
            d[phase] = d.get(phase, 0.0) + max(0.0, float(end) - float(start_s))
    return out


def _phase_spans(episode: Mapping[str, Any]) -> dict[str, list[tuple[str, float, float]]]:
    """Per robot, each phase entered as (phase, start_s, end_s), in order."""
    end_s = float(episode.get("sim_time_s") or 0.0)
    out: dict[str, list[tuple[str, float, float]]] = {}
    for robot, entered in (episode.get("phases") or {}).items():
        ends = [t for _, t in entered[1:]] + [end_s]
        out[robot] = [(str(phase), float(start), max(float(start), float(end)))
                      for (phase, start), end in zip(entered, ends, strict=True)]
    return out


def _successes(episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [e for e in episodes if e.get("success")]


def _sim_s(e: Mapping[str, Any]) -> float:
    return float(e.get("sim_time_s") or 0.0)


def _median_sim_s(episodes: list[dict[str, Any]]) -> float | None:
    """The median sim time of the successes, s (``None`` without successes)."""
    sims = [_sim_s(e) for e in _successes(episodes)]
    return statistics.median(sims) if sims else None


def _flatten(value: Any, prefix: str) -> dict[str, Any]:
    """Nested dicts -> ``{"a.b.c": leaf}``; an empty dict is a leaf."""
    if isinstance(value, dict) and value:
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}.{k}"))
        return out
    return {prefix: value}


def _show(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(value)


# -- comparing two runs -------------------------------------------------------------------------
@dataclass(frozen=True)
class SeedComparison:
    """One seed's episode in A and in B (``None`` where that file lacks the seed)."""

    seed: int
    a: dict[str, Any] | None
    b: dict[str, Any] | None
    change: str
    """"identical", "same", "success -> FAILURE", "failure -> success", "faster by X s",
    "slower by X s", "failure changed", "only in A" or "only in B"."""

    @property
    def identical(self) -> bool:
        return self.change == "identical"


@dataclass(frozen=True)
class Comparison:
    """Two runs side by side, per seed, and their provenance differences."""

    a: Results
    b: Results
    seeds: list[SeedComparison]
    provenance_changes: list[tuple[str, Any, Any]] = field(default_factory=list)
    """(flattened key, value in A, value in B), for keys whose values differ; ``ABSENT``
    where a file lacks the key. Empty when either file has no provenance."""

    @property
    def identical_count(self) -> int:
        return sum(s.identical for s in self.seeds)

    @property
    def identical(self) -> bool:
        """Every seed is in both files and every episode is identical (``wall_time_s`` and
        ``trace_file`` aside)."""
        return all(s.identical for s in self.seeds)


def _comparable(e: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in e.items() if k not in IGNORED_IN_IDENTITY}


def _fmt_s(seconds: float) -> str:
    return f"{seconds:.1f}" if abs(seconds) >= 0.05 else f"{seconds:.3g}"


def _change(a: dict[str, Any], b: dict[str, Any]) -> str:
    if _comparable(a) == _comparable(b):
        return "identical"
    ok_a, ok_b = bool(a.get("success")), bool(b.get("success"))
    if ok_a and not ok_b:
        return "success -> FAILURE"
    if ok_b and not ok_a:
        return "failure -> success"
    if not ok_a and a.get("failure") != b.get("failure"):
        return "failure changed"
    d = _sim_s(b) - _sim_s(a)
    if d < -SAME_TIME_S:
        return f"faster by {_fmt_s(-d)} s"
    if d > SAME_TIME_S:
        return f"slower by {_fmt_s(d)} s"
    return "same"


def _by_seed(episodes: list[dict[str, Any]]) -> dict[tuple[int, int], dict[str, Any]]:
    """Episodes keyed by (seed, occurrence): a seed run twice is paired in order."""
    out: dict[tuple[int, int], dict[str, Any]] = {}
    for e in episodes:
        k = 0
        while (e["seed"], k) in out:
            k += 1
        out[(e["seed"], k)] = e
    return out


def _seed_order(key: tuple[Any, int]) -> tuple[int, Any, int]:
    """Numeric seeds first, in order, then any others by their text."""
    seed, k = key
    return (0, seed, k) if isinstance(seed, (int, float)) else (1, str(seed), k)


def compare(a: Results, b: Results) -> Comparison:
    """Pair the episodes of ``a`` and ``b`` by seed and say what changed in each, and which
    provenance values differ."""
    ea, eb = _by_seed(a.episodes), _by_seed(b.episodes)
    keys = sorted(set(ea) | set(eb), key=_seed_order)
    seeds = []
    for key in keys:
        x, y = ea.get(key), eb.get(key)
        change = "only in B" if x is None else "only in A" if y is None else _change(x, y)
        seeds.append(SeedComparison(seed=key[0], a=x, b=y, change=change))
    changes: list[tuple[str, Any, Any]] = []
    if a.provenance and b.provenance:
        fa, fb = _flatten(a.provenance, "provenance"), _flatten(b.provenance, "provenance")
        for k in sorted(set(fa) | set(fb)):
            va, vb = fa.get(k, ABSENT), fb.get(k, ABSENT)
            if va != vb:
                changes.append((k, va, vb))
    return Comparison(a=a, b=b, seeds=seeds, provenance_changes=changes)


def _outcome(e: dict[str, Any] | None) -> str:
    if e is None:
        return f"{'-':<14}"
    return f"{'ok' if e.get('success') else 'FAILED':<6} {_sim_s(e):>7.1f}"


def format_comparison(c: Comparison) -> str:
    """A readable report of :func:`compare`'s result: the provenance differences (at most
    ``MAX_PROVENANCE_LINES``), one line per seed (with the failure texts where they matter),
    the totals, and last either "the episodes are identical" or "N of M episodes differ"."""
    lines = [f"A: {c.a.source or '(A)'}", f"B: {c.b.source or '(B)'}"]
    if not c.a.provenance or not c.b.provenance:
        which = " and ".join(n for n, r in (("A", c.a), ("B", c.b)) if not r.provenance)
        lines.append(f"provenance: not recorded in {which}")
    elif not c.provenance_changes:
        lines.append("provenance: the same")
    else:
        lines.append("provenance differences (A -> B):")
        shown = c.provenance_changes
        if len(shown) > MAX_PROVENANCE_LINES:
            shown = shown[:MAX_PROVENANCE_LINES - 1]
        for k, va, vb in shown:
            lines.append(f"  {k}: {_show(va)} -> {_show(vb)}")
        if len(shown) < len(c.provenance_changes):
            lines.append(f"  ... and {len(c.provenance_changes) - len(shown)} more")

    lines.append("")
    lines.append(f"{'seed':>6}  {'A':<14}  {'B':<14}  {'B-A s':>7}  change")
    for s in c.seeds:
        diff = (f"{_sim_s(s.b) - _sim_s(s.a):>+7.1f}" if s.a is not None and s.b is not None
                else f"{'':>7}")
        lines.append(f"{s.seed!s:>6}  {_outcome(s.a)}  {_outcome(s.b)}  {diff}  {s.change}")
        if s.change not in ("identical", "same"):
            for name, e in (("A", s.a), ("B", s.b)):
                if e is not None and not e.get("success") and e.get("failure"):
                    lines.append(f"{'':>8}{name} failed: {e['failure']}")

    lines.append("")
    ok_a, ok_b = len(_successes(c.a.episodes)), len(_successes(c.b.episodes))
    lines.append(f"successes: A {ok_a}/{len(c.a.episodes)}, B {ok_b}/{len(c.b.episodes)}")
    ma, mb = _median_sim_s(c.a.episodes), _median_sim_s(c.b.episodes)
    lines.append("median sim time of successes: "
                 f"A {'none' if ma is None else f'{ma:.1f} s'}, "
                 f"B {'none' if mb is None else f'{mb:.1f} s'}")
    total = len(c.seeds)
    lines.append(f"identical episodes: {c.identical_count} of {total}")
    lines.append("the episodes are identical" if c.identical
                 else f"{total - c.identical_count} of {total} episodes differ")
    return "\n".join(lines)


# -- the HTML report ----------------------------------------------------------------------------
_PALETTE = ("#0067a5", "#f38400", "#8db600", "#be0032", "#a1caf1", "#f3c300", "#875692",
            "#008856", "#e68fac", "#c2b280", "#604e97", "#f99379", "#848482", "#dcd300",
            "#b3446c", "#882d17", "#f6a600", "#654522", "#e25822", "#2b3d26")
"""Kelly's colours of maximum contrast (without white and black), one per phase."""

_CSS = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 1.5em auto; max-width: 1100px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: .5em 0; }
th, td { border: 1px solid #ccc; padding: .2em .5em; text-align: left; vertical-align: top; }
th { background: #f2f2f2; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
tr.failed td.outcome { color: #b00; font-weight: bold; }
.legend span { display: inline-block; margin: 0 1em .3em 0; white-space: nowrap; }
.legend i { display: inline-block; width: 1em; height: 1em; vertical-align: -.15em;
            margin-right: .3em; border: 1px solid #888; }
.muted { color: #777; } code { font-size: .95em; }
svg text { font: 11px system-ui, sans-serif; fill: #333; }
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _phase_colours(episodes: list[dict[str, Any]]) -> dict[str, str]:
    """Each phase name (first-seen order over all episodes and robots) -> a fill colour."""
    names: dict[str, None] = {}
    for e in episodes:
        for entered in (e.get("phases") or {}).values():
            for phase, _ in entered:
                names.setdefault(str(phase), None)
    out = {}
    for i, name in enumerate(names):
        out[name] = (_PALETTE[i] if i < len(_PALETTE)
                     else f"hsl({(i * 137.508) % 360:.0f}, 55%, 55%)")
    return out


def _nice_max(value: float) -> float:
    """A round axis end at or above ``value`` (at least 1)."""
    if value <= 1.0:
        return 1.0
    step = 10 ** math.floor(math.log10(value))
    for k in (1, 2, 2.5, 5, 10):
        if k * step >= value:
            return k * step
    return 10 * step


def _axis(x0: float, x1: float, y: float, max_s: float, unit: str = "s") -> str:
    """A horizontal axis from ``x0`` to ``x1`` px for 0..``max_s`` with five ticks."""
    parts = [f'<line x1="{x0}" y1="{y}" x2="{x1}" y2="{y}" stroke="#888"/>']
    for i in range(6):
        v = max_s * i / 5
        x = x0 + (x1 - x0) * i / 5
        parts.append(f'<line x1="{x:.1f}" y1="{y}" x2="{x:.1f}" y2="{y + 4}" stroke="#888"/>')
        parts.append(f'<text x="{x:.1f}" y="{y + 16}" text-anchor="middle">{v:g} {unit}</text>')
    return "".join(parts)


def _rate_svg(successes: int, n: int) -> str:
    lo, hi = wilson_interval(successes, n)
    w, x0, x1 = 640, 20, 600
    rate = successes / n if n else 0.0
    sx = lambda p: x0 + (x1 - x0) * p  # noqa: E731
    return (
        f'<svg class="rate" width="{w}" height="70" viewBox="0 0 {w} 70" role="img">'
        f'<title>success rate {rate:.0%}, 95 % interval {lo:.0%} to {hi:.0%}</title>'
        f'<rect x="{x0}" y="10" width="{x1 - x0}" height="22" fill="#eee" stroke="#ccc"/>'
        f'<rect x="{x0}" y="10" width="{sx(rate) - x0:.1f}" height="22" fill="#59a14f"/>'
        f'<line x1="{sx(lo):.1f}" y1="21" x2="{sx(hi):.1f}" y2="21" stroke="#222" '
        'stroke-width="2"/>'
        f'<line x1="{sx(lo):.1f}" y1="13" x2="{sx(lo):.1f}" y2="29" stroke="#222" '
        'stroke-width="2"/>'
        f'<line x1="{sx(hi):.1f}" y1="13" x2="{sx(hi):.1f}" y2="29" stroke="#222" '
        'stroke-width="2"/>'
        + _axis(x0, x1, 36, 100, "%") + "</svg>")


def _sim_time_svg(successes: list[dict[str, Any]]) -> str:
    """A strip plot of the successes' sim times, with the median and the worst marked."""
    sims = [_sim_s(e) for e in successes]
    w, x0, x1 = 640, 20, 600
    max_s = _nice_max(max(sims))
    sx = lambda s: x0 + (x1 - x0) * s / max_s  # noqa: E731
    med, worst = statistics.median(sims), max(sims)
    parts = [f'<svg class="sim-times" width="{w}" height="110" viewBox="0 0 {w} 110" '
             'role="img"><title>sim time of the successes</title>']
    for i, e in enumerate(sorted(successes, key=_sim_s)):
        y = 30 + (i % 7) * 6  # a little vertical spread so that equal times stay visible
        parts.append(f'<circle cx="{sx(_sim_s(e)):.1f}" cy="{y}" r="4" fill="#4e79a7" '
                     f'fill-opacity="0.7"><title>seed {_e(e["seed"])}: '
                     f'{_sim_s(e):.1f} s</title></circle>')
    for label, v, colour in (("median", med, "#e15759"), ("worst", worst, "#b07aa1")):
        parts.append(f'<line x1="{sx(v):.1f}" y1="16" x2="{sx(v):.1f}" y2="74" '
                     f'stroke="{colour}" stroke-dasharray="4 2"/>')
        anchor = "end" if label == "median" else "start"
        dx = -3 if label == "median" else 3
        parts.append(f'<text x="{sx(v) + dx:.1f}" y="12" text-anchor="{anchor}" '
                     f'style="fill:{colour}">{label} {v:.1f} s</text>')
    parts.append(_axis(x0, x1, 80, max_s))
    parts.append("</svg>")
    return "".join(parts)


def _phases_svg(episodes: list[dict[str, Any]], colours: dict[str, str]) -> str:
    """Per seed, one stacked bar per robot: its phases, coloured, along the sim time."""
    bar_h, gap, label_w, w = 12, 8, 170, 960
    x0, x1 = label_w, w - 20
    robots = sorted({r for e in episodes for r in (e.get("phases") or {})})
    max_s = _nice_max(max([_sim_s(e) for e in episodes] + [1.0]))
    sx = lambda s: x0 + (x1 - x0) * s / max_s  # noqa: E731
    rows_h = [max(1, len(robots)) * bar_h + gap for _ in episodes]
    h = sum(rows_h) + 30
    parts = [f'<svg class="phases" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img">'
             '<title>time in each phase, per seed and robot</title>']
    y = 4.0
    for e, row_h in zip(episodes, rows_h, strict=True):
        spans = _phase_spans(e)
        ok = bool(e.get("success"))
        parts.append(f'<g class="seed-bars" data-seed="{_e(e["seed"])}">')
        parts.append(f'<text x="4" y="{y + bar_h - 2:.1f}" style="fill:{"#333" if ok else "#b00"}">'
                     f'seed {_e(e["seed"])}{"" if ok else " (failed)"}</text>')
        for j, robot in enumerate(robots):
            by = y + j * bar_h
            parts.append(f'<text x="{x0 - 4}" y="{by + bar_h - 3:.1f}" text-anchor="end" '
                         f'style="fill:#777">{_e(robot)}</text>')
            for phase, start_s, end_s in spans.get(robot, []):
                parts.append(
                    f'<rect x="{sx(start_s):.2f}" y="{by:.1f}" '
                    f'width="{max(0.0, sx(end_s) - sx(start_s)):.2f}" height="{bar_h - 2}" '
                    f'fill="{colours.get(phase, "#999")}"><title>seed {_e(e["seed"])} '
                    f'{_e(robot)} {_e(phase)}: {start_s:.1f} to {end_s:.1f} s '
                    f'({end_s - start_s:.1f} s)</title></rect>')
        parts.append("</g>")
        y += row_h
    parts.append(_axis(x0, x1, y + 2, max_s))
    parts.append("</svg>")
    return "".join(parts)


def _table(header: list[str], rows: list[str]) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _num(value: Any, fmt: str) -> str:
    return "" if value is None else format(float(value), fmt)


def write_html(results: Results, out_dir: str | os.PathLike[str], *,
               title: str | None = None) -> pathlib.Path:
    """Write ``out_dir/index.html``, one self-contained page (inline CSS and SVG) about
    ``results``, and return its path; ``out_dir`` is created if need be.

    The page shows the success rate with its 95 % Wilson interval, the sim times of the
    successes (median and worst marked), the failures grouped by :func:`failure_group`, the
    time in each phase per seed and robot, every episode (a failed one's ``trace_file`` linked
    as given, relative to the page), and the provenance.
    """
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    episodes = results.episodes
    ok = _successes(episodes)
    n = len(episodes)
    title = title or "handover eval results"
    lo, hi = wilson_interval(len(ok), n)

    body = [f"<h1>{_e(title)}</h1>"]
    command = results.provenance.get("command")
    if command:
        body.append(f"<p><code>{_e(command)}</code></p>")
    if results.source:
        body.append(f'<p class="muted">from {_e(results.source)}</p>')

    body.append("<h2>Success rate</h2>")
    if n:
        body.append(f'<p class="rate-text"><b>{len(ok)}/{n} succeeded ({len(ok) / n:.0%})</b>'
                    f"; 95 % Wilson interval {lo:.0%} to {hi:.0%}</p>")
        body.append(_rate_svg(len(ok), n))
    else:
        body.append('<p class="rate-text"><b>0/0 succeeded</b>: no episodes</p>')

    body.append("<h2>Sim time of the successes</h2>")
    if ok:
        sims = [_sim_s(e) for e in ok]
        body.append(f"<p>median {statistics.median(sims):.1f} s, worst {max(sims):.1f} s, "
                    f"best {min(sims):.1f} s</p>")
        body.append(_sim_time_svg(ok))
    else:
        body.append('<p class="muted">no successes</p>')

    body.append("<h2>Failures</h2>")
    groups: dict[tuple[str, str], list[Any]] = {}
    for e in episodes:
        if not e.get("success"):
            key = failure_group(str(e.get("failure") or "no failure recorded"))
            groups.setdefault(key, []).append(e["seed"])
    if groups:
        rows = [f"<tr><td>{_e(where)}</td><td>{_e(reason)}</td><td class=\"num\">{len(seeds)}"
                f"</td><td>{_e(', '.join(str(s) for s in seeds))}</td></tr>"
                for (where, reason), seeds in sorted(groups.items(),
                                                     key=lambda kv: (-len(kv[1]), kv[0]))]
        body.append(_table(["where", "reason", "count", "seeds"], rows))
    else:
        body.append('<p class="muted">no failures</p>')

    body.append("<h2>Time in each phase</h2>")
    if any(e.get("phases") for e in episodes):
        colours = _phase_colours(episodes)
        legend = "".join(f'<span><i style="background:{c}"></i>{_e(p)}</span>'
                         for p, c in colours.items())
        body.append(f'<div class="legend">{legend}</div>')
        body.append(_phases_svg(episodes, colours))
    else:
        body.append('<p class="muted">no phases recorded</p>')

    body.append("<h2>Episodes</h2>")
    if episodes:
        rows = []
        for e in episodes:
            success = bool(e.get("success"))
            failure = "" if success else _e(e.get("failure") or "")
            trace = e.get("trace_file")
            if not success and trace:
                href = _e(urllib.parse.quote(str(trace)))
                failure += f' <a href="{href}">trace</a>'
            rows.append(
                f'<tr class="{"ok" if success else "failed"}"><td class="num">{_e(e["seed"])}'
                f'</td><td class="outcome">{"success" if success else "FAILED"}</td>'
                f'<td class="num">{_num(e.get("sim_time_s"), ".1f")}</td>'
                f'<td class="num">{_num(e.get("wall_time_s"), ".1f")}</td>'
                f'<td class="num">{_num(e.get("final_distance_m"), ".3f")}</td>'
                f'<td class="num">{_num(e.get("final_tilt_deg"), ".1f")}</td>'
                f"<td>{failure}</td></tr>")
        body.append(_table(["seed", "outcome", "sim time s", "wall time s", "final distance m",
                            "final tilt deg", "failure"], rows))
    else:
        body.append('<p class="muted">no episodes</p>')

    body.append("<h2>Provenance</h2>")
    if results.provenance:
        flat = _flatten(results.provenance, "provenance")
        rows = [f"<tr><td><code>{_e(k[len('provenance.'):])}</code></td><td>{_e(_show(v))}"
                "</td></tr>" for k, v in flat.items()]
        body.append(_table(["key", "value"], rows))
    else:
        body.append('<p class="muted">not recorded (an old result file)</p>')

    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")
    path = out / "index.html"
    path.write_text(page, encoding="utf-8")
    return path
