"""The dashboard's state against the messages it was fed (no browser, no Zenoh)."""

from __future__ import annotations

import math

import pytest

from dashboard.state import DashboardState
from protocol import messages as m


def clock(t: float, episode: int = 0) -> m.Clock:
    return m.Clock(stamp=t, tick=int(round(t * 30)), dt_s=1 / 30, episode=episode)


def agent(robot: str, phase: str, since: float, failure: str | None = None) -> m.AgentState:
    return m.AgentState(stamp=since, robot=robot, phase=phase, phase_since=since,
                        failure=failure)


def err(t: float, **values) -> m.ServoError:
    fields = {"e_x_px": None, "e_y_px": None, "e_z_px2": None, "e_d_m": None, "e_z_m": None}
    fields.update(values)
    return m.ServoError(stamp=t, phase="x", **fields)


def word(t: float, seq: int, w: str, said: float, kind: str = "word") -> m.LinkWord:
    return m.LinkWord(stamp=t, kind=kind, seq=seq, word=w, said_s=said)


def test_phases_and_their_boundaries():
    s = DashboardState()
    s.on_clock(clock(0.0))
    s.on_agent(agent("youbot1", "init", 0.0))
    s.on_agent(agent("youbot1", "init", 0.0))  # repeated every tick: one entry
    s.on_agent(agent("youbot1", "align_wall", 1.9))
    s.on_agent(agent("youbot2", "wait_view", 4.3))
    assert s.robots["youbot1"].phase == "align_wall"
    assert s.phase_boundaries("youbot1") == [(0.0, "init"), (1.9, "align_wall")]
    assert s.phase_boundaries("youbot2") == [(4.3, "wait_view")]
    assert s.outcome() == "running"


def test_error_series_keep_time_order_and_gaps():
    s = DashboardState(max_points=3)
    s.on_error("youbot1", err(1.0, e_d_m=0.10))
    s.on_error("youbot1", err(1.1, e_d_m=0.05, e_x_px=4.0))
    s.on_error("youbot1", err(1.05, e_d_m=9.9))  # older than the last: dropped
    s.on_error("youbot1", err(1.2, e_y_px=-3.0))
    s.on_error("youbot1", err(1.3, e_y_px=-2.0))  # the oldest point goes
    v = s.robots["youbot1"]
    assert list(v.t_s) == [1.1, 1.2, 1.3]
    assert list(v.series["e_d_m"])[0] == 0.05 and math.isnan(list(v.series["e_d_m"])[1])
    assert s.longitudinal("youbot1")[0] == "e_y_px"
    s.on_error("youbot2", err(5.0, e_z_m=0.3))
    assert s.longitudinal("youbot2") == ("e_z_m", [0.3])
    with pytest.raises(ValueError):
        DashboardState(max_points=1)


def test_the_protocol_timeline_tells_words_resends_and_acks():
    s = DashboardState()
    s.on_link("youbot1", "youbot2", word(50.3, 1, "view", 50.3))
    s.on_link("youbot1", "youbot2", word(51.3, 1, "view", 50.3))  # not acked yet: resent
    s.on_link("youbot2", "youbot1", word(51.4, 1, "view", 50.3, kind="ack"))
    s.on_link("youbot2", "youbot1", word(73.1, 1, "grasped", 73.1))
    assert [(e.kind, e.word) for e in s.timeline] == [
        ("said", "view"), ("resent", "view"), ("ack", "view"), ("said", "grasped")]
    assert [(e.sender, e.word, e.t_s) for e in s.words()] == [
        ("youbot1", "view", 50.3), ("youbot2", "grasped", 73.1)]
    assert s.acked("youbot1", 1) == 51.4 and s.acked("youbot2", 1) is None


def test_outcome_failure_and_done():
    s = DashboardState()
    s.on_agent(agent("youbot1", "done", 80.0))
    s.on_agent(agent("youbot2", "place", 90.0))
    assert s.outcome() == "running"
    s.on_agent(agent("youbot2", "done", 120.0))
    assert s.outcome() == "done"
    s.on_agent(agent("youbot2", "failed", 121.0, failure="take: timeout after 40 s"))
    assert s.outcome() == "failed: youbot2 take: timeout after 40 s"


def test_a_new_episode_starts_afresh_but_keeps_liveliness():
    s = DashboardState()
    s.on_clock(clock(10.0, episode=0))
    s.on_liveliness("youbot1/servo", True)
    s.on_agent(agent("youbot1", "search_object", 9.0))
    s.on_error("youbot1", err(9.5, e_x_px=1.0))
    s.on_link("youbot1", "youbot2", word(9.6, 1, "view", 9.6))
    s.on_clock(clock(0.0, episode=1))
    assert s.episode == 1 and s.seed is None  # the new episode's seed: from the sim's status
    assert s.robots["youbot1"].phases == [] and not s.robots["youbot1"].t_s
    assert s.timeline == []
    assert s.processes() == [("youbot1/servo", True)]
    s.on_liveliness("youbot1/servo", False)
    assert s.processes() == [("youbot1/servo", False)]


def test_a_late_joiner_learns_the_phases_from_the_sim_status():
    s = DashboardState()
    s.on_clock(clock(42.0))
    s.on_status(m.SimStatus(
        stamp=42.0, mode="lockstep", seed=3, episode=0, tick=1260, paused=False,
        renderer="egl", real_time_factor=1.0, physics_hz=240.0, tick_hz=30.0, camera_hz=15.0,
        camera_width_px=320, camera_height_px=240, laser_hz=10.0,
        agents=[m.AgentSummary(robot="youbot1", phase="align_partner"),
                m.AgentSummary(robot="youbot2", phase="wait_view")]))
    assert s.robots["youbot1"].phase == "align_partner"
    assert s.phase_boundaries("youbot2") == [(42.0, "wait_view")]


def test_the_first_episode_seen_keeps_what_came_before_it():
    s = DashboardState()
    s.on_agent(agent("youbot2", "wait_view", 2.0))  # overtook the first clock
    s.on_clock(clock(3.0, episode=4))
    assert s.episode == 4 and s.robots["youbot2"].phase == "wait_view"
    s.on_clock(clock(0.0, episode=5))  # a real new episode clears it
    assert s.robots["youbot2"].phase is None


def tree(robot: str, t: float, leaf: str = "running") -> m.AgentTree:
    return m.AgentTree(stamp=t, robot=robot, phase="approach", nodes=[
        m.TreeNode(id=0, parent=None, name="task", kind="sequence", status="running"),
        m.TreeNode(id=1, parent=0, name="approach", kind="action", status=leaf)])


def test_each_robots_latest_tree_is_kept_for_the_episode():
    s = DashboardState()
    s.on_clock(clock(5.0, episode=0))
    first = tree("youbot1", 5.0)
    s.on_tree(first)
    assert s.robots["youbot1"].tree is first and s.robots["youbot2"].tree is None
    later = tree("youbot1", 5.1, leaf="success")
    s.on_tree(later)
    s.on_tree(tree("youbot1", 5.0))  # an older one that came late: the latest stays
    assert s.robots["youbot1"].tree is later
    other = tree("youbot2", 5.1)
    s.on_tree(other)
    assert s.robots["youbot2"].tree is other and s.robots["youbot1"].tree is later
    s.on_clock(clock(0.0, episode=1))  # a new episode: no tree until its servos publish one
    assert s.robots["youbot1"].tree is None and s.robots["youbot2"].tree is None
    s.on_tree(tree("youbot1", 0.0))
    assert s.robots["youbot1"].tree.stamp == 0.0
