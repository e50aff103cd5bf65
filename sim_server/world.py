"""The static world of the handover task and its random episode layout.

World frame: z up, floor top at z=0, a rectangular room centred at the origin whose sides are
drawn per episode (3.5-6 m each; the inner wall faces on x = +-size_x/2, y = +-size_y/2). The
"place" QR board stands against one of the walls (drawn), facing into the room; the spot where
the cylinder must be set down is marked on the floor in front of it. Up to two static boxes
stand on the floor. Everything is built in a given pybullet client from a :class:`Layout`;
nothing here knows the robots' URDF. What a layout draws goes into coop/sim/status and the
eval's results, never into a message the robots' services read.
"""

from __future__ import annotations

import itertools
import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from protocol.task import PLACE_SPOT_FROM_BOARD_M, WORKPIECE_LENGTH_M, WORKPIECE_RADIUS_M
from sim_server import qr

log = logging.getLogger(__name__)

# --- room -------------------------------------------------------------------------------------
ROOM_HALF_SIZE_M = 2.0
"""Half the side of the default room (a 4 x 4 m room, without a layout)."""
ROOM_SIDE_RANGE_M = (3.5, 6.0)
"""Each side of an episode's room is drawn uniformly from this range, m."""
WALL_HEIGHT_M = 0.5
"""Wall height: above the Hokuyo (base height) and the robots' camera views of the floor."""
WALL_THICKNESS_M = 0.05
"""Wall thickness; walls grow outwards so the inner faces lie exactly on +-2 m."""
FLOOR_MARGIN_M = 1.0
"""The floor slab reaches this far beyond the walls, so no edge is ever in view."""
FLOOR_THICKNESS_M = 0.1
"""Floor slab thickness; its top is z = 0."""
FLOOR_LATERAL_FRICTION = 1.0
"""Floor friction coefficient (rubber on lab floor, order of 1)."""
FLOOR_RGBA = (0.55, 0.50, 0.45, 1.0)
"""Warm mid grey (hue ~ 30 deg, low saturation): far from the workpiece blue in HSV."""
WALL_RGBA = (0.85, 0.85, 0.85, 1.0)
"""Light neutral grey, brighter than the floor so the wall-floor edge is visible."""

# --- workpiece (contract) -----------------------------------------------------------------------
CYLINDER_RADIUS_M = WORKPIECE_RADIUS_M
"""Workpiece diameter 0.03 m (the task contract, :mod:`protocol.task`)."""
CYLINDER_HEIGHT_M = WORKPIECE_LENGTH_M
"""Workpiece height 0.09 m (the task contract)."""
CYLINDER_MASS_KG = 0.05
"""Workpiece mass."""
CYLINDER_LATERAL_FRICTION = 1.0
"""Friction that lets the gripper hold it by contact alone."""
CYLINDER_SPINNING_FRICTION = 1e-4
"""Small torsional friction (m) so a spun cylinder does not spin forever."""
CYLINDER_ROLLING_FRICTION = 1e-5
"""Small rolling friction (m) so a knocked-over cylinder comes to rest."""
CYLINDER_RGBA = (0.05, 0.15, 0.85, 1.0)
"""The blue the perception segments (contract)."""

