"""`handover record` and `handover report`: every catalogued key written to MCAP and read back
(in memory, and over Zenoh as a real process), bad arguments, the report's pure parts on
hand-made messages, bad recordings, and a live run of `handover up --seed 6` recorded and
reported (Figures 7, 8, 9 and 11 drawn from it, the rest named as missing)."""

from __future__ import annotations

import json
import math
import os
import queue
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from _support import ROOT
from mcap.reader import make_reader

from dashboard import report
from handover.access import credentials, identity_env
from handover.cli import main as cli_main
from handover.record import (
    RAW_IMAGE_SCHEMA,
    RAW_IMAGE_SCHEMA_NAME,
    McapRecorder,
    Received,
    RecordingError,
    TruncatedRecording,
    read_recording,
)
from handover.router import free_loopback_endpoint, open_router
from protocol import codec
from protocol import messages as m
from protocol.catalog import catalog, model_for_key
from protocol.keys import Keys
from protocol.robot import Q_TUCKED
from protocol.session import ZenohSettings, open_session, wait_matching

K = Keys()
JSON = str(codec.JSON)
ENCODINGS = {str(e): e for e in (codec.JSON, codec.RGB8, codec.MONO16)}


# -- one valid message on every catalogued key ---------------------------------------------------
def _image(robot: str, encoding: str, stamp: float) -> tuple[m.ImageHeader, np.ndarray]:
    h = m.ImageHeader(stamp=stamp, seq=7, tick=60, width=8, height=6, encoding=encoding,
                      frame=f"{robot}/camera_optical")
    rng = np.random.default_rng(3)
    px = (rng.integers(0, 255, (6, 8, 3), dtype=np.uint8) if encoding == "rgb8"
          else rng.integers(0, 3500, (6, 8), dtype=np.uint16).astype("<u2"))
    return h, px


