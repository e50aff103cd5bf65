"""Perception: synthetic images with known answers, rendered sim frames against the pinhole
projection of the true geometry, and the Zenoh adapter against a real router."""

from __future__ import annotations

import logging
import math
import queue
import sys
import threading
import time

import cv2
import numpy as np
import pytest
from _support import ROOT

from protocol import codec
from protocol import messages as m
from protocol.keys import Keys
from protocol.robot.arm import Q_TUCKED
from protocol.session import open_session
from services.perception import (
    DECODERS,
    DEFAULT_DECODER,
    FrameAssembler,
    FrameError,
    PerceptionConfig,
    available,
    blue_mask,
    detect_blob,
    detect_markers,
)
from services.perception.markers import quad_area, quad_centre
from services.perception.service import PerceptionService, build
from services.runtime import Node
from sim_server import render, world
from sim_server.config import SimConfig
from sim_server.simulation import Simulation

sys.path.insert(0, str(ROOT / "bench"))
import bench_qr_decoders as scenes  # noqa: E402  (the board scenes and their true corners)

CFG = PerceptionConfig()
WORKPIECE_RGB = np.array([0.05, 0.15, 0.85])
H, W = 240, 320


# -- synthetic images ------------------------------------------------------------------------
def grey_background(h: int = H, w: int = W) -> np.ndarray:
    """Mid grey with a left-to-right brightness gradient (0.3 .. 0.8)."""
    g = np.linspace(0.3, 0.8, w)[None, :, None] * np.ones((h, 1, 3))
    return (255 * g).astype(np.uint8)


def shaded_blue(mask: np.ndarray) -> np.ndarray:
    """The workpiece blue under a shading ramp (brightness 0.45 .. 1.0 from left to right)."""
    h, w = mask.shape
    shade = np.linspace(0.45, 1.0, w)[None, :, None]
    return np.clip(255 * WORKPIECE_RGB * shade * np.ones((h, 1, 1)), 0, 255).astype(np.uint8)