# --- place location -----------------------------------------------------------------------------
PLACE_WALLS = ("+x", "-x", "+y", "-y")
"""The walls the place board may stand against (drawn per episode)."""
PLACE_CORNER_CLEARANCE_M = 1.0
"""The board's centre keeps at least this far from the room's corners along its wall."""
PLACE_BOARD_SIDE_M = 0.80
"""Edge of the square board, quiet zone included. OpenCV's detectors decode a 29-module code
reliably from about 3 px per module, i.e. board side >= 0.30 m per metre of distance at
320 x 240 (fy = 290 px), 0.15 m per metre at 640 x 480: 0.45 m decodes at 1.5 m at 320 x 240
(0.40 m fails in ~10 % of the poses there, 0.30 m in 25-70 %). The place board is 0.80 m: it
decodes from about 2.7 m, so youBot_2 finds it from most of the room while it spins."""
PLACE_BOARD_CENTRE_Z_M = 0.55
"""Board centre height: youBot_2's pedestal camera height (0.55 m in protocol.robot.sensors),
so it sees the board level when it turns to search for it."""
PLACE_BOARD_THICKNESS_M = 0.02
"""Board thickness; its back touches the wall."""
PLACE_STAND_SIDE_M = 0.05
"""Square post from the floor to the board's lower edge, against the wall."""
PLACE_STAND_RGBA = (0.3, 0.3, 0.3, 1.0)
"""Dark grey post."""
PLACE_SPOT_FROM_WALL_M = PLACE_BOARD_THICKNESS_M + PLACE_SPOT_FROM_BOARD_M
"""Set-down spot distance in front of the board's wall: the robot stops with its camera beyond
the 0.8 m depth minimum from the board and reaches forward with the arm."""
PLACE_MARK_RADIUS_M = 0.05
"""Radius of the floor mark of the set-down spot (visual only)."""
PLACE_MARK_THICKNESS_M = 0.002
"""Mark thickness; it also floats this much above the floor, which keeps it clear of EGL's
16-bit depth steps (no z-fighting with the floor)."""
PLACE_MARK_RGBA = (0.95, 0.55, 0.10, 1.0)
"""Orange: visible on the grey floor, far from blue in hue."""

# --- episode layout -----------------------------------------------------------------------------
ROBOT_WALL_CLEARANCE_M = 0.6
"""Minimum distance of a robot's base centre from every wall."""
ROBOT_FOOTPRINT_HALF_DIAGONAL_M = 0.35
"""Half diagonal of the youBot base (580 x 380 mm, KUKA data sheet): 0.347 m."""
ROBOT_ROBOT_MIN_DISTANCE_M = 2 * ROBOT_FOOTPRINT_HALF_DIAGONAL_M + 0.2
"""Minimum distance between the base centres: footprints never overlap at any yaw, 0.2 m gap."""
ROBOT_CYLINDER_MIN_DISTANCE_M = 0.6
"""Minimum distance from a base centre to the cylinder."""
CYLINDER_WALL_CLEARANCE_M = 0.5
"""Minimum distance of the cylinder from every wall."""
PLACE_SPOT_CLEARANCE_M = 0.6
"""Robots and cylinder start at least this far from the set-down spot (the task is not done
at the start and nothing stands on the stand's approach)."""
OBSTACLE_COUNT_MAX = 2
"""0 to this many static boxes stand on the floor (drawn per episode, uniformly)."""
OBSTACLE_SIDE_RANGE_M = (0.4, 0.8)
"""Each box's footprint sides, m: a stack of cartons or a small pallet, a warehouse's size."""
OBSTACLE_HEIGHT_RANGE_M = (0.3, 0.8)
"""Box heights, m: above the laser's plane, some above the cameras."""
OBSTACLE_RGBA = (0.62, 0.46, 0.30, 1.0)
"""Cardboard brown: far from the workpiece blue and the place mark orange in hue."""
PASSAGE_MIN_M = 1.0
"""Free gap kept between a box and every wall and between two boxes (a youBot, 0.58 x 0.38 m,
passes turning): every box is an island with a passage all round it, so no box ever blocks
every way to the cylinder or the place."""
OBSTACLE_ROBOT_CLEARANCE_M = 0.25
"""A robot's footprint circle starts at least this far from every box."""
OBSTACLE_CYLINDER_CLEARANCE_M = 0.6
"""The cylinder stands at least this far from every box (room for a robot's approach)."""
OBSTACLE_SPOT_CLEARANCE_M = 1.0
"""The set-down spot keeps at least this far from every box."""
LIGHT_INTENSITY_RANGE = (0.75, 1.25)
"""The room light's intensity relative to the nominal light, drawn per episode (it scales the
rendered colours; the camera's own exposure draw comes on top)."""
_MAX_LAYOUT_TRIES = 10_000


@dataclass(frozen=True)
class Pose2D:
    """A planar pose in the world frame: x, y (m), yaw (rad, about z, CCW from +x)."""

    x_m: float
    y_m: float
    yaw_rad: float

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m])


