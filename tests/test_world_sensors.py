"""World, camera and laser emulation against the pinhole model and the room's geometry.

pybullet DIRECT only. Renderer-dependent tests run with TinyRenderer and with EGL (skipped only
where the EGL plugin cannot load on the machine).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pybullet as p
import pytest

from sim_server import laser, qr, render, world
from sim_server.render import CameraSpec, Renderer, intrinsics, look_at, project, render_camera

RENDERERS = ["tiny", "egl"]


def _connect(renderer_name: str) -> tuple[int, Renderer]:
    client = p.connect(p.DIRECT)
    try:
        return client, Renderer(client, renderer_name)
    except RuntimeError as exc:
        p.disconnect(client)
        pytest.skip(f"EGL renderer unavailable here: {exc}")


@pytest.fixture(scope="module")
def asset_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("assets")


@pytest.fixture(scope="module", params=RENDERERS)
def sim(request, asset_dir):
    """A client with the built world (cylinder at the room centre) and its renderer."""
    client, renderer = _connect(request.param)
    w = world.build_world(client, asset_dir=asset_dir)
    yield client, renderer, w
    renderer.close()
    p.disconnect(client)


@pytest.fixture
def bare(request):
    """An empty client with the given renderer (indirect parametrisation)."""
    client, renderer = _connect(request.param)
    yield client, renderer
    renderer.close()
    p.disconnect(client)


def blue_blob(rgb: np.ndarray) -> tuple[np.ndarray, int]:
    """Centroid (u, v) px and area of the largest blue region, HSV thresholds as perception."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, (100, 150, 40), (130, 255, 255))
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask)
    assert n > 1, "no blue pixels"
    i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return cents[i], int(stats[i, cv2.CC_STAT_AREA])


# --- camera model -----------------------------------------------------------------------------


def test_intrinsics_follow_the_contract():
    K = intrinsics(320, 240, 45.0)
    assert K.fx == K.fy == pytest.approx(120.0 / math.tan(math.radians(22.5)))
    assert (K.cx, K.cy) == (159.5, 119.5)
    hfov_deg = math.degrees(2 * math.atan(160.0 / K.fx))
    assert hfov_deg == pytest.approx(58.0, abs=0.5)  # Xtion data sheet: 58 x 45 deg
    assert intrinsics(640, 480, 45.0).fx == pytest.approx(2 * K.fx)


def test_gl_matrices_match_the_pinhole_model():
    spec = CameraSpec()
    cam = np.array([0.3, -0.2, 0.5])
    R = look_at(cam, [1.5, 0.4, 0.1])
    pts = np.array([[1.5, 0.4, 0.1], [2.0, -0.3, 0.6], [1.0, 0.5, 0.0], [1.2, 0.0, 0.9]])
    V = np.array(render.view_matrix(cam, R)).reshape(4, 4, order="F")
    P = np.array(render.projection_matrix(spec)).reshape(4, 4, order="F")
    clip = (P @ V @ np.column_stack([pts, np.ones(len(pts))]).T).T
    ndc = clip[:, :3] / clip[:, 3:]
    u_gl = (ndc[:, 0] + 1) / 2 * spec.width_px - 0.5
    v_gl = (1 - ndc[:, 1]) / 2 * spec.height_px - 0.5
    uv, z = project(pts, cam, R, intrinsics(320, 240, spec.vfov_deg))
    np.testing.assert_allclose(np.column_stack([u_gl, v_gl]), uv, atol=1e-9)
    assert np.all(z > 0)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


