"""Rules of the world for the services: sensors only, no simulator, validated input."""

from __future__ import annotations

import argparse
import ast

import pytest
from _support import ROOT

from protocol import codec
from protocol.keys import ROBOTS, Keys
from services.runtime import Node

SERVICES = ROOT / "services"


TOOLING = ("handover.cli", "handover.launcher", "handover.record", "handover.compose",
           "handover.processes", "handover.profiling")
"""The tooling's modules the contract and the services never import (the router and its access
control a service may start in a test, but not the launcher that starts services)."""


def imported_modules(path) -> list[str]:
    """Every module a Python file imports (``from . import x`` counts as "")."""
    out: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            out.append(node.module or "")
    return out


def test_the_contract_and_the_services_import_no_tooling():
    for root in (ROOT / "protocol", SERVICES):
        for path in root.rglob("*.py"):
            for name in imported_modules(path):
                assert not name.startswith(TOOLING), f"{path}: imports {name}"
                if root.name == "protocol":
                    assert not name.startswith(("handover", "services", "sim_server",
                                                "dashboard")), f"{path}: imports {name}"


def test_nothing_in_services_imports_the_simulator_or_reads_truth():
    for path in SERVICES.rglob("*.py"):
        for name in imported_modules(path):
            assert not name.startswith("sim_server"), f"{path}: imports {name}"
        text = path.read_text()
        assert "truth" not in text.replace("ground truth", ""), f"{path} mentions truth keys"


def _float_literals(path) -> set[float]:
    return {node.value for node in ast.walk(ast.parse(path.read_text(), str(path)))
            if isinstance(node, ast.Constant) and isinstance(node.value, float)}


def test_the_task_contract_is_defined_once_and_nothing_in_services_copies_it():
    """The workpiece's size, the handover height and the place spot's offset come from
    protocol/task.py: the sim builds its world from them, and no service holds the numbers as
    literals of its own (a copy would drift); the sim's place spot is the contract's."""
    from protocol import task
    from sim_server import evaluate, world

    assert world.CYLINDER_RADIUS_M == evaluate.CYLINDER_RADIUS_M == task.WORKPIECE_RADIUS_M
    assert world.CYLINDER_HEIGHT_M == evaluate.CYLINDER_HEIGHT_M == task.WORKPIECE_LENGTH_M
    assert world.PLACE_SPOT_FROM_WALL_M - world.PLACE_BOARD_THICKNESS_M == pytest.approx(
        task.PLACE_SPOT_FROM_BOARD_M, abs=1e-12)
    contract = {task.WORKPIECE_RADIUS_M, task.WORKPIECE_LENGTH_M, task.WORKPIECE_LENGTH_M / 2,
                task.PLACE_SPOT_FROM_BOARD_M, task.HANDOVER_HEIGHT_M}
    copies = {str(p.relative_to(ROOT)): sorted(_float_literals(p) & contract)
              for p in SERVICES.rglob("*.py") if _float_literals(p) & contract}
    # The few equal numbers that are not the contract, each named here:
    allowed = {"services/servo/config.py": [0.45],  # a turn rate, a reach, a box's half side
               "services/arm/config.py": [0.015, 0.45],  # a tcp offset; a reach
               "services/arm/geometry.py": [0.015],  # the same tcp offset
               "services/perception/config.py": [0.45]}  # a saturation
    assert {k: v for k, v in copies.items() if allowed.get(k) != v} == {}, copies


def test_the_dashboard_draws_the_room_from_messages_not_from_the_simulator():
    for path in (ROOT / "dashboard").rglob("*.py"):
        for name in imported_modules(path):
            assert not name.startswith("sim_server"), f"{path}: imports {name}"


def _args(service: str, robot: str) -> argparse.Namespace:
    from handover.cli import build_parser

    parser = build_parser([service])
    return parser.parse_args([service, "--robot", robot])


def _allowed(key: str, robot: str) -> bool:
    partner = next(r for r in ROBOTS if r != robot)
    return (key.startswith(f"coop/{robot}/") or key == "coop/sim/clock"
            or key == f"coop/link/{partner}/{robot}" or key == f"coop/sim/ack/{robot}/servo")


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("service", ["perception", "servo", "arm"])
def test_each_service_subscribes_only_to_its_robots_sensors_and_words(session, service, robot):
    import importlib

    module = importlib.import_module(f"services.{service}.service")
    # Someone listens to everything, so lockstep's wait for subscribers returns at once.
    session.declare_subscriber("coop/**", lambda _s: None)
    node = Node(session, Keys(), robot, service)
    args = _args(service, robot)
    if service == "perception":
        from services.perception.config import PerceptionConfig

        module.build(node, PerceptionConfig(), lockstep=True)
    elif service == "arm":
        from services.arm.config import ArmConfig

        module.build(node, ArmConfig(), lockstep=True)
    else:
        args.lockstep = True
        module.build(node, args)
    keys = list(node._handlers) + [p for p, _, _ in node._prefix_handlers]
    assert keys, "a service that listens to nothing"
    for key in keys:
        assert "truth" not in key and _allowed(key, robot), f"{service}/{robot} listens to {key}"


