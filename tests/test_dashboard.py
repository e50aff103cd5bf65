"""The dashboard without a browser: overlays, panel text, plots, behaviour trees and the scene
from the messages it was fed; its command line; the `handover up` progress line."""

from __future__ import annotations

import io
import math
from html.parser import HTMLParser

import numpy as np
import pytest
from _support import free_port

from dashboard import text
from dashboard.overlay import GREEN, MAGENTA, YELLOW, draw_overlay
from dashboard.server import Bus, Dashboard, DashboardConfig, expected_processes
from dashboard.state import DashboardState
from dashboard.tree import NOTE_CHARS, running_path, shorten, tree_html
from handover.launcher import Console, UpConfig, child_extra_args, progress_line
from handover.processes import PROCESS_TABLE
from protocol import codec
from protocol import messages as m
from protocol.session import ZenohSettings


def blob(cx=100.0, cy=80.0) -> m.BlobDetection:
    return m.BlobDetection(centroid_px=(cx, cy), area_px=300.0, bbox_px=(90, 70, 21, 21),
                           depth_m=0.42, contour_px=[(90, 70), (110, 70), (110, 90), (90, 90)])


def test_overlay_draws_contour_centroid_reference_and_codes():
    rgb = np.zeros((240, 320, 3), np.uint8)
    obj = m.PerceptionObject(stamp=1.0, frame_seq=3, tick=30, latency_s=0.01, blob=blob())
    mk = m.Marker(text="youbot2", corners_px=((200, 40), (260, 40), (260, 100), (200, 100)),
                  centroid_px=(230, 70), area_px=3600, orientation_rad=0.0,
                  corner_depth_m=(1.0, 1.0, 1.0, 1.0))
    markers = m.PerceptionMarkers(stamp=1.0, frame_seq=3, tick=30, latency_s=0.02, markers=[mk])
    err = m.ServoError(stamp=1.0, phase="approach_far", e_x_px=-40.0, e_y_px=20.0, e_z_px2=None,
                       e_d_m=None, ref_u_px=60.0, ref_v_px=100.0)
    out = draw_overlay(rgb, 1.0, obj, markers, err)
    assert out is not rgb and not rgb.any()  # a copy; the frame is untouched
    assert tuple(out[70, 100]) == GREEN  # the contour's top edge
    assert tuple(out[80, 100]) == GREEN  # the centroid's cross
    assert tuple(out[40, 230]) == YELLOW  # the code's top edge
    assert tuple(out[100, 65]) == MAGENTA  # the reference circle (radius 5)
    # Only C_xd (a QR alignment): a vertical line at u = C_xd.
    line = draw_overlay(rgb, 1.0, error=m.ServoError(
        stamp=1.0, phase="align_partner", e_x_px=3.0, e_y_px=None, e_z_px2=None, e_d_m=0.0,
        ref_u_px=159.5))
    assert all(tuple(line[v, 160]) == MAGENTA for v in (0, 120, 239))
    # Results of an older frame say how old they are (white text, bottom left).
    old = draw_overlay(rgb, 3.0, obj)
    assert old[225:240, 0:120].max() == 255
    with pytest.raises(ValueError, match="RGB"):
        draw_overlay(np.zeros((240, 320), np.uint8), 0.0)