@pytest.mark.parametrize("bare", RENDERERS, indirect=True)
def test_rendered_discs_sit_at_their_projection_subpixel(bare):
    client, renderer = bare
    spec = CameraSpec()
    K = intrinsics(spec.width_px, spec.height_px, spec.vfov_deg)
    cam = np.array([0.0, 0.0, 1.0])
    R = look_at(cam, [2.0, 0.0, 1.0])
    # Flat discs facing the camera: the silhouette of each is a circle around its projection.
    vis = p.createVisualShape(
        p.GEOM_CYLINDER,
        radius=0.06,
        length=0.002,
        rgbaColor=world.CYLINDER_RGBA,
        physicsClientId=client,
    )
    centres = np.array([[2.0, 0.0, 1.0], [2.0, 0.5, 1.3], [2.0, -0.6, 0.75], [2.0, 0.3, 0.6]])
    facing_x = p.getQuaternionFromEuler((0.0, math.pi / 2, 0.0))
    for c in centres:
        p.createMultiBody(0, -1, vis, c.tolist(), facing_x, physicsClientId=client)
    rgb, _ = render_camera(client, renderer, cam, R, spec)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, (100, 150, 40), (130, 255, 255))
    n, _, stats, cents = cv2.connectedComponentsWithStats(mask)
    assert n - 1 == len(centres)
    uv, _ = project(centres, cam, R, K)
    area_px = math.pi * (0.06 * K.fx / 2.0) ** 2
    for c, a in zip(cents[1:], stats[1:, cv2.CC_STAT_AREA], strict=True):
        err = np.linalg.norm(uv - c, axis=1).min()
        assert err < 0.25, f"blob at {c} is {err:.2f} px from its projection"
        assert a == pytest.approx(area_px, rel=0.1)


def test_cylinder_appears_where_the_pinhole_model_projects_it(sim):
    client, renderer, w = sim
    K = intrinsics(320, 240, render.XTION_VFOV_DEG)
    pos, _ = p.getBasePositionAndOrientation(w.cylinder_id, physicsClientId=client)
    centre = np.array(pos)
    # Camera poses around the cylinder, aimed off it so it lands away from the image centre.
    poses = [
        ((-1.0, 0.2, 0.5), (0.1, -0.1, 0.0)),
        ((0.6, -0.9, 0.3), (-0.05, 0.1, 0.08)),
        ((0.4, 1.2, 0.7), (0.0, 0.0, 0.1)),
    ]
    for cam, aim_offset in poses:
        cam = np.array(cam)
        R = look_at(cam, centre + np.array(aim_offset))
        rgb, _ = render_camera(client, renderer, cam, R)
        (uv,), _ = project(centre[None], cam, R, K)
        blob, area = blue_blob(rgb)
        assert np.linalg.norm(blob - uv) < 3.0, f"{renderer.name}: blob {blob}, model {uv}"
        assert area > 20


# --- depth --------------------------------------------------------------------------------------


def test_depth_of_a_wall_and_of_the_floor(sim):
    client, renderer, _ = sim
    spec = CameraSpec()
    K = intrinsics(spec.width_px, spec.height_px, spec.vfov_deg)
    # Facing the bare -x wall head-on from 2.5 m, the optical axis level at 0.25 m.
    cam = np.array([0.5, 0.3, 0.25])
    R = look_at(cam, [-2.0, 0.3, 0.25])
    _, depth = render_camera(client, renderer, cam, R, spec)
    assert depth.dtype == np.uint16 and depth.shape == (240, 320)
    assert abs(int(depth[120, 160]) - 2500) <= 10
    # The wall band (z in 0..0.5 m) is rows where the wall is seen; Z is constant there.
    rows_wall = slice(int(K.cy - 0.2 * K.fy / 2.5), int(K.cy + 0.2 * K.fy / 2.5))
    assert np.abs(depth[rows_wall, :].astype(int) - 2500).max() <= 10
    # Floor: per pixel, Z of the ray's intersection with z = 0.
    v = np.arange(spec.height_px)
    rays_o = np.column_stack([np.zeros_like(v), (v - K.cy) / K.fy, np.ones_like(v)])
    rays_w = rays_o @ R.T
    z_expected = -cam[2] / rays_w[:, 2]  # optical z of the ray is 1, so t = Z
    col = depth[:, 160].astype(float) / 1000.0
    floor = (rays_w[:, 2] < 0) & (z_expected > 0.8) & (z_expected < 2.4)
    assert floor.sum() > 40
    np.testing.assert_allclose(col[floor], z_expected[floor], atol=0.01)


def test_depth_is_zero_outside_the_xtion_range(sim):
    client, renderer, _ = sim
    near = np.array([-1.6, 0.5, 0.25])  # 0.4 m from the -x wall
    _, depth = render_camera(client, renderer, near, look_at(near, [-2.0, 0.5, 0.25]))
    assert not depth[100:140, 140:180].any()
    far = np.array([1.9, -1.9, 0.3])  # the opposite corner is > 3.5 m away
    rgb, depth = render_camera(client, renderer, far, look_at(far, [-2.0, 2.0, 0.3]))
    assert not depth[120, 160]
    # Above the walls nothing is hit: background colour, depth 0.
    up = look_at(far, [-2.0, 2.0, 1.5])
    rgb, depth = render_camera(client, renderer, far, up)
    assert tuple(rgb[0, 160]) == render.BACKGROUND_RGB and depth[0, 160] == 0