def every_key_messages(stamp: float = 2.0) -> list[tuple[str, object]]:
    """(key, message or (header, pixels)) for every catalogue entry, both robots."""
    s = stamp
    pose = m.Pose2D(x_m=0.4, y_m=-0.2, yaw_rad=0.3)
    truth = m.RobotTruth(base=pose, arm_q_rad=tuple(Q_TUCKED), finger_position_m=(0.01, 0.01))
    out: list[tuple[str, object]] = [
        (K.clock, m.Clock(stamp=s, tick=60, dt_s=1 / 30, episode=2)),
        (K.status, m.SimStatus(stamp=s, mode="realtime", seed=6, episode=2, tick=60,
                               paused=False, renderer="tiny", real_time_factor=0.8,
                               physics_hz=240, tick_hz=30, camera_hz=15, camera_width_px=320,
                               camera_height_px=240, laser_hz=10)),
        (K.control, m.SimControl(command="reset", seed=5)),
        (K.truth_world, m.TruthWorld(
            stamp=s, tick=60, episode=2, robots={"youbot1": truth, "youbot2": truth},
            workpiece=m.BodyPose(position_m=(1.0, 0.5, 0.05), orientation_xyzw=(0, 0, 0, 1)),
            workpiece_contacts=["floor"], place_spot_m=(1.6, 0.0))),
    ]
    for r in ("youbot1", "youbot2"):
        out += [
            (K.ack(r, "servo"), m.LockstepAck(stamp=s, tick=60, episode=2)),
            (K.camera_rgb(r), _image(r, "rgb8", s)),
            (K.camera_depth(r), _image(r, "mono16", s)),
            (K.camera_info(r), m.CameraInfo(
                stamp=s, seq=7, tick=60, frame=f"{r}/camera_optical", width=8, height=6,
                fx_px=7.0, fy_px=7.0, cx_px=3.5, cy_px=2.5, hfov_deg=58, vfov_deg=45,
                depth_min_m=0.8, depth_max_m=3.5, rate_hz=15)),
            (K.laser_scan(r), m.LaserScan(
                stamp=s, seq=3, tick=60, frame=f"{r}/laser", angle_min_rad=-2.09,
                angle_max_rad=2.09, angle_increment_rad=0.00614, range_min_m=0.02,
                range_max_m=5.6, ranges_m=[1.0, 0.0, 2.5])),
            (K.joints_state(r), m.JointState(
                stamp=s, tick=60, arm_q_rad=tuple(Q_TUCKED), arm_dq_radps=(0, 0, 0, 0, 0),
                finger_position_m=(0.01, 0.01), finger_stalled=(False, True))),
            (K.base_odom(r), m.Odometry(stamp=s, tick=60, pose=pose, v_long_mps=0.1,
                                        v_trans_mps=0.0, omega_radps=0.2,
                                        wheel_speeds_radps=(1, 1, 1, 1))),
            (K.base_cmd(r), m.BaseCommand(stamp=s, wheel_speeds_radps=(1.0, -1.0, 1.0, -1.0))),
            (K.arm_goal(r), m.ArmGoal(stamp=s, goal_id=1, name="search")),
            (K.arm_status(r), m.ArmStatus(stamp=s, goal_id=1, name="search", state="done")),
            (K.arm_cmd(r), m.ArmCommand(stamp=s, q_rad=tuple(Q_TUCKED))),
            (K.gripper_cmd(r), m.GripperCommand(stamp=s, opening_m=0.03, max_force_n=5.0)),
            (K.perception_object(r), m.PerceptionObject(
                stamp=s, frame_seq=7, tick=60, latency_s=0.004,
                blob=m.BlobDetection(centroid_px=(3.0, 2.0), area_px=12.0, bbox_px=(1, 1, 4, 3),
                                     depth_m=1.2))),
            (K.perception_markers(r), m.PerceptionMarkers(
                stamp=s, frame_seq=7, tick=60, latency_s=0.004, markers=[m.Marker(
                    text="youbot2", corners_px=((1, 1), (5, 1), (5, 4), (1, 4)),
                    centroid_px=(3, 2.5), area_px=12, orientation_rad=0.0,
                    corner_depth_m=(1.5, 1.52, None, 1.5))])),
            (K.servo_error(r), m.ServoError(stamp=s, phase="align_wall", e_x_px=None,
                                            e_y_px=None, e_z_px2=None, e_d_m=-0.02)),
            (K.agent_state(r), m.AgentState(stamp=s, robot=r, phase="align_wall",
                                            phase_since=1.0)),
            (K.agent_tree(r), m.AgentTree(stamp=s, robot=r, phase="align_wall", nodes=[
                m.TreeNode(id=0, parent=None, name=r, kind="sequence", status="running"),
                m.TreeNode(id=1, parent=0, name="align_wall", kind="decorator",
                           status="running", note="e_d_m -0.020")])),
        ]
    out.append((K.link("youbot1", "youbot2"), m.LinkWord(stamp=s, kind="word", seq=1,
                                                          word="view", said_s=s)))
    out.append((K.link("youbot2", "youbot1"), m.LinkWord(stamp=s, kind="ack", seq=1,
                                                          word="view", said_s=s)))
    return out


def wire(key: str, msg: object) -> tuple[bytes, str, bytes | None]:
    """(payload, Zenoh encoding, attachment) as the system sends ``msg`` on ``key``."""
    if isinstance(msg, tuple):
        header, px = msg
        payload, att = codec.encode_image(header, px)
        enc = codec.RGB8 if header.encoding == "rgb8" else codec.MONO16
        return payload, str(enc), att
    return codec.encode(msg), JSON, None


def assert_same(key: str, sent: object, got: object) -> None:
    if isinstance(sent, tuple):
        assert isinstance(got, codec.Image), key
        assert got.header == sent[0], key
        assert got.pixels.shape == sent[1].shape and np.array_equal(got.pixels, sent[1]), key
    else:
        assert got == sent, key


def test_every_key_pattern_of_the_catalogue_is_covered_here():
    covered = {e.key for key, _ in every_key_messages() if (e := model_for_key(key))}
    assert covered == {e.key for e in catalog()}


