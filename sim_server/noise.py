"""Sensor errors: pure numpy functions, and the per-episode noise state drawn from the seed.

Every figure comes from the robot description (:mod:`protocol.robot.sensors`, each with its
source); this module holds only the math. The sim applies it with ``--sensor-noise on``.

Determinism: every draw comes from a numpy Generator seeded from the episode seed. A frame's or a
scan's noise is a function of (seed, stream, robot, tick) alone (:meth:`EpisodeNoise.rng`), so it
does not depend on wall time, on what else was rendered, or on how often; the per-episode draws
(each camera's exposure and white balance, each base's odometry calibration) are functions of
(seed, stream, robot).

Cost: the camera is the sim's hot path, so the Gaussian draws are inverse-CDF table lookups of
random bytes (:func:`gaussian_table`): one byte per RGB value, 12 bits per depth pixel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from statistics import NormalDist

import cv2
import numpy as np

from protocol.robot.base import twist_from_wheels
from protocol.robot.sensors import (
    ODOMETRY_ERRORS,
    URG_04LX_NOISE,
    XTION_DEPTH_NOISE,
    XTION_RGB_NOISE,
    DepthNoiseSpec,
    LaserNoiseSpec,
    OdometryErrorSpec,
    RgbNoiseSpec,
)

# Streams: the second entry of every generator's seed, so no two sensors share draws.
STREAM_CAMERA = 1
STREAM_LASER = 2
STREAM_EXPOSURE = 3
STREAM_ODOMETRY = 4


@cache
def gaussian_table(bits: int) -> np.ndarray:
    """The 2**bits equiprobable quantiles of N(0, 1), scaled to std 1 (float32).

    Indexed by uniformly random ``bits``-bit integers it gives Gaussian draws, tails cut at
    2.7 sigma (8 bits) or 3.5 sigma (12 bits)."""
    n = 2**bits
    nd = NormalDist()
    q = np.array([nd.inv_cdf((k + 0.5) / n) for k in range(n)])
    return (q / q.std()).astype(np.float32)


def _random_words(rng: np.random.Generator, shape: tuple[int, ...], dtype) -> np.ndarray:
    """Uniformly random unsigned integers of ``dtype`` (uint8, uint16): the generator's raw
    64-bit outputs cut up (10 times faster than ``rng.bytes``)."""
    n = int(np.prod(shape))
    per_word = 8 // np.dtype(dtype).itemsize
    raw = rng.bit_generator.random_raw(-(-n // per_word))
    return raw.view(dtype)[:n].reshape(shape)


# -- depth -----------------------------------------------------------------------------------
def depth_edges(z_m: np.ndarray, jump_fraction: float) -> np.ndarray:
    """Pixels next to a depth jump: bool (H, W), True where a 4-neighbour's depth differs by more
    than ``jump_fraction`` of the nearer of the two (the farther one beyond (1 + f) times the
    nearer). Both sides of a jump are marked; a surface next to a pixel that sees nothing (inf)
    is on an edge."""
    z = np.asarray(z_m, dtype=np.float32)
    k = np.float32(1.0 + jump_fraction)
    edge = np.zeros(z.shape, dtype=bool)
    with np.errstate(invalid="ignore"):  # inf against inf: no edge
        for a, b, ea, eb in ((z[1:], z[:-1], edge[1:], edge[:-1]),
                             (z[:, 1:], z[:, :-1], edge[:, 1:], edge[:, :-1])):
            jump = np.maximum(a, b) > k * np.minimum(a, b)
            ea |= jump
            eb |= jump
    return edge


def noisy_depth_mm(
    z_m: np.ndarray,
    fx_px: float,
    rng: np.random.Generator,
    *,
    depth_min_m: float,
    depth_max_m: float,
    spec: DepthNoiseSpec = XTION_DEPTH_NOISE,
) -> np.ndarray:
    """A structured-light depth image from the true depth ``z_m`` (float (H, W), Z along the
    optical axis in m, inf where nothing is hit) at focal length ``fx_px``.

    Returns uint16 (H, W) mm: the disparity ``d = fx * b / z`` plus Gaussian noise, rounded to
    ``spec.disparity_step_px``, back to depth and rounded to mm; 0 outside
    [depth_min_m, depth_max_m] (judged on the measured depth) and along depth edges.

    The noise is drawn in disparity, where it arises: a constant sigma_d = k * fx * b [px] is,
    to first order (dz = z^2 / (fx b) dd), the depth noise sigma_z = k z^2 of the spec
    (relative error of the approximation k z: 0.5 % at 3.5 m).
    """
    z = np.ascontiguousarray(z_m, dtype=np.float32)
    # Disparity in steps of spec.disparity_step_px: z = fb_steps / steps.
    fb_steps = np.float32(fx_px * spec.baseline_m / spec.disparity_step_px)
    sigma_steps = np.float32(spec.axial_sigma_per_m) * fb_steps
    steps = np.take(gaussian_table(12), _random_words(rng, z.shape, np.uint16) >> 4)
    steps *= sigma_steps
    with np.errstate(invalid="ignore", divide="ignore"):  # no geometry (inf): 0 steps
        steps += fb_steps / z
        np.rint(steps, out=steps)
        valid = (steps >= fb_steps / np.float32(depth_max_m)) & \
            (steps <= fb_steps / np.float32(depth_min_m))
        valid &= ~depth_edges(z, spec.edge_jump_fraction)
        mm = np.rint(np.float32(1000.0) * fb_steps / steps).astype(np.uint16)
    mm *= valid
    return mm


def disparity_step_m(z_m: float, fx_px: float, spec: DepthNoiseSpec = XTION_DEPTH_NOISE) -> float:
    """Depth step of one disparity step at depth ``z_m`` [m]: z^2 * step_px / (fx * b)."""
    return z_m * z_m * spec.disparity_step_px / (fx_px * spec.baseline_m)


# -- rgb -------------------------------------------------------------------------------------
def draw_exposure(rng: np.random.Generator, spec: RgbNoiseSpec = XTION_RGB_NOISE) -> np.ndarray:
    """One camera's exposure for an episode: per-channel gains (3,) = brightness x white
    balance, brightness 1 + U(-b, b), each channel 1 + U(-w, w)."""
    brightness = 1.0 + rng.uniform(-spec.brightness_fraction, spec.brightness_fraction)
    balance = 1.0 + rng.uniform(-spec.white_balance_fraction, spec.white_balance_fraction, 3)
    return brightness * balance


def noisy_rgb(
    rgb: np.ndarray,
    gains: np.ndarray,
    rng: np.random.Generator,
    spec: RgbNoiseSpec = XTION_RGB_NOISE,
) -> np.ndarray:
    """The colour image ``rgb`` (uint8 (H, W, 3)) times the per-channel ``gains`` (3,), plus
    Gaussian noise of ``spec.pixel_sigma_levels`` per pixel and channel, rounded and clipped to
    0..255 (uint8 (H, W, 3))."""
    gain_lut = np.clip(np.rint(np.arange(256.0)[:, None] * np.asarray(gains)[None, :]), 0, 255)
    noise = _noise_levels(spec.pixel_sigma_levels)
    out = cv2.LUT(np.ascontiguousarray(rgb), gain_lut.astype(np.uint8).reshape(1, 256, 3))
    u = _random_words(rng, out.shape, np.uint8)
    # Saturating uint8 arithmetic: add the positive part, subtract the negative one.
    cv2.add(out, cv2.LUT(u, noise[0]), dst=out)
    cv2.subtract(out, cv2.LUT(u, noise[1]), dst=out)
    return out


@cache
def _noise_levels(sigma_levels: float) -> tuple[np.ndarray, np.ndarray]:
    """(positive part, negative part) uint8 (256,) of rint(sigma * N(0, 1)) by random byte."""
    n = np.rint(sigma_levels * gaussian_table(8)).astype(int)
    return np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8)


# -- laser -----------------------------------------------------------------------------------
def noisy_ranges(
    ranges_m: np.ndarray,
    rng: np.random.Generator,
    *,
    range_min_m: float,
    range_max_m: float,
    spec: LaserNoiseSpec = URG_04LX_NOISE,
) -> np.ndarray:
    """A scan's ranges with the data sheet's error as 1 sigma: ``near_sigma_m`` up to
    ``near_range_m``, ``far_sigma_fraction`` of the range beyond; rounded to the resolution and
    kept within [range_min_m, range_max_m]. 0 (no return) stays 0. float32 (beams,)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    sigma = np.where(r <= spec.near_range_m, spec.near_sigma_m, spec.far_sigma_fraction * r)
    noisy = r + sigma * rng.standard_normal(r.shape)
    noisy = np.clip(np.rint(noisy / spec.resolution_m) * spec.resolution_m, range_min_m,
                    range_max_m)
    return np.where(r > 0.0, noisy, 0.0).astype(np.float32)


