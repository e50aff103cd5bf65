"""Fuzzing a live system: schema-valid, absurd and broken messages on every key a process
consumes, from an outside session (``bench/fuzz.py``, ``tests/test_fuzz.py``).

:func:`message_strategy` draws JSON documents from a message model's JSON Schema (hypothesis
strategies built from the schema: numbers within its bounds or anywhere, strings, enums,
tuples and lists of the sizes it allows, ``null`` where it allows one) and breaks some on
purpose (not JSON, a JSON array, an unknown field, a field of the wrong type). Whether each
one is valid is decided by the model itself, so the report knows how many a receiver must
refuse. :func:`run_fuzz` starts ``handover up --headless`` (realtime, no access control, so
that the messages reach the processes; the router's allow-list is tested on its own), waits
until every process is up, publishes the messages and then checks that every process
survived (no exit, no restart), the sim clock still advances, the sim counted every invalid
message on the keys it consumes, and the bodies stayed finite and in the room.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from protocol import codec
from protocol import messages as m
from protocol.catalog import catalog
from protocol.keys import ROBOTS, Keys

MAX_LIST = 8
"""Longest list drawn where the schema sets no maximum (a message stays small)."""
_RESPONDERS = [(r, s) for r in ROBOTS for s in ("servo", "arm")]


def schema_strategy(schema: dict, defs: dict | None = None) -> st.SearchStrategy:
    """JSON values for a JSON Schema (the subset pydantic writes: ``$ref``, ``anyOf``,
    ``enum``/``const``, objects, tuples and lists, numbers with bounds, strings)."""
    defs = schema.get("$defs", {}) if defs is None else defs
    if "$ref" in schema:
        return st.deferred(lambda: schema_strategy(defs[schema["$ref"].split("/")[-1]], defs))
    if "const" in schema:
        return st.just(schema["const"])
    if "enum" in schema:
        return st.sampled_from(schema["enum"])
    if "anyOf" in schema:
        return st.one_of([schema_strategy(s, defs) for s in schema["anyOf"]])
    kind = schema.get("type")
    if kind == "null":
        return st.none()
    if kind == "boolean":
        return st.booleans()
    if kind in ("number", "integer"):
        lo = schema.get("minimum", schema.get("exclusiveMinimum"))
        hi = schema.get("maximum", schema.get("exclusiveMaximum"))
        if kind == "integer":
            if lo is not None:
                lo = math.floor(lo) + 1 if "minimum" not in schema else math.ceil(lo)
            if hi is not None:
                hi = math.ceil(hi) - 1 if "maximum" not in schema else math.floor(hi)
            return st.integers(min_value=lo, max_value=hi)
        return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False,
                         exclude_min=lo is not None and "minimum" not in schema,
                         exclude_max=hi is not None and "maximum" not in schema)
    if kind == "string":
        return st.text(min_size=schema.get("minLength", 0),
                       max_size=min(schema.get("maxLength", 40), 200))
    if kind == "array":
        if "prefixItems" in schema:
            return st.tuples(*[schema_strategy(s, defs) for s in schema["prefixItems"]]).map(list)
        lo = schema.get("minItems", 0)
        hi = schema.get("maxItems", max(lo, MAX_LIST))
        return st.lists(schema_strategy(schema.get("items", {}), defs), min_size=lo,
                        max_size=min(hi, max(lo, MAX_LIST)))
    if kind == "object" or "properties" in schema:
        props = schema.get("properties", {})
        required = set(schema.get("required", []))
        if not props and isinstance(schema.get("additionalProperties"), dict):
            names = schema.get("propertyNames", {})
            keys = st.sampled_from(names["enum"]) if "enum" in names else st.text(max_size=12)
            return st.dictionaries(keys, schema_strategy(schema["additionalProperties"], defs),
                                   max_size=3)
        return st.fixed_dictionaries(
            {k: schema_strategy(v, defs) for k, v in props.items() if k in required},
            optional={k: schema_strategy(v, defs) for k, v in props.items()
                      if k not in required})
    # No type: any small JSON value.
    return st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False),
                     st.text(max_size=10))


def _broken(doc: object, how: int) -> bytes:
    """``doc`` made invalid for every model: not JSON, a JSON array, an unknown field, a
    stamp of the wrong type."""
    if how == 0:
        return b"{\"stamp\": " + os.urandom(8).hex().encode()
    if how == 1:
        return json.dumps([doc]).encode()
    d = dict(doc) if isinstance(doc, dict) else {}
    if how == 2:
        d["zz_unknown_field"] = 1
    else:
        d["stamp"] = "yesterday"
    return json.dumps(d).encode()


def message_strategy(model: type[BaseModel]) -> st.SearchStrategy[bytes]:
    """Payloads for ``model``: drawn from its JSON Schema, a quarter of them broken."""
    doc = schema_strategy(model.model_json_schema())
    return st.one_of(
        doc.map(lambda d: json.dumps(d, allow_nan=False).encode()),
        doc.map(lambda d: json.dumps(d, allow_nan=False).encode()),
        doc.map(lambda d: json.dumps(d, allow_nan=False).encode()),
        st.tuples(doc, st.integers(0, 3)).map(lambda t: _broken(*t)))


def consumed_keys(keys: Keys) -> list[tuple[str, type[BaseModel] | None]]:
    """Every concrete key some process of ``handover up --headless`` consumes, with its model
    (None for a raw image key). The sim's control key is left to the broken messages only (a
    valid control message is a legitimate command: it may pause or reset the sim)."""
    out: list[tuple[str, type[BaseModel] | None]] = []
    for e in catalog(keys):
        if e.subscribers in ("dashboard", "dashboard, tools", "dashboard, evaluation") or \
                e.key in (keys.status, keys.truth_world):
            continue
        if e.key == keys.ack_all:
            out += [(keys.ack(r, s), e.model) for r, s in _RESPONDERS]
        elif e.key == keys.link("*", "*"):
            out += [(keys.link(a, b), e.model) for a in ROBOTS for b in ROBOTS if a != b]
        elif "*" in e.key:
            image = e.model is m.ImageHeader
            out += [(e.key.replace("*", r), None if image else e.model) for r in ROBOTS]
        else:
            out.append((e.key, e.model))
    return out


def sim_consumed(keys: Keys) -> set[str]:
    """The keys whose invalid messages the sim counts (in ``coop/sim/status``)."""
    out = {keys.control} | {keys.ack(r, s) for r, s in _RESPONDERS}
    for r in ROBOTS:
        out |= {keys.base_cmd(r), keys.arm_cmd(r), keys.gripper_cmd(r), keys.agent_state(r)}
    return out


def is_valid(model: type[BaseModel] | None, payload: bytes) -> bool:
    if model is None:
        return False
    try:
        codec.decode_json(model, payload, str(codec.JSON))
        return True
    except codec.DecodeError:  # malformed, or refused by the model's validators
        return False


@dataclass
class FuzzReport:
    """What one fuzz run sent and found."""

    sent: int = 0
    invalid_sent: int = 0
    """Of them, refused by the model (what a receiver must count)."""
    per_key: dict[str, list[int]] = field(default_factory=dict)
    """key -> [sent, invalid]."""
    sim_counted: int = 0
    """Invalid messages the sim counted on its keys during the run."""
    sim_expected: int = 0
    """... of the invalid ones sent to the sim's keys."""
    crashes: list[str] = field(default_factory=list)
    """Lines of `up` that report a process that died or was restarted."""
    clock_advanced_s: float = 0.0
    """Sim time the clock moved in the seconds after the fuzzing."""
    bodies_ok: bool = False
    """Every body's position finite and within the room after the run."""
    wall_s: float = 0.0

    def lines(self) -> list[str]:
        return [f"sent {self.sent} messages on {len(self.per_key)} keys, {self.invalid_sent} "
                f"invalid by their model",
                f"the sim counted {self.sim_counted} invalid on its keys "
                f"(sent there: {self.sim_expected} invalid)",
                f"crashes or restarts: {len(self.crashes)}",
                f"clock advanced {self.clock_advanced_s:.2f} s after the run; bodies finite "
                f"and in the room: {self.bodies_ok}",
                f"wall time {self.wall_s:.1f} s"]