def test_panel_text_and_plot_data():
    s = DashboardState()
    s.on_clock(m.Clock(stamp=60.0, tick=1800, dt_s=1 / 30, episode=2))
    s.on_agent(m.AgentState(stamp=0.0, robot="youbot1", phase="align_wall", phase_since=0.0))
    for i in range(10):
        s.on_error("youbot1", m.ServoError(stamp=i * 0.1, phase="align_wall", e_x_px=None,
                                           e_y_px=None, e_z_px2=None, e_d_m=0.1 - i * 0.01))
    s.on_agent(m.AgentState(stamp=1.0, robot="youbot1", phase="search_object", phase_since=1.0))
    for i in range(10, 20):
        s.on_error("youbot1", m.ServoError(stamp=i * 0.1, phase="search_object", e_x_px=None,
                                           e_y_px=None, e_z_px2=None, e_d_m=0.0))
    t, v, phase = text.plot_data(s, "youbot1", "e_d_m")
    assert len(t) == 20 and v[0] == pytest.approx(0.1)
    assert list(phase[:10]) == [1] * 10 and list(phase[10:]) == [2] * 10  # the boundary at 1 s
    t, v, phase = text.plot_data(s, "youbot1", "e_d_m", max_points=5)
    assert len(t) == 5 and t[0] == 0.0 and t[-1] == pytest.approx(1.9)
    assert len(text.plot_data(s, "youbot1", "e_x_px")[0]) == 0  # never measured
    assert "1 align_wall 0.0 s · 2 search_object 1.0 s" == text.phase_legend(s, "youbot1")
    assert "`search_object` since 1.0 s" in text.robot_phases(s, "youbot1")
    assert "no phase yet" in text.robot_phases(s, "youbot2")
    # The clock carries no seed: the sim's status says it.
    assert "**Episode** 2" in text.summary(s) and "seed** -" in text.summary(s)
    s.on_link("youbot1", "youbot2", m.LinkWord(stamp=50.0, kind="word", seq=1, word="view",
                                               said_s=50.0))
    s.on_link("youbot1", "youbot2", m.LinkWord(stamp=51.0, kind="word", seq=1, word="view",
                                               said_s=50.0))
    s.on_link("youbot2", "youbot1", m.LinkWord(stamp=51.1, kind="ack", seq=1, word="view",
                                               said_s=50.0))
    assert "| **view** | youbot1 → youbot2 | 50.00 | 1 | 51.10 |" in text.timeline(s)
    s.on_liveliness("youbot1/servo", True)
    s.on_liveliness("youbot2/arm", False)
    h = text.health(s, ["router/router", "youbot1/servo", "youbot2/arm"])
    assert "| router/router | ⚪ not seen | 0 |" in h and "| youbot1/servo | 🟢 alive | 0 |" in h
    assert "| youbot2/arm | 🔴 **gone** | 0 |" in h
    s.on_liveliness("youbot2/arm", True)  # back: restarted
    s.on_liveliness("youbot2/arm", True)  # (a repeat is no restart)
    s.on_liveliness("youbot2/arm", False)
    s.on_liveliness("youbot2/arm", True)
    h = text.health(s, ["router/router", "youbot1/servo", "youbot2/arm"])
    assert "| youbot2/arm | 🟢 alive | **2** |" in h and s.returns == {"youbot2/arm": 2}


def test_banner_says_when_no_system_runs():
    assert "No system running" in text.banner(text.Connection("tcp/x:1", connected=False,
                                                              attempts=3))
    assert "no simulation" in text.banner(text.Connection("tcp/x:1", connected=True))
    assert "silent" in text.banner(text.Connection("tcp/x:1", connected=True, sim_silent_s=9.0))
    assert text.banner(text.Connection("tcp/x:1", connected=True,
                                       sim_silent_s=0.5)).startswith("Live")


def test_paths_grow_with_travel_and_restart_with_the_episode():
    s = DashboardState(path_step_m=0.05)

    def truth(x: float, episode: int = 0) -> m.TruthWorld:
        rt = m.RobotTruth(base=m.Pose2D(x_m=x, y_m=0.0, yaw_rad=0.0), arm_q_rad=(0,) * 5,
                          finger_position_m=(0.01, 0.01))
        return m.TruthWorld(stamp=x, tick=0, episode=episode,
                            robots={"youbot1": rt, "youbot2": rt},
                            workpiece=m.BodyPose(position_m=(0, 0, 0.045),
                                                 orientation_xyzw=(0, 0, 0, 1)),
                            workpiece_contacts=["floor"], place_spot_m=(1.4, 0.0))

    for x in (0.0, 0.01, 0.02, 0.06, 0.07, 0.12):
        s.on_truth(truth(x))
    assert s.robots["youbot1"].path_m == [(0.0, 0.0), (0.06, 0.0), (0.12, 0.0)]
    s.on_truth(truth(0.5, episode=1))
    assert s.robots["youbot1"].path_m == [(0.5, 0.0)]
    with pytest.raises(ValueError):
        DashboardState(path_step_m=0.0)


HOSTILE = '<script>alert("x")</script>'
LONG_NOTE = "blob lost for 12 frames; searching by turning left at 0.4 rad/s until it is seen"


