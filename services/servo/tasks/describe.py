"""The trees in words: the servo README's task description is generated from the trees.

    python -m services.servo.tasks.describe            # print both trees as markdown
    python -m services.servo.tasks.describe --write    # rewrite services/servo/README.md's

README's section between ``<!-- tree:youbotN -->`` and ``<!-- /tree -->`` is this output for
that robot (a test checks it matches).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

import py_trees

from ..config import ServoConfig
from .core import Context, Phase, Recover
from .leaves import Servo

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def _line(node: py_trees.behaviour.Behaviour) -> str:
    kind = type(node).__name__
    if isinstance(node, Phase):
        if node.timeout_s is None:
            limit = "no timeout"
        else:
            limit = f"timeout {node.timeout_s:g} s, then " + (
                "goes on" if node.timeout_ok else "fails")
        return f"phase **`{node.name}`** ({limit})"
    if isinstance(node, Recover):
        kinds = ", ".join(sorted(node.on))
        text = f"*{node.name}*: again after a failure ({kinds}), at most {node.attempts} " \
               f"times: {node.reason}"
        if node.recovery is not None:
            only = "" if node.recover_on == node.on else \
                f" (after {', '.join(sorted(node.recover_on))})"
            text += f"; first{only}: *{node.recovery.name}*"
        return text
    if isinstance(node, py_trees.composites.Sequence):
        if not node.memory:
            return f"*{node.name}*, checked every tick:"
        return f"*{node.name}*, in order:"
    if isinstance(node, py_trees.composites.Selector):
        return f"*{node.name}*, the first that succeeds of:"
    if isinstance(node, py_trees.decorators.Decorator):
        small = ", small turns" if getattr(node, "small_turns", False) else ""
        return f"*{node.name}* ({kind}{small}) over:"
    if isinstance(node, Servo):
        tol = ", ".join(f"|{k}| < {v:g}" for k, v in node.tolerances.items())
        room = "".join(f" (|{k}| < {v:g} once it stops shrinking over {node.stuck_s:g} s)"
                       for k, v in node.room_tolerances.items())
        return f"{node.name} ({kind}: {tol}{room} for {node.hold_s:g} s; " \
               f"lost after {node.lost_s:g} s)"
    turns = getattr(node, "turns", None)
    if turns is not None:
        return f"{node.name} ({kind}, " + (
            "until seen)" if math.isinf(turns) else f"at most {turns:g} turn(s))")
    return f"{node.name} ({kind})"


def describe(root: py_trees.behaviour.Behaviour) -> str:
    """The tree as a nested markdown list, one node a line (a recovery under its retry)."""
    lines: list[str] = []

    def visit(node: py_trees.behaviour.Behaviour, depth: int) -> None:
        lines.append("  " * depth + "- " + _line(node))
        children = list(node.children)
        if isinstance(node, Recover) and node.recovery is not None:
            children = [node.main]
            visit(node.main, depth + 1)
            lines.append("  " * (depth + 1) + f"- between tries, *{node.recovery.name}*:")
            for c in node.recovery.children or [node.recovery]:
                visit(c, depth + 2)
            return
        for child in children:
            visit(child, depth + 1)

    visit(root, 0)
    return "\n".join(lines) + "\n"


def tree_markdown(robot: str, config: ServoConfig | None = None) -> str:
    from ..agent import build_tree

    return describe(build_tree(Context(robot, config or ServoConfig())))


def _section(robot: str) -> tuple[str, str]:
    return f"<!-- tree:{robot} -->\n", "<!-- /tree -->"


def readme_with_trees(text: str) -> str:
    """README text with each robot's tree section regenerated (ValueError without one)."""
    for robot in ("youbot1", "youbot2"):
        start, end = _section(robot)
        a = text.find(start)
        b = text.find(end, a + 1)
        if a < 0 or b < 0:
            raise ValueError(f"README has no section {start.strip()} ... {end}")
        text = text[:a + len(start)] + tree_markdown(robot) + text[b:]
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.servo.tasks.describe",
                                description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true",
                   help=f"rewrite the tree sections of {README.relative_to(README.parents[2])}")
    args = p.parse_args(argv)
    if args.write:
        README.write_text(readme_with_trees(README.read_text()))
        return 0
    for robot in ("youbot1", "youbot2"):
        sys.stdout.write(f"## {robot}\n\n{tree_markdown(robot)}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