# --- QR boards ----------------------------------------------------------------------------------


def test_qr_texture_has_quiet_zone_and_decodes():
    code = qr.encode("youbot2")
    assert code.version == 1 and code.modules == 29 and code.symbol_modules == 21
    assert not code.dark[: qr.QUIET_ZONE_MODULES].any() and not code.dark[:, -4:].any()
    img = qr.texture_image(code, 512)
    assert img.shape == (512, 512, 3) and set(np.unique(img)) == {0, 255}
    assert (img[: 512 * 4 // 29] == 255).all()
    text, _, _ = cv2.QRCodeDetector().detectAndDecode(img)
    assert text == "youbot2"


def test_board_mesh_puts_the_code_upright_on_plus_x():
    # OBJ texture coordinates of the +x face: u grows with y (viewer's right), v with z (up).
    lines = qr.board_obj_text(0.4, 0.02).splitlines()
    v = np.array([[float(t) for t in s.split()[1:]] for s in lines if s.startswith("v ")])
    vt = np.array([[float(t) for t in s.split()[1:]] for s in lines if s.startswith("vt ")])
    front = np.isclose(v[:, 0], 0.0) & np.all(np.isin(np.round(vt, 6), [0.0, 1.0]), axis=1)
    assert front.sum() == 4
    np.testing.assert_allclose(vt[front, 0], (v[front, 1] + 0.2) / 0.4)
    np.testing.assert_allclose(vt[front, 1], (v[front, 2] + 0.2) / 0.4)
    assert np.all(v[:, 0] <= 0.0) and v[:, 0].min() == pytest.approx(-0.02)


def _decode(rgb: np.ndarray) -> tuple[str, np.ndarray | None]:
    """Text and corners by cv2.QRCodeDetector, falling back to cv2.QRCodeDetectorAruco."""
    for detector in (cv2.QRCodeDetector(), cv2.QRCodeDetectorAruco()):
        text, corners, _ = detector.detectAndDecode(rgb)
        if text:
            return text, corners
    return "", None


DECODE_ANGLES_DEG = range(-25, 26, 5)
"""Viewing directions swept around a board's normal for the decoding tests."""
MIN_DECODE_RATE = 0.8
"""At about 3 px per module (0.45 m at 1.5 m, 320 x 240) OpenCV's decoders miss single poses;
the perception must expect that, so the tests require a rate rather than every frame."""


def _decode_board(client, renderer, centre_w, normal_w, lateral_w, *, distance_m=1.5):
    """Texts decoded from `distance_m` in front of a board, over `DECODE_ANGLES_DEG`."""
    texts = []
    for angle_deg in DECODE_ANGLES_DEG:
        a = math.radians(angle_deg)
        cam = centre_w + distance_m * (math.cos(a) * normal_w + math.sin(a) * lateral_w)
        rgb, _ = render_camera(client, renderer, cam, look_at(cam, centre_w))
        text, corners = _decode(rgb)
        texts.append(text)
        if text and abs(angle_deg) <= 10:
            # Upright and not mirrored: corners come top-left, top-right, bottom-right, ...
            c = corners.reshape(-1, 2)
            assert c[1, 0] > c[0, 0] + 20 and abs(c[1, 1] - c[0, 1]) < 5
            assert c[2, 1] > c[1, 1] + 20 and abs(c[2, 0] - c[1, 0]) < 5
    return texts


def _decode_rate(texts: list[str], expected: str) -> float:
    assert set(texts) <= {expected, ""}, f"wrong text decoded: {set(texts)}"
    return texts.count(expected) / len(texts)


def test_place_board_decodes_at_1_5_m(sim):
    client, renderer, w = sim
    centre = np.array(w.place_board_centre_w)
    texts = _decode_board(client, renderer, centre, np.array([-1.0, 0, 0]), np.array([0, 1.0, 0]))
    assert _decode_rate(texts, "place") >= MIN_DECODE_RATE, texts


def _robot_board_urdf(side_m: float, thickness_m: float) -> str:
    # A stand-in for youbot2's pedestal: a fixed column and a `qr_board` link whose box visual
    # is the board, +x face front, link origin at the face centre (as protocol/robot has it).
    return f"""<robot name="board_test">
  <link name="pedestal">
    <visual><origin xyz="-0.05 0 0.3"/><geometry><box size="0.06 0.06 0.6"/></geometry></visual>
    <collision><origin xyz="-0.05 0 0.3"/><geometry><box size="0.06 0.06 0.6"/></geometry>
    </collision>
  </link>
  <link name="qr_board">
    <inertial><mass value="0.2"/><inertia ixx="1e-3" iyy="1e-3" izz="1e-3" ixy="0" ixz="0"
      iyz="0"/></inertial>
    <visual><origin xyz="{-thickness_m / 2} 0 0"/>
      <geometry><box size="{thickness_m} {side_m} {side_m}"/></geometry>
      <material name="white"><color rgba="0.97 0.97 0.97 1"/></material></visual>
    <collision><origin xyz="{-thickness_m / 2} 0 0"/>
      <geometry><box size="{thickness_m} {side_m} {side_m}"/></geometry></collision>
  </link>
  <joint name="qr_board_joint" type="fixed"><parent link="pedestal"/><child link="qr_board"/>
    <origin xyz="-0.015 0 0.6"/></joint>
</robot>"""


@pytest.mark.parametrize("bare", RENDERERS, indirect=True)
def test_robot_board_link_decodes_at_1_5_m(bare, tmp_path):
    client, renderer = bare
    world.build_world(client, asset_dir=tmp_path)
    side_m = world.PLACE_BOARD_SIDE_M  # the size that decodes at 1.5 m (0.30 m does not)
    xml = world.urdf_with_qr_board(
        _robot_board_urdf(side_m, 0.005), "qr_board", "youbot2", asset_dir=tmp_path
    )
    board = ET.fromstring(xml).find("./link[@name='qr_board']")
    assert board.find("./visual/geometry/mesh") is not None  # the visual box became the mesh
    assert board.find("./visual/geometry/box") is None
    assert board.find("./collision/geometry/box").get("size") == f"0.005 {side_m} {side_m}"
    urdf = tmp_path / "board.urdf"
    urdf.write_text(xml)
    yaw = 0.6  # facing into the room, towards +x and +y
    body = p.loadURDF(
        str(urdf),
        (-1.0, -0.8, 0.0),
        p.getQuaternionFromEuler((0, 0, yaw)),
        useFixedBase=True,
        physicsClientId=client,
    )
    assert p.getJointInfo(body, 0, physicsClientId=client)[12] == b"qr_board"
    world.apply_qr_texture(client, body, 0, "youbot2", asset_dir=tmp_path)
    state = p.getLinkState(body, 0, computeForwardKinematics=True, physicsClientId=client)
    R_w_board = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    centre = np.array(state[4])
    texts = _decode_board(client, renderer, centre, R_w_board[:, 0], R_w_board[:, 1])
    assert _decode_rate(texts, "youbot2") >= MIN_DECODE_RATE, texts
    # The "place" board is still intact next to it (textures of other bodies are not disturbed).
    rgb, _ = render_camera(
        client, renderer, np.array([0.5, 0.0, 0.45]), look_at([0.5, 0, 0.45], [2, 0, 0.45])
    )
    assert _decode(rgb)[0] == "place"


def test_apply_qr_texture_refuses_a_box_primitive():
    client = p.connect(p.DIRECT)
    try:
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=(0.01, 0.2, 0.2), physicsClientId=client)
        body = p.createMultiBody(0, -1, vis, physicsClientId=client)
        with pytest.raises(ValueError, match="box"):
            world.apply_qr_texture(client, body, -1, "youbot2")
    finally:
        p.disconnect(client)


# --- laser --------------------------------------------------------------------------------------


def _room_ranges(origin_xy: np.ndarray, angles_w: np.ndarray) -> np.ndarray:
    """Distance from a point to the inner wall faces of the square room along each angle."""
    d = np.column_stack([np.cos(angles_w), np.sin(angles_w)])
    h = world.ROOM_HALF_SIZE_M
    with np.errstate(divide="ignore"):
        t = np.where(d > 0, (h - origin_xy) / d, np.where(d < 0, (-h - origin_xy) / d, np.inf))
    return t.min(axis=1)


def test_laser_ranges_to_the_walls(sim):
    client, _, _ = sim
    spec = laser.URG_04LX
    assert spec.beams == 683
    assert math.degrees(spec.angle_max_rad - spec.angle_min_rad) == pytest.approx(240.0)
    # Facing the -x,-y corner: the cylinder (centre) and the place stand (+x wall) lie in the
    # unscanned rear sector, so every beam ends on a wall. Off the diagonal, so CW vs CCW matter.
    origin = np.array([-1.2, -0.7, 0.1])
    yaw = math.radians(-135.0)
    ranges = laser.scan(client, origin, yaw, spec)
    assert ranges.dtype == np.float32 and ranges.shape == (683,)
    expected = _room_ranges(origin[:2], yaw + spec.angles_rad())
    np.testing.assert_allclose(ranges, expected, atol=0.01)
    assert ranges[341] == pytest.approx(_room_ranges(origin[:2], np.array([yaw]))[0], abs=0.01)


def test_laser_reads_zero_without_return_and_too_close(sim):
    client, _, _ = sim
    # Above the walls and the board: nothing to hit.
    assert not laser.scan(client, np.array([0.0, 0.0, 1.5]), 0.0).any()
    # Beyond 5.6 m: from a corner outside the room looking out, nothing in range either.
    assert not laser.scan(client, np.array([-2.2, -2.2, 0.1]), math.radians(-135.0)).any()
    # 1 cm in front of the cylinder's surface (< 2 cm minimum): reads 0.
    pos, _ = p.getBasePositionAndOrientation(sim[2].cylinder_id, physicsClientId=client)
    origin = np.array([pos[0] - world.CYLINDER_RADIUS_M - 0.01, pos[1], 0.05])
    assert laser.scan(client, origin, 0.0)[341] == 0.0


def test_laser_passes_through_its_own_robot():
    client = p.connect(p.DIRECT)
    try:
        w = world.build_world(client)
        p.resetBasePositionAndOrientation(
            w.cylinder_id, (1.0, 1.0, 0.045), (0, 0, 0, 1), physicsClientId=client
        )
        # A scanner on the front of a "chassis" (base box) with a second box as a link: the
        # beam at -120 deg crosses both, 5 cm apart, before it reaches the -y wall.
        origin = np.array([0.0, -0.5, 0.1])
        col = p.createCollisionShape(
            p.GEOM_BOX, halfExtents=(0.25, 0.2, 0.05), physicsClientId=client
        )
        robot = p.createMultiBody(
            10.0,
            col,
            -1,
            (-0.3, -0.5, 0.1),
            linkMasses=[1.0],
            linkCollisionShapeIndices=[col],
            linkVisualShapeIndices=[-1],
            linkPositions=[(0.0, -0.45, 0.0)],
            linkOrientations=[(0, 0, 0, 1)],
            linkInertialFramePositions=[(0, 0, 0)],
            linkInertialFrameOrientations=[(0, 0, 0, 1)],
            linkParentIndices=[0],
            linkJointTypes=[p.JOINT_FIXED],
            linkJointAxis=[(0, 0, 1)],
            physicsClientId=client,
        )
        blind = laser.scan(client, origin, 0.0)
        assert blind[0] == pytest.approx(0.1, abs=0.005)  # chassis front face at x = -0.05
        assert blind[-1] == pytest.approx(0.1, abs=0.005)
        seeing = laser.scan(client, origin, 0.0, ignore_body_id=robot)
        sin60 = math.sin(math.radians(60))
        assert seeing[0] == pytest.approx(1.5 / sin60, abs=0.01)  # the -y wall
        assert seeing[-1] == pytest.approx(2.5 / sin60, abs=0.01)  # the +y wall
        assert seeing[341] == blind[341] == pytest.approx(2.0, abs=0.01)  # the +x wall
    finally:
        p.disconnect(client)


# --- world and layout ---------------------------------------------------------------------------


def test_cylinder_is_the_contract_workpiece_and_rests_upright():
    client = p.connect(p.DIRECT)
    try:
        w = world.build_world(client, layout=world.sample_layout(7))
        info = p.getDynamicsInfo(w.cylinder_id, -1, physicsClientId=client)
        assert info[0] == pytest.approx(0.05) and info[1] == pytest.approx(1.0)
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        for _ in range(240):
            p.stepSimulation(physicsClientId=client)
        pos, orn = p.getBasePositionAndOrientation(w.cylinder_id, physicsClientId=client)
        assert pos[:2] == pytest.approx(world.sample_layout(7).cylinder_xy_m, abs=1e-3)
        assert pos[2] == pytest.approx(world.CYLINDER_HEIGHT_M / 2, abs=2e-3)
        axis_z = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)[:, 2]
        assert axis_z[2] > math.cos(math.radians(1.0))
    finally:
        p.disconnect(client)