# -- odometry --------------------------------------------------------------------------------
@dataclass(frozen=True)
class OdometryErrors:
    """One base's odometry calibration errors for an episode."""

    wheel_scale: tuple[float, float, float, float]
    """Reported / true travel of each wheel (fl, fr, rl, rr): the odometry's radius error."""
    yaw_scale: float
    """Reported / true rotation rate (the rollers' slip)."""


def draw_odometry_errors(
    rng: np.random.Generator, spec: OdometryErrorSpec = ODOMETRY_ERRORS
) -> OdometryErrors:
    """Wheel scales 1 + U(-r, r) each and the yaw scale 1 + U(-s, s)."""
    r, s = spec.wheel_radius_fraction, spec.yaw_slip_fraction
    wheels = 1.0 + rng.uniform(-r, r, 4)
    return OdometryErrors(tuple(float(w) for w in wheels), float(1.0 + rng.uniform(-s, s)))


def odometry_twist(
    wheel_speeds_radps: Sequence[float] | np.ndarray, errors: OdometryErrors
) -> tuple[float, float, float]:
    """The body twist (v_long, v_trans, omega) the odometry computes from measured wheel
    speeds: eq. 1 of the wheel speeds times their scales, the rotation rate times yaw_scale.
    (The wheel speeds it reports stay what the encoders read: the error is in the conversion.)"""
    w = np.asarray(wheel_speeds_radps, dtype=float) * np.asarray(errors.wheel_scale)
    v_long, v_trans, omega = twist_from_wheels(w)
    return v_long, v_trans, omega * errors.yaw_scale