def test_invalid_messages_are_counted_and_never_handled(session, client_settings):
    import time

    from protocol import messages as m
    from protocol.session import open_session

    node = Node(session, Keys(), "youbot1", "test")
    got = []
    node.on("coop/youbot1/joints/state", m.JointState, got.append)
    node.declare()
    with open_session(client_settings) as other:
        time.sleep(0.3)
        other.put("coop/youbot1/joints/state", b"{broken", encoding=codec.JSON)
        other.put("coop/youbot1/joints/state", b'{"stamp": -1}', encoding=codec.JSON)
        good = m.JointState(stamp=1.0, tick=30, arm_q_rad=(0.0,) * 5, arm_dq_radps=(0.0,) * 5,
                            finger_position_m=(0.0, 0.0), finger_stalled=(False, False))
        codec.put_json(other, "coop/youbot1/joints/state", good)
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            node.poll(0.1)
    assert got == [good]
    assert node.invalid == {"coop/youbot1/joints/state": 2}


def test_a_node_refuses_oversized_payloads_uncopied_and_bounds_its_inbox(session,
                                                                         client_settings):
    """A payload over the protocol's limit is counted invalid without being copied; while the
    main thread does not poll (a stopped or slow process) the inbox takes at most
    ``MAX_INBOX`` samples, and the rest are dropped and counted, not queued."""
    import time

    from protocol import messages as m
    from protocol.session import open_session
    from services import runtime

    node = Node(session, Keys(), "youbot1", "test")
    got = []
    node.on("coop/youbot1/joints/state", m.JointState, got.append)
    node.declare()
    good = m.JointState(stamp=1.0, tick=30, arm_q_rad=(0.0,) * 5, arm_dq_radps=(0.0,) * 5,
                        finger_position_m=(0.0, 0.0), finger_stalled=(False, False))
    n = runtime.MAX_INBOX + 100
    with open_session(client_settings) as other:
        time.sleep(0.3)
        import zenoh

        pub = other.declare_publisher("coop/youbot1/joints/state", encoding=codec.JSON,
                                      congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(b" " * (codec.MAX_JSON_BYTES + 1))
        for _ in range(n):
            codec.put_json(pub, None, good)
        deadline = time.monotonic() + 10
        while sum(node.dropped.values()) + node._inbox.qsize() < n + 1 and \
                time.monotonic() < deadline:
            time.sleep(0.05)
    assert node._inbox.qsize() == runtime.MAX_INBOX
    assert node.dropped == {"coop/youbot1/joints/state": n + 1 - runtime.MAX_INBOX}
    while node.poll(0.1):
        pass
    assert node.invalid == {"coop/youbot1/joints/state": 1}
    assert len(got) == runtime.MAX_INBOX - 1 and node._inbox_bytes == 0


def test_a_handler_that_fails_is_counted_and_the_node_goes_on(session, client_settings):
    """A valid message its handler fails on (a bug, or a case it did not foresee) no longer
    kills the service: the failure is logged and counted per key, and the next message is
    handled."""
    import time

    from protocol import messages as m
    from protocol.session import open_session

    node = Node(session, Keys(), "youbot1", "test")
    got = []

    def handler(msg):
        if msg.tick == 13:
            raise AttributeError("a field the handler did not expect")
        got.append(msg.tick)

    node.on("coop/youbot1/joints/state", m.JointState, handler)
    node.declare()
    with open_session(client_settings) as other:
        time.sleep(0.3)
        for tick in (12, 13, 14):
            codec.put_json(other, "coop/youbot1/joints/state", m.JointState(
                stamp=tick / 30.0, tick=tick, arm_q_rad=(0.0,) * 5, arm_dq_radps=(0.0,) * 5,
                finger_position_m=(0.0, 0.0), finger_stalled=(False, False)))
        deadline = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < deadline:
            node.poll(0.1)
    assert got == [12, 14]
    assert node.failed == {"coop/youbot1/joints/state": 1} and node.invalid == {}


def test_a_clock_that_jumps_is_refused_and_the_followed_clock_goes_on(session, client_settings):
    """A tick 2**62 ahead froze the servos; an episode 5 ahead reset them: through a service's
    Node, such clocks are counted as invalid and never handled; the sim's next ticks and its
    next episode are."""
    import time

    from protocol import messages as m
    from protocol.session import open_session

    node = Node(session, Keys(), "youbot1", "test")
    got = []
    node.on("coop/sim/clock", m.Clock, got.append)
    node.declare()
    ticks = [(0, 10), (0, 4611686018427387904), (5, 11), (0, 11), (1, 0), (0, 12)]
    with open_session(client_settings) as other:
        time.sleep(0.3)
        for episode, tick in ticks:
            codec.put_json(other, "coop/sim/clock", m.Clock(stamp=tick / 30.0 if tick < 1e6
                                                            else 1.0, tick=tick, dt_s=1 / 30,
                                                            episode=episode))
        deadline = time.monotonic() + 5
        while (len(got) < 3 or sum(node.invalid.values()) < 3) and time.monotonic() < deadline:
            node.poll(0.1)
    assert [(c.episode, c.tick) for c in got] == [(0, 10), (0, 11), (1, 0)]
    assert node.invalid == {"coop/sim/clock": 3}  # the jump, the skipped episode, the old one