def test_floor_walls_and_the_place_mark(sim):
    client, _, w = sim
    # Floor top at z = 0, also on the mark (visual only: a wheel or beam passes through it).
    sx, sy = w.place_spot_xy_m
    hits = p.rayTestBatch(
        [(0.5, 0.5, 1.0), (sx, sy, 1.0)], [(0.5, 0.5, -1.0), (sx, sy, -1.0)], physicsClientId=client
    )
    assert [h[0] for h in hits] == [w.floor_id, w.floor_id]
    assert [h[3][2] for h in hits] == pytest.approx([0.0, 0.0], abs=1e-6)
    mark_pos, _ = p.getBasePositionAndOrientation(w.place_mark_id, physicsClientId=client)
    assert mark_pos[:2] == pytest.approx(w.place_spot_xy_m)
    assert p.getCollisionShapeData(w.place_mark_id, -1, physicsClientId=client) == ()
    # The spot lies in front of the board, which faces into the room from the +x wall.
    assert w.place_board_centre_w[0] > sx and w.place_board_centre_w[1] == pytest.approx(sy)


def test_layout_is_deterministic_and_within_bounds():
    layouts = [world.sample_layout(s) for s in range(300)]
    assert layouts[5] == world.sample_layout(5)
    assert len({(lay.youbot1, lay.cylinder_xy_m) for lay in layouts}) == len(layouts)
    for lay in layouts:
        hx, hy = lay.room_size_m[0] / 2, lay.room_size_m[1] / 2
        assert all(world.ROOM_SIDE_RANGE_M[0] <= v <= world.ROOM_SIDE_RANGE_M[1]
                   for v in lay.room_size_m)
        spot = np.array(world.place_spot_xy(lay))
        assert abs(spot[0]) < hx and abs(spot[1]) < hy  # in the room, in front of the board
        r1, r2, c = lay.youbot1.xy, lay.youbot2.xy, np.array(lay.cylinder_xy_m)
        for r in (r1, r2):
            assert abs(r[0]) <= hx - world.ROBOT_WALL_CLEARANCE_M + 1e-9
            assert abs(r[1]) <= hy - world.ROBOT_WALL_CLEARANCE_M + 1e-9
        assert abs(c[0]) <= hx - world.CYLINDER_WALL_CLEARANCE_M + 1e-9
        assert abs(c[1]) <= hy - world.CYLINDER_WALL_CLEARANCE_M + 1e-9
        assert np.linalg.norm(r1 - r2) >= max(0.6, world.ROBOT_ROBOT_MIN_DISTANCE_M)
        assert min(np.linalg.norm(r1 - c), np.linalg.norm(r2 - c)) >= 0.6
        assert min(np.linalg.norm(v - spot) for v in (r1, r2, c)) >= world.PLACE_SPOT_CLEARANCE_M
        assert -math.pi <= lay.youbot1.yaw_rad < math.pi
        assert world.LIGHT_INTENSITY_RANGE[0] <= lay.light_intensity \
            <= world.LIGHT_INTENSITY_RANGE[1]
        # Every box has a passage all round it: from the walls, from the other box; robots,
        # the cylinder and the spot keep their clearances from it.
        for i, o in enumerate(lay.obstacles):
            assert hx - abs(o.x_m) - o.radius_m >= world.PASSAGE_MIN_M - 1e-9
            assert hy - abs(o.y_m) - o.radius_m >= world.PASSAGE_MIN_M - 1e-9
            for q in lay.obstacles[i + 1:]:
                assert math.dist((o.x_m, o.y_m), (q.x_m, q.y_m)) - o.radius_m - q.radius_m \
                    >= world.PASSAGE_MIN_M - 1e-9
            for r in (r1, r2):
                assert world._distance_to_box(r, o) >= world.ROBOT_FOOTPRINT_HALF_DIAGONAL_M \
                    + world.OBSTACLE_ROBOT_CLEARANCE_M - 1e-9
            assert world._distance_to_box(c, o) >= world.OBSTACLE_CYLINDER_CLEARANCE_M - 1e-9
            assert world._distance_to_box(spot, o) >= world.OBSTACLE_SPOT_CLEARANCE_M - 1e-9
    # The samples spread over the rooms and over all headings.
    xs = np.array([lay.youbot1.x_m for lay in layouts])
    yaws = np.array([lay.youbot2.yaw_rad for lay in layouts])
    assert xs.min() < -1.0 and xs.max() > 1.0 and yaws.min() < -2.5 and yaws.max() > 2.5