@dataclass(frozen=True)
class Obstacle:
    """A static box on the floor: centre (m), footprint sides along its own x and y (m),
    height (m) and yaw (rad)."""

    x_m: float
    y_m: float
    size_x_m: float
    size_y_m: float
    height_m: float
    yaw_rad: float

    @property
    def radius_m(self) -> float:
        """Radius of the footprint's circumscribed circle."""
        return math.hypot(self.size_x_m, self.size_y_m) / 2


@dataclass(frozen=True)
class Layout:
    """Everything one episode's seed draws: the room, the place board, the boxes, the light,
    and the initial poses of both robots' base_link and the cylinder's floor position."""

    seed: int
    youbot1: Pose2D
    youbot2: Pose2D
    cylinder_xy_m: tuple[float, float]
    room_size_m: tuple[float, float] = (2 * ROOM_HALF_SIZE_M, 2 * ROOM_HALF_SIZE_M)
    """Inner sides of the room along x and y, m."""
    place_wall: str = "+x"
    """The wall the place board stands against (one of ``PLACE_WALLS``)."""
    place_offset_m: float = 0.0
    """The board's centre along its wall (m, on the wall's axis: y for an x wall, x else)."""
    obstacles: tuple[Obstacle, ...] = ()
    light_intensity: float = 1.0

    def to_dict(self) -> dict:
        """The layout as plain JSON data (for coop/sim/status and the eval's results)."""
        from dataclasses import asdict

        return asdict(self)


@dataclass(frozen=True)
class World:
    """Body ids and key positions of the built world (world frame, metres)."""

    floor_id: int
    wall_ids: tuple[int, int, int, int]
    cylinder_id: int
    place_stand_id: int
    place_board_id: int
    """The "place" board (textured box mesh with a box collision)."""
    place_mark_id: int
    place_spot_xy_m: tuple[float, float]
    """Where the cylinder must be set down."""
    place_board_centre_w: tuple[float, float, float]
    """Centre of the code's face; the board faces into the room."""
    place_board_side_m: float
    obstacle_ids: tuple[int, ...] = ()


def _default_layout() -> Layout:
    return Layout(seed=0, youbot1=Pose2D(-1.0, 0.0, 0.0), youbot2=Pose2D(1.0, 0.0, math.pi),
                  cylinder_xy_m=(0.0, 0.0))