def _validate(schema_data: bytes, data: bytes) -> None:
    jsonschema.validate(json.loads(data), json.loads(schema_data),
                        cls=jsonschema.Draft202012Validator)


def test_the_recorder_writes_every_key_for_foxglove_and_reads_it_back(tmp_path):
    sent = every_key_messages()
    path = tmp_path / "all.mcap"
    t0 = time.time_ns()
    with path.open("wb") as f:
        rec = McapRecorder(f, K)
        for i, (key, msg) in enumerate(sent):
            rec.write(Received(key, *wire(key, msg), t0 + i))
        # Not catalogued: kept raw, as JSON when it parses as an object; an invalid message
        # on a catalogued key goes raw to "<key> (invalid)".
        rec.write(Received("coop/extra/note", b'{"hello": 1}', "zenoh/bytes", None, t0 + 100))
        rec.write(Received("coop/extra/blob", b"\xff\x00 bytes", "zenoh/bytes", None, t0 + 101))
        rec.write(Received(K.base_cmd("youbot1"), b'{"stamp": 1.0, "wheel_speeds_radps": [99]}',
                           JSON, None, t0 + 102))
        rec.delete()
        rec.finish()
    assert rec.invalid == {K.base_cmd("youbot1"): 1} and rec.deletes == 1

    got = list(read_recording(path))
    assert len(got) == len(sent) + 3
    for (key, msg), r in zip(sent, got[:len(sent)], strict=True):
        assert r.key == key
        assert_same(key, msg, r.message)
    assert [(r.key, r.message) for r in got[len(sent):]] == [
        ("coop/extra/note", b'{"hello": 1}'), ("coop/extra/blob", b"\xff\x00 bytes"),
        (K.base_cmd("youbot1"), b'{"stamp": 1.0, "wheel_speeds_radps": [99]}')]
    assert [r.log_time_ns - t0 for r in got] == [*range(len(sent)), 100, 101, 102]

    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = summary.channels
        by_topic = {c.topic: c for c in channels.values()}
        # One channel per key, its topic the key; the key and encoding in its metadata.
        assert set(by_topic) == {k for k, _ in sent} | {
            "coop/extra/note", "coop/extra/blob", K.base_cmd("youbot1") + " (invalid)"}
        for key, msg in sent:
            c = by_topic[key]
            assert c.message_encoding == "json"
            assert c.metadata["key"] == key and c.metadata["zenoh_encoding"] == wire(key, msg)[1]
            schema = summary.schemas[c.schema_id]
            assert schema.encoding == "jsonschema"
            if isinstance(msg, tuple):
                assert schema.name == RAW_IMAGE_SCHEMA_NAME
                assert json.loads(schema.data) == RAW_IMAGE_SCHEMA
            else:
                assert schema.name == f"handover.{type(msg).__name__}"
                assert json.loads(schema.data) == type(msg).model_json_schema()
        assert by_topic["coop/extra/note"].message_encoding == "json"
        assert by_topic["coop/extra/blob"].message_encoding == ""
        invalid = by_topic[K.base_cmd("youbot1") + " (invalid)"]
        assert invalid.schema_id == 0 and invalid.metadata["key"] == K.base_cmd("youbot1")
        assert {c.schema_id for t, c in by_topic.items() if t.startswith("coop/extra")} == {0}

        # Every message is valid against its channel's JSON Schema, as Foxglove reads it;
        # publish time is the message's sim stamp.
        seen = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is None or schema.id == 0:
                continue
            _validate(schema.data, message.data)
            if channel.topic != K.control:  # SimControl has no stamp: its log time
                assert message.publish_time == 2_000_000_000, channel.topic
            seen += 1
        assert seen == len(sent)
    image = json.loads(next(
        msg.data for sch, ch, msg in make_reader(path.open("rb")).iter_messages()
        if ch.topic == K.camera_depth("youbot1")))
    assert (image["encoding"], image["step"], image["width"], image["height"]) == (
        "16UC1", 16, 8, 6)
    assert image["timestamp"] == {"sec": 2, "nsec": 0}
    assert image["frame_id"] == "youbot1/camera_optical"