def _session(endpoint: str):
    from protocol.session import ZenohSettings, open_session

    return open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=30))


def _wait_up(session, keys: Keys, timeout_s: float) -> None:
    from handover.processes import HEADLESS_TABLE

    want = {keys.alive(p.robot, p.service) for p in HEADLESS_TABLE}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        alive = {str(r.ok.key_expr) for r in session.liveliness().get(f"{keys.root}/alive/**",
                                                                      timeout=2)
                 if r.ok is not None}
        if alive >= want:
            return
        time.sleep(0.3)
    raise RuntimeError(f"the system did not come up in {timeout_s:g} s")


def _invalid_on(status: m.SimStatus | None, wanted: set[str]) -> int:
    if status is None:
        return 0
    return sum(c.count for c in status.invalid_messages if c.key in wanted)


def run_fuzz(messages: int, endpoint: str | None = None, rate_hz: float = 400.0,
             log=None) -> FuzzReport:
    """Fuzz a fresh ``handover up --headless`` with ``messages`` messages (see the module
    docstring), at most ``rate_hz`` a second; the draws are derandomized (the same run each
    time); ``log`` (a file) receives `up`'s output."""
    import zenoh

    from handover.router import free_loopback_endpoint

    endpoint = endpoint or free_loopback_endpoint()
    keys = Keys()
    report = FuzzReport()
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "handover", "up", "--headless", "--no-access-control",
         "--listen", endpoint, "--seed", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        with _session(endpoint) as s:
            _wait_up(s, keys, 120.0)
            latest: dict[str, bytes] = {}  # the newest sample per watched key (no queue
            # that fills while nobody reads it: a full one would block this session)
            for key in (keys.status, keys.clock, keys.truth_world):
                s.declare_subscriber(key, lambda smp: latest.__setitem__(
                    str(smp.key_expr), smp.payload.to_bytes()))

            def newest(key: str, model):
                raw = latest.get(key)
                return None if raw is None else codec.decode(model, raw)

            time.sleep(1.0)
            sim_keys = sim_consumed(keys)
            counted0 = _invalid_on(newest(keys.status, m.SimStatus), sim_keys)
            targets = consumed_keys(keys)
            pubs = {k: s.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                    for k, _ in targets}

            def send(key: str, model, payload: bytes, attachment: bytes | None = None):
                bad = not is_valid(model, payload)
                enc = codec.JSON if model is not None else codec.RGB8
                pubs[key].put(payload, encoding=enc, attachment=attachment)
                row = report.per_key.setdefault(key, [0, 0])
                row[0] += 1
                row[1] += bad
                report.sent += 1
                report.invalid_sent += bad
                if bad and key in sim_keys:
                    report.sim_expected += 1
                time.sleep(1.0 / rate_hz)

            strategies = {k: message_strategy(model) for k, model in targets
                          if model is not None}

            @settings(max_examples=messages, database=None, deadline=None,
                      suppress_health_check=list(HealthCheck), derandomize=True)
            @given(st.data())
            def fuzz(data):
                key, model = data.draw(st.sampled_from(targets))
                if model is None:  # a raw image key: a broken frame
                    header = data.draw(schema_strategy(m.ImageHeader.model_json_schema()))
                    size = data.draw(st.integers(0, 4096))
                    send(key, None, bytes(size), json.dumps(header).encode())
                    return
                payload = data.draw(strategies[key])
                if key == keys.control and is_valid(model, payload):
                    payload = _broken({}, 3)  # never a real pause or reset
                send(key, model, payload)

            fuzz()
            time.sleep(2.0)
            st0 = newest(keys.clock, m.Clock)
            time.sleep(3.0)
            st1 = newest(keys.clock, m.Clock)
            if st0 is not None and st1 is not None and st1.episode == st0.episode:
                report.clock_advanced_s = st1.stamp - st0.stamp
            report.sim_counted = _invalid_on(newest(keys.status, m.SimStatus), sim_keys) - \
                counted0
            truth = newest(keys.truth_world, m.TruthWorld)
            report.bodies_ok = truth is not None and _in_room(truth)
    finally:
        proc.send_signal(2)
        try:
            out, _ = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
    if log is not None:
        log.write(out)
    report.crashes = [line for line in out.splitlines()
                      if line.startswith("up ") and ("killed by signal" in line
                                                     or "exited with code" in line)]
    report.wall_s = time.monotonic() - t0
    return report


def _in_room(truth: m.TruthWorld, half_m: float = 10.0) -> bool:
    """Every body's position finite and within ``half_m`` of the origin, above the floor."""
    points = [(r.base.x_m, r.base.y_m, 0.0) for r in truth.robots.values()]
    points.append(tuple(truth.workpiece.position_m))
    return all(all(math.isfinite(v) for v in p) and abs(p[0]) < half_m and abs(p[1]) < half_m
               and -0.05 < p[2] < 3.0 for p in points)


__all__ = ["FuzzReport", "consumed_keys", "message_strategy", "run_fuzz", "schema_strategy"]