def place_frame(layout: Layout | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """(the foot of the board's wall face under its centre (x, y), the unit normal into the
    room, the yaw the board faces) of ``layout``'s place board."""
    lay = layout or _default_layout()
    hx, hy = lay.room_size_m[0] / 2, lay.room_size_m[1] / 2
    d = lay.place_offset_m
    wall, normal, yaw = {
        "+x": ((hx, d), (-1.0, 0.0), math.pi), "-x": ((-hx, d), (1.0, 0.0), 0.0),
        "+y": ((d, hy), (0.0, -1.0), -math.pi / 2), "-y": ((d, -hy), (0.0, 1.0), math.pi / 2),
    }[lay.place_wall]
    return np.array(wall, float), np.array(normal, float), yaw


def place_spot_xy(layout: Layout | None = None) -> tuple[float, float]:
    """The set-down spot on the floor (m, world frame): ``PLACE_SPOT_FROM_WALL_M`` in front of
    the board's wall."""
    foot, normal, _ = place_frame(layout)
    x, y = foot + normal * PLACE_SPOT_FROM_WALL_M
    return (float(x), float(y))


def build_world(
    client: int,
    *,
    layout: Layout | None = None,
    place_board_side_m: float = PLACE_BOARD_SIDE_M,
    asset_dir: Path | None = None,
) -> World:
    """Create floor, walls, the place board with stand and floor mark, the boxes and the
    cylinder, as ``layout`` draws them (a 4 x 4 m room, the board on the +x wall, no boxes and
    the cylinder at the centre without one).

    Create the `Renderer` of `client` before calling this (EGL draws only later bodies).
    """
    lay = layout or _default_layout()
    hx, hy = lay.room_size_m[0] / 2, lay.room_size_m[1] / 2
    floor_half = max(hx, hy) + FLOOR_MARGIN_M
    floor_id = _box(
        client,
        "floor",
        half_extents=(floor_half, floor_half, FLOOR_THICKNESS_M / 2),
        position=(0.0, 0.0, -FLOOR_THICKNESS_M / 2),
        rgba=FLOOR_RGBA,
        asset_dir=asset_dir,
    )
    p.changeDynamics(floor_id, -1, lateralFriction=FLOOR_LATERAL_FRICTION, physicsClientId=client)

    t, zh = WALL_THICKNESS_M, WALL_HEIGHT_M / 2
    # Walls grow outwards from the inner faces and overlap at the corners, closing the room.
    wall_ids = tuple(
        _box(client, name, half_extents=he, position=pos, rgba=WALL_RGBA, asset_dir=asset_dir)
        for name, he, pos in (
            ("wall_px", (t / 2, hy + t, zh), (hx + t / 2, 0.0, zh)),
            ("wall_mx", (t / 2, hy + t, zh), (-hx - t / 2, 0.0, zh)),
            ("wall_py", (hx + t, t / 2, zh), (0.0, hy + t / 2, zh)),
            ("wall_my", (hx + t, t / 2, zh), (0.0, -hy - t / 2, zh)),
        )
    )
    obstacle_ids = tuple(
        _box(client, f"obstacle{i}", half_extents=(o.size_x_m / 2, o.size_y_m / 2,
                                                   o.height_m / 2),
             position=(o.x_m, o.y_m, o.height_m / 2), rgba=OBSTACLE_RGBA, asset_dir=asset_dir,
             yaw_rad=o.yaw_rad)
        for i, o in enumerate(lay.obstacles)
    )

    stand_id, board_id, board_centre = _build_place_board(client, lay, place_board_side_m,
                                                          asset_dir)
    spot = place_spot_xy(lay)
    mark_vis = p.createVisualShape(
        p.GEOM_CYLINDER,
        radius=PLACE_MARK_RADIUS_M,
        length=PLACE_MARK_THICKNESS_M,
        rgbaColor=PLACE_MARK_RGBA,
        physicsClientId=client,
    )
    # Visual only (no collision shape): it can neither trip a wheel nor block a laser beam.
    mark_id = p.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=-1,
        baseVisualShapeIndex=mark_vis,
        basePosition=(spot[0], spot[1], 1.5 * PLACE_MARK_THICKNESS_M),
        physicsClientId=client,
    )

    cylinder_id = _create_cylinder(client)
    place_cylinder(client, cylinder_id, lay.cylinder_xy_m)
    return World(
        floor_id=floor_id,
        wall_ids=wall_ids,  # type: ignore[arg-type]
        cylinder_id=cylinder_id,
        place_stand_id=stand_id,
        place_board_id=board_id,
        place_mark_id=mark_id,
        place_spot_xy_m=spot,
        place_board_centre_w=board_centre,
        place_board_side_m=place_board_side_m,
        obstacle_ids=obstacle_ids,
    )


def place_cylinder(client: int, cylinder_id: int, xy_m: tuple[float, float]) -> None:
    """Stand the cylinder upright at rest at `xy_m` on the floor (episode reset only)."""
    p.resetBasePositionAndOrientation(
        cylinder_id, (xy_m[0], xy_m[1], CYLINDER_HEIGHT_M / 2), (0, 0, 0, 1), physicsClientId=client
    )
    p.resetBaseVelocity(cylinder_id, (0, 0, 0), (0, 0, 0), physicsClientId=client)