def sample_tree(robot: str = "youbot1", stamp: float = 12.0) -> m.AgentTree:
    """A tree of 14 nodes as a servo's could stand mid-phase: the running path is task ->
    phases -> approach -> search (ids 0, 4, 7, 9); a condition with a hostile name failed;
    a stale running node (13) hangs under a node that is not running."""
    rows = [  # id: (parent, name, kind, status, note)
        (None, "task", "sequence", "running", ""),
        (0, "guards", "sequence", "success", ""),
        (1, "no_collision", "condition", "success", ""),
        (1, "link_alive", "condition", "success", ""),
        (0, "phases", "sequence", "running", ""),
        (4, "align_wall", "sequence", "success", "e_d 0.003 m"),
        (5, "turn_to_wall", "action", "success", ""),
        (4, "approach", "selector", "running", ""),
        (7, HOSTILE, "condition", "failure", 'not seen" onmouseover="alert(1)'),
        (7, "search", "action", "running", LONG_NOTE),
        (4, "grasp", "sequence", "invalid", ""),
        (10, "close_gripper", "action", "invalid", ""),
        (0, "recovery", "selector", "invalid", ""),
        (12, "back_off", "action", "running", ""),
    ]
    return m.AgentTree(stamp=stamp, robot=robot, phase="approach", nodes=[
        m.TreeNode(id=i, parent=p, name=n, kind=k, status=st, note=note)
        for i, (p, n, k, st, note) in enumerate(rows)])


class Lines(HTMLParser):
    """A tree block parsed as a browser would: each ``div.bt-node``'s attributes and text, and
    every tag the block holds."""

    def __init__(self, html: str) -> None:
        super().__init__()
        self.nodes: list[dict[str, str]] = []
        self.tags: list[str] = []
        self._depth = 0  # nesting inside the current node's div
        self.feed(html)
        self.close()

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        a = {k: v or "" for k, v in attrs}
        if tag == "div" and "bt-node" in a.get("class", "").split():
            self.nodes.append({**a, "text": ""})
            self._depth = 1
        elif self._depth and tag in ("div", "span", "small"):
            self._depth += 1

    def handle_endtag(self, tag):
        if self._depth and tag in ("div", "span", "small"):
            self._depth -= 1

    def handle_data(self, data):
        if self._depth:
            self.nodes[-1]["text"] += data

    def ids(self, cls: str) -> list[int]:
        return [int(n["data-id"]) for n in self.nodes if cls in n["class"].split()]


def test_the_tree_highlights_exactly_the_running_path():
    tree = sample_tree()
    assert running_path(tree) == [0, 4, 7, 9]  # 13 runs, but under a node that does not
    page = Lines(tree_html(tree, "youbot1"))
    assert page.ids("running-path") == [0, 4, 7, 9]
    shown = {int(n["data-id"]): n for n in page.nodes}
    assert all(shown[i]["data-status"] == "running" and "font-weight:bold" in shown[i]["style"]
               for i in (0, 4, 7, 9))
    assert shown[13]["data-status"] == "running" and "running-path" not in shown[13]["class"]
    # Depth-first, indented by depth.
    assert [int(n["data-id"]) for n in page.nodes] == [0, 1, 4, 5, 7, 8, 9, 10, 12, 13]
    assert [int(shown[i]["data-depth"]) for i in (0, 4, 7, 9)] == [0, 1, 2, 3]
    # Nothing runs: no path.
    idle = tree.model_copy(update={"nodes": [n.model_copy(update={"status": "invalid"})
                                             for n in tree.nodes]})
    assert running_path(idle) == [] and Lines(tree_html(idle, "youbot1")).ids("running-path") == []


