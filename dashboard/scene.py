"""The dashboard's 3D scene in viser: the room, both youBots, the cylinder, paths and frustums.

The robots are the same URDF as the sim's (:func:`protocol.robot.urdf.urdf_xml`), loaded with
``yourdfpy`` and shown with :class:`viser.extras.ViserUrdf`; each is posed from ground truth
(its base pose, arm angles and finger travel). The room (its size, walls, the place board, the
boxes on the floor) is drawn from the world description the sim publishes in coop/sim/status
(:class:`protocol.messages.WorldInfo`), anew whenever it changes: every episode draws its own.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import cv2
import numpy as np
import viser
import viser.transforms as tf
import yourdfpy
from viser.extras import ViserUrdf

from protocol import messages as m
from protocol.robot import sensors, urdf

ROBOT_COLORS = {"youbot1": (230, 120, 20), "youbot2": (30, 140, 220)}
"""Each robot's colour for its path, frustum and label (RGB 0-255)."""
CAMERA_LINK = "camera_optical"
FRUSTUM_SCALE_M = 0.15

# Image frames (viser: x right, y down, seen along +z) of the two QR codes, in their parents:
R_BOARD_FACING_PLUS_X = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""A code facing +x of its board's frame (seen along -x, right = +y): youBot_2's boards, the
place board (its frame turned to face into the room)."""


def _wxyz(R: np.ndarray) -> np.ndarray:
    return tf.SO3.from_matrix(R).wxyz


def _qr_image(text: str, size_px: int = 256) -> np.ndarray:
    """The QR code of ``text`` as an RGB texture (what the boards show; the dashboard encodes
    the texts itself, it needs no sim to draw them)."""
    code = cv2.QRCodeEncoder.create().encode(text)
    gray = cv2.resize(code, (size_px, size_px), interpolation=cv2.INTER_NEAREST)
    return np.repeat(gray[:, :, None], 3, axis=2)


class RobotModel:
    """One youBot in the scene: its URDF under ``/<robot>``, a label, a path and a frustum."""

    def __init__(self, server: viser.ViserServer, robot: str, directory: Path) -> None:
        self.robot = robot
        self._drawn: m.RobotTruth | None = None
        self._path_mark: tuple | None = None
        path = directory / f"{robot}.urdf"
        path.write_text(urdf.urdf_xml(robot))
        self.urdf = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=True)
        self.root = server.scene.add_frame(f"/{robot}", show_axes=False)
        self.model = ViserUrdf(server, self.urdf, root_node_name=f"/{robot}")
        self.joint_names = self.model.get_actuated_joint_names()
        color = ROBOT_COLORS[robot]
        server.scene.add_label(f"/{robot}/label", robot, position=(0.0, 0.0, 0.75))
        self.path = server.scene.add_line_segments(
            f"/paths/{robot}", np.zeros((1, 2, 3)), color, thickness=0.012, visible=False)
        cam = sensors.XTION
        self.frustum = server.scene.add_camera_frustum(
            f"/frustums/{robot}", fov=cam.vfov_rad, aspect=cam.width_px / cam.height_px,
            scale=FRUSTUM_SCALE_M, color=color, thickness=0.004)
        if robot == "youbot2":  # the codes on its pedestal's four sides, as the sim textures them
            for side, code in sensors.PARTNER_CODE_TEXTS.items():
                T = self.urdf.get_transform(sensors.qr_board_link(side), "base_link")
                server.scene.add_image(
                    f"/{robot}/qr_{side}", _qr_image(code), sensors.QR_BOARD_SIDE_M,
                    sensors.QR_BOARD_SIDE_M, wxyz=_wxyz(T[:3, :3] @ R_BOARD_FACING_PLUS_X),
                    position=T[:3, 3] + T[:3, 0] * 0.002)

    def configuration(self, t: m.RobotTruth) -> np.ndarray:
        """The URDF's actuated joints' values (in its order) from the truth: arm angles
        (the URDF's joints are the DH angles), finger travel; wheels at 0 (decoration)."""
        values = {f"arm_joint_{i + 1}": q for i, q in enumerate(t.arm_q_rad)}
        values["gripper_finger_joint_l"], values["gripper_finger_joint_r"] = t.finger_position_m
        return np.array([values.get(n, 0.0) for n in self.joint_names])

    def update(self, t: m.RobotTruth, path_m: list[tuple[float, float]]) -> None:
        if t != self._drawn:  # a robot standing still costs nothing
            self._drawn = t
            self._pose(t)
        mark = (len(path_m), path_m[-1] if path_m else None)
        if mark != self._path_mark:
            self._path_mark = mark
            self._path(path_m)

    def _pose(self, t: m.RobotTruth) -> None:
        b = t.base
        self.root.position = (b.x_m, b.y_m, 0.0)
        self.root.wxyz = tf.SO3.from_z_radians(b.yaw_rad).wxyz
        self.model.update_cfg(self.configuration(t))
        T_world_base = np.eye(4)
        c, s = math.cos(b.yaw_rad), math.sin(b.yaw_rad)
        T_world_base[:2, :2] = [[c, -s], [s, c]]
        T_world_base[:2, 3] = (b.x_m, b.y_m)
        T = T_world_base @ self.urdf.get_transform(CAMERA_LINK, "base_link")
        self.frustum.position = T[:3, 3]
        self.frustum.wxyz = _wxyz(T[:3, :3])

    def _path(self, path_m: list[tuple[float, float]]) -> None:
        if len(path_m) >= 2:
            xy = np.asarray(path_m, float)
            pts = np.concatenate([xy, np.full((len(xy), 1), 0.005)], axis=1)
            self.path.points = np.stack([pts[:-1], pts[1:]], axis=1)
            self.path.visible = True
        else:
            self.path.visible = False


class SceneView:
    """The whole 3D scene; :meth:`update` poses it from a ``TruthWorld``."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self._tmp = tempfile.TemporaryDirectory(prefix="handover-dashboard-")
        sc = server.scene
        sc.set_up_direction("+z")
        # No environment map: its set-up blocks a software-rendered page (no GPU) for ~7 s.
        sc.configure_environment_map(hdri=None)
        sc.configure_default_lights(cast_shadow=False)
        self._room: list = []
        self.world: m.WorldInfo | None = None
        self.spot = self.cylinder = None  # drawn with the first world description
        directory = Path(self._tmp.name)
        self.robots = {r: RobotModel(server, r, directory) for r in ("youbot1", "youbot2")}

    def set_world(self, info: m.WorldInfo) -> None:
        """Draw the room of ``info`` (replacing the one drawn before)."""
        if info == self.world:
            return
        for handle in self._room:
            handle.remove()
        self.world = info
        sc, add = self.server.scene, self._room.append
        self.spot = sc.add_cylinder("/place_spot", radius=info.place_mark_radius_m,
                                    height=0.004, color=(242, 140, 25),
                                    position=(*info.place_spot_m, 0.002))
        self.cylinder = sc.add_cylinder(
            "/workpiece", radius=info.cylinder_radius_m, height=info.cylinder_height_m,
            color=(13, 38, 217),
            position=(*info.cylinder_start_m, info.cylinder_height_m / 2))
        add(self.spot)
        add(self.cylinder)
        hx, hy = info.room_size_m[0] / 2, info.room_size_m[1] / 2
        add(sc.add_grid("/room/floor", width=2 * hx, height=2 * hy, plane="xy", cell_size=0.5,
                        section_size=1.0))
        t, wh = info.wall_thickness_m, info.wall_height_m
        for name, dims, pos in (
                ("px", (t, 2 * hy + 2 * t, wh), (hx + t / 2, 0.0, wh / 2)),
                ("mx", (t, 2 * hy + 2 * t, wh), (-hx - t / 2, 0.0, wh / 2)),
                ("py", (2 * hx + 2 * t, t, wh), (0.0, hy + t / 2, wh / 2)),
                ("my", (2 * hx + 2 * t, t, wh), (0.0, -hy - t / 2, wh / 2))):
            add(sc.add_box(f"/room/wall_{name}", color=(210, 210, 210), dimensions=dims,
                           position=pos, opacity=0.5))
        for i, o in enumerate(info.obstacles):
            add(sc.add_box(f"/room/box{i}", color=(158, 117, 77),
                           dimensions=(o.size_x_m, o.size_y_m, o.height_m),
                           position=(o.x_m, o.y_m, o.height_m / 2),
                           wxyz=_wxyz(tf.SO3.from_z_radians(o.yaw_rad).as_matrix())))
        side, thick = info.place_board_side_m, info.place_board_thickness_m
        R_yaw = tf.SO3.from_z_radians(info.place_board_yaw_rad).as_matrix()
        face = np.asarray(info.place_board_centre_m, float)
        normal = R_yaw[:, 0]  # out of the code's face, into the room
        add(sc.add_box("/room/place_board", color=(240, 240, 240),
                       dimensions=(thick, side, side), position=face - normal * thick / 2,
                       wxyz=_wxyz(R_yaw)))
        add(sc.add_image("/room/place_code", _qr_image("place"), side, side,
                         wxyz=_wxyz(R_yaw @ R_BOARD_FACING_PLUS_X),
                         position=face + normal * 0.002))

    def update(self, truth: m.TruthWorld, paths: dict[str, list[tuple[float, float]]]) -> None:
        for r, model in self.robots.items():
            if r in truth.robots:
                model.update(truth.robots[r], paths.get(r, []))
        if self.cylinder is None or self.spot is None:
            return  # no world description yet: nothing to pose them in
        x, y, z, w = truth.workpiece.orientation_xyzw
        self.cylinder.position = truth.workpiece.position_m
        self.cylinder.wxyz = (w, x, y, z)
        self.spot.position = (*truth.place_spot_m, 0.002)

    def close(self) -> None:
        self._tmp.cleanup()


__all__ = ["SceneView", "RobotModel", "ROBOT_COLORS"]