def apply_qr_texture(
    client: int,
    body_id: int,
    link_index: int,
    text: str,
    *,
    texture_px: int = qr.DEFAULT_TEXTURE_PX,
    asset_dir: Path | None = None,
) -> int:
    """Show the QR code of `text` on a link's board mesh; returns the pybullet texture id.

    The link's visual must be a mesh with board UVs (`qr.board_obj_text`, or a URDF passed
    through `urdf_with_qr_board`): pybullet's box primitive cannot carry the code (its texture
    coordinates are degenerate and differ between renderers), so a box visual is refused. EGL
    puts the texture on every visual of the link: the board mesh should be the link's only one.
    The colour is set to white so that no renderer tints the code.
    """
    shapes = p.getVisualShapeData(body_id, physicsClientId=client)
    kinds = [s[2] for s in shapes if s[1] == link_index]
    if p.GEOM_MESH not in kinds:
        names = {p.GEOM_BOX: "box", p.GEOM_SPHERE: "sphere", p.GEOM_CYLINDER: "cylinder"}
        found = ", ".join(names.get(k, str(k)) for k in kinds) or "none"
        raise ValueError(
            f"link {link_index} of body {body_id} has no mesh visual (found: {found}); a QR "
            "code needs a board mesh (sim_server.qr.board_obj_text, world.urdf_with_qr_board)"
        )
    if any(k != p.GEOM_MESH for k in kinds):
        log.warning("link %d of body %d: other visuals get the QR texture too", link_index, body_id)
    png = qr.texture_png(text, texture_px=texture_px, directory=asset_dir)
    tex = p.loadTexture(str(png), physicsClientId=client)
    if tex < 0:
        raise RuntimeError(f"pybullet could not load texture {png}")
    p.changeVisualShape(
        body_id, link_index, textureUniqueId=tex, rgbaColor=(1, 1, 1, 1), physicsClientId=client
    )
    return tex


def create_qr_board(
    client: int,
    text: str,
    side_m: float,
    position_w: tuple[float, float, float],
    orientation_w_xyzw: tuple[float, float, float, float] = (0, 0, 0, 1),
    *,
    thickness_m: float = PLACE_BOARD_THICKNESS_M,
    texture_px: int = qr.DEFAULT_TEXTURE_PX,
    asset_dir: Path | None = None,
) -> int:
    """A static board showing the QR code of `text` on its +x face; returns the body id.

    The body frame (`position_w`, `orientation_w_xyzw`) is the centre of the code's face, x out
    of the face, z up along the code; the board (collision box too) extends `thickness_m` to -x.
    """
    # The mesh without an MTL (the texture is set by `apply_qr_texture` alone; EGL would tint
    # an MTL texture with a palette colour), in a file of its own (see `_unique_mesh_path`).
    dims = "x".join(str(round(v * 1e4)) for v in (thickness_m, side_m))
    obj = qr.write_obj(
        _unique_mesh_path(asset_dir, f"{qr.asset_stem(text)}_board_{dims}e-4m"),
        qr.board_obj_text(side_m, thickness_m),
    )
    vis = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), physicsClientId=client)
    if vis < 0:
        raise RuntimeError(f"pybullet could not load {obj}")
    col = p.createCollisionShape(
        p.GEOM_BOX,
        halfExtents=(thickness_m / 2, side_m / 2, side_m / 2),
        collisionFramePosition=(-thickness_m / 2, 0, 0),
        physicsClientId=client,
    )
    body = p.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=position_w,
        baseOrientation=orientation_w_xyzw,
        physicsClientId=client,
    )
    apply_qr_texture(client, body, -1, text, texture_px=texture_px, asset_dir=asset_dir)
    return body


def urdf_with_qr_board(
    urdf_xml: str, link_name: str, text: str, *, asset_dir: Path | None = None
) -> str:
    """The URDF with `link_name`'s box visual replaced by a board mesh of the same size.

    For the robot's `qr_board` link: the box's +x face becomes the code's face; texture it with
    `apply_qr_texture(..., text)` after `loadURDF`. Collision, origin and material stay. The
    mesh path is absolute, so the URDF can be written anywhere. Each call writes its own mesh
    file: load each returned URDF once (EGL mixes up textures of bodies sharing a mesh file).
    """
    root = ET.fromstring(urdf_xml)
    link = root.find(f"./link[@name='{link_name}']")
    if link is None:
        raise ValueError(f"no link {link_name!r} in the URDF")
    boxes = [v.find("./geometry/box") for v in link.findall("./visual")]
    if len(boxes) != 1 or boxes[0] is None:
        raise ValueError(f"link {link_name!r} must have exactly one visual, a box")
    size = tuple(float(v) for v in boxes[0].get("size", "").split())
    if len(size) != 3 or min(size) <= 0:
        raise ValueError(f"bad box size on link {link_name!r}: {boxes[0].get('size')!r}")
    dims = "x".join(str(round(v * 1e4)) for v in size)
    obj = qr.write_obj(
        _unique_mesh_path(asset_dir, f"{qr.asset_stem(text)}_{link_name}_{dims}e-4m"),
        qr.box_obj_text(size, qr_front=True),
    )
    geometry = link.find("./visual/geometry")
    geometry.remove(boxes[0])
    ET.SubElement(geometry, "mesh", filename=str(obj.resolve()))
    return ET.tostring(root, encoding="unicode")