def test_the_tree_marks_failures_and_escapes_what_came_from_the_bus():
    html = tree_html(sample_tree(), "youbot1")
    page = Lines(html)
    assert page.ids("failed") == [8]
    failed = next(n for n in page.nodes if n["data-id"] == "8")
    assert failed["data-status"] == "failure" and "✗" in failed["text"]
    # The hostile name and note are text, not markup: no script element, no event handler.
    assert "script" not in page.tags and "<script>" not in html
    assert HOSTILE in failed["text"]
    assert not any(k.startswith("on") for n in page.nodes for k in n)
    assert failed["title"].endswith('not seen" onmouseover="alert(1)')
    # A long note is cut on its line, whole in the tooltip.
    search = next(n for n in page.nodes if n["data-id"] == "9")
    assert shorten(LONG_NOTE) in search["text"] and LONG_NOTE not in search["text"]
    assert len(shorten(LONG_NOTE)) == NOTE_CHARS and shorten(LONG_NOTE).endswith("…")
    assert search["title"].endswith(LONG_NOTE)
    assert shorten("short\nnote") == "short note"


def test_the_tree_folds_subtrees_with_nothing_running_or_failed():
    page = Lines(tree_html(sample_tree(), "youbot1"))
    shown = {int(n["data-id"]): n for n in page.nodes}
    assert not {2, 3, 6, 11} & set(shown)  # below done or untouched nodes
    assert "(+2 below: 2 success)" in shown[1]["text"]
    assert "(+1 below: 1 success)" in shown[5]["text"]
    assert "(+1 below: 1 not ticked)" in shown[10]["text"] and "not ticked" in shown[10]["text"]
    assert 12 in shown and 13 in shown  # a running node below keeps its branch open
    # A tree of 60 nodes whose first phases are done and the rest not ticked yet: a few lines.
    rows = [m.TreeNode(id=0, parent=None, name="task", kind="sequence", status="running")]
    for phase in range(6):
        head = len(rows)
        status = "success" if phase < 2 else "running" if phase == 2 else "invalid"
        rows.append(m.TreeNode(id=head, parent=0, name=f"phase{phase}", kind="sequence",
                               status=status))
        for leaf in range(8):
            leaf_status = status if status != "running" else ("success" if leaf < 7 else
                                                              "running")
            rows.append(m.TreeNode(id=len(rows), parent=head, name=f"step{phase}.{leaf}",
                                   kind="action", status=leaf_status))
    big = m.AgentTree(stamp=1.0, robot="youbot2", phase="phase2", nodes=rows + [
        m.TreeNode(id=len(rows) + i, parent=0, name=f"spare{i}", kind="condition",
                   status="invalid") for i in range(5)])
    assert len(big.nodes) == 60
    page = Lines(tree_html(big, "youbot2"))
    assert len(page.nodes) == 1 + 6 + 8 + 5
    assert page.ids("running-path") == [0, 19, 27]
    assert [int(n["data-id"]) for n in page.nodes if "(+8 below: " in n["text"]] == [
        1, 10, 28, 37, 46]  # the phases done and those to come, one line each


def test_the_tree_block_before_any_tree():
    html = tree_html(None, "youbot2")
    assert 'data-robot="youbot2"' in html and "no behaviour tree yet" in html
    assert Lines(html).nodes == []


@pytest.fixture()
def dash():
    bus = Bus(ZenohSettings(connect=("tcp/127.0.0.1:1",)), DashboardConfig())
    d = Dashboard(DashboardConfig(port=free_port(), allow_control=True), bus)
    yield d
    d.close()