def test_a_drawn_world_is_built_as_its_layout_says():
    """The walls, the board on its wall and the boxes stand where the layout draws them."""
    seed = next(s for s in range(100) if len(world.sample_layout(s).obstacles) == 2
                and world.sample_layout(s).place_wall == "-y")
    lay = world.sample_layout(seed)
    client = p.connect(p.DIRECT)
    try:
        w = world.build_world(client, layout=lay)
        hx, hy = lay.room_size_m[0] / 2, lay.room_size_m[1] / 2
        # Rays from the room's centre out to each wall (along +x, -x, +y, -y, at laser height,
        # only those that no box stops) end on the walls' inner faces.
        for to, want in (((9, 0, 0.2), hx), ((-9, 0, 0.2), hx), ((0, 9, 0.2), hy),
                         ((0, -9, 0.2), hy)):
            hit = p.rayTest((0, 0, 0.2), to, physicsClientId=client)[0]
            if hit[0] in w.obstacle_ids:
                continue
            assert hit[0] in w.wall_ids or hit[0] == w.place_stand_id
            assert max(abs(hit[3][0]), abs(hit[3][1])) == pytest.approx(want, abs=0.06)
        for oid, o in zip(w.obstacle_ids, lay.obstacles, strict=True):
            pos, _ = p.getBasePositionAndOrientation(oid, physicsClientId=client)
            assert pos == pytest.approx((o.x_m, o.y_m, o.height_m / 2))
        bx, by, _ = w.place_board_centre_w
        assert by == pytest.approx(-hy + world.PLACE_BOARD_THICKNESS_M)
        assert bx == pytest.approx(lay.place_offset_m)
        assert w.place_spot_xy_m == pytest.approx((lay.place_offset_m,
                                                   -hy + world.PLACE_SPOT_FROM_WALL_M))
    finally:
        p.disconnect(client)


