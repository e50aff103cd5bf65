"""Test helpers shared by the test modules (importable because pytest puts tests/ on sys.path)."""

from __future__ import annotations

import math
import os
import pathlib
import socket
import sys

import cv2
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def handover_children(parent_pid: int) -> list[tuple[list[str], int]]:
    """(the arguments after ``python -m handover``, pid) of each child of ``parent_pid``
    (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmd = [a.decode() for a in f.read().split(b"\0")[3:]]
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent_pid:
            out.append(([a for a in cmd if a], int(entry)))
    return out


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def qr_texts(rgb: np.ndarray) -> set[str]:
    """Every QR text in ``rgb`` by the perception's decoder (several codes in view)."""
    from services.perception.config import PerceptionConfig
    from services.perception.markers import detect_markers

    return {mk.text for mk in detect_markers(rgb, None, PerceptionConfig())}


def decode_qr(rgb: np.ndarray) -> str:
    """The text of a QR code in ``rgb`` by OpenCV's two detectors (an independent check of
    the sim's boards, apart from the perception service's decoder); "" if none decodes."""
    for detector in (cv2.QRCodeDetector(), cv2.QRCodeDetectorAruco()):
        text, _, _ = detector.detectAndDecode(rgb)
        if text:
            return text
    return ""


# -- the servo's inputs, built by hand (the pure tests of services/servo) ---------------------
def camera_info(robot: str = "youbot1"):
    """The camera info of the robots' 320 x 240 depth camera (both robots' are alike)."""
    from protocol import messages as m

    return m.CameraInfo(stamp=0.0, seq=0, tick=0, frame=f"{robot}/camera_optical", width=320,
                        height=240, fx_px=289.7056274847714, fy_px=289.7056274847714,
                        cx_px=159.5, cy_px=119.5, hfov_deg=57.8, vfov_deg=45.0,
                        depth_min_m=0.8, depth_max_m=3.5, rate_hz=15.0)


def joints(q=(0.0,) * 5, stalled: bool = False, finger_m: float = 0.005):
    """A joint state with the arm at ``q`` (rad) and both fingers stalled or not."""
    from protocol import messages as m

    return m.JointState(stamp=0.0, tick=0, arm_q_rad=tuple(float(v) for v in q),
                        arm_dq_radps=(0.0,) * 5, finger_position_m=(finger_m, finger_m),
                        finger_stalled=(stalled, stalled))


def odom(x: float, y: float = 0.0, yaw: float = 0.0, stamp: float = 0.0):
    """Odometry at pose (x, y, yaw) in the odometry frame, standing."""
    from protocol import messages as m

    return m.Odometry(stamp=stamp, tick=0, pose=m.Pose2D(x_m=x, y_m=y, yaw_rad=yaw),
                      v_long_mps=0.0, v_trans_mps=0.0, omega_radps=0.0,
                      wheel_speeds_radps=(0.0,) * 4)


LASER_BEAMS = 683
LASER_FOV_RAD = math.radians(240.0)


def object_seen(blob, stamp: float = 0.0):
    """The perception's object message with ``blob`` (None: nothing seen) at ``stamp``."""
    from protocol import messages as m

    return m.PerceptionObject(stamp=stamp, frame_seq=0, tick=0, latency_s=0.0, blob=blob)


def laser_angles() -> np.ndarray:
    """The beam angles (rad, CCW from ahead) of :func:`laser_scan`."""
    return -LASER_FOV_RAD / 2 + np.arange(LASER_BEAMS) * LASER_FOV_RAD / (LASER_BEAMS - 1)


def laser_scan(ranges_m, stamp: float = 0.0):
    """youBot_1's 240 deg scan of 683 beams with these ranges (m; one value: every beam)."""
    from protocol import messages as m

    r = np.broadcast_to(np.asarray(ranges_m, dtype=float), (LASER_BEAMS,))
    return m.LaserScan(stamp=stamp, seq=1, tick=0, frame="youbot1/laser_link",
                       angle_min_rad=-LASER_FOV_RAD / 2, angle_max_rad=LASER_FOV_RAD / 2,
                       angle_increment_rad=LASER_FOV_RAD / (LASER_BEAMS - 1), range_min_m=0.02,
                       range_max_m=5.6, ranges_m=[float(v) for v in r])


def scan_with_post(bearing_rad: float, range_m: float, background_m: float = 3.5):
    """A scan of open space with one thin post (a few beams wide) at ``bearing_rad``."""
    ang = laser_angles()
    r = np.full(LASER_BEAMS, background_m)
    r[np.abs(ang - bearing_rad) < math.radians(0.5)] = range_m
    return laser_scan(r)


def arm_answer(agent, now: float, state: str = "done", reason: str | None = None) -> None:
    """The arm's verdict on the agent's latest goal, fed to its senses."""
    from protocol import messages as m

    mem = agent.ctx.mem
    assert mem.last_goal_id > 0, "no arm goal sent yet"
    agent.senses.on_arm_status(m.ArmStatus(stamp=now, goal_id=mem.last_goal_id,
                                           name=mem.arm_pose, state=state, reason=reason))


def agent_at(robot: str, phase: str, config=None, now: float = 0.0):
    """``robot``'s agent started at ``phase`` (:meth:`Agent.skip_to`: what comes before it
    counts as done)."""
    from services.servo.agent import Agent
    from services.servo.config import ServoConfig

    agent = Agent(robot, config or ServoConfig())
    agent.skip_to(phase, now)
    return agent


def kinematic_base(agent, pose, t: float, dt: float, until, laser=None):
    """Step ``agent`` on a kinematic base from ``pose`` (x, y, yaw; odometry frame): odometry
    fed before each step, the twist integrated after it; ``laser(pose)`` (a scan) fed too
    when given. Until ``until(t, out)`` holds or 2000 s. Returns the final pose, the time and
    the outputs."""
    x, y, yaw = pose
    outs = []
    while t < 2000.0:
        agent.senses.on_odom(odom(x, y, yaw, t))
        if laser is not None:
            agent.senses.on_laser(laser((x, y, yaw)))
        out = agent.step(t, dt)
        outs.append(out)
        v_l, v_t, w = out.twist
        x += (math.cos(yaw) * v_l - math.sin(yaw) * v_t) * dt
        y += (math.sin(yaw) * v_l + math.cos(yaw) * v_t) * dt
        yaw += w * dt
        t += dt
        if until(t, out):
            break
    return (x, y, yaw), t, outs


def kept_clear(ctx, twist) -> tuple[float, float, float]:
    """What youBot_2's keep-clear guard (:class:`services.servo.tasks.guards.KeepClear`) lets
    through of a child that drives ``twist``, in one tick on the robot's context ``ctx`` (a
    fresh guard: it sees at most the latest depth frame, too few to forget youBot_1)."""
    from py_trees.common import Status

    from services.servo.tasks.core import Leaf
    from services.servo.tasks.guards import KeepClear

    class Wants(Leaf):
        def update(self) -> Status:
            self.ctx.drive(*twist)
            return Status.RUNNING

    guard = KeepClear("keep clear of youbot1", Wants("wants", ctx), ctx)
    ctx.begin_tick(ctx.now, 1.0 / 30.0)
    guard.tick_once()
    return ctx.cmd.twist
