"""No control: the hip is free (u = 0).  For the passive rimless wheel and for validation."""

from __future__ import annotations

import numpy as np

from rimless.control.base import ControlAction, register_controller
from rimless.params import Config


class ZeroController:
    """u = 0, sampled at ``period`` (only so that the disturbance grid has a clock)."""

    name = "none"

    def __init__(self, n_u: int, period: float) -> None:
        self.n_u = n_u
        self.period = period
        self._zero = np.zeros(n_u)

    def reset(self, t0: float, x0: np.ndarray) -> None:
        pass

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        return ControlAction(u=self._zero, du=self._zero)


@register_controller("none")
def _make_none(config: Config, model) -> ZeroController:
    return ZeroController(model.n_u, config.sim.disturbance_dt)
