"""No control: the hip is free (u = 0).  For the passive rimless wheel and for validation."""

from __future__ import annotations

import casadi as ca
import numpy as np

from rimless.control.base import (
    ControlAction,
    NativeSpec,
    native_sample_function,
    register_controller,
)
from rimless.params import Config


class ZeroController:
    """u = 0, sampled at ``period`` (only so that the disturbance grid has a clock)."""

    name = "none"

    def __init__(self, n_u: int, period: float, n_x: int) -> None:
        self.n_u = n_u
        self.n_x = n_x
        self.period = period
        self._zero = np.zeros(n_u)

    def reset(self, t0: float, x0: np.ndarray) -> None:
        pass

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        return ControlAction(u=self._zero, du=self._zero)

    def native_spec(self) -> NativeSpec:
        x = ca.SX.sym("x", self.n_x)
        return NativeSpec(sample=native_sample_function("zero_sample", x, ca.SX.zeros(self.n_u)),
                          memory=np.zeros(0), params=np.zeros(0), timed=False)


@register_controller(
    "none", sections=(), period=lambda config: config.sim.disturbance_dt,
    paths=("python", "native", "env", "vec-env", "service", "walk3d", "gait"),
    summary="no control: the hip is free (u = 0)")
def _make_none(config: Config, model) -> ZeroController:
    return ZeroController(model.n_u, config.sim.disturbance_dt, model.n_x)
