"""``handover eval --fault``: the fault specs, and what the eval gives the servos for them."""

from __future__ import annotations

import pytest

from handover.processes import HEADLESS_TABLE
from sim_server.evaluate import child_args
from sim_server.faults import Fault, link_outage_args, parse_fault, process_faults


def test_fault_specs_parse_to_what_they_say():
    assert parse_fault("kill:youbot1/servo@40") == Fault("kill", "youbot1/servo", 40.0)
    assert parse_fault("stop:youbot2/perception@12.5+3") == \
        Fault("stop", "youbot2/perception", 12.5, 3.0)
    assert parse_fault("drop-link@50+5") == Fault("drop-link", None, 50.0, 5.0)
    f = parse_fault("kill:youbot2/arm@0")
    assert (f.process, str(f)) == ("arm-youbot2", "kill:youbot2/arm@0")
    assert str(parse_fault("stop:youbot1/arm@7+0.5")) == "stop:youbot1/arm@7+0.5"
    cut = parse_fault("cut:youbot2@45+5")
    assert cut == Fault("cut", "youbot2", 45.0, 5.0)
    assert (cut.process, str(cut)) == (None, "cut:youbot2@45+5")  # a router, not a process


@pytest.mark.parametrize(("spec", "why"), [
    ("kill:youbot3/servo@40", "robot must be one of youbot1, youbot2"),
    ("kill:youbot1/sim@40", "service must be one of perception, servo, arm"),
    ("kill:youbot1/servo@-1", "T must be a number of seconds >= 0"),
    ("kill:youbot1/servo@nan", "T must be"),
    ("kill:youbot1/servo@40+5", "a kill takes no duration"),
    ("stop:youbot1/servo@40", "a stop needs its duration"),
    ("stop:youbot1/servo@40+0", "the stop's D must be > 0"),
    ("drop-link@40", "expected kill:ROBOT/SERVICE@T"),
    ("drop-link@40+0", "the outage D must be > 0"),
    ("explode:youbot1/servo@4", "expected kill:ROBOT/SERVICE@T"),
    ("cut:youbot3@4+5", "robot must be one of youbot1, youbot2"),
    ("cut:youbot1@4", "a cut needs its duration"),
    ("cut:youbot1@4+0", "the cut's D must be > 0"),
    ("cut:youbot1@-4+5", "T must be a number of seconds >= 0"),
    ("cut:youbot1/servo@4+5", "cut:ROBOT@T\\+D"),
    ("", "expected"),
])
def test_bad_fault_specs_say_what_is_wrong(spec, why):
    with pytest.raises(ValueError, match=why):
        parse_fault(spec)


def test_a_cut_needs_the_per_robot_topology_and_eval_says_so():
    from sim_server.evaluate import EvalConfig

    cut = (parse_fault("cut:youbot1@40+5"),)
    assert EvalConfig(topology="per-robot", faults=cut).topology == "per-robot"
    with pytest.raises(ValueError, match="a cut fault .* needs --topology per-robot"):
        EvalConfig(faults=cut)
    with pytest.raises(ValueError, match="--topology must be one of single, per-robot"):
        EvalConfig(topology="mesh")


def test_eval_refuses_a_cut_without_the_per_robot_topology_before_it_starts(capsys):
    from handover.cli import main

    with pytest.raises(SystemExit, match="a cut fault .* needs --topology per-robot"):
        main(["eval", "--seeds", "1", "--fault", "cut:youbot1@40+5"])
    with pytest.raises(SystemExit):
        main(["eval", "--seeds", "1", "--topology", "mesh"])
    assert "invalid choice: 'mesh'" in capsys.readouterr().err


def test_link_outages_go_to_both_servos_and_kills_are_ordered_by_time():
    faults = tuple(parse_fault(s) for s in ("kill:youbot1/arm@30", "drop-link@50+5",
                                            "stop:youbot2/servo@10+2"))
    assert link_outage_args(faults) == ("--link-outage", "50.0+5.0")
    assert [str(f) for f in process_faults(faults)] == ["stop:youbot2/servo@10+2",
                                                        "kill:youbot1/arm@30"]
    responders = [p.lockstep_responder for p in HEADLESS_TABLE if p.lockstep_responder]
    for spec in HEADLESS_TABLE:
        args = child_args(spec, seed=4, camera_size="320x240", responders=responders,
                          faults=faults)
        assert ("--link-outage" in args) is (spec.service == "servo"), spec.name


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_eval_kills_stops_and_restarts_at_exact_ticks_and_the_episode_goes_on(tmp_path):
    from sim_server.evaluate import EvalConfig, run_episodes

    faults = tuple(parse_fault(s) for s in (
        "kill:youbot2/arm@2",          # in its first goal (the search pose, 4.3 s)
        "drop-link@1+5",               # (no word is due: the servos take the flag)
        "kill:youbot1/perception@6",
        "stop:youbot2/servo@8+2",      # the sim waits for it: no sim time passes
        "kill:youbot1/servo@12"))      # not holding anything yet: it starts over
    config = EvalConfig(max_sim_time_s=16.0, faults=faults)
    (run,) = run_episodes([1], config, log_path=str(tmp_path / "children.log"))
    e = run.episode
    log = (tmp_path / "children.log").read_text()[-3000:]
    assert e.failure.startswith("timeout: 16 s of sim time"), (e.failure, log)
    assert e.faults == ["kill:youbot2/arm@2 at tick 60 (2.00 s)",
                        "kill:youbot1/perception@6 at tick 180 (6.00 s)",
                        "stop:youbot2/servo@8+2 at tick 240 (8.00 s)",
                        "kill:youbot1/servo@12 at tick 360 (12.00 s)"]
    assert e.restarts == {"arm-youbot2": 1, "perception-youbot1": 1, "servo-youbot1": 1}
    # youBot_2's servo sent its lost goal again to the restarted arm, and went on waiting.
    assert [p for p, _ in e.phases["youbot2"]] == ["init", "wait_view"], e.phases
    # youBot_1's restarted servo began again (nothing held, no word said), and went on.
    starts = [t for p, t in e.phases["youbot1"] if p == "init"]
    assert len(starts) == 2 and starts[1] >= 12.0 and len(e.phases["youbot1"]) > 3, e.phases


def test_the_fault_matrix_takes_its_moments_from_the_run_without_faults():
    import sys

    from _support import ROOT

    sys.path.insert(0, str(ROOT / "bench"))
    import fault_matrix

    from sim_server.evaluate import Episode

    base = Episode(seed=2, success=True, sim_time_s=190.0, phases={
        "youbot1": [("init", 0.0), ("approach_far", 30.0), ("search_partner", 58.0),
                    ("approach_far", 70.0)],
        "youbot2": [("wait_view", 3.0), ("take", 140.0)]})
    assert fault_matrix.moments_from(base) == {
        "approach": 30.0 + fault_matrix.APPROACH_AFTER_S,  # the first start counts
        "holding": 58.0 + fault_matrix.HOLDING_AFTER_S,
        "take": 140.0 + fault_matrix.TAKE_AFTER_S}
    base.phases["youbot2"] = [("wait_view", 3.0)]  # never took it: no moment for the take
    with pytest.raises(ValueError, match="never reached youbot2 take"):
        fault_matrix.moments_from(base)
    drop = Episode(seed=2, failure="object dropped at 80.00 s (touching floor)")
    assert fault_matrix.cell(drop) == "FAILED: object dropped at 80.00 s (touching floor)"
    assert fault_matrix.dropped(drop) and not fault_matrix.dropped(base)
    assert fault_matrix.cell(base) == "ok 190.0 s"