def paint(img: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = img.copy()
    out[mask] = shaded_blue(mask)[mask]
    return out


def disc_mask(u: float, v: float, r: float, h: int = H, w: int = W) -> np.ndarray:
    """Pixels whose centre lies inside the circle (pixel-index coordinates)."""
    vv, uu = np.mgrid[0:h, 0:w]
    return (uu - u) ** 2 + (vv - v) ** 2 <= r * r


def test_disc_centroid_area_bbox_under_shading():
    u, v, r = 131.3, 97.8, 21.0
    img = paint(grey_background(), disc_mask(u, v, r))
    b = detect_blob(img, None, CFG)
    assert b is not None
    assert math.hypot(b.centroid_px[0] - u, b.centroid_px[1] - v) < 1.0
    assert b.area_px == pytest.approx(math.pi * r * r, rel=0.03)
    x0, y0, bw, bh = b.bbox_px
    assert (x0, y0) == (math.ceil(u - r), math.ceil(v - r))
    assert (bw, bh) == (math.floor(u + r) - x0 + 1, math.floor(v + r) - y0 + 1)
    assert b.depth_m is None


def test_rectangle_exact_and_the_largest_blob_wins():
    img = grey_background()
    rect = np.zeros((H, W), bool)
    rect[40:90, 200:230] = True  # 30 x 50 px, centre (214.5, 64.5)
    small = disc_mask(60.0, 180.0, 8.0)
    img = paint(img, rect | small)
    b = detect_blob(img, None, CFG)
    assert b.area_px == 30 * 50
    assert b.centroid_px == pytest.approx((214.5, 64.5), abs=1e-9)
    assert b.bbox_px == (200, 40, 30, 50)
    # Its contour (for display) runs through the boundary pixels' centres.
    assert sorted(b.contour_px) == [(200, 40), (200, 89), (229, 40), (229, 89)]


def test_a_round_blob_contour_is_simplified_to_fit_the_message():
    from protocol.messages import MAX_CONTOUR_POINTS

    u, v, r = 160.0, 120.0, 100.0
    b = detect_blob(paint(grey_background(), disc_mask(u, v, r)), None, CFG)
    assert 8 <= len(b.contour_px) <= MAX_CONTOUR_POINTS
    for x, y in b.contour_px:  # every point on the disc's edge, within the simplification
        assert abs(math.hypot(x - u, y - v) - r) < 3.0
    m.BlobDetection(centroid_px=b.centroid_px, area_px=b.area_px, bbox_px=b.bbox_px,
                    depth_m=None, contour_px=list(b.contour_px))  # fits the wire model


def test_no_blue_no_blob():
    img = grey_background()
    # Things that are not the workpiece: the renderer's bluish-grey background, the robots'
    # bluish grey, the orange floor mark, black and white.
    for k, rgb in enumerate([(178, 178, 204), (140, 140, 148), (242, 140, 26), (13, 13, 13),
                             (247, 247, 247)]):
        img[20 + 40 * k:50 + 40 * k, 100:200] = rgb
    assert not blue_mask(img, CFG).any()
    assert detect_blob(img, None, CFG) is None


def test_min_area_and_morphology():
    img = paint(grey_background(), disc_mask(50.0, 50.0, 1.5))  # 9 px speck
    assert detect_blob(img, None, CFG.model_copy(update={"min_area_px": 9})).area_px == 9
    assert detect_blob(img, None, CFG.model_copy(update={"min_area_px": 10})) is None
    # An opening removes the speck; a closing fills a one-pixel slit through a disc.
    assert detect_blob(img, None, CFG.model_copy(update={"open_px": 5})) is None
    disc = disc_mask(160.0, 120.0, 15.0)
    disc[:, 160] = False
    img = paint(grey_background(), disc)
    assert detect_blob(img, None, CFG).area_px < 0.6 * math.pi * 15**2  # one half only
    closed = detect_blob(img, None, CFG.model_copy(update={"close_px": 3}))
    assert closed.area_px == pytest.approx(math.pi * 15**2, rel=0.03)


def test_blob_depth_is_the_median_of_valid_blob_pixels_at_the_centroid():
    u, v, r = 160.0, 120.0, 12.0
    mask = disc_mask(u, v, r)
    img = paint(grey_background(), mask)
    uu = np.arange(W)[None, :] * np.ones((H, 1))
    depth = (1500 + 2 * uu).astype(np.uint16)  # mm, a ramp along u
    depth[~mask] = 600  # a nearer background must not leak in
    assert detect_blob(img, depth, CFG).depth_m == pytest.approx((1500 + 2 * 160) / 1000.0)
    depth[mask] = 0  # the Xtion reports 0 where it has no depth
    assert detect_blob(img, depth, CFG).depth_m is None


# -- synthetic QR codes ----------------------------------------------------------------------
QUIET = 4
MODULE_PX = 6


def code_image(text: str) -> tuple[np.ndarray, np.ndarray]:
    """A cv2.QRCodeEncoder code with a 4-module quiet zone (grey uint8) and its symbol corners
    TL, TR, BR, BL in its pixel-index coordinates (the outer edge of the modules)."""
    img = cv2.QRCodeEncoder.create().encode(text)
    dark = img < 128
    rows, cols = np.flatnonzero(dark.any(axis=1)), np.flatnonzero(dark.any(axis=0))
    symbol = dark[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1]
    n = symbol.shape[0]
    padded = np.pad(symbol, QUIET, constant_values=False)
    big = np.kron(padded, np.ones((MODULE_PX, MODULE_PX), bool))
    a, b = QUIET * MODULE_PX - 0.5, (QUIET + n) * MODULE_PX - 0.5
    return np.where(big, 0, 255).astype(np.uint8), np.array([(a, a), (b, a), (b, b), (a, b)])


def paste(code: np.ndarray, H_img_code: np.ndarray, shape=(H, W)) -> np.ndarray:
    """The code warped into a grey RGB image by the homography (pixel-index coordinates)."""
    warped = cv2.warpPerspective(code, H_img_code, shape[::-1], flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=128)
    return np.repeat(warped[:, :, None], 3, axis=2)


def apply_h(Hm: np.ndarray, pts: np.ndarray) -> np.ndarray:
    q = np.column_stack([pts, np.ones(len(pts))]) @ Hm.T
    return q[:, :2] / q[:, 2:]


def homography(size: int, rotate_deg: float, scale: float, centre, tilt: float) -> np.ndarray:
    """Code image -> frame: about the code's centre, rotate, scale, a perspective tilt, move."""
    c = (size - 1) / 2.0
    T0 = np.array([[1, 0, -c], [0, 1, -c], [0, 0, 1.0]])
    a = math.radians(rotate_deg)
    Rs = np.array([[scale * math.cos(a), -scale * math.sin(a), 0],
                   [scale * math.sin(a), scale * math.cos(a), 0], [0, 0, 1.0]])
    P = np.array([[1, 0, 0], [0, 1, 0], [tilt, 0, 1.0]])
    T1 = np.array([[1, 0, centre[0]], [0, 1, centre[1]], [0, 0, 1.0]])
    return T1 @ P @ Rs @ T0


MISSING = {name: why for name, why in available().items() if why is not None}


@pytest.mark.parametrize("decoder", DECODERS)
@pytest.mark.parametrize("rotate_deg,tilt", [(0.0, 0.0), (12.0, 0.0015), (-20.0, -0.0015),
                                             (90.0, 0.0), (180.0, 0.001)])
def test_qr_corners_centroid_area_orientation_from_a_known_homography(decoder, rotate_deg, tilt):
    if decoder in MISSING and decoder != DEFAULT_DECODER:  # the default one must be there
        pytest.skip(f"optional decoder not installed: {MISSING[decoder]}")
    code, corners_code = code_image("youbot2")
    Hm = homography(code.shape[0], rotate_deg, 0.75, (165.3, 118.6), tilt / 0.75)
    img = paste(code, Hm)
    want = apply_h(Hm, corners_code)
    found = detect_markers(img, None, CFG.model_copy(update={"decoder": decoder}))
    assert [mk.text for mk in found] == ["youbot2"]
    mk = found[0]
    assert np.abs(mk.corners_px - want).max() < 2.0, (mk.corners_px, want)
    centre = apply_h(Hm, np.array([[(code.shape[0] - 1) / 2.0] * 2]))[0]
    assert np.hypot(*(np.array(mk.centroid_px) - centre)) < 1.0
    assert mk.area_px == pytest.approx(quad_area(want), rel=0.03)
    top = want[1] - want[0]
    assert mk.orientation_rad == pytest.approx(math.atan2(top[1], top[0]), abs=0.03)
    assert mk.corner_depth_m == (None,) * 4


def test_corner_depths_from_a_depth_ramp():
    code, corners_code = code_image("place")
    Hm = homography(code.shape[0], 8.0, 0.8, (160.0, 120.0), 0.0)
    img = paste(code, Hm)
    vv, uu = np.mgrid[0:H, 0:W]
    depth = (1200 + 3 * uu + 1 * vv).astype(np.uint16)  # a plane tilted mostly about v
    mk = detect_markers(img, depth, CFG)[0]
    centre = np.array(mk.centroid_px)
    for c, d in zip(mk.corners_px, mk.corner_depth_m, strict=True):
        s = np.rint(c + CFG.corner_inset * (centre - c))
        assert d == pytest.approx((1200 + 3 * s[0] + s[1]) / 1000.0, abs=1e-9)
    # Against the true corners: within the ramp's change over the corner tolerance (2 px).
    want = apply_h(Hm, corners_code)
    s = want + CFG.corner_inset * (want.mean(axis=0) - want)
    np.testing.assert_allclose(mk.corner_depth_m, (1200 + 3 * s[:, 0] + s[:, 1]) / 1000.0,
                               atol=0.008)
    depth[:] = 0
    assert detect_markers(img, depth, CFG)[0].corner_depth_m == (None,) * 4


def test_no_code_no_marker():
    assert detect_markers(grey_background(), None, CFG) == []


# -- rendered frames -------------------------------------------------------------------------
@pytest.fixture(scope="module", params=["egl", "tiny"])
def sim(request):
    s = Simulation(SimConfig(seed=1, renderer=request.param, fixed_room=True, sensor_noise=False))
    assert s.renderer_name == request.param
    yield s
    s.close()


def silhouette(sim: Simulation, xy) -> tuple[np.ndarray, float]:
    """Centroid (px) and area (px^2) of the cylinder's true silhouette in youbot1's camera:
    the convex hull of its projected rims (the outline of a convex body)."""
    cam, R = sim.robots["youbot1"].camera_pose()
    K = scenes.intrinsics(sim, "youbot1")
    a = np.linspace(0.0, 2 * math.pi, 180, endpoint=False)
    r = world.CYLINDER_RADIUS_M
    rims = np.vstack([np.column_stack([xy[0] + r * np.cos(a), xy[1] + r * np.sin(a),
                                       np.full(a.size, z)])
                      for z in (0.0, world.CYLINDER_HEIGHT_M)])
    uv, _ = render.project(rims, cam, R, K)
    hull = cv2.convexHull(uv.astype(np.float32))
    mom = cv2.moments(hull)
    return np.array([mom["m10"], mom["m01"]]) / mom["m00"], mom["m00"]


@pytest.mark.parametrize("ahead_m,left_m", [(0.7, 0.0), (0.9, -0.15), (1.2, 0.2), (1.6, 0.0)])
def test_rendered_cylinder_matches_its_projection(sim, ahead_m, left_m):
    # youbot1 in the tucked pose looks 20 deg down at the floor ahead: the search view.
    sim.robots["youbot1"].reset((0.0, 0.0, 0.0), q_arm_rad=Q_TUCKED)
    sim.robots["youbot2"].reset((-1.5, 1.5, 0.0), q_arm_rad=Q_TUCKED)
    world.place_cylinder(sim.client, sim.world.cylinder_id, (ahead_m, left_m))
    rgb, depth = sim.render_camera("youbot1")
    b = detect_blob(rgb.pixels, depth.pixels, CFG)
    centroid, area = silhouette(sim, (ahead_m, left_m))
    assert b is not None
    assert np.hypot(*(np.array(b.centroid_px) - centroid)) < 1.5
    # The rendered cylinder mesh covers one pixel row more at each end than the ideal
    # silhouette: 4-8 % more area, never less.
    assert 0.98 < b.area_px / area < 1.12
    cam, R = sim.robots["youbot1"].camera_pose()
    z_axis = (np.array([ahead_m, left_m, world.CYLINDER_HEIGHT_M / 2]) - cam) @ R[:, 2]
    if z_axis - world.CYLINDER_RADIUS_M < 0.8:
        assert b.depth_m is None  # nearer than the Xtion's 0.8 m minimum
    else:  # the front of the cylinder, a radius nearer than its axis
        assert b.depth_m == pytest.approx(z_axis - world.CYLINDER_RADIUS_M, abs=0.005)


BOARD_POSES = [(1.0, -30.0), (1.0, 0.0), (1.0, 30.0), (1.5, -30.0), (1.5, 30.0), (2.0, 0.0)]


def test_rendered_qr_boards_match_their_projection(sim):
    frames = [f for d, a in BOARD_POSES
              for f in scenes.board_frames(sim, distances_m=(d,), angles_deg=(a,))]
    assert len(frames) == 2 * len(BOARD_POSES)
    for f in frames:
        where = (f.scene, f.distance_m, f.angle_deg)
        found = [mk for mk in detect_markers(f.rgb, f.depth_mm, CFG) if mk.text == f.text]
        assert found, where
        mk = found[0]
        err = np.linalg.norm(mk.corners_px - f.corners_px, axis=1)
        # TL, TR, BL come from the finder patterns; BR is extrapolated (see markers.py).
        # (2.5 px: the 0.8 m place board seen from 1 m at 30 deg is the hardest case.)
        assert err[[0, 1, 3]].max() < 2.5 and err[2] < 4.0, (where, err)
        assert np.hypot(*(np.array(mk.centroid_px) - quad_centre(f.corners_px))) < 1.0, where
        assert mk.area_px == pytest.approx(quad_area(f.corners_px), rel=0.05), where
        # Depth is planar on the board: at the sample point, inset towards the centre.
        z = f.corner_depth_m + CFG.corner_inset * (f.corner_depth_m.mean() - f.corner_depth_m)
        assert np.abs(np.array(mk.corner_depth_m, float) - z).max() < 0.01, where
        if f.angle_deg != 0.0:  # the paper's alignment signal: the two top corners' depths
            tl, tr = mk.corner_depth_m[:2]
            assert np.sign(tr - tl) == np.sign(z[1] - z[0]) and abs(tr - tl) > 0.05, where


# -- frame pairing ---------------------------------------------------------------------------
def image(encoding: str, seq: int, tick: int, stamp: float, *, w: int = W, h: int = H,
          frame: str = "youbot1/camera_optical", pixels: np.ndarray | None = None) -> codec.Image:
    header = m.ImageHeader(stamp=stamp, seq=seq, tick=tick, width=w, height=h,
                           encoding=encoding, frame=frame)
    if pixels is None:
        pixels = np.zeros((h, w, 3), np.uint8) if encoding == "rgb8" else np.zeros((h, w),
                                                                                   np.uint16)
    return codec.Image(header, pixels)


def info(seq: int, tick: int, stamp: float, *, w: int = W, h: int = H,
         frame: str = "youbot1/camera_optical") -> m.CameraInfo:
    k = render.intrinsics(w, h, 45.0)
    return m.CameraInfo(stamp=stamp, seq=seq, tick=tick, frame=frame, width=w, height=h,
                        fx_px=k.fx, fy_px=k.fy, cx_px=k.cx, cy_px=k.cy, hfov_deg=57.8,
                        vfov_deg=45.0, depth_min_m=0.8, depth_max_m=3.5, rate_hz=15.0)


def test_frame_assembler_pairs_by_seq_and_reports_the_rest():
    drops = []
    fa = FrameAssembler("youbot1", on_drop=lambda seq, why: drops.append(seq))
    assert fa.add("rgb", image("rgb8", 1, 2, 0.1)) is None
    assert fa.add("depth", image("mono16", 1, 2, 0.1)) is None
    f = fa.add("info", info(1, 2, 0.1))
    assert (f.seq, f.tick, f.stamp) == (1, 2, 0.1)
    # Frame 2 loses its info; frame 3 completes and frame 2 is given up.
    fa.add("rgb", image("rgb8", 2, 4, 0.2))
    fa.add("depth", image("mono16", 2, 4, 0.2))
    for part in (image("rgb8", 3, 6, 0.3), image("mono16", 3, 6, 0.3)):
        assert fa.add("rgb" if part.header.encoding == "rgb8" else "depth", part) is None
    assert fa.add("info", info(3, 6, 0.3)).seq == 3
    assert drops == [2]
    # The lockstep sim re-sends a tick: the repeat is a frame again.
    for part, msg in (("rgb", image("rgb8", 3, 6, 0.3)), ("depth", image("mono16", 3, 6, 0.3))):
        fa.add(part, msg)
    assert fa.add("info", info(3, 6, 0.3)).seq == 3
    bad = [("rgb", image("mono16", 4, 8, 0.4)),
           ("depth", image("rgb8", 4, 8, 0.4)),
           ("rgb", image("rgb8", 4, 8, 0.4, frame="youbot2/camera_optical")),
           ("info", info(4, 8, 0.4, frame="youbot2/camera_optical"))]
    for part, msg in bad:
        with pytest.raises(FrameError):
            fa.add(part, msg)
    fa.add("rgb", image("rgb8", 5, 10, 0.5))
    fa.add("depth", image("mono16", 5, 11, 0.55))
    with pytest.raises(FrameError, match="tick/stamp"):
        fa.add("info", info(5, 10, 0.5))
    fa.add("rgb", image("rgb8", 6, 12, 0.6))
    fa.add("depth", image("mono16", 6, 12, 0.6, w=160, h=120))
    with pytest.raises(FrameError, match="size"):
        fa.add("info", info(6, 12, 0.6))


class _Capture:
    """Stands in for the Node's publishing and registration (no session needed)."""

    def __init__(self) -> None:
        self.keys, self.robot = Keys(), "youbot1"
        self.log = logging.getLogger("test.perception")
        self.handlers: dict[str, object] = {}
        self.sent: list[tuple[str, object]] = []

    def on(self, key, model, handler) -> None:
        self.handlers[key] = handler

    def publish(self, key, msg) -> None:
        self.sent.append((key, msg))


def feed(svc_node: _Capture, seq: int, tick: int) -> None:
    k = svc_node.keys
    svc_node.handlers[k.camera_rgb("youbot1")](image("rgb8", seq, tick, tick / 30))
    svc_node.handlers[k.camera_depth("youbot1")](image("mono16", seq, tick, tick / 30))
    svc_node.handlers[k.camera_info("youbot1")](info(seq, tick, tick / 30))


def test_realtime_processes_the_newest_frame_and_lockstep_every_frame():
    node = _Capture()
    rt = PerceptionService(node, CFG, lockstep=False)
    for seq in (1, 2, 3):
        feed(node, seq, 2 * seq)
    assert node.sent == []  # realtime processes after the batch
    rt.idle()
    assert [msg.frame_seq for _, msg in node.sent] == [3, 3]
    assert rt.counters.skipped == 2 and rt.counters.processed == 1
    node = _Capture()
    ls = PerceptionService(node, CFG, lockstep=True)
    for seq in (1, 2, 3):
        feed(node, seq, 2 * seq)
    k = node.keys
    assert [(key, msg.frame_seq, msg.tick) for key, msg in node.sent] == [
        (k.perception_object("youbot1"), s, 2 * s) if i % 2 == 0 else
        (k.perception_markers("youbot1"), s, 2 * s)
        for s in (1, 2, 3) for i in range(2)]
    assert ls.counters.processed == 3 and ls.counters.skipped == 0
    assert all(msg.blob is None for key, msg in node.sent if key.endswith("object"))
    assert all(msg.markers == [] for key, msg in node.sent if key.endswith("markers"))


# -- the adapter on a real router ------------------------------------------------------------
def scene_frame() -> tuple[np.ndarray, np.ndarray]:
    """A blue disc at (80, 60) and a 'youbot2' code on grey; depth 1.5 m everywhere."""
    code, _ = code_image("youbot2")
    Hm = homography(code.shape[0], 0.0, 0.6, (220.0, 120.0), 0.0)
    rgb = paste(code, Hm)
    mask = disc_mask(80.0, 60.0, 10.0)
    rgb[mask] = shaded_blue(mask)[mask]
    return rgb, np.full((H, W), 1500, np.uint16)


def test_service_on_zenoh_publishes_per_frame_and_ignores_malformed_input(client_settings):
    keys, robot = client_settings.keys, "youbot1"
    rgb, depth = scene_frame()
    got: queue.Queue = queue.Queue()
    with open_session(client_settings) as sim_side, open_session(client_settings) as svc_side:
        subs = [sim_side.declare_subscriber(
            key, lambda s, model=model: got.put(codec.decode_sample(model, s)))
            for key, model in ((keys.perception_object(robot), m.PerceptionObject),
                               (keys.perception_markers(robot), m.PerceptionMarkers))]
        node = Node(svc_side, keys, robot, "perception")
        svc = build(node, CFG, lockstep=True)
        node.declare()
        stop = threading.Event()
        spinner = threading.Thread(target=node.spin, args=(stop, svc.idle), daemon=True)
        spinner.start()
        pubs = [sim_side.declare_publisher(k) for k in (keys.camera_rgb(robot),
                                                      keys.camera_depth(robot),
                                                      keys.camera_info(robot))]
        # Both ways: the perception's subscriptions, and the test's subscribers seen by the
        # perception's result publishers (else its first results can go to nobody).
        outs = [node.publisher(keys.perception_object(robot)),
                node.publisher(keys.perception_markers(robot))]
        deadline = time.monotonic() + 10
        while not all(p.matching_status.matching for p in [*pubs, *outs]):
            assert time.monotonic() < deadline, "perception never subscribed"
            time.sleep(0.01)

        def send(seq, tick, *, rgb_px=rgb, depth_px=depth, rgb_enc="rgb8", skip_info=False):
            stamp = tick / 30.0
            common = dict(stamp=stamp, seq=seq, tick=tick, width=W, height=H,
                          frame=f"{robot}/camera_optical")
            # Blocking: on a loaded machine a full queue would drop an image (Zenoh's
            # default for a put), and its frame would never give a result.
            codec.put_image(sim_side, keys.camera_rgb(robot),
                            m.ImageHeader(encoding=rgb_enc, **common), rgb_px, block=True)
            codec.put_image(sim_side, keys.camera_depth(robot),
                            m.ImageHeader(encoding="mono16", **common), depth_px, block=True)
            if not skip_info:
                codec.put_json(sim_side, keys.camera_info(robot), info(seq, tick, stamp))

        send(1, 3)
        # Malformed: a payload shorter than its header says, an rgb key carrying depth, a
        # frame whose info never comes. None of them gives a result.
        header = m.ImageHeader(stamp=0.2, seq=2, tick=6, width=W, height=H, encoding="rgb8",
                               frame=f"{robot}/camera_optical")
        sim_side.put(keys.camera_rgb(robot), rgb.tobytes()[:-10],
                     attachment=codec.encode(header))
        send(3, 9, rgb_px=depth, rgb_enc="mono16")
        send(4, 12, skip_info=True)
        send(5, 15, rgb_px=np.full((H, W, 3), 128, np.uint8))  # nothing in view
        results = [got.get(timeout=10) for _ in range(4)]
        time.sleep(0.3)
        stop.set()
        spinner.join(timeout=5)
        for s in subs:
            s.undeclare()
    assert got.empty()
    obj1, mk1, obj5, mk5 = sorted(
        results, key=lambda r: (r.frame_seq, isinstance(r, m.PerceptionMarkers)))
    for msg, seq, tick in ((obj1, 1, 3), (mk1, 1, 3), (obj5, 5, 15), (mk5, 5, 15)):
        assert (msg.frame_seq, msg.tick, msg.stamp) == (seq, tick, tick / 30.0)
        assert 0.0 <= msg.latency_s < 1.0
    assert obj1.blob.centroid_px == pytest.approx((80.0, 60.0), abs=0.5)
    assert obj1.blob.depth_m == 1.5
    assert [mk.text for mk in mk1.markers] == ["youbot2"]
    assert mk1.markers[0].corner_depth_m == (1.5,) * 4
    assert mk1.latency_s >= obj1.latency_s
    assert obj5.blob is None and mk5.markers == []
    assert node.invalid == {keys.camera_rgb(robot): 1}
    assert svc.counters.invalid == 1  # mono16 on the rgb key
    assert svc.counters.unpaired == 2  # frame 3 (its rgb refused) and frame 4 (no info)
    assert svc.counters.processed == 2
