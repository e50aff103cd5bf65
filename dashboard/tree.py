"""A robot's behaviour tree as an HTML block for the page (pure: strings, no viser).

The block is one line per node, indented by depth, in the tree's depth-first order: a glyph and
colour for the status, the name, the kind, the status and the note (shortened; the whole note
is the line's tooltip). The *running path* (the running nodes whose ancestors all run: from the
root down to the running leaves, several branches under a parallel) is bold on a blue ground;
failed nodes are red. A subtree with nothing running or failed in it (a phase done, or one not
ticked yet) is one line, its node's, with a count of the nodes below it by status, so a tree of
60 nodes shows the path being run, the failures and little else.

Node names, notes and the phase come from the bus: every string is HTML-escaped (viser sets the
block as ``innerHTML``).

What a browser test can select:

- ``div.bt-tree[data-robot="youbot1"]``: one robot's block, with ``data-phase`` and
  ``data-nodes`` (the tree's node count); without a tree yet, ``data-nodes="0"``;
- ``div.bt-node``: one line per node shown, with ``data-id``, ``data-status`` (``invalid``,
  ``running``, ``success``, ``failure``), ``data-kind`` and ``data-depth``;
- class ``running-path`` on the lines of the running path, class ``failed`` on failed nodes;
- ``span.bt-more[data-hidden="N"]``: on a collapsed line, the N nodes left out below it.
"""

from __future__ import annotations

from collections import Counter
from html import escape

from protocol import messages as m

NOTE_CHARS = 48
"""A note longer than this is cut (with "…") on its line; the tooltip has all of it."""
INDENT_PX = 14
"""Indentation per level of depth."""

GLYPH = {"running": "▶", "success": "✓", "failure": "✗", "invalid": "○"}
COLOR = {"running": "#b26a00", "success": "#2e7d32", "failure": "#c62828", "invalid": "#9e9e9e"}
"""Each status's glyph and colour (a running node off the running path is amber)."""
PATH_STYLE = "font-weight:bold;color:#0b57d0;background:#e8f0fe"
"""The running path's lines."""
FAILED_STYLE = "color:#c62828;background:#fdecea"
KIND = {"sequence": "seq", "selector": "sel", "parallel": "par", "decorator": "deco",
        "action": "act", "condition": "cond"}
"""Short kind names, shown after each node's name."""
COUNTED = ("running", "failure", "success", "invalid")
"""Order of the status counts of a collapsed line."""


def running_path(tree: m.AgentTree) -> list[int]:
    """Ids of the running path's nodes, root first: every running node whose ancestors all run
    (empty when the root does not run)."""
    on: dict[int, bool] = {}
    for n in tree.nodes:  # a parent comes before its children (AgentTree checks it)
        on[n.id] = n.status == "running" and (n.parent is None or on[n.parent])
    return [i for i, yes in on.items() if yes]


def shorten(note: str, limit: int = NOTE_CHARS) -> str:
    """``note`` on one line, cut to ``limit`` characters with "…" when longer."""
    flat = " ".join(note.split())
    return flat if len(flat) <= limit else flat[:limit - 1].rstrip() + "…"


def _below(tree: m.AgentTree, children: dict[int, list[int]]) -> dict[int, Counter[str]]:
    """For every node, the statuses of the nodes below it (not itself), counted."""
    below: dict[int, Counter[str]] = {n.id: Counter() for n in tree.nodes}
    for n in reversed(tree.nodes):  # children before parents
        for c in children[n.id]:
            below[n.id][tree.nodes[c].status] += 1
            below[n.id].update(below[c])
    return below


def _line(node: m.TreeNode, depth: int, on_path: bool, hidden: Counter[str] | None) -> str:
    classes = ["bt-node"]
    if on_path:
        classes.append("running-path")
        look = PATH_STYLE
    elif node.status == "failure":
        look = FAILED_STYLE
    else:
        look = f"color:{COLOR[node.status]}"
    if node.status == "failure":
        classes.append("failed")
        look += ";font-weight:bold"
    style = f"padding-left:{depth * INDENT_PX + 2}px;{look}"
    name = escape(node.name)
    status = node.status if node.status != "invalid" else "not ticked"
    parts = [f'<span class="bt-glyph">{GLYPH[node.status]}</span> '
             f'<span class="bt-name">{name}</span> '
             f'<small style="color:#757575">{KIND[node.kind]}</small> '
             f'<span class="bt-status">{status}</span>']
    if hidden:
        n = sum(hidden.values())
        counts = ", ".join(f"{hidden[s]} {'not ticked' if s == 'invalid' else s}"
                           for s in COUNTED if hidden[s])
        parts.append(f' <span class="bt-more" data-hidden="{n}" style="color:#757575">'
                     f'(+{n} below: {counts})</span>')
    if node.note:
        parts.append(f' <span class="bt-note" style="font-weight:normal">— '
                     f'{escape(shorten(node.note))}</span>')
    title = f"{node.name} ({node.kind}, {node.status})" + (f": {node.note}" if node.note else "")
    return (f'<div class="{" ".join(classes)}" data-id="{node.id}" '
            f'data-status="{node.status}" data-kind="{node.kind}" data-depth="{depth}" '
            f'title="{escape(title)}" style="{style};white-space:nowrap;overflow:hidden;'
            f'text-overflow:ellipsis">{"".join(parts)}</div>')


def tree_html(tree: m.AgentTree | None, robot: str) -> str:
    """``robot``'s behaviour tree as an HTML block (see the module docstring); a line saying
    there is none yet while ``tree`` is None."""
    who = escape(robot)
    if tree is None:
        return (f'<div class="bt-tree" data-robot="{who}" data-nodes="0">'
                f"<b>{who}</b>: no behaviour tree yet (its servo publishes it on "
                f"<code>{who}/agent/tree</code> once a second of sim time)</div>")
    children: dict[int, list[int]] = {n.id: [] for n in tree.nodes}
    for n in tree.nodes[1:]:
        children[n.parent].append(n.id)  # type: ignore[index]  # only the root has none
    below = _below(tree, children)
    path = running_path(tree)
    on_path = set(path)
    failed = sum(1 for n in tree.nodes if n.status == "failure")
    head = (f"<b>{who}</b> · phase <code>{escape(tree.phase)}</code> · {len(tree.nodes)} nodes "
            f"· at {tree.stamp:.1f} s")
    if failed:
        head += f' · <b style="color:#c62828">{failed} failed</b>'
    trail = " → ".join(escape(tree.nodes[i].name) for i in path) or "nothing runs"
    lines = [f'<div class="bt-tree" data-robot="{who}" data-phase="{escape(tree.phase)}" '
             f'data-nodes="{len(tree.nodes)}" style="font-size:0.85em;line-height:1.45">',
             f'<div class="bt-head">{head}</div>',
             f'<div class="bt-trail" style="color:#0b57d0;margin-bottom:2px">running: '
             f"{trail}</div>"]
    stack = [(0, 0)]  # (node id, depth), depth first from the root
    while stack:
        i, depth = stack.pop()
        node, hidden = tree.nodes[i], below[i]
        collapse = bool(hidden) and not (hidden["running"] or hidden["failure"])
        lines.append(_line(node, depth, i in on_path, hidden if collapse else None))
        if not collapse:
            stack.extend((c, depth + 1) for c in reversed(children[i]))
    lines.append("</div>")
    return "\n".join(lines)


__all__ = ["running_path", "shorten", "tree_html"]
