"""RGB-D camera emulation (Asus Xtion Pro) with pybullet's EGL or TinyRenderer.

Frames: a camera pose is given as its optical frame in the world, `position_w` (m) and
`R_w_optical` (3x3, columns = optical x right, y down, z forward, in world coordinates).
Pixels are indexed (u, v) = (column, row) with the centre of pixel (0, 0) at (0, 0).

The EGL plugin replaces pybullet's visual-shape bookkeeping for a client: bodies created before
it is loaded are not drawn by it, and while it is loaded every `getCameraImage` goes through it,
whatever renderer flag is passed. So a `Renderer` is made right after `connect`, before any body,
and one client has exactly one renderer.
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import pybullet as p

from protocol.robot.sensors import XTION
from protocol.robot.sensors import CameraSpec as DeviceCameraSpec

RendererName = Literal["egl", "tiny"]

# The device figures have one source, the robot description (Asus Xtion Pro data sheet).
XTION_VFOV_DEG = math.degrees(XTION.vfov_rad)
"""Asus Xtion Pro vertical field of view (58 x 45 deg); the horizontal one follows from square
pixels at 4:3 (57.8 deg), so only the vertical FOV parametrises the model."""
XTION_DEPTH_MIN_M = XTION.depth_min_m
"""Xtion depth range lower limit; the device reports 0 below it."""
XTION_DEPTH_MAX_M = XTION.depth_max_m
"""Xtion depth range upper limit; the device reports 0 beyond it."""
DEFAULT_WIDTH_PX = XTION.width_px
DEFAULT_HEIGHT_PX = XTION.height_px
"""Default image size (QVGA, 15 Hz here for speed; the device also gives 640 x 480 @ 30)."""
CLIP_NEAR_M = 0.05
"""Near clip plane: well below the depth range so close objects still appear in RGB."""
CLIP_FAR_M = 10.0
"""Far clip plane: beyond the 5.7 m room diagonal."""

BACKGROUND_RGB = (178, 178, 204)
"""Colour where no geometry is hit (EGL's clear colour); TinyRenderer's white is repainted to
it so both renderers give the same picture."""

# TinyRenderer lighting (the EGL plugin ignores getCameraImage's light arguments and uses its own
# fixed light). Strong ambient, no shadows and no specular: flat colours make HSV thresholds easy.
LIGHT_DIRECTION_W = (0.4, 0.3, 1.0)
"""Direction towards the light, world frame (mostly from above)."""
LIGHT_AMBIENT = 0.6
LIGHT_DIFFUSE = 0.45
LIGHT_SPECULAR = 0.0

TINY_PIXEL_OFFSET_PX = (0.5, -0.5)
"""Where TinyRenderer draws a point relative to the pinhole model, (du, dv) px: it samples at
pixel corners, not centres (measured: flat discs' centroids are off by +0.5, -0.5 px, EGL by
< 0.15 px). `render_camera` shifts TinyRenderer's frustum by the opposite amount."""

# Window depth of "nothing drawn": 1.0 in EGL, 1 - 2^-24 in TinyRenderer; any surface closer
# than ~9.98 m (the whole room) stays below this threshold.
_BACKGROUND_ZBUF = 1.0 - 1e-5

# Optical frame (x right, y down, z forward) -> OpenGL eye frame (x right, y up, z backward).
_OPTICAL_TO_GL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraSpec:
    """Image size, field of view and range of an RGB-D camera."""

    width_px: int = DEFAULT_WIDTH_PX
    height_px: int = DEFAULT_HEIGHT_PX
    vfov_deg: float = XTION_VFOV_DEG
    depth_min_m: float = XTION_DEPTH_MIN_M
    depth_max_m: float = XTION_DEPTH_MAX_M
    clip_near_m: float = CLIP_NEAR_M
    clip_far_m: float = CLIP_FAR_M


XTION_QVGA = CameraSpec()
XTION_VGA = CameraSpec(width_px=640, height_px=480)


class Intrinsics(NamedTuple):
    """Pinhole intrinsics in pixels: u = fx * X/Z + cx, v = fy * Y/Z + cy (optical frame)."""

    fx: float
    fy: float
    cx: float
    cy: float


def intrinsics(width_px: int, height_px: int, vfov_deg: float) -> Intrinsics:
    """Square-pixel intrinsics from the vertical FOV; principal point at the image centre.

    cx = width/2 - 0.5 because pixel (0, 0) has its centre at (0, 0): the image centre lies
    between the two middle pixels. `render_camera` images agree with it to a fraction of a
    pixel with either renderer (TinyRenderer's half-pixel offset is compensated).
    """
    k = DeviceCameraSpec(width_px=width_px, height_px=height_px,
                         vfov_rad=math.radians(vfov_deg)).intrinsics()
    return Intrinsics(fx=k.fx_px, fy=k.fy_px, cx=k.cx_px, cy=k.cy_px)


def look_at(
    position_w: np.ndarray, target_w: np.ndarray, up_w: np.ndarray = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """R_w_optical of a camera at `position_w` looking at `target_w`, image up towards `up_w`."""
    z = np.asarray(target_w, float) - np.asarray(position_w, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up_w, float))
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError("viewing direction is parallel to up_w")
    x /= n
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def project(
    points_w: np.ndarray,
    position_w: np.ndarray,
    R_w_optical: np.ndarray,
    K: Intrinsics,
) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of world points (N, 3): returns pixels (N, 2) as (u, v) and Z (N,) m."""
    pts = np.atleast_2d(np.asarray(points_w, float))
    p_o = (pts - np.asarray(position_w, float)) @ np.asarray(R_w_optical, float)
    z = p_o[:, 2]
    uv = np.column_stack([K.fx * p_o[:, 0] / z + K.cx, K.fy * p_o[:, 1] / z + K.cy])
    return uv, z


def view_matrix(position_w: np.ndarray, R_w_optical: np.ndarray) -> list[float]:
    """pybullet view matrix (column-major 4x4) of the optical frame."""
    T_w_gl = np.eye(4)
    T_w_gl[:3, :3] = np.asarray(R_w_optical, float) @ _OPTICAL_TO_GL
    T_w_gl[:3, 3] = np.asarray(position_w, float)
    return np.linalg.inv(T_w_gl).flatten(order="F").tolist()


def projection_matrix(
    spec: CameraSpec, *, pixel_shift_px: tuple[float, float] = (0.0, 0.0)
) -> list[float]:
    """pybullet projection matrix (column-major 4x4) matching `intrinsics(spec)` exactly.

    Built from fx, fy, cx, cy rather than the FOV so that the principal point is explicit:
    NDC x = 2 (u + 0.5) / W - 1, NDC y = 1 - 2 (v + 0.5) / H for a renderer sampling pixel
    centres. `pixel_shift_px` (du, dv) moves the image content by that many pixels.
    """
    w, h = spec.width_px, spec.height_px
    K = intrinsics(w, h, spec.vfov_deg)
    cx, cy = K.cx + pixel_shift_px[0], K.cy + pixel_shift_px[1]
    n, f = spec.clip_near_m, spec.clip_far_m
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * K.fx / w
    P[0, 2] = 1.0 - 2.0 * (cx + 0.5) / w
    P[1, 1] = 2.0 * K.fy / h
    P[1, 2] = 2.0 * (cy + 0.5) / h - 1.0
    P[2, 2] = -(f + n) / (f - n)
    P[2, 3] = -2.0 * f * n / (f - n)
    P[3, 2] = -1.0
    return P.flatten(order="F").tolist()


def egl_plugin_path() -> str | None:
    """File of pybullet's EGL renderer plugin, or None where it is not installed."""
    spec = importlib.util.find_spec("eglRenderer")
    return spec.origin if spec is not None else None


class Renderer:
    """The renderer of one pybullet client: "egl" (hardware OpenGL through EGL) or "tiny".

    `mode` "auto" loads EGL when the plugin loads and falls back to TinyRenderer; "egl" fails
    when it does not load; "tiny" never loads it. Create it before any body (see module doc).
    `name` is the renderer in use ("egl" or "tiny").
    """

    def __init__(self, client: int, mode: Literal["auto", "egl", "tiny"] = "auto") -> None:
        if mode not in ("auto", "egl", "tiny"):
            raise ValueError(f"renderer mode must be auto, egl or tiny, got {mode!r}")
        self.client = client
        self._plugin_id = -1
        self.name: RendererName = "tiny"
        if mode == "tiny":
            return
        if p.getNumBodies(physicsClientId=client) > 0:
            raise RuntimeError(
                "create the Renderer before any body: the EGL plugin does not draw bodies "
                "created before it was loaded"
            )
        path = egl_plugin_path()
        plugin_id = -1
        if path is not None:
            with _quiet_stdout():  # the plugin prints its GL banner on the C stdout
                plugin_id = p.loadPlugin(path, "_eglRendererPlugin", physicsClientId=client)
        if plugin_id < 0:
            if mode == "egl":
                raise RuntimeError(f"EGL renderer plugin did not load (plugin file: {path})")
            return
        self._plugin_id = plugin_id
        self.name = "egl"

    @property
    def flag(self) -> int:
        """The `renderer=` argument for `p.getCameraImage`."""
        return p.ER_BULLET_HARDWARE_OPENGL if self.name == "egl" else p.ER_TINY_RENDERER

    @property
    def pixel_shift_px(self) -> tuple[float, float]:
        """Frustum shift that makes this renderer's image agree with the pinhole model."""
        if self.name == "tiny":
            return (-TINY_PIXEL_OFFSET_PX[0], -TINY_PIXEL_OFFSET_PX[1])
        return (0.0, 0.0)

    def close(self) -> None:
        """Unload the EGL plugin (no-op for TinyRenderer or when already closed)."""
        if self._plugin_id >= 0:
            with contextlib.suppress(p.error):
                p.unloadPlugin(self._plugin_id, physicsClientId=self.client)
            self._plugin_id = -1

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Renderer(client={self.client}, name={self.name!r})"


def render_camera(
    client: int,
    renderer: Renderer,
    position_w: np.ndarray,
    R_w_optical: np.ndarray,
    spec: CameraSpec = XTION_QVGA,
) -> tuple[np.ndarray, np.ndarray]:
    """Render one RGB-D frame from the optical frame (`position_w` m, `R_w_optical`).

    Returns rgb uint8 (H, W, 3) and depth uint16 (H, W) in millimetres: the Z distance along the
    optical axis, rounded, 0 outside [spec.depth_min_m, spec.depth_max_m] (as the Xtion reports).
    """
    rgb, z_m = render_camera_m(client, renderer, position_w, R_w_optical, spec)
    valid = (z_m >= spec.depth_min_m) & (z_m <= spec.depth_max_m)
    depth_mm = np.where(valid, np.rint(z_m * 1000.0), 0.0).astype(np.uint16)
    return rgb, depth_mm


def render_camera_m(
    client: int,
    renderer: Renderer,
    position_w: np.ndarray,
    R_w_optical: np.ndarray,
    spec: CameraSpec = XTION_QVGA,
) -> tuple[np.ndarray, np.ndarray]:
    """Like `render_camera` but depth as float32 Z in metres, unclipped (inf where no geometry)."""
    w, h = spec.width_px, spec.height_px
    _, _, rgba, zbuf, _ = p.getCameraImage(
        w,
        h,
        viewMatrix=view_matrix(position_w, R_w_optical),
        projectionMatrix=projection_matrix(spec, pixel_shift_px=renderer.pixel_shift_px),
        renderer=renderer.flag,
        shadow=0,
        lightDirection=LIGHT_DIRECTION_W,
        lightAmbientCoeff=LIGHT_AMBIENT,
        lightDiffuseCoeff=LIGHT_DIFFUSE,
        lightSpecularCoeff=LIGHT_SPECULAR,
        flags=p.ER_NO_SEGMENTATION_MASK,
        physicsClientId=client,
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    zbuf = np.asarray(zbuf, dtype=np.float64).reshape(h, w)
    background = zbuf >= _BACKGROUND_ZBUF
    rgb[background] = BACKGROUND_RGB
    n, f = spec.clip_near_m, spec.clip_far_m
    # Invert the perspective depth mapping of `projection_matrix` (window depth in [0, 1]).
    z_m = (f * n / (f - (f - n) * zbuf)).astype(np.float32)
    z_m[background] = np.inf
    return rgb, z_m


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    # C code prints to file descriptor 1, below Python's sys.stdout: redirect the descriptor.
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # captured stdout (pytest) has no descriptor
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