# -- the command on a router --------------------------------------------------------------------
def start_handover(argv: list[str], env: dict[str, str] | None = None) -> subprocess.Popen:
    full = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", **(env or {}))
    return subprocess.Popen([sys.executable, "-m", "handover", *argv], cwd=ROOT, env=full,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(proc: subprocess.Popen, timeout_s: float = 60.0) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"{proc.args} did not end in {timeout_s} s:\n{out[-3000:]}") from None
    return out


def publish_all(endpoint: str, sent: list[tuple[str, object]], proc: subprocess.Popen) -> None:
    """Publish every message once the recorder's subscriber matches each key."""
    with open_session(ZenohSettings(connect=(endpoint,), connect_timeout_s=10)) as s:
        pubs = [s.declare_publisher(key) for key, _ in sent]
        deadline = time.monotonic() + 60
        while not wait_matching(pubs, 0.5):
            assert proc.poll() is None, finish(proc)
            assert time.monotonic() < deadline, "the recorder never subscribed"
        for pub, (key, msg) in zip(pubs, sent, strict=True):
            payload, enc, att = wire(key, msg)
            pub.put(payload, encoding=ENCODINGS[enc], attachment=att)
        time.sleep(0.5)  # let the samples leave this session before it closes


def test_record_configured_by_the_environment_stops_after_its_duration(tmp_path):
    """As `handover up --record` runs it: the connection from HANDOVER_ZENOH_*."""
    endpoint, path = free_loopback_endpoint(), tmp_path / "env.mcap"
    sent = every_key_messages(stamp=4.5)
    with open_router([endpoint]):
        t0 = time.monotonic()
        proc = start_handover(["record", str(path), "--duration", "8"],
                              {"HANDOVER_ZENOH_CONNECT": endpoint, "HANDOVER_ZENOH_MODE": "client",
                               "HANDOVER_KEY_ROOT": "coop"})
        publish_all(endpoint, sent, proc)
        out = finish(proc)
        took_s = time.monotonic() - t0
    assert proc.returncode == 0, out
    assert took_s >= 8.0
    assert "done (duration)" in out, out
    got = list(read_recording(path))
    assert [r.key for r in got] == [k for k, _ in sent]
    for (key, msg), r in zip(sent, got, strict=True):
        assert_same(key, msg, r.message)


def test_record_finishes_the_file_on_sigterm(tmp_path):
    endpoint, path = free_loopback_endpoint(), tmp_path / "term.mcap"
    sent = [every_key_messages()[0]]
    with open_router([endpoint]):
        proc = start_handover(["record", str(path), "--connect", endpoint])
        publish_all(endpoint, sent, proc)
        proc.send_signal(signal.SIGTERM)
        out = finish(proc)
    assert proc.returncode == 0, out
    assert "done (signal)" in out, out
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == 1
    assert [r.message for r in read_recording(path)] == [sent[0][1]]


@pytest.mark.parametrize("argv, why", [
    (["{d}/out.txt"], "must end in .mcap"),
    (["{d}/nowhere/out.mcap"], "no directory"),
    (["{d}/exists.mcap"], "exists (--overwrite replaces it)"),
    (["{d}/out.mcap", "--duration", "0"], "--duration must be > 0"),
    (["{d}"], "must end in .mcap"),
])
def test_record_refuses_bad_arguments(tmp_path, capsys, argv, why):
    (tmp_path / "exists.mcap").write_bytes(b"keep me")
    with pytest.raises(SystemExit) as exc:
        cli_main(["record", *(a.format(d=tmp_path) for a in argv)])
    assert exc.value.code == 2
    assert why in capsys.readouterr().err
    assert (tmp_path / "exists.mcap").read_bytes() == b"keep me"
    assert not (tmp_path / "out.mcap").exists()