def test_the_page_from_the_messages_it_was_fed(dash):
    k = dash.keys

    def feed(key: str, msg) -> bool:
        return dash.feed(key, codec.encode(msg), str(codec.JSON))

    assert feed(k.clock, m.Clock(stamp=12.0, tick=360, dt_s=1 / 30, episode=0))
    world = m.WorldInfo(
        room_size_m=(5.0, 4.0), wall_height_m=0.5, wall_thickness_m=0.05, place_wall="+x",
        place_board_centre_m=(2.5, 0.0, 0.2), place_board_yaw_rad=math.pi,
        place_board_side_m=0.2, place_board_thickness_m=0.02, place_spot_m=(1.9, 0.0),
        place_mark_radius_m=0.05, light_intensity=1.0, cylinder_start_m=(0.2, 0.1),
        cylinder_radius_m=0.015, cylinder_height_m=0.09)
    assert feed(k.status, m.SimStatus(
        stamp=12.0, mode="lockstep", seed=3, episode=0, tick=360, paused=False,
        renderer="tiny", real_time_factor=1.0, physics_hz=240.0, tick_hz=30.0, camera_hz=15.0,
        camera_width_px=320, camera_height_px=240, laser_hz=10.0, world=world))
    assert feed(k.agent_state("youbot1"), m.AgentState(stamp=12.0, robot="youbot1",
                                                       phase="approach_far", phase_since=10.0))
    for i in range(5):
        assert feed(k.servo_error("youbot1"), m.ServoError(
            stamp=10.0 + i, phase="approach_far", e_x_px=4.0 - i, e_y_px=-2.0, e_z_px2=None,
            e_d_m=None, ref_u_px=160.0, ref_v_px=200.0))
    assert feed(k.link("youbot1", "youbot2"), m.LinkWord(stamp=12.0, kind="word", seq=1,
                                                         word="view", said_s=12.0))
    rt = m.RobotTruth(base=m.Pose2D(x_m=0.5, y_m=-0.3, yaw_rad=math.pi / 2),
                      arm_q_rad=(0.1, 0.2, -0.3, 0.4, 0.0), finger_position_m=(0.005, 0.006))
    assert feed(k.truth_world, m.TruthWorld(
        stamp=12.0, tick=360, episode=0, robots={"youbot1": rt, "youbot2": rt},
        workpiece=m.BodyPose(position_m=(0.2, 0.1, 0.045), orientation_xyzw=(0, 0, 0, 1)),
        workpiece_contacts=["floor"], place_spot_m=(1.4, 0.0)))
    # Invalid input is refused, counted, and changes nothing.
    assert not dash.feed(k.agent_state("youbot1"), b'{"stamp": -1}', str(codec.JSON))
    assert not dash.feed(k.servo_error("youbot1"), b"not json", str(codec.JSON))
    assert dash.invalid[k.agent_state("youbot1")] == 1
    assert dash.state.robots["youbot1"].phase == "approach_far"
    dash.render(now=100.0)
    assert "`approach_far` since 10.0 s" in dash.md_robot["youbot1"].content
    assert "**view** | youbot1 → youbot2" in dash.md_timeline.content
    assert "invalid messages refused: 2" in dash.md_health.content
    ex = dash.plots[("youbot1", "e_x_px")]
    assert ex.visible and list(ex.data[1]) == [4.0, 3.0, 2.0, 1.0, 0.0]
    assert list(ex.data[0]) == [10.0, 11.0, 12.0, 13.0, 14.0]
    assert not dash.plots[("youbot1", "e_d_m")].visible  # nothing measured
    robot = dash.scene.robots["youbot1"]
    assert np.allclose(robot.root.position, (0.5, -0.3, 0.0))
    cfg = dict(zip(robot.joint_names, robot.configuration(rt), strict=True))
    assert cfg["arm_joint_3"] == -0.3 and cfg["gripper_finger_joint_r"] == 0.006
    # The frustum of youbot1's camera in hand is where the URDF puts it for that pose.
    T = robot.urdf.get_transform("camera_optical", "base_link")
    assert np.allclose(robot.frustum.position, (0.5 - T[1, 3], -0.3 + T[0, 3], T[2, 3]))
    assert np.allclose(dash.scene.cylinder.position, (0.2, 0.1, 0.045))
    # The room, the cylinder and the spot drawn from the world description (no sim import).
    assert dash.scene.world == world and dash.scene.cylinder.radius == 0.015
    wall = next(h for h in dash.scene._room if getattr(h, "name", "") == "/room/wall_px")
    assert np.allclose(wall.position, (2.525, 0.0, 0.25))
    # A control without a router is refused on the page.
    dash._control(m.SimControl(command="pause"))
    assert "not sent" in dash.md_control.content