def _distance_to_box(xy: np.ndarray, o: Obstacle) -> float:
    """Distance (m) from a floor point to a box's footprint (0 inside)."""
    c, s = math.cos(o.yaw_rad), math.sin(o.yaw_rad)
    dx, dy = xy[0] - o.x_m, xy[1] - o.y_m
    lx, ly = abs(c * dx + s * dy) - o.size_x_m / 2, abs(-s * dx + c * dy) - o.size_y_m / 2
    return math.hypot(max(lx, 0.0), max(ly, 0.0)) + min(max(lx, ly), 0.0)


def _draw_obstacles(rng: np.random.Generator, hx: float, hy: float,
                    spot: np.ndarray) -> tuple[Obstacle, ...]:
    """0..OBSTACLE_COUNT_MAX boxes, each with a passage of PASSAGE_MIN_M all round it."""
    count = int(rng.integers(0, OBSTACLE_COUNT_MAX + 1))
    out: list[Obstacle] = []
    for _ in range(count):
        for _ in range(200):
            sx, sy = rng.uniform(*OBSTACLE_SIDE_RANGE_M, size=2)
            o = Obstacle(0.0, 0.0, float(sx), float(sy),
                         float(rng.uniform(*OBSTACLE_HEIGHT_RANGE_M)),
                         float(rng.uniform(-math.pi, math.pi)))
            lim_x, lim_y = hx - PASSAGE_MIN_M - o.radius_m, hy - PASSAGE_MIN_M - o.radius_m
            if lim_x <= 0 or lim_y <= 0:
                continue
            x, y = rng.uniform(-lim_x, lim_x), rng.uniform(-lim_y, lim_y)
            o = Obstacle(float(x), float(y), o.size_x_m, o.size_y_m, o.height_m, o.yaw_rad)
            if _distance_to_box(spot, o) < OBSTACLE_SPOT_CLEARANCE_M:
                continue
            if any(math.dist((o.x_m, o.y_m), (q.x_m, q.y_m)) < o.radius_m + q.radius_m
                   + PASSAGE_MIN_M for q in out):
                continue
            out.append(o)
            break
    return tuple(out)