# --- renderer selection and agreement ----------------------------------------------------------


def test_renderer_selection():
    client = p.connect(p.DIRECT)
    try:
        assert Renderer(client, "tiny").name == "tiny"
        auto = Renderer(client, "auto")
        assert auto.name in ("egl", "tiny")
        assert auto.name == ("egl" if render.egl_plugin_path() else "tiny")
        auto.close()
        with pytest.raises(ValueError):
            Renderer(client, "opengl")  # type: ignore[arg-type]
        p.createMultiBody(0, -1, -1, physicsClientId=client)
        with pytest.raises(RuntimeError, match="before any body"):
            Renderer(client, "egl")
    finally:
        p.disconnect(client)


def test_tiny_and_egl_render_the_same_scene(asset_dir):
    frames = {}
    cam = np.array([-1.2, -0.4, 0.45])
    R = look_at(cam, [0.0, 0.0, 0.05])
    for name in RENDERERS:
        client, renderer = _connect(name)
        try:
            world.build_world(client, asset_dir=asset_dir)
            frames[name] = render_camera(client, renderer, cam, R)
        finally:
            renderer.close()
            p.disconnect(client)
    (rgb_t, d_t), (rgb_e, d_e) = frames["tiny"], frames["egl"]
    (c_t, a_t), (c_e, a_e) = blue_blob(rgb_t), blue_blob(rgb_e)
    assert np.linalg.norm(c_t - c_e) < 0.5 and a_t == pytest.approx(a_e, rel=0.1)
    both = (d_t > 0) & (d_e > 0)
    assert both.mean() > 0.5
    assert np.mean(np.abs(d_t[both].astype(int) - d_e[both].astype(int)) <= 10) > 0.99
    # Same picture up to lighting (EGL ignores the light settings): a few grey levels apart.
    assert np.abs(rgb_t.astype(int) - rgb_e.astype(int)).mean() < 10