def test_record_without_a_router_says_where_it_looked(tmp_path, capsys):
    endpoint, path = free_loopback_endpoint(), tmp_path / "none.mcap"
    assert cli_main(["record", str(path), "--connect", endpoint, "--connect-timeout", "0"]) == 2
    assert f"no Zenoh router answered at {endpoint}" in capsys.readouterr().err
    assert not path.exists()


# -- the report's pure parts --------------------------------------------------------------------
def state(t: float, phase: str, since: float, robot: str = "youbot1") -> m.AgentState:
    return m.AgentState(stamp=t, robot=robot, phase=phase, phase_since=since)


def err(t: float, phase: str, **e: float | None) -> m.ServoError:
    return m.ServoError(stamp=t, phase=phase, e_x_px=e.get("e_x_px"), e_y_px=e.get("e_y_px"),
                        e_z_px2=None, e_d_m=e.get("e_d_m"), e_z_m=e.get("e_z_m"))


def test_phase_segments_start_at_phase_since_and_end_where_the_next_begins():
    states = [state(0.1, "init", 0.0), state(0.2, "init", 0.0), state(0.3, "align_wall", 0.25),
              state(0.4, "align_wall", 0.25), state(0.5, "search_object", 0.45),
              # re-entered: the same phase with a new phase_since is a new segment
              state(0.6, "search_object", 0.58), state(0.7, "search_object", 0.58)]
    assert report.phase_segments(list(reversed(states))) == [
        report.PhaseSegment("init", 0.0, 0.25), report.PhaseSegment("align_wall", 0.25, 0.45),
        report.PhaseSegment("search_object", 0.45, 0.58),
        report.PhaseSegment("search_object", 0.58, 0.7)]
    assert report.phase_segments([]) == []


def test_error_samples_keep_the_tick_that_ends_a_phase():
    errors = [err(1.0, "align_wall", e_d_m=None), err(1.1, "align_wall", e_d_m=-0.3),
              err(1.2, "align_wall", e_d_m=-0.1),
              # the tick that met the tolerance is labelled with the next phase
              err(1.3, "search_object", e_d_m=-0.004), err(1.4, "search_object", e_d_m=None),
              err(1.5, "approach_far", e_x_px=40.0, e_y_px=20.0)]
    t, v = report.error_samples(errors, "e_d_m", ("align_wall",))
    assert t.tolist() == [1.1, 1.2, 1.3] and v.tolist() == [-0.3, -0.1, -0.004]
    t, v = report.error_samples(errors, "e_x_px", report.FIGURES[1].phases)
    assert t.tolist() == [1.5] and v.tolist() == [40.0]
    t, _ = report.error_samples(errors, "e_z_m", ("approach_place",))
    assert len(t) == 0


def test_to_initial_frame_puts_the_start_at_the_origin_facing_x():
    origin = m.Pose2D(x_m=1.0, y_m=2.0, yaw_rad=math.pi / 2)
    poses = [origin, m.Pose2D(x_m=1.0, y_m=3.0, yaw_rad=math.pi / 2),  # 1 m ahead
             m.Pose2D(x_m=0.0, y_m=2.0, yaw_rad=-math.pi + 0.1)]  # 1 m to the left, turned
    got = report.to_initial_frame(poses, origin)
    np.testing.assert_allclose(got, [[0, 0, 0], [1, 0, 0], [0, 1, math.pi / 2 + 0.1]],
                               atol=1e-12)
    assert report.to_initial_frame([], origin).shape == (0, 3)


