"""The control laws as tasks (ViSP's task/feature split): features in, a base twist out.

A :class:`ServoTask` maps each error feature (an image or depth error, eq. 4) to one component
of the base twist through its own PD channel (eq. 5). A leaf of the behaviour tree names the
features it measures, the references they are taken against, and the gains: the task owns the
channels' state (the filtered derivative between measurements) and their output limits, so
every gain in the configuration belongs to exactly one task that uses it.

Twist components: ``v_l`` (longitudinal, m/s), ``v_t`` (transversal, m/s), ``omega`` (rad/s),
all in base_link.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from .pd import PdChannel, PdGains
from .senses import Twist

Component = Literal["v_l", "v_t", "omega"]
_INDEX: dict[str, int] = {"v_l": 0, "v_t": 1, "omega": 2}


@dataclass(frozen=True)
class Feature:
    """One error feature of a task: its name (with its unit, e.g. ``e_x_px``), the twist
    component it drives, and the gains."""

    name: str
    drives: Component
    gains: PdGains


class ServoTask:
    """e = s* - s for each feature; twist[drives] = PD(e). A feature measured as ``None`` this
    tick drives nothing (its component is 0 unless another feature drives it)."""

    def __init__(self, *features: Feature) -> None:
        names = [f.name for f in features]
        if len(set(names)) != len(names):
            raise ValueError(f"features named twice: {names}")
        self.features = features
        self._channels = {f.name: PdChannel(f.gains) for f in features}

    def reset(self) -> None:
        """Forget the derivative filters' state (a new stretch of servoing)."""
        for ch in self._channels.values():
            ch.reset()

    def twist(self, errors: Mapping[str, float | None], t_s: float) -> Twist:
        """The twist for the errors measured at sim time ``t_s`` (the measurement's stamp, so
        the derivative is taken between frames, not control ticks)."""
        out = [0.0, 0.0, 0.0]
        for f in self.features:
            e = errors.get(f.name)
            if e is not None:
                out[_INDEX[f.drives]] += self._channels[f.name].update(float(e), t_s)
        return out[0], out[1], out[2]


__all__ = ["Component", "Feature", "ServoTask"]