def sample_layout(seed: int, *, fixed_room: bool = False) -> Layout:
    """Everything an episode's seed draws, deterministic per seed (numpy PCG64).

    The room (each side uniform in ``ROOM_SIDE_RANGE_M``), the place board's wall and its
    position along it (its centre at least ``PLACE_CORNER_CLEARANCE_M`` from the corners), 0 to
    ``OBSTACLE_COUNT_MAX`` boxes (``_draw_obstacles``), the light's intensity, then the robots
    and the cylinder: robot base centres at least ``ROBOT_WALL_CLEARANCE_M`` from the walls and
    their footprint circles ``OBSTACLE_ROBOT_CLEARANCE_M`` from the boxes, any yaw (uniform,
    independently: no robot faces the other by rule), at least ``ROBOT_ROBOT_MIN_DISTANCE_M``
    apart and ``ROBOT_CYLINDER_MIN_DISTANCE_M`` from the cylinder; the cylinder at least
    ``CYLINDER_WALL_CLEARANCE_M`` from the walls and ``OBSTACLE_CYLINDER_CLEARANCE_M`` from the
    boxes; robots and cylinder at least ``PLACE_SPOT_CLEARANCE_M`` from the set-down spot.

    ``fixed_room``: the default room instead (4 x 4 m, the board centred on the +x wall, no
    boxes, the nominal light), the poses still drawn: for tests and demonstrations that need
    a known geometry (``handover sim --fixed-room``); evaluation always draws the room.
    """
    rng = np.random.default_rng(seed)
    if fixed_room:
        sx = sy = 2 * ROOM_HALF_SIZE_M
        wall, offset, light, obstacles = "+x", 0.0, 1.0, ()
        hx, hy = sx / 2, sy / 2
        spot = np.array(place_spot_xy())
    else:
        sx, sy = (float(v) for v in rng.uniform(*ROOM_SIDE_RANGE_M, size=2))
        hx, hy = sx / 2, sy / 2
        wall = PLACE_WALLS[int(rng.integers(len(PLACE_WALLS)))]
        along = hy if wall in ("+x", "-x") else hx
        offset = float(rng.uniform(-(along - PLACE_CORNER_CLEARANCE_M),
                                   along - PLACE_CORNER_CLEARANCE_M))
        light = float(rng.uniform(*LIGHT_INTENSITY_RANGE))
        room = Layout(seed, Pose2D(0, 0, 0), Pose2D(0, 0, 0), (0.0, 0.0), (sx, sy), wall,
                      offset)
        spot = np.array(place_spot_xy(room))
        obstacles = _draw_obstacles(rng, hx, hy, spot)
    rx, ry = hx - ROBOT_WALL_CLEARANCE_M, hy - ROBOT_WALL_CLEARANCE_M
    cx, cy = hx - CYLINDER_WALL_CLEARANCE_M, hy - CYLINDER_WALL_CLEARANCE_M

    def clear_of_boxes(xy: np.ndarray, clearance_m: float) -> bool:
        return all(_distance_to_box(xy, o) >= clearance_m for o in obstacles)

    robot_clear = ROBOT_FOOTPRINT_HALF_DIAGONAL_M + OBSTACLE_ROBOT_CLEARANCE_M
    for _ in range(_MAX_LAYOUT_TRIES):
        r1 = rng.uniform((-rx, -ry), (rx, ry))
        r2 = rng.uniform((-rx, -ry), (rx, ry))
        cyl = rng.uniform((-cx, -cy), (cx, cy))
        yaws = rng.uniform(-math.pi, math.pi, size=2)
        if (
            np.linalg.norm(r1 - r2) >= ROBOT_ROBOT_MIN_DISTANCE_M
            and min(np.linalg.norm(r1 - cyl), np.linalg.norm(r2 - cyl))
            >= ROBOT_CYLINDER_MIN_DISTANCE_M
            and min(np.linalg.norm(v - spot) for v in (r1, r2, cyl)) >= PLACE_SPOT_CLEARANCE_M
            and clear_of_boxes(r1, robot_clear) and clear_of_boxes(r2, robot_clear)
            and clear_of_boxes(cyl, OBSTACLE_CYLINDER_CLEARANCE_M)
        ):
            return Layout(
                seed=seed,
                youbot1=Pose2D(float(r1[0]), float(r1[1]), float(yaws[0])),
                youbot2=Pose2D(float(r2[0]), float(r2[1]), float(yaws[1])),
                cylinder_xy_m=(float(cyl[0]), float(cyl[1])),
                room_size_m=(sx, sy),
                place_wall=wall,
                place_offset_m=offset,
                obstacles=obstacles,
                light_intensity=light,
            )
    raise RuntimeError(f"no valid layout after {_MAX_LAYOUT_TRIES} tries (seed {seed})")


_mesh_counter = itertools.count()


def _unique_mesh_path(asset_dir: Path | None, stem: str) -> Path:
    # EGL shares the graphics of all bodies loaded from one mesh file, and textures set on one
    # of them afterwards land on the others (or vanish): every textured body gets its own file.
    # Numbered per process: a rerun rewrites the same files (same stem, same content) instead
    # of adding new ones, and concurrent processes write identical bytes atomically.
    directory = Path(asset_dir) if asset_dir is not None else qr.default_asset_dir()
    return directory / f"{stem}_{next(_mesh_counter)}.obj"


