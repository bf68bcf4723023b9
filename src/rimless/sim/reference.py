"""The reference integration of a walk: a tight adaptive method in the one hybrid loop.

Every integrator of the walk is judged against the same walk integrated with scipy's
Dormand-Prince 8(5,3) (``DOP853``) at relative and absolute tolerance 1e-12 between the cuts,
with the touchdowns located exactly (Brent's method of :class:`~rimless.sim.hybrid_loop.HybridLoop`
on the adaptive flow, to its tolerances).  :class:`ReferenceStepper` has the interface of the
compiled integration interval of :func:`rimless.sim.integrator.build_stepper` (``clone``, ``bind``:
``step(xs, du, w, h) -> (xs_next, g)``), so the loop, the control samples, the disturbance and
the records are the ones of every walk: only the integration between cuts differs.

:func:`reference_walk` is :func:`rimless.sim.simulate` with it; :func:`distance` compares two
walks (SR, speed, post-impact states).  It runs in Python (about a second per simulated second)
and is a measuring instrument, not a simulator path.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from rimless.codegen import CompiledFunction

if TYPE_CHECKING:
    from rimless.params import Config
    from rimless.sim.trajectory import Trajectory

#: The reference's tolerances (relative, absolute).
RTOL = ATOL = 1e-12


class ReferenceStepper:
    """``step(xs, du, w, h) -> (xs_next, g)`` by DOP853 at :data:`RTOL` / :data:`ATOL` over
    [x, u, E] with the same right-hand side as the integration interval (flow, input ramp,
    power)."""

    def __init__(self, system: Any, *, rtol: float = RTOL, atol: float = ATOL) -> None:
        n_x, n_u, n_w = system.n_x, system.n_u, system.n_w
        z = ca.SX.sym("z", n_x + n_u + 1)
        du = ca.SX.sym("du", n_u)
        w = ca.SX.sym("w", n_w)
        x, u = z[:n_x], z[n_x:n_x + n_u]
        rhs = ca.vertcat(system.flow(x, u, w), du, system.power(x, u))
        self._rhs = CompiledFunction(ca.Function("reference_rhs", [z, du, w], [rhs]))
        self._guard = CompiledFunction(ca.Function("reference_guard", [x],
                                                   [system.guard(x)]))
        self.n_x, self.rtol, self.atol = n_x, float(rtol), float(atol)
        self.evaluations = 0

    #: no continuous extension: the loop locates a touchdown by integrating again
    guard_at = state_at = None

    def clone(self) -> ReferenceStepper:
        new = object.__new__(ReferenceStepper)
        new.__dict__.update(self.__dict__)
        new._rhs, new._guard = self._rhs.clone(), self._guard.clone()
        new.evaluations = 0
        return new

    def bind(self, inputs: Sequence[np.ndarray], outputs: Sequence[np.ndarray]
             ) -> Callable[[], None]:
        xs, du, w, h = inputs
        xs_next, g = outputs
        rhs, guard = self._rhs, self._guard

        def f(_t: float, z: np.ndarray) -> np.ndarray:
            self.evaluations += 1
            return rhs.call_into((z, du, w))[0].copy()

        def run() -> None:
            span = float(h[0])
            if span <= 0.0:
                xs_next[:] = xs
            else:
                sol = solve_ivp(f, (0.0, span), xs.copy(), method="DOP853", rtol=self.rtol,
                                atol=self.atol)
                if not sol.success:
                    raise RuntimeError(f"reference integration: {sol.message}")
                xs_next[:] = sol.y[:, -1]
            g[0] = float(guard.call_into((xs_next[:self.n_x],))[0][0])
        return run


def reference_walk(config: Config) -> Trajectory:
    """The walk of ``config`` with the reference integration (:class:`ReferenceStepper`)."""
    from rimless.sim.simulator import simulate

    traj = simulate(config, stepper_for=ReferenceStepper)
    traj.metadata["integrator"] = "reference (DOP853, 1e-12)"
    return traj


@dataclass(frozen=True)
class Distance:
    """One walk against the reference: relative differences of SR and speed, the largest
    difference of a post-impact state (max norm over the impacts), and whether both walks
    made the same number of steps with the same status."""

    sr_rel: float
    speed_rel: float
    x_plus_max: float
    same_steps: bool

    def as_dict(self) -> dict[str, float | bool]:
        return {"sr_rel": self.sr_rel, "speed_rel": self.speed_rel,
                "x_plus_max": self.x_plus_max, "same_steps": self.same_steps}


def distance(walk: Trajectory, reference: Trajectory) -> Distance:
    """``walk`` against ``reference`` (see :class:`Distance`)."""
    a, b = walk.summary(), reference.summary()

    def rel(k: str) -> float:
        x, y = a.get(k), b.get(k)
        if x is None or y is None or not (math.isfinite(x) and math.isfinite(y)) or y == 0:
            return math.nan
        return abs(x / y - 1.0)

    n = min(len(walk.impacts), len(reference.impacts))
    dx = max((float(np.max(np.abs(walk.impacts[i].x_plus - reference.impacts[i].x_plus)))
              for i in range(n)), default=math.nan)
    same = len(walk.impacts) == len(reference.impacts) and walk.status == reference.status
    return Distance(sr_rel=rel("specific_resistance"), speed_rel=rel("speed_mps"),
                    x_plus_max=dx, same_steps=same)


__all__ = ["ATOL", "RTOL", "Distance", "ReferenceStepper", "distance", "reference_walk"]
