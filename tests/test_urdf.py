"""The generated URDF: valid XML, loads in pybullet, joints as described, frames where the
description (DH FK, sensor mounts) says they are."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from protocol.robot import (
    ARM_JOINT_NAMES,
    FINGER_JOINT_NAMES,
    Q_MAX_RAD,
    Q_MIN_RAD,
    QD_MAX_RADPS,
    ROBOT_NAMES,
    T_BASE_ARM0,
    WHEEL_JOINT_NAMES,
    fk,
    gripper,
    sensors,
    urdf_xml,
    write_urdf,
)


def _joints(root: ET.Element) -> dict[str, ET.Element]:
    return {j.get("name"): j for j in root.iter("joint")}


@pytest.mark.parametrize("robot", ROBOT_NAMES)
def test_urdf_is_xml_with_the_described_joints(robot):
    text = urdf_xml(robot)
    root = ET.fromstring(text)
    assert root.tag == "robot" and root.get("name") == robot
    assert "package://" not in text and "<mesh" not in text
    joints = _joints(root)
    for i, name in enumerate(ARM_JOINT_NAMES):
        j = joints[name]
        assert j.get("type") == "revolute"
        lim = j.find("limit")
        assert math.isclose(float(lim.get("lower")), Q_MIN_RAD[i], abs_tol=1e-9)
        assert math.isclose(float(lim.get("upper")), Q_MAX_RAD[i], abs_tol=1e-9)
        assert math.isclose(float(lim.get("velocity")), QD_MAX_RADPS[i], abs_tol=1e-9)
        assert j.find("axis").get("xyz") == "0 0 1"
    for name in FINGER_JOINT_NAMES:
        j = joints[name]
        assert j.get("type") == "prismatic" and j.find("parent").get("link") == "tcp"
        lim = j.find("limit")
        assert float(lim.get("lower")) == 0.0
        assert math.isclose(float(lim.get("upper")), gripper.FINGER_TRAVEL_M)
        assert math.isclose(float(lim.get("effort")), gripper.GRIP_FORCE_MAX_N)
    for name in WHEEL_JOINT_NAMES:
        j = joints[name]
        assert j.get("type") == "continuous" and j.find("axis").get("xyz") == "0 1 0"
    links = {link.get("name"): link for link in root.iter("link")}
    for name in WHEEL_JOINT_NAMES:  # wheels are visual only
        assert links[name.replace("joint", "link")].find("collision") is None
    # base_link: one collision box from the floor up, inertial origin at the link origin.
    base_link = links["base_link"]
    (collision,) = base_link.findall("collision")
    size = [float(v) for v in collision.find("geometry/box").get("size").split()]
    z = float(collision.find("origin").get("xyz").split()[2])
    assert math.isclose(z - size[2] / 2, 0.0, abs_tol=1e-12)
    assert base_link.find("inertial/origin").get("xyz") == "0 0 0"
    expected = {"camera_optical", "tcp"} | (
        {"laser_link"} if robot == "youbot1" else {"pedestal", "qr_board"}
    )
    assert expected <= set(links)
    assert ("laser_link" in links) == (robot == "youbot1")


def _load(robot: str, tmp_path, client: int) -> tuple[int, dict[str, int], dict[str, int]]:
    body = p.loadURDF(str(write_urdf(robot, tmp_path)), physicsClientId=client)
    links, joints = {}, {}
    for i in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, i, physicsClientId=client)
        joints[info[1].decode()] = i
        links[info[12].decode()] = i
    return body, links, joints


def _link_T(body: int, index: int, client: int) -> np.ndarray:
    state = p.getLinkState(body, index, computeForwardKinematics=True, physicsClientId=client)
    T = np.eye(4)
    T[:3, :3] = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    T[:3, 3] = state[4]
    return T


def _base_T(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    T[:3, 3] = (x, y, 0.0)
    return T


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


@pytest.mark.parametrize("robot", ROBOT_NAMES)
def test_pybullet_frames_match_fk_and_mounts(robot, tmp_path, client):
    body, links, joints = _load(robot, tmp_path, client)
    for i, name in enumerate(ARM_JOINT_NAMES):
        info = p.getJointInfo(body, joints[name], physicsClientId=client)
        assert info[2] == p.JOINT_REVOLUTE
        assert math.isclose(info[8], Q_MIN_RAD[i], abs_tol=1e-9)
        assert math.isclose(info[9], Q_MAX_RAD[i], abs_tol=1e-9)
    T_world_base = _base_T(0.7, -0.4, 2.1)
    pos = T_world_base[:3, 3]
    quat = p.getQuaternionFromEuler((0, 0, 2.1))
    p.resetBasePositionAndOrientation(body, pos, quat, physicsClientId=client)
    rng = np.random.default_rng(3)
    m = sensors.mounts(robot)
    worst = 0.0
    for _ in range(100):
        q = rng.uniform(Q_MIN_RAD, Q_MAX_RAD)
        s_l, s_r = rng.uniform(0.0, gripper.FINGER_TRAVEL_M, 2)
        for i, name in enumerate(ARM_JOINT_NAMES):
            p.resetJointState(body, joints[name], q[i], physicsClientId=client)
        p.resetJointState(body, joints[FINGER_JOINT_NAMES[0]], s_l, physicsClientId=client)
        p.resetJointState(body, joints[FINGER_JOINT_NAMES[1]], s_r, physicsClientId=client)
        T_tcp = T_world_base @ T_BASE_ARM0 @ fk(q)
        got = _link_T(body, links["tcp"], client)
        worst = max(worst, float(np.abs(got - T_tcp).max()))
        # Finger link origins sit on the pad's inner face, on the y5 axis through the tcp.
        for side, s, sign in (("l", s_l, 1.0), ("r", s_r, -1.0)):
            finger = _link_T(body, links[f"gripper_finger_link_{side}"], client)
            expected = T_tcp[:3, 3] + sign * (gripper.CLOSED_GAP_M / 2 + s) * T_tcp[:3, 1]
            np.testing.assert_allclose(finger[:3, 3], expected, atol=1e-6)
        if robot == "youbot1":
            expected_cam = T_tcp @ sensors.T_TCP_CAMERA1
            np.testing.assert_allclose(
                _link_T(body, links["camera_optical"], client), expected_cam, atol=1e-6
            )
    assert worst < 1e-6
    if robot == "youbot1":
        np.testing.assert_allclose(
            _link_T(body, links["laser_link"], client),
            T_world_base @ sensors.T_BASE_LASER,
            atol=1e-6,
        )
        # The optical axis is the approach axis, image x the finger axis.
        cam = _link_T(body, links["camera_optical"], client)
        np.testing.assert_allclose(cam[:3, 2], T_tcp[:3, 2], atol=1e-6)
        np.testing.assert_allclose(cam[:3, 0], T_tcp[:3, 1], atol=1e-6)
        assert m.T_base_laser is not None and m.laser is not None
    else:
        cam = _link_T(body, links["camera_optical"], client)
        np.testing.assert_allclose(cam, T_world_base @ sensors.T_BASE_CAMERA2, atol=1e-6)
        # 0.55 m up, looking along the base's +x.
        assert math.isclose(cam[2, 3], 0.55, abs_tol=1e-6)
        np.testing.assert_allclose(cam[:3, 2], T_world_base[:3, 0], atol=1e-6)
        board = _link_T(body, links["qr_board"], client)
        np.testing.assert_allclose(board, T_world_base @ sensors.T_BASE_QR_BOARD, atol=1e-6)
        # The board's face is above the camera body and faces +x of the base.
        assert board[2, 3] - sensors.QR_BOARD_SIDE_M / 2 > cam[2, 3] + 0.02
        # A ray along -x of the base hits the board's front face exactly at the link origin.
        start = board[:3, 3] + 1.0 * T_world_base[:3, 0]
        hit = p.rayTest(start, board[:3, 3] - 0.1 * T_world_base[:3, 0], physicsClientId=client)[0]
        assert hit[0] == body and hit[1] == links["qr_board"]
        np.testing.assert_allclose(hit[3], board[:3, 3], atol=1e-3)


def test_yourdfpy_loads_the_urdf(tmp_path):
    import yourdfpy  # the dashboard's URDF loader (viser.extras.ViserUrdf)

    for robot in ROBOT_NAMES:
        model = yourdfpy.URDF.load(str(write_urdf(robot, tmp_path)))
        assert set(ARM_JOINT_NAMES) <= set(model.actuated_joint_names)
        model.update_cfg({name: 0.0 for name in model.actuated_joint_names})
        T = model.get_transform("tcp", "arm_link_0")
        np.testing.assert_allclose(T, fk(np.zeros(5)), atol=1e-9)