def _episode_records(episode: int, t_end: float, *, done: bool, t_start: float = 1 / 30,
                     keys: Keys = K):
    """Hand-made records of one episode: clock, truth, odometry, a phase and its errors."""
    k = keys
    out = []
    n0, n1 = round(t_start * 30), round(t_end * 30)
    for i in range(n0, n1 + 1):
        t = i / 30
        pose = m.Pose2D(x_m=1.0 + 0.1 * t, y_m=0.0, yaw_rad=math.pi)  # backing off along +x
        truth = m.RobotTruth(base=pose, arm_q_rad=tuple(Q_TUCKED),
                             finger_position_m=(0.0, 0.0))
        out += [
            (k.clock, m.Clock(stamp=t, tick=i, dt_s=1 / 30, episode=episode)),
            (k.truth_world, m.TruthWorld(
                stamp=t, tick=i, episode=episode, robots={"youbot1": truth, "youbot2": truth},
                workpiece=m.BodyPose(position_m=(0, 0, 0.05), orientation_xyzw=(0, 0, 0, 1)),
                workpiece_contacts=[], place_spot_m=(1.6, 0.0))),
            (k.base_odom("youbot1"), m.Odometry(
                stamp=t, tick=i, pose=m.Pose2D(x_m=-0.1 * t, y_m=0.0, yaw_rad=0.0),
                v_long_mps=-0.1, v_trans_mps=0, omega_radps=0, wheel_speeds_radps=(0,) * 4)),
            (k.servo_error("youbot1"), err(t, "align_wall", e_d_m=-0.2 / (1 + t))),
            (k.agent_state("youbot1"), state(t, "done" if done and i == n1 else "align_wall",
                                             t if done and i == n1 else 0.0)),
            (k.agent_state("youbot2"), state(t, "done" if done and i == n1 else "wait_view",
                                             0.0, "youbot2")),
        ]
    return [(k, 1_000 + j, msg) for j, (k, msg) in enumerate(out)]


def test_episodes_are_split_by_the_clock_and_the_last_complete_one_is_used():
    first = _episode_records(0, 13.0, done=False, t_start=10.0)  # joined late, then a reset
    # a servo error of episode 0 that arrives after episode 1's first clock
    straggler = [(K.servo_error("youbot1"), 0, err(13.1, "align_wall", e_d_m=0.5))]
    second = _episode_records(1, 4.0, done=True)
    third = _episode_records(2, 1.0, done=False)  # cut off by the end of the recording
    episodes = report.split_episodes([*first, *second[:2], *straggler, *second[2:], *third])
    assert [e.number for e in episodes] == [0, 1, 2]
    e0, e1, e2 = episodes
    # The clock carries no seed: only a status would say it, and these records have none.
    assert e1.seed is None and e1.sim_span_s == pytest.approx((1 / 30, 4.0))
    assert all(x.stamp <= 4.0 for x in e1.errors["youbot1"])  # the straggler was dropped
    assert (e0.started_in_file, e0.ended_in_file) == (False, True)  # began before the file
    assert e0.sim_span_s == pytest.approx((10.0, 13.0))
    assert e1.complete and not e2.complete
    chosen, why = report.select_episode(episodes)
    assert chosen is e1 and "start to its end" in why
    assert report.select_episode(episodes, 2)[0] is e2
    assert report.select_episode(episodes, 7) == (None, "episode 7 is not in the recording "
                                                        "(episodes: 0, 1, 2)")
    only_partial, why = report.select_episode([e2])
    assert only_partial is e2 and why.startswith("partial: it ends at sim time 1.0 s")