def test_the_page_shows_each_robots_tree_at_most_tree_hz(dash):
    k = dash.keys

    def feed(msg: m.AgentTree) -> bool:
        return dash.feed(k.agent_tree(msg.robot), codec.encode(msg), str(codec.JSON))

    assert k.agent_tree("youbot1") in dash.bus.subscriptions()
    assert k.agent_tree("youbot2") in dash.bus.subscriptions()
    assert feed(sample_tree("youbot1", stamp=12.0))
    dash.render(now=100.0)
    assert Lines(dash.html_tree["youbot1"].content).ids("running-path") == [0, 4, 7, 9]
    assert "no behaviour tree yet" in dash.html_tree["youbot2"].content
    # A later tree is drawn no sooner than 1 / tree_hz after the last redraw.
    done = sample_tree("youbot1", stamp=12.5)
    done = done.model_copy(update={"nodes": [n.model_copy(update={"status": "success"})
                                             for n in done.nodes]})
    assert feed(done)
    dash.render(now=100.0 + 0.5 / dash.config.tree_hz)
    assert "running-path" in dash.html_tree["youbot1"].content
    dash.render(now=100.0 + 1.0 / dash.config.tree_hz)
    assert "running-path" not in dash.html_tree["youbot1"].content
    assert 'data-nodes="14"' in dash.html_tree["youbot1"].content
    # A broken tree is refused and counted; a new episode clears the trees from the page.
    assert not dash.feed(k.agent_tree("youbot2"), b'{"stamp": 1.0, "robot": "youbot2", '
                         b'"phase": "x", "nodes": []}', str(codec.JSON))
    assert dash.invalid[k.agent_tree("youbot2")] == 1
    assert dash.feed(k.clock, codec.encode(m.Clock(stamp=0.0, tick=0, dt_s=1 / 30, episode=0)),
                     str(codec.JSON))
    assert dash.feed(k.clock, codec.encode(m.Clock(stamp=0.0, tick=0, dt_s=1 / 30, episode=1)),
                     str(codec.JSON))
    dash.render(now=200.0)
    assert "no behaviour tree yet" in dash.html_tree["youbot1"].content


def test_health_expects_every_process_of_the_table():
    names = expected_processes(Bus(ZenohSettings(), DashboardConfig()).keys)
    assert names[0] == "router/router"
    assert set(names[1:]) == {f"{p.robot}/{p.service}" for p in PROCESS_TABLE}


def test_dashboard_command_line_refuses_bad_values():
    from handover.cli import main

    for argv, msg in [(["--port", "0"], "--port"), (["--image-hz", "0"], "--image-hz"),
                      (["--plot-hz", "-1"], "--plot-hz")]:
        with pytest.raises(SystemExit, match=msg):
            main(["dashboard", *argv])


def test_up_gives_the_dashboard_its_port_and_the_controls():
    spec = next(p for p in PROCESS_TABLE if p.name == "dashboard")
    assert spec.gui
    assert child_extra_args(spec, UpConfig(listen=(), dashboard_port=8123)) == (
        "--allow-control", "--port", "8123")
    with pytest.raises(ValueError, match="--dashboard-port"):
        UpConfig(listen=(), dashboard_port=0)


def test_up_progress_line_in_place_on_a_terminal_and_as_lines_elsewhere():
    st = m.SimStatus(stamp=42.0, mode="realtime", seed=3, episode=1, tick=1260, paused=False,
                     renderer="egl", real_time_factor=0.97, physics_hz=240.0, tick_hz=30.0,
                     camera_hz=15.0, camera_width_px=320, camera_height_px=240, laser_hz=10.0,
                     agents=[m.AgentSummary(robot="youbot1", phase="align_partner"),
                             m.AgentSummary(robot="youbot2", phase="wait_view")])
    line, key = progress_line(st)
    assert line == ("progress | youbot1 align_partner · youbot2 wait_view · sim 42.0 s · "
                    "RTF 0.97 · episode 1 seed 3")
    tty = io.StringIO()
    c = Console(tty, tty=True)
    c.progress(line, key)
    c.line("sim | hello")
    assert tty.getvalue() == f"\r\x1b[K{line}\r\x1b[Ksim | hello\n{line}"
    pipe = io.StringIO()
    c = Console(pipe, tty=False, every_s=1e9)
    c.progress(line, key)
    c.progress(line, key)  # same phases, too soon: not repeated
    c.progress(line.replace("wait_view", "approach"), "changed")
    assert pipe.getvalue().count("progress |") == 2


def test_up_refuses_a_record_file_it_could_not_write_before_starting(tmp_path):
    from handover.cli import main

    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"")
    for path, msg in [(tmp_path / "run.txt", "must end in .mcap"), (existing, "file exists")]:
        with pytest.raises(SystemExit, match=msg):
            main(["up", "--record", str(path), "--listen", "tcp/127.0.0.1:1"])
