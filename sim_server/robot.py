"""One youBot in pybullet: Mecanum base driven by eq. 1, position-controlled arm, force-limited
fingers, wheel odometry, sensor link poses. Pure pybullet, no transport.

The sim owns the loop: each physics step it calls ``robot.apply(now_s, dt_s)``, then
``p.stepSimulation()``, then reads state (``joint_state()``, ``odometry()``, ``camera_pose()``).
Commands (``set_wheel_speeds``, ``set_arm_targets``, ``set_gripper``) may come at any time; bad
ones raise ValueError and change nothing.

Base model: the chassis is one frictionless collision box resting on the floor. Every step its
base velocity is set to the eq. 1 twist of the applied wheel speeds (rotated into the world),
plus a small correction towards the pose those wheel speeds imply (the wheels' grip: the arm's
reaction forces do not push the base around). The correction is capped, so a base pushing
against an obstacle slips instead of winding up; and the velocity's part into a fixed body the
chassis touches is dropped (the base stalls against it and slides along). Roll and pitch are
held at zero.

Odometry: eq. 1 integrated from the measured wheel speeds (the applied ones with per-step
encoder noise, ``wheel_noise_fraction``); with ``odometry_errors`` (the sim draws them per
episode, see :mod:`sim_server.noise`) through a miscalibrated wheel radius per wheel and a yaw
slip, so dead reckoning drifts as a real base's. The truth (the physics) follows the applied
wheel speeds exactly either way.

Gripper sensing (as the youBot's driver): finger positions and whether each finger stalled
(:func:`finger_stalled`); the contact force is kept as ground truth only.

Physics the sim should apply once per client: :func:`configure_physics` (1/240 s step, 100 solver
iterations; the grasp also holds with pybullet's default 50). Gravity is the world's business;
configure_physics sets it only when asked.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from protocol.robot import (
    ARM_JOINT_NAMES,
    CLOSED_GAP_M,
    EFFORT_MAX_NM,
    FINGER_JOINT_NAMES,
    FINGER_TRAVEL_M,
    GRIP_FORCE_MAX_N,
    OPEN_GAP_M,
    Q_TUCKED,
    QD_MAX_RADPS,
    ROBOT_NAMES,
    WHEEL_JOINT_NAMES,
    WHEEL_MAX_SPEED_RADPS,
    limit_violations,
    opening_m_to_finger_positions,
    twist_from_wheels,
    write_urdf,
)
from protocol.robot import gripper as _gripper
from protocol.robot.sensors import GRIPPER_SENSING, GripperSensingSpec

from .noise import OdometryErrors, odometry_twist

PHYSICS_DT_S = 1.0 / 240.0
DEADMAN_S = 0.3
SOLVER_ITERATIONS = 100

# Base pose tracking: time constant of the correction towards the wheel-implied pose, and the
# largest error it holds before the wheels "slip" (the implied pose is dragged along).
_BASE_TAU_S = 0.05
_BASE_SLIP_M = 0.02
_BASE_SLIP_RAD = 0.05
# Arm joint position-loop gains of pybullet's POSITION_CONTROL motor.
_ARM_POSITION_GAIN = 0.3
_ARM_VELOCITY_GAIN = 1.0
_FINGER_POSITION_GAIN = 0.3
# Pad contact parameters (pybullet soft contact): firm, well damped pads keep the grasp from
# jittering; torsional friction over the contact patch resists the object spinning in the grip.
_PAD_CONTACT_STIFFNESS = 3.0e4  # N/m
_PAD_CONTACT_DAMPING = 3.0e2  # N s/m
_PAD_SPINNING_FRICTION = 0.01  # m
# Play of the self-locking finger drive (see SimRobot._ratchet_fingers).
_FINGER_BACKLASH_M = 0.0002


def configure_physics(client: int, *, dt_s: float = PHYSICS_DT_S, gravity: bool = False) -> None:
    """Set the engine parameters the robots rely on (time step, solver iterations).

    With ``gravity=True`` also sets g = 9.81 m/s^2 down (normally the world does this).
    """
    p.setPhysicsEngineParameter(
        fixedTimeStep=dt_s, numSolverIterations=SOLVER_ITERATIONS, physicsClientId=client
    )
    if gravity:
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=client)


@dataclass(frozen=True)
class JointState:
    """Arm and gripper state after the last physics step."""

    q_rad: np.ndarray  # (5,) arm joint angles, DH convention (protocol.robot.arm)
    dq_radps: np.ndarray  # (5,)
    finger_pos_m: tuple[float, float]  # (left, right) travel from the closed stop
    opening_m: float  # gap between the pads
    finger_stalled: tuple[bool, bool]  # stopped short of the drive's position (finger_stalled)
    finger_force_n: tuple[float, float]  # truth only (no youBot sensor): summed contact force
    finger_contacts: tuple[frozenset[int], frozenset[int]]  # body ids each finger touches


@dataclass(frozen=True)
class Odometry:
    """Integrated eq. 1 in the odom frame (= the base_link pose at creation / reset)."""

    x_m: float
    y_m: float
    yaw_rad: float
    v_long_mps: float  # body-frame twist from the (noisy) wheel speeds and the odometry errors
    v_trans_mps: float
    omega_radps: float
    wheel_speeds_radps: tuple[float, float, float, float]  # measured: applied + encoder noise


def _wrap(a: float) -> float:
    return math.remainder(a, 2.0 * math.pi)


def finger_stalled(
    drive_m: float, position_m: float, speed_mps: float,
    spec: GripperSensingSpec = GRIPPER_SENSING,
) -> bool:
    """A finger stalled: its drive's (rate-limited commanded) position ``drive_m`` is more than
    ``spec.stall_tolerance_m`` away from the finger at ``position_m``, and the finger moves
    slower than ``spec.stall_speed_mps`` (``speed_mps``): the drive's force limit holds it,
    short of its target."""
    return abs(drive_m - position_m) > spec.stall_tolerance_m and \
        abs(speed_mps) < spec.stall_speed_mps


def _se2_step(
    pose: tuple[float, float, float], v_long: float, v_trans: float, omega: float, dt: float
) -> tuple[float, float, float]:
    """Exact pose after moving with a constant body twist for dt (SE(2) exponential)."""
    x, y, yaw = pose
    dth = omega * dt
    if abs(dth) < 1e-9:
        a, b = 1.0 - dth * dth / 6.0, dth / 2.0
    else:
        a, b = math.sin(dth) / dth, (1.0 - math.cos(dth)) / dth
    dx_body = (a * v_long - b * v_trans) * dt
    dy_body = (b * v_long + a * v_trans) * dt
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * dx_body - s * dy_body, y + s * dx_body + c * dy_body, _wrap(yaw + dth)


class SimRobot:
    """A youBot ("youbot1" or "youbot2") loaded from the generated URDF into a pybullet client."""

    def __init__(
        self,
        client: int,
        robot: str,
        pose_xyyaw: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        q_arm_rad: Sequence[float] | np.ndarray = Q_TUCKED,
        opening_m: float = OPEN_GAP_M,
        rng: np.random.Generator | None = None,
        wheel_noise_fraction: float = 0.0,
        odometry_errors: OdometryErrors | None = None,
        deadman_s: float = DEADMAN_S,
        urdf_text: str | None = None,
    ) -> None:
        if robot not in ROBOT_NAMES:
            raise ValueError(f"unknown robot {robot!r}, expected one of {ROBOT_NAMES}")
        if wheel_noise_fraction < 0.0:
            raise ValueError("wheel_noise_fraction must be >= 0")
        if wheel_noise_fraction > 0.0 and rng is None:
            raise ValueError("wheel noise needs a numpy Generator (rng) for determinism")
        self.client = client
        self.name = robot
        self.deadman_s = deadman_s
        self.wheel_noise_fraction = wheel_noise_fraction
        self._rng = rng
        self.odometry_errors = odometry_errors
        """Systematic odometry errors (None: none), kept over resets."""
        with tempfile.TemporaryDirectory() as tmp:
            if urdf_text is None:
                path = write_urdf(robot, tmp)
            else:  # the description's URDF, edited by the sim (e.g. a textured QR board mesh)
                path = Path(tmp) / f"{robot}.urdf"
                path.write_text(urdf_text)
            self.body_id = p.loadURDF(
                str(path),
                basePosition=(0.0, 0.0, 0.0),
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=client,
            )
        self._links: dict[str, int] = {"base_link": -1}
        self._joints: dict[str, int] = {}
        for i in range(p.getNumJoints(self.body_id, physicsClientId=client)):
            info = p.getJointInfo(self.body_id, i, physicsClientId=client)
            self._joints[info[1].decode()] = i
            self._links[info[12].decode()] = i
        self._arm = [self._joints[n] for n in ARM_JOINT_NAMES]
        self._fingers = [self._joints[n] for n in FINGER_JOINT_NAMES]
        self._wheels = [self._joints[n] for n in WHEEL_JOINT_NAMES]
        self._chassis_links = self._links_off_the_arm()
        self._configure_links()
        self.reset(pose_xyyaw, q_arm_rad=q_arm_rad, opening_m=opening_m)

    # --- setup --------------------------------------------------------------------------------
    def _links_off_the_arm(self) -> frozenset[int]:
        """The base and every link not carried by an arm joint (the chassis, its wheels, a
        pedestal): what a bumper would be on."""
        c, b = self.client, self.body_id
        arm = set(self._arm)
        off = {-1}
        for i in range(p.getNumJoints(b, physicsClientId=c)):
            j, carried = i, False
            while j >= 0:
                if j in arm:
                    carried = True
                    break
                j = p.getJointInfo(b, j, physicsClientId=c)[16]
            if not carried:
                off.add(i)
        return frozenset(off)

    def _configure_links(self) -> None:
        c, b = self.client, self.body_id
        # Frictionless chassis: the base moves by its set velocity, not by floor friction.
        p.changeDynamics(
            b, -1, lateralFriction=0.0, spinningFriction=0.0, rollingFriction=0.0, physicsClientId=c
        )
        for j in self._fingers:
            p.changeDynamics(
                b,
                j,
                lateralFriction=_gripper.PAD_LATERAL_FRICTION,
                spinningFriction=_PAD_SPINNING_FRICTION,
                contactStiffness=_PAD_CONTACT_STIFFNESS,
                contactDamping=_PAD_CONTACT_DAMPING,
                physicsClientId=c,
            )
        # Wheels are kinematic decoration: no motor, their angle is set every step.
        p.setJointMotorControlArray(
            b, self._wheels, p.VELOCITY_CONTROL, forces=[0.0] * 4, physicsClientId=c
        )

    def reset(
        self,
        pose_xyyaw: Sequence[float],
        *,
        q_arm_rad: Sequence[float] | np.ndarray = Q_TUCKED,
        opening_m: float = OPEN_GAP_M,
        rng: np.random.Generator | None = None,
    ) -> None:
        """Episode reset: place the base on the floor at (x, y, yaw) and the joints at rest.

        Clears all commands; the odometry frame becomes this pose. ``rng`` replaces the
        odometry noise generator (the sim reseeds it per episode).
        """
        q = np.asarray(q_arm_rad, dtype=float)
        self._check_arm(q)
        if rng is not None:
            self._rng = rng
        fingers = opening_m_to_finger_positions(opening_m)
        x, y, yaw = (float(v) for v in pose_xyyaw)
        c, b = self.client, self.body_id
        p.resetBasePositionAndOrientation(
            b, (x, y, 0.0), p.getQuaternionFromEuler((0.0, 0.0, yaw)), physicsClientId=c
        )
        p.resetBaseVelocity(b, (0, 0, 0), (0, 0, 0), physicsClientId=c)
        for j, qi in zip(self._arm, q, strict=True):
            p.resetJointState(b, j, float(qi), 0.0, physicsClientId=c)
        for j, s in zip(self._fingers, fingers, strict=True):
            p.resetJointState(b, j, s, 0.0, physicsClientId=c)
        self._wheel_angle = np.zeros(4)
        for j in self._wheels:
            p.resetJointState(b, j, 0.0, 0.0, physicsClientId=c)

        self._origin = (x, y, yaw)
        self._ideal = (x, y, yaw)  # pose implied by the applied wheel speeds (world)
        self._odom = (0.0, 0.0, 0.0)
        self._odom_twist = (0.0, 0.0, 0.0)
        self._odom_wheels = (0.0, 0.0, 0.0, 0.0)
        self._wheel_cmd = np.zeros(4)
        self._wheel_cmd_stamp_s = -math.inf
        self._applied_wheels = np.zeros(4)
        self._arm_target = q.copy()
        self._arm_setpoint = q.copy()
        self._finger_target = np.array(fingers)
        self._finger_setpoint = np.array(fingers)
        self._grip_force_n = GRIP_FORCE_MAX_N
        self._finger_lock = [0.0, 0.0]
        for k in range(2):
            self._set_finger_lock(k, FINGER_TRAVEL_M)
        self._command_joints(np.zeros(5), np.zeros(2))

    # --- commands -------------------------------------------------------------------------------
    def set_wheel_speeds(self, wheel_speeds_radps: Sequence[float], stamp_s: float) -> None:
        """Wheel speeds (fl, fr, rl, rr) [rad/s], positive = rolling forward, valid from stamp_s.

        Raises ValueError (and keeps the previous command) for a wrong shape, non-finite values
        or a speed beyond WHEEL_MAX_SPEED_RADPS.
        """
        w = np.asarray(wheel_speeds_radps, dtype=float)
        if w.shape != (4,) or not np.all(np.isfinite(w)):
            raise ValueError(f"expected 4 finite wheel speeds [rad/s], got {wheel_speeds_radps!r}")
        if np.max(np.abs(w)) > WHEEL_MAX_SPEED_RADPS * (1.0 + 1e-9):
            raise ValueError(
                f"wheel speed {np.max(np.abs(w)):.2f} rad/s beyond the "
                f"{WHEEL_MAX_SPEED_RADPS:.2f} rad/s maximum"
            )
        if not math.isfinite(stamp_s):
            raise ValueError(f"stamp must be finite, got {stamp_s!r}")
        self._wheel_cmd = w
        self._wheel_cmd_stamp_s = float(stamp_s)

    def _check_arm(self, q: np.ndarray) -> None:
        if q.shape != (5,) or not np.all(np.isfinite(q)):
            raise ValueError(f"expected 5 finite arm joint angles [rad], got {q!r}")
        bad = limit_violations(q)
        if bad:
            raise ValueError("arm target outside the joint limits: " + "; ".join(bad))

    def set_arm_targets(self, q_rad: Sequence[float] | np.ndarray) -> None:
        """Joint targets (5,) [rad], DH convention; reached at up to QD_MAX_RADPS per joint.

        Raises ValueError (targets unchanged) outside the joint limits.
        """
        q = np.asarray(q_rad, dtype=float)
        self._check_arm(q)
        self._arm_target = q.copy()

    def arm_targets(self) -> np.ndarray:
        """The current arm joint targets [rad] (a copy)."""
        return self._arm_target.copy()

    def set_gripper(self, opening_m: float, max_force_n: float = GRIP_FORCE_MAX_N) -> None:
        """Symmetric finger opening [m] (gap between the pads), each finger pushing with at most
        ``max_force_n`` [N]. Raises ValueError (command unchanged) for an opening outside
        [CLOSED_GAP_M, OPEN_GAP_M] or a force outside (0, GRIP_FORCE_MAX_N]."""
        fingers = opening_m_to_finger_positions(opening_m)
        if not (math.isfinite(max_force_n) and 0.0 < max_force_n <= GRIP_FORCE_MAX_N):
            raise ValueError(f"grip force {max_force_n!r} N outside (0, {GRIP_FORCE_MAX_N}] N")
        self._finger_target = np.array(fingers)
        for k in range(2):  # opening releases the self-locking drive
            if fingers[k] > self._finger_lock[k] - _FINGER_BACKLASH_M:
                self._set_finger_lock(k, FINGER_TRAVEL_M)
        self._grip_force_n = float(max_force_n)

    # --- physics step ---------------------------------------------------------------------------
    def apply(self, now_s: float, dt_s: float = PHYSICS_DT_S) -> None:
        """Drive base, arm and fingers for the physics step [now_s, now_s + dt_s]."""
        c, b = self.client, self.body_id
        fresh = now_s - self._wheel_cmd_stamp_s <= self.deadman_s
        wheels = self._wheel_cmd if fresh else np.zeros(4)
        self._applied_wheels = wheels
        v_long, v_trans, omega = twist_from_wheels(wheels)

        pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=c)
        lin_now, _ = p.getBaseVelocity(b, physicsClientId=c)
        roll, pitch, yaw = p.getEulerFromQuaternion(orn)
        ix, iy, iyaw = self._ideal
        ex, ey, eyaw = ix - pos[0], iy - pos[1], _wrap(iyaw - yaw)
        # Wheel slip: the implied pose never runs further than a couple of cm from the truth.
        e_xy = math.hypot(ex, ey)
        if e_xy > _BASE_SLIP_M:
            ex, ey = ex * _BASE_SLIP_M / e_xy, ey * _BASE_SLIP_M / e_xy
        eyaw = max(-_BASE_SLIP_RAD, min(_BASE_SLIP_RAD, eyaw))
        self._ideal = (pos[0] + ex, pos[1] + ey, _wrap(yaw + eyaw))
        cy, sy = math.cos(yaw), math.sin(yaw)
        vx = cy * v_long - sy * v_trans + ex / _BASE_TAU_S
        vy = sy * v_long + cy * v_trans + ey / _BASE_TAU_S
        vx, vy, wz = self._stall_at_contacts(pos, vx, vy, omega + eyaw / _BASE_TAU_S)
        p.resetBaseVelocity(
            b,
            (vx, vy, min(lin_now[2], 0.0)),
            (-roll / _BASE_TAU_S, -pitch / _BASE_TAU_S, wz),
            physicsClientId=c,
        )
        self._ideal = _se2_step(self._ideal, v_long, v_trans, omega, dt_s)

        # Odometry from the applied wheel speeds, noisy like encoders on slipping rollers.
        w_odom = wheels
        if self.wheel_noise_fraction > 0.0:
            # Proportional to the speed: a wheel at rest reads exactly zero.
            w_odom = wheels * (1.0 + self._rng.normal(0.0, self.wheel_noise_fraction, 4))
        self._odom_wheels = tuple(float(v) for v in w_odom)
        if self.odometry_errors is None:
            self._odom_twist = twist_from_wheels(w_odom)
        else:  # the encoders read the wheels right; the odometry's calibration is off
            self._odom_twist = odometry_twist(w_odom, self.odometry_errors)
        self._odom = _se2_step(self._odom, *self._odom_twist, dt_s)

        # Set to the angle at the start of the step: the step itself advances it by w * dt.
        for j, a, w in zip(self._wheels, self._wheel_angle, wheels, strict=True):
            p.resetJointState(b, j, float(a), float(w), physicsClientId=c)
        self._wheel_angle = np.remainder(self._wheel_angle + wheels * dt_s, 2.0 * math.pi)

        # Arm and fingers: rate-limited setpoints, tracked by pybullet's position motors.
        step = np.clip(
            self._arm_target - self._arm_setpoint, -QD_MAX_RADPS * dt_s, QD_MAX_RADPS * dt_s
        )
        self._arm_setpoint = self._arm_setpoint + step
        f_max = _gripper.FINGER_MAX_SPEED_MPS * dt_s
        f_step = np.clip(self._finger_target - self._finger_setpoint, -f_max, f_max)
        self._finger_setpoint = self._finger_setpoint + f_step
        self._command_joints(step / dt_s, f_step / dt_s)
        self._ratchet_fingers()

    def _is_fixed(self, body: int) -> bool:
        """A body the chassis cannot push: massless (walls, boxes, boards) or articulated (the
        other youBot). The workpiece is neither: a chassis pushes it along."""
        c = self.client
        return p.getDynamicsInfo(body, -1, physicsClientId=c)[0] == 0.0 \
            or p.getNumJoints(body, physicsClientId=c) > 0

    def _stall_at_contacts(self, pos, vx: float, vy: float, wz: float
                           ) -> tuple[float, float, float]:
        """The base's world twist less what drives the chassis into a fixed body it touches
        (the latest step's contacts with a horizontal normal): the velocity's part along the
        contact normal goes, and the turn too where the turn alone presses the touching point
        in. A real base against a box stalls, its wheels slipping; a velocity set into the
        contact instead has the solver throw the arm about (a chassis grazing a box's corner
        at 0.2 m/s flung the arm's joints by up to 3 rad)."""
        c, b = self.client, self.body_id
        for cp in p.getContactPoints(bodyA=b, physicsClientId=c):
            nx, ny, nz = (-float(v) for v in cp[7])  # from the chassis into the body
            if abs(nz) > 0.5 or cp[2] == b or cp[3] not in self._chassis_links:
                continue  # the floor (or a top face), itself, its arm
            if not self._is_fixed(cp[2]):  # asked last: the floor's contacts are every step's
                continue
            rx, ry = cp[5][0] - pos[0], cp[5][1] - pos[1]
            into = nx * vx + ny * vy
            if into > 0.0:
                vx, vy = vx - into * nx, vy - into * ny
            if nx * (vx - wz * ry) + ny * (vy + wz * rx) > 0.0:
                wz = 0.0
        return vx, vy, wz

    def _ratchet_fingers(self) -> None:
        # The youBot's finger drives are self-locking (not back-drivable): a finger that closes
        # with the force limit cannot be pushed open again by the object. Without this the two
        # force-saturated fingers form a neutral pair and the grasped object creeps sideways.
        # Modelled as each finger's open limit following it down while it is commanded closed.
        c, b = self.client, self.body_id
        for k, j in enumerate(self._fingers):
            pos = p.getJointState(b, j, physicsClientId=c)[0]
            if self._finger_target[k] < pos:
                lock = max(self._finger_target[k], pos + _FINGER_BACKLASH_M)
                if lock < self._finger_lock[k] - 1e-6:
                    self._set_finger_lock(k, lock)

    def _set_finger_lock(self, k: int, upper_m: float) -> None:
        self._finger_lock[k] = upper_m
        p.changeDynamics(
            self.body_id,
            self._fingers[k],
            jointLowerLimit=0.0,
            jointUpperLimit=upper_m,
            physicsClientId=self.client,
        )

    def _command_joints(self, arm_vel: np.ndarray, finger_vel: np.ndarray) -> None:
        c, b = self.client, self.body_id
        p.setJointMotorControlArray(
            b,
            self._arm,
            p.POSITION_CONTROL,
            targetPositions=self._arm_setpoint.tolist(),
            targetVelocities=arm_vel.tolist(),
            forces=EFFORT_MAX_NM.tolist(),
            positionGains=[_ARM_POSITION_GAIN] * 5,
            velocityGains=[_ARM_VELOCITY_GAIN] * 5,
            physicsClientId=c,
        )
        p.setJointMotorControlArray(
            b,
            self._fingers,
            p.POSITION_CONTROL,
            targetPositions=self._finger_setpoint.tolist(),
            targetVelocities=finger_vel.tolist(),
            forces=[self._grip_force_n] * 2,
            positionGains=[_FINGER_POSITION_GAIN] * 2,
            velocityGains=[1.0] * 2,
            physicsClientId=c,
        )

    # --- state ----------------------------------------------------------------------------------
    def joint_state(self) -> JointState:
        """Arm q/dq, finger positions, stalls, contact forces (truth) and touched bodies."""
        c, b = self.client, self.body_id
        arm = p.getJointStates(b, self._arm, physicsClientId=c)
        fingers = p.getJointStates(b, self._fingers, physicsClientId=c)
        forces, touched = [], []
        for j in self._fingers:
            total, bodies = 0.0, set()
            for cp in p.getContactPoints(bodyA=b, linkIndexA=j, physicsClientId=c):
                if cp[2] != b:
                    total += cp[9]
                    bodies.add(cp[2])
            forces.append(total)
            touched.append(frozenset(bodies))
        pos_l, pos_r = fingers[0][0], fingers[1][0]
        stalled = [finger_stalled(float(self._finger_setpoint[k]), f[0], f[1])
                   for k, f in enumerate(fingers)]
        return JointState(
            q_rad=np.array([s[0] for s in arm]),
            dq_radps=np.array([s[1] for s in arm]),
            finger_pos_m=(pos_l, pos_r),
            opening_m=CLOSED_GAP_M + pos_l + pos_r,
            finger_stalled=(stalled[0], stalled[1]),
            finger_force_n=(forces[0], forces[1]),
            finger_contacts=(touched[0], touched[1]),
        )

    def base_pose(self) -> tuple[float, float, float]:
        """Ground truth (x_m, y_m, yaw_rad) of base_link in the world."""
        pos, orn = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
        return pos[0], pos[1], p.getEulerFromQuaternion(orn)[2]

    def base_height_tilt(self) -> tuple[float, float, float]:
        """Ground truth (z_m, roll_rad, pitch_rad) of base_link: should stay (0, 0, 0)."""
        pos, orn = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
        roll, pitch, _ = p.getEulerFromQuaternion(orn)
        return pos[2], roll, pitch

    def odometry(self) -> Odometry:
        """Wheel odometry: pose in the odom frame (the reset pose) and body twist."""
        return Odometry(*self._odom, *self._odom_twist, self._odom_wheels)

    def applied_wheel_speeds(self) -> np.ndarray:
        """Wheel speeds used in the last step (zeros after the deadman) [rad/s]."""
        return self._applied_wheels.copy()

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose of a URDF link frame: (position (3,) [m], rotation matrix (3, 3))."""
        c, b = self.client, self.body_id
        index = self._links[link]
        if index == -1:
            pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=c)
        else:
            state = p.getLinkState(b, index, computeForwardKinematics=True, physicsClientId=c)
            pos, orn = state[4], state[5]
        return np.array(pos), np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)

    @property
    def link_names(self) -> tuple[str, ...]:
        """Every URDF link of this robot (base_link first)."""
        return tuple(self._links)

    def link_index(self, link: str) -> int:
        """pybullet link index of a URDF link (-1 for base_link)."""
        return self._links[link]

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of ``camera_optical`` (z forward, x right, y down)."""
        return self.link_pose("camera_optical")

    def laser_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of ``laser_link``; ValueError for a robot without a laser."""
        if "laser_link" not in self._links:
            raise ValueError(f"{self.name} has no laser")
        return self.link_pose("laser_link")

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the tcp (DH frame 5)."""
        return self.link_pose("tcp")
