"""The PD law of eq. 5 with a filtered derivative, and velocity/acceleration limits.

e -> u = Kp e + Kd de/dt, where de/dt is the slope of the error between two *measurements*
(a camera frame, not a control tick), low-pass filtered with time constant ``tau_s``. The
twist limiter bounds each component's magnitude and its change per second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pydantic import BaseModel, ConfigDict, Field


class PdGains(BaseModel):
    """Gains of one error channel: ``u = kp * e + kd * de/dt``, output clipped to ``u_max``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    kp: float
    kd: float = 0.0
    u_max: float = Field(math.inf, gt=0.0)
    tau_s: float = Field(0.1, gt=0.0, le=10.0)
    """Derivative low-pass time constant, s."""


@dataclass
class PdChannel:
    """One channel of eq. 5: state of the derivative filter between measurements."""

    gains: PdGains
    _last_e: float | None = field(default=None, init=False)
    _last_t: float | None = field(default=None, init=False)
    _de: float = field(default=0.0, init=False)

    def reset(self) -> None:
        self._last_e = self._last_t = None
        self._de = 0.0

    def update(self, e: float, t_s: float) -> float:
        """Feed the error ``e`` measured at sim time ``t_s``; return the control output."""
        g = self.gains
        if self._last_t is not None and t_s > self._last_t:
            dt = t_s - self._last_t
            raw = (e - self._last_e) / dt
            alpha = dt / (g.tau_s + dt)
            self._de += alpha * (raw - self._de)
        elif self._last_t is None:
            self._de = 0.0
        if self._last_t is None or t_s > self._last_t:
            self._last_e, self._last_t = e, t_s
        u = g.kp * e + g.kd * self._de
        return max(-g.u_max, min(g.u_max, u))

    @property
    def derivative(self) -> float:
        return self._de


class TwistLimits(BaseModel):
    """Base twist bounds: speeds (m/s, rad/s) and accelerations (m/s^2, rad/s^2)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    v_max_mps: float = Field(0.30, gt=0.0, le=1.0)
    omega_max_radps: float = Field(0.8, gt=0.0, le=3.0)
    a_max_mps2: float = Field(0.6, gt=0.0, le=5.0)
    alpha_max_radps2: float = Field(2.0, gt=0.0, le=10.0)


@dataclass
class TwistLimiter:
    """Clips a commanded twist to :class:`TwistLimits` given the previous output."""

    limits: TwistLimits = field(default_factory=TwistLimits)
    _last: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        self._last = (0.0, 0.0, 0.0)

    def __call__(self, v_long: float, v_trans: float, omega: float,
                 dt_s: float) -> tuple[float, float, float]:
        lim = self.limits

        def step(prev: float, want: float, vmax: float, amax: float) -> float:
            want = max(-vmax, min(vmax, want))
            dv = max(-amax * dt_s, min(amax * dt_s, want - prev))
            return prev + dv

        out = (step(self._last[0], v_long, lim.v_max_mps, lim.a_max_mps2),
               step(self._last[1], v_trans, lim.v_max_mps, lim.a_max_mps2),
               step(self._last[2], omega, lim.omega_max_radps, lim.alpha_max_radps2))
        self._last = out
        return out