def test_the_trajectory_is_in_the_initial_frame_and_odometry_agrees():
    (ep,) = report.split_episodes(_episode_records(0, 2.0, done=True))
    truth, odom, t0 = report.trajectory(ep, "youbot1")
    assert t0 == pytest.approx(1 / 30)
    # Facing -x and moving along +x: straight backwards in the robot's own frame.
    np.testing.assert_allclose(truth[-1], [-0.1 * (2.0 - 1 / 30), 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(odom[-1], truth[-1], atol=1e-9)
    assert report.trajectory(report.Episode(9), "youbot1") is None


@pytest.mark.parametrize("root", ["coop", "lab/pair2"])
def test_the_report_of_a_hand_made_recording(tmp_path, root):
    """Figure 7, 11 and 16 from the messages above (under the recording's key root); the
    others named with the reason."""
    path = tmp_path / "made.mcap"
    keys = Keys(root)
    with path.open("wb") as f:
        rec = McapRecorder(f, keys)
        for key, t_ns, msg in _episode_records(0, 3.0, done=True, keys=keys):
            rec.write(Received(key, codec.encode(msg), JSON, None, t_ns))
        rec.finish()
    out = tmp_path / "rep"
    assert cli_main(["report", str(path), "--out", str(out)]) == 0
    drawn = sorted(p.name for p in out.glob("*.png"))
    assert drawn == ["fig07_youbot1_e_d.png", "fig11_youbot1_trajectory.png",
                     "fig16_youbot2_trajectory.png"]
    page = (out / "index.html").read_text()
    for n in (8, 9, 10, 12, 13, 14, 15):
        assert f"<li><b>Fig. {n}</b>" in page
    assert "no e_x_px measured in approach_far, look_down, approach_near" in page
    # A report written again leaves no figure of an earlier one behind.
    (out / "fig12_youbot2_e_x.png").write_bytes(b"stale")
    assert cli_main(["report", str(path), "--out", str(out)]) == 0
    assert not (out / "fig12_youbot2_e_x.png").exists()


def test_an_unfinished_recording_is_read_up_to_where_it_was_cut_off(tmp_path):
    """A recorder killed before it finished the file: no summary, a chunk cut in two."""
    path = tmp_path / "killed.mcap"
    records = _episode_records(0, 3.0, done=False)
    with path.open("wb") as f:
        rec = McapRecorder(f, K, chunk_size_bytes=4096)
        for key, t_ns, msg in records:
            rec.write(Received(key, codec.encode(msg), JSON, None, t_ns))
        rec.finish()
    data = path.read_bytes()
    path.write_bytes(data[:len(data) * 3 // 5])
    got = []
    with pytest.raises(TruncatedRecording) as exc:
        got.extend(read_recording(path))
    assert 0 < exc.value.messages == len(got) < len(records)
    assert [r.message for r in got] == [msg for _, _, msg in records[:len(got)]]
    out = tmp_path / "rep"
    assert cli_main(["report", str(path), "--out", str(out)]) == 0
    assert "unfinished MCAP file, cut off after" in (out / "index.html").read_text()
    assert (out / "fig07_youbot1_e_d.png").exists()


def test_the_report_refuses_bad_recordings(tmp_path, capsys):
    missing = tmp_path / "missing.mcap"
    assert cli_main(["report", str(missing), "--out", str(tmp_path / "a")]) == 2
    assert "no such file" in capsys.readouterr().err
    text = tmp_path / "notes.mcap"
    text.write_text("this is not an MCAP file\n" * 10)
    assert cli_main(["report", str(text), "--out", str(tmp_path / "b")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    with pytest.raises(RecordingError):
        list(read_recording(text))
    # A readable recording without servo errors: nothing to draw.
    empty = tmp_path / "clock.mcap"
    with empty.open("wb") as f:
        rec = McapRecorder(f, K)
        clock = m.Clock(stamp=0.1, tick=3, dt_s=1 / 30, episode=0)
        rec.write(Received(K.clock, codec.encode(clock), JSON, None, 5))
        rec.finish()
    assert cli_main(["report", str(empty), "--out", str(tmp_path / "c")]) == 1
    assert "nothing to draw: the recording holds no servo errors" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# -- live: `handover up --seed 6`, recorded and reported ----------------------------------------
APPROACH_SIM_S = 3.0
"""Sim seconds of youBot_1's approach to record (Figures 8 and 9) before stopping."""


def png_is_a_plot(path: Path) -> bool:
    """More than a blank canvas: many colours, and a fair share of non-white pixels."""
    from matplotlib.image import imread

    img = imread(path)[..., :3]
    colours = len(np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0))
    ink = float(np.mean(np.any(img < 0.9, axis=-1)))
    return colours > 50 and ink > 0.02


@pytest.mark.timeout(600)
def test_a_live_run_recorded_and_reported(tmp_path):
    endpoint, path = free_loopback_endpoint(), tmp_path / "live.mcap"
    t_start = time.monotonic()
    # The recorder first, so it is in before the sim's first tick: it waits for the router.
    rec = start_handover(["record", str(path), "--connect", endpoint, "--connect-timeout", "60",
                          "--duration", "240"], identity_env("observer"))
    up = start_handover(["up", "--headless", "--listen", endpoint, "--seed", "6"])
    seen: set[str] = set()
    approach_since = None
    try:
        inbox: queue.SimpleQueue = queue.SimpleQueue()
        settings = ZenohSettings(connect=(endpoint,), connect_timeout_s=60,
                                 **credentials("observer"))
        with open_session(settings) as s:
            sub = s.declare_subscriber(K.everything, lambda smp: inbox.put(
                (str(smp.key_expr), smp.payload.to_bytes())))
            deadline = time.monotonic() + 240
            while True:
                assert time.monotonic() < deadline, f"youBot_1 never approached: {seen}"
                assert up.poll() is None and rec.poll() is None, "a process exited"
                try:
                    key, payload = inbox.get(timeout=1.0)
                except queue.Empty:
                    continue
                seen.add(key)
                if key != K.agent_state("youbot1"):
                    continue
                st = codec.decode(m.AgentState, payload)
                if st.phase in report.FIGURES[1].phases and approach_since is None:
                    approach_since = st.phase_since
                if approach_since is not None and st.stamp - approach_since >= APPROACH_SIM_S:
                    break
            sub.undeclare()
        rec.send_signal(signal.SIGINT)
        rec_out = finish(rec)
    finally:
        if rec.poll() is None:
            rec.kill()
        up.send_signal(signal.SIGINT)
        up_out = finish(up)
    took_s = time.monotonic() - t_start
    assert rec.returncode == 0, rec_out
    assert "done (signal)" in rec_out and " 0 invalid" in rec_out, rec_out
    assert up.returncode == 0, up_out[-3000:]

    # Everything the system published while the test listened is in the file, decoded.
    by_key: dict[str, int] = {}
    for r in read_recording(path):
        entry = model_for_key(r.key)
        assert entry is not None, r.key
        if entry.model is m.ImageHeader:
            h = r.message.header
            want = (h.height, h.width, 3) if h.encoding == "rgb8" else (h.height, h.width)
            assert r.message.pixels.shape == want and (h.width, h.height) == (320, 240)
        else:
            assert isinstance(r.message, entry.model), r.key
        by_key[r.key] = by_key.get(r.key, 0) + 1
    expected = {K.clock, K.status, K.truth_world, K.laser_scan("youbot1")}
    for r in ("youbot1", "youbot2"):
        expected |= {f(r) for f in (K.camera_rgb, K.camera_depth, K.camera_info,
                                    K.joints_state, K.base_odom, K.base_cmd,
                                    K.perception_object, K.perception_markers, K.servo_error,
                                    K.agent_state, K.arm_goal, K.arm_status, K.arm_cmd,
                                    K.gripper_cmd)}
    assert expected <= seen, expected - seen
    assert seen <= set(by_key), seen - set(by_key)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    for c in summary.channels.values():
        assert c.message_encoding == "json" and c.topic == c.metadata["key"]
        assert summary.schemas[c.schema_id].encoding == "jsonschema"

    out = tmp_path / "report"
    assert cli_main(["report", str(path), "--out", str(out)]) == 0
    page = (out / "index.html").read_text()
    for spec in report.FIGURES:
        png = out / spec.filename
        if spec.number in (7, 8, 9, 11, 16):
            assert png.exists() and png_is_a_plot(png), spec.number
        elif spec.number in (10, 12, 13, 14, 15):  # not reached in this short a run
            assert not png.exists() and f"<li><b>Fig. {spec.number}</b>" in page
    assert "seed 6" in page
    print(f"live record + report: {took_s:.0f} s wall, {sum(by_key.values())} messages on "
          f"{len(by_key)} keys, {path.stat().st_size / 1e6:.1f} MB")