# -- quantisation ----------------------------------------------------------------------------
def quantise(values: Sequence[float] | np.ndarray, step: float) -> np.ndarray:
    """``values`` rounded to whole multiples of ``step``."""
    return np.rint(np.asarray(values, dtype=float) / step) * step


# -- the episode's state -------------------------------------------------------------------------
class EpisodeNoise:
    """The noise state of one episode, all from its seed: per-frame generators and the
    per-episode systematic draws of each robot (by its index in ``robots``)."""

    def __init__(self, seed: int, robots: Sequence[str]) -> None:
        self.seed = int(seed)
        self._index = {r: i for i, r in enumerate(robots)}
        self.exposure: dict[str, np.ndarray] = {
            r: draw_exposure(self._episode_rng(STREAM_EXPOSURE, r)) for r in robots}
        """Each camera's per-channel gains (3,) for the episode."""
        self.odometry: dict[str, OdometryErrors] = {
            r: draw_odometry_errors(self._episode_rng(STREAM_ODOMETRY, r)) for r in robots}
        """Each base's odometry calibration errors for the episode."""

    def _episode_rng(self, stream: int, robot: str) -> np.random.Generator:
        return np.random.default_rng([self.seed, stream, self._index[robot]])

    def rng(self, stream: int, robot: str, tick: int) -> np.random.Generator:
        """The generator of ``robot``'s ``stream`` (STREAM_CAMERA, STREAM_LASER) at ``tick``: the
        same for the same (seed, stream, robot, tick), whatever was drawn before."""
        return np.random.default_rng([self.seed, stream, self._index[robot], 1 + int(tick)])
