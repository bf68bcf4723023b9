"""The 2D plant of the environments: the simulator's own compiled pieces, built once per process.

:func:`plant` gives, for a configuration's code-shaping settings (robot, ground, substep,
disturbance period, control period), the walker model, its :class:`WalkerHybridSystem`, the
compiled integration interval of :func:`rimless.sim.integrator.build_stepper` (the function
:func:`rimless.sim.simulator.run` calls, same interval bound, same substeps, so the same
generated code and the same compiled library) and the walker's compiled terminal checks.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

from rimless.codegen import CompiledFunction
from rimless.control import controller_info
from rimless.hybrid import WalkerHybridSystem
from rimless.model import build_model
from rimless.params import Config, ParameterError, section_code_key
from rimless.sim.integrator import Stepper, build_stepper


@dataclass(frozen=True)
class Plant:
    """What one 2D environment needs of the model (shared between environments)."""

    model: Any
    system: WalkerHybridSystem
    stepper: Stepper  # step(xs, du, w, h) -> (xs_next, g[, ext]), xs = [x, u, E]
    checks: CompiledFunction  # checks(x) -> (rule, hub offset)
    h_max: float
    n_substeps: int
    period: float
    total_mass: float
    g: float
    step_length: float  # the robot's nominal step length [m] (rimless: 2 l1 sin(alpha / 2))


_PLANTS: dict[tuple, Plant] = {}
_LOCK = threading.Lock()


def control_period(config: Config, period: float | None = None) -> float:
    """The environment's step: ``period`` or the control period of the config's controller
    (its declaration, :meth:`rimless.control.ControllerInfo.control_period`)."""
    if period is None:
        period = controller_info(config.controller).control_period(config)
    period = float(period)
    if not (math.isfinite(period) and period > 0):
        raise ParameterError(f"control_period: must be a positive number [s], got {period}")
    return period


def plant(config: Config, period: float) -> Plant:
    """The plant of ``config`` stepped every ``period`` seconds (built once per settings)."""
    sim = config.sim
    h_max = min(float(period), float(sim.disturbance_dt))
    key = (config.model, section_code_key(config.robot), section_code_key(config.ground),
           round(h_max, 12), sim.substep, sim.integrator, float(period))
    with _LOCK:
        hit = _PLANTS.get(key)
    if hit is not None:
        return hit
    model = build_model(config.model, config.robot, config.ground)
    if model.n_u < 1:
        raise ParameterError(f"model: the environments need a robot with an input (the "
                             f"action); {config.model!r} has none")
    system = WalkerHybridSystem(model)
    stepper, n = build_stepper(system, h_max, sim.substep, sim.integrator)
    out = Plant(model=model, system=system, stepper=stepper,
                checks=CompiledFunction(system.checks), h_max=h_max, n_substeps=n,
                period=float(period), total_mass=float(model.total_mass), g=float(model.g),
                step_length=float(model.nominal_step_length))
    with _LOCK:
        _PLANTS.setdefault(key, out)
        return _PLANTS[key]
