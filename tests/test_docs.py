"""The design document stays in step with the code: docs/architecture.md lists every key the
README's keys table lists, and nothing in the repository points at the old design file."""

from __future__ import annotations

import inspect
import pathlib
import re
import subprocess

import pytest

from protocol.keys import ROBOTS, SERVICES, Keys

ROOT = pathlib.Path(__file__).resolve().parents[1]
ARCHITECTURE = ROOT / "docs" / "architecture.md"
OLD_DESIGN = "DESIGN" + ".md"  # spelled apart, so that this file does not name it
DEPARTURES = "## Departures from the original design"

PARAMETER_VALUES: dict[str, tuple[str, ...]] = {
    "robot": ROBOTS, "sender": ROBOTS, "receiver": ROBOTS, "robot_or_role": ROBOTS,
    "service": SERVICES,
}
"""The values each parameter of a ``Keys`` method is called with."""


def code_keys(keys: Keys) -> set[str]:
    """Every key ``keys`` builds: its string properties, and its methods called with every
    robot and service."""
    out: set[str] = set()
    for name, attr in inspect.getmembers(type(keys)):
        if name.startswith("_"):
            continue
        if isinstance(attr, property):
            value = getattr(keys, name)
            if isinstance(value, str):
                out.add(value)
        elif inspect.isfunction(attr):
            params = list(inspect.signature(attr).parameters)[1:]
            unknown = [p for p in params if p not in PARAMETER_VALUES]
            assert not unknown, f"Keys.{name}: add {unknown} to PARAMETER_VALUES"
            calls: list[tuple[str, ...]] = [()]
            for p in params:
                calls = [c + (v,) for c in calls for v in PARAMETER_VALUES[p]]
            for args in calls:
                value = getattr(keys, name)(*args)
                out.update([value] if isinstance(value, str) else value)
    return out


def backticked_keys(text: str, root: str = "coop") -> list[str]:
    """The key expressions in backticks, line by line: ``coop/...`` spelled in full, and a
    short form ``/b/c`` after one (as in ``coop/<robot>/arm/goal``, ``/arm/status``) standing
    for the previous key with its last segments replaced."""
    out: list[str] = []
    for line in text.splitlines():
        last: list[str] | None = None
        for span in re.findall(r"`([^`\s]+)`", line):
            if span.startswith(root + "/"):
                last = span.split("/")
                out.append(span)
            elif span.startswith("/") and last is not None:
                tail = span.strip("/").split("/")
                out.append("/".join(last[:-len(tail)] + tail))
    return out


def readme_key_table() -> list[str]:
    """The keys in the first column of the README's keys table (section "## Keys")."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("\n## Keys\n", 1)
    assert len(section) == 2, "README.md has no '## Keys' section"
    lines = section[1].splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("|")), len(lines))
    cells = []
    for line in lines[start:]:
        if not line.startswith("|"):
            break  # the end of the section's first table
        cells.append(line.split("|")[1])
    return backticked_keys("\n".join(cells))


def matches(pattern: str, key: str) -> bool:
    """``pattern`` as written in a document, each ``<...>`` standing for one key chunk."""
    regex = "".join("[^/]+" if part.startswith("<") else re.escape(part)
                    for part in re.split(r"(<[^>/]+>)", pattern) if part)
    return re.fullmatch(regex, key) is not None


def test_the_architecture_lists_every_key_of_the_readme_table():
    keys = code_keys(Keys("coop"))
    table = readme_key_table()
    assert len(table) >= 20, f"README keys table not found or shrunk: {table}"
    unknown = [p for p in table if not any(matches(p, k) for k in keys)]
    assert not unknown, f"README's keys table lists keys that protocol/keys.py lacks: {unknown}"
    listed = sorted(k for k in keys if any(matches(p, k) for p in table))
    documented = backticked_keys(ARCHITECTURE.read_text())
    missing = [k for k in listed if not any(matches(p, k) for p in documented)]
    assert not missing, f"docs/architecture.md does not list these keys: {missing}"


def _repository_files() -> list[pathlib.Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                              "--exclude-standard"], cwd=ROOT, capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / name for name in out.stdout.decode().split("\0") if name]


def test_nothing_refers_to_the_old_design_file():
    files = _repository_files()
    assert ARCHITECTURE in files
    offenders = []
    for path in files:
        if not path.is_file():
            continue  # deleted in the working tree
        text = path.read_bytes().decode("utf-8", "replace")
        if path == ARCHITECTURE:
            assert DEPARTURES in text, f"{path} lost its section {DEPARTURES!r}"
            head, _, rest = text.partition(DEPARTURES)
            following = re.search(r"^## ", rest, re.MULTILINE)
            text = head + (rest[following.start():] if following else "")
        if OLD_DESIGN in text:
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, f"these files still refer to {OLD_DESIGN}: {offenders}"


def test_the_servo_readme_describes_the_trees_the_code_builds():
    from services.servo.tasks.describe import README, readme_with_trees

    text = README.read_text()
    assert "<!-- tree:youbot1 -->" in text and "<!-- tree:youbot2 -->" in text
    assert readme_with_trees(text) == text, (
        "services/servo/README.md's trees are stale: python -m services.servo.tasks.describe "
        "--write")
    for phase in ("search_partner", "approach_place", "wait_grasped", "take"):
        assert f"**`{phase}`**" in text


def test_the_tree_description_names_every_phase_and_changes_with_the_config():
    from services.servo.agent import Agent
    from services.servo.config import ServoConfig
    from services.servo.tasks.describe import tree_markdown

    for robot in ROBOTS:
        text = tree_markdown(robot)
        for phase in Agent(robot, ServoConfig()).phase_names:
            assert f"**`{phase}`**" in text
    assert "timeout 120 s" in tree_markdown("youbot1")
    assert "timeout 71 s" in tree_markdown("youbot1", ServoConfig(search_partner_timeout_s=71))