def _box_visual(
    client: int,
    name: str,
    half_extents: tuple[float, float, float],
    rgba: tuple[float, float, float, float],
    asset_dir: Path | None,
) -> int:
    # pybullet's box primitive has smoothed normals in EGL (a shading seam across large faces
    # such as the floor); an OBJ box with flat normals shades evenly in both renderers. EGL
    # cannot take in-memory vertices, hence a file, and one file per body (`name`): EGL shares
    # the graphics of bodies loaded from one file, which scrambles textures set afterwards.
    directory = Path(asset_dir) if asset_dir is not None else qr.default_asset_dir()
    mm = "x".join(str(round(2e4 * h)) for h in half_extents)
    path = directory / f"{name}_{mm}e-4m.obj"
    qr.write_obj(path, qr.box_obj_text(tuple(2 * h for h in half_extents)))
    vis = p.createVisualShape(
        p.GEOM_MESH, fileName=str(path), rgbaColor=rgba, physicsClientId=client
    )
    if vis < 0:
        raise RuntimeError(f"pybullet could not load {path}")
    return vis


def _box(
    client: int,
    name: str,
    *,
    half_extents: tuple[float, float, float],
    position: tuple[float, float, float],
    rgba: tuple[float, float, float, float],
    asset_dir: Path | None = None,
    yaw_rad: float = 0.0,
) -> int:
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents, physicsClientId=client)
    vis = _box_visual(client, name, half_extents, rgba, asset_dir)
    return p.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=position,
        baseOrientation=p.getQuaternionFromEuler((0.0, 0.0, yaw_rad)),
        physicsClientId=client,
    )


def _build_place_board(
    client: int, layout: Layout, side_m: float, asset_dir: Path | None
) -> tuple[int, int, tuple[float, float, float]]:
    # The board's back touches its wall; a post carries it from the floor.
    bottom_z = PLACE_BOARD_CENTRE_Z_M - side_m / 2
    if bottom_z <= 0:
        raise ValueError(f"a {side_m} m board does not fit below {PLACE_BOARD_CENTRE_Z_M} m")
    foot, normal, yaw = place_frame(layout)
    post = foot + normal * PLACE_STAND_SIDE_M / 2
    stand_id = _box(
        client,
        "place_stand",
        half_extents=(PLACE_STAND_SIDE_M / 2, PLACE_STAND_SIDE_M / 2, bottom_z / 2),
        position=(float(post[0]), float(post[1]), bottom_z / 2),
        rgba=PLACE_STAND_RGBA,
        asset_dir=asset_dir,
    )
    face = foot + normal * PLACE_BOARD_THICKNESS_M
    centre = (float(face[0]), float(face[1]), PLACE_BOARD_CENTRE_Z_M)
    facing = p.getQuaternionFromEuler((0.0, 0.0, yaw))
    board_id = create_qr_board(client, "place", side_m, centre, facing, asset_dir=asset_dir)
    return stand_id, board_id, centre


def _create_cylinder(client: int) -> int:
    col = p.createCollisionShape(
        p.GEOM_CYLINDER,
        radius=CYLINDER_RADIUS_M,
        height=CYLINDER_HEIGHT_M,
        physicsClientId=client,
    )
    vis = p.createVisualShape(
        p.GEOM_CYLINDER,
        radius=CYLINDER_RADIUS_M,
        length=CYLINDER_HEIGHT_M,
        rgbaColor=CYLINDER_RGBA,
        specularColor=(0, 0, 0),
        physicsClientId=client,
    )
    body = p.createMultiBody(
        baseMass=CYLINDER_MASS_KG,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=(0.0, 0.0, CYLINDER_HEIGHT_M / 2),
        physicsClientId=client,
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=CYLINDER_LATERAL_FRICTION,
        spinningFriction=CYLINDER_SPINNING_FRICTION,
        rollingFriction=CYLINDER_ROLLING_FRICTION,
        physicsClientId=client,
    )
    return body
