"""Fuzzing (handover/fuzz.py): the schema strategies, and a live system under 2,000 fuzzed
messages on every key its processes consume (``bench/fuzz.py --messages 10000`` is the long
run)."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from jsonschema import Draft202012Validator

from handover.fuzz import consumed_keys, message_strategy, run_fuzz, schema_strategy
from protocol import messages as m
from protocol.catalog import catalog
from protocol.keys import Keys

MODELS = sorted({e.model for e in catalog()}, key=lambda c: c.__name__)


@pytest.mark.parametrize("model", MODELS, ids=lambda c: c.__name__)
def test_the_schema_strategy_draws_documents_the_schema_accepts(model):
    schema = model.model_json_schema()
    validator = Draft202012Validator(schema)

    @settings(max_examples=40, database=None, deadline=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(schema_strategy(schema))
    def check(doc):
        errors = [e.message for e in validator.iter_errors(doc)]
        assert not errors, (doc, errors)

    check()


def test_message_payloads_are_both_valid_and_invalid_by_the_model():
    """Over many draws each model gets messages it accepts and messages it refuses (the
    broken quarter at least), so a run tests both paths."""
    from handover.fuzz import is_valid

    for model in (m.BaseCommand, m.LinkWord, m.Clock, m.ArmGoal):
        seen = set()

        @settings(max_examples=60, database=None, deadline=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(message_strategy(model))
        def draw(payload):
            seen.add(is_valid(model, payload))  # noqa: B023 - one model per loop

        draw()
        assert seen == {True, False}, model.__name__


def test_every_consumed_key_is_fuzzed_and_truth_never():
    k = Keys()
    keys = dict(consumed_keys(k))
    assert k.clock in keys and k.truth_world not in keys and k.status not in keys
    for r in ("youbot1", "youbot2"):
        assert keys[k.base_cmd(r)] is m.BaseCommand and keys[k.camera_rgb(r)] is None
        assert keys[k.arm_goal(r)] is m.ArmGoal and k.ack(r, "servo") in keys
    assert keys[k.link("youbot2", "youbot1")] is m.LinkWord
    assert json.dumps(sorted(keys))  # concrete keys only
    assert not any("*" in key for key in keys)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_live_system_survives_two_thousand_fuzzed_messages(tmp_path):
    """2,000 messages, schema-valid, absurd and broken, on every key the sim and the six
    services consume: no process dies or is restarted, the sim clock goes on, the sim counts
    every invalid message sent to its keys, and the bodies stay finite and in the room."""
    with open(tmp_path / "up.log", "w") as log:
        r = run_fuzz(2000, log=log)
    out = (tmp_path / "up.log").read_text()[-3000:]
    assert r.sent == 2000 and 0 < r.invalid_sent < r.sent
    assert set(r.per_key) == {key for key, _ in consumed_keys(Keys())}
    assert r.crashes == [], out
    assert r.clock_advanced_s > 0.5, out
    assert r.sim_expected > 0 and r.sim_counted >= r.sim_expected, (r.lines(), out)
    assert r.bodies_ok, out
