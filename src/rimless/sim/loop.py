"""The sampled-control loop's one definition of a control sample, shared by every simulator.

The 2D event-driven simulator (:mod:`rimless.sim.simulator`) and the MuJoCo loop
(:mod:`rimless.sim3d.loop`) step different physics, but a control sample is the same thing in
both, and it is written here once:

* **when**: sample k is due at t0 + k period (:class:`SampleClock`; a time within 1e-12 s of it
  counts as due, so that a cut computed by another sum still meets the sample);
* **what the controller is told**: the time, the measured state and whether a leg switch
  happened since the last sample (the impact flag, :meth:`ControlSampler.note_impact`);
* **what ends the walk**: a controller that raises, a non-finite input, or an optimality
  residual above the controller's ``divergence_residual`` -- each is ``solver_diverged`` with
  its own reason (:mod:`rimless.status`);
* **diagnostics**: per sample its time, the update's wall time and the residual.

The disturbance redraws run on a :class:`SampleClock` of their own.  The native walk
(:mod:`rimless.native`) follows the same rules in C with the same constants.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from rimless.status import (
    DIVERGED_NON_FINITE,
    DIVERGED_RAISED,
    DIVERGED_RESIDUAL,
    LOOP,
    Status,
    Stop,
)

if TYPE_CHECKING:
    from rimless.control import Controller

#: A time within this of a sample's time is that sample [s] (:data:`rimless.status.LOOP`).
TIME_TOL = LOOP.time


class SampleClock:
    """Samples at t0 + k period, k = 0, 1, ...; ``due(t)`` until :meth:`advance` is called."""

    __slots__ = ("t0", "period", "k")

    def __init__(self, t0: float, period: float) -> None:
        self.t0, self.period, self.k = float(t0), float(period), 0

    @property
    def next_time(self) -> float:
        return self.t0 + self.k * self.period

    def due(self, t: float) -> bool:
        tc = self.t0 + self.k * self.period
        return abs(t - tc) <= TIME_TOL or t > tc

    def advance(self) -> None:
        self.k += 1

    def restart(self, t: float) -> None:
        """Restart the clock at ``t`` (a sample is due at once), in place."""
        self.t0, self.k = float(t), 0


def divergence_limit(controller: Controller) -> float:
    """The residual above which a controller's solution counts as diverged (inf: never)."""
    lim = getattr(controller, "divergence_residual", None)
    return math.inf if lim is None else float(lim)


def diverged_detail(residual: float, limit: float) -> str:
    return f"||F|| = {residual:.3g} > {limit:g}"


class ControlSampler:
    """A controller in a sampled loop: the one definition of a control sample.

    After a successful :meth:`sample`, ``u`` and ``du`` hold the plant input from that sample
    on, u(t) = u + du (t - t_k).  The diagnostics of every sample are kept in ``times``,
    ``update_s`` and ``residual`` (NaN where not measured).
    """

    def __init__(self, controller: Controller, *, t0: float, n_u: int) -> None:
        self.controller = controller
        self.clock = SampleClock(t0, controller.period)
        self.limit = divergence_limit(controller)
        self.u = np.zeros(n_u)
        self.du = np.zeros(n_u)
        self.n_u = n_u
        self.impact_pending = False
        self.times: list[float] = []
        self.update_s: list[float] = []
        self.residual: list[float] = []
        # the controller's fast path (optional ``sample_into()``): the same sample without a
        # ControlAction, its input written into the controller's buffers
        fast = getattr(controller, "sample_into", None)
        self._fast = fast() if callable(fast) else None

    def reset(self, t0: float, x0: np.ndarray) -> None:
        self.controller.reset(t0, np.array(x0, float))

    def due(self, t: float) -> bool:
        return self.clock.due(t)

    def note_impact(self) -> None:
        """A leg switch happened: the next sample is told ``impact=True``."""
        self.impact_pending = True

    def sample(self, t: float, x: np.ndarray) -> Stop | None:
        """Ask the controller at the sample ``t``; a :class:`Stop` when the walk must end."""
        if self._fast is not None:
            return self._sample_fast(t, x)
        try:
            act = self.controller.update(t, x, impact=self.impact_pending)
        except Exception as e:  # a controller that cannot produce an input
            self._log(t, math.nan, math.nan)
            return Stop(Status.SOLVER_DIVERGED, DIVERGED_RAISED, f"{type(e).__name__}: {e}")
        self.impact_pending = False
        res = math.nan if act.residual is None else float(act.residual)
        self._log(t, math.nan if act.update_s is None else act.update_s, res)
        u = np.asarray(act.u, float).reshape(self.n_u)
        du = np.asarray(act.du, float).reshape(self.n_u)
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(du))):
            return Stop(Status.SOLVER_DIVERGED, DIVERGED_NON_FINITE)
        if res > self.limit:
            return Stop(Status.SOLVER_DIVERGED, DIVERGED_RESIDUAL,
                        diverged_detail(res, self.limit))
        self.u, self.du = u, du
        self.clock.advance()
        return None

    def _sample_fast(self, t: float, x: np.ndarray) -> Stop | None:
        """:meth:`sample` through the controller's ``sample_into`` (same rules, same order)."""
        fn, u_buf, du_buf = self._fast
        try:
            res, upd = fn(t, x, self.impact_pending)
        except Exception as e:  # a controller that cannot produce an input
            self._log(t, math.nan, math.nan)
            return Stop(Status.SOLVER_DIVERGED, DIVERGED_RAISED, f"{type(e).__name__}: {e}")
        self.impact_pending = False
        self.times.append(t)
        self.update_s.append(upd)
        self.residual.append(res)
        isfinite = math.isfinite
        for v in (*u_buf.tolist(), *du_buf.tolist()):
            if not isfinite(v):
                return Stop(Status.SOLVER_DIVERGED, DIVERGED_NON_FINITE)
        if res > self.limit:
            return Stop(Status.SOLVER_DIVERGED, DIVERGED_RESIDUAL,
                        diverged_detail(res, self.limit))
        self.u, self.du = u_buf.copy(), du_buf.copy()
        self.clock.k += 1
        return None

    def _log(self, t: float, update_s: float, residual: float) -> None:
        self.times.append(t)
        self.update_s.append(update_s)
        self.residual.append(residual)

    def diagnostics(self) -> dict[str, np.ndarray]:
        """``sample_t``, ``update_s``, ``residual`` as arrays (the Trajectory's fields)."""
        return {"sample_t": np.array(self.times, float),
                "update_s": np.array(self.update_s, float),
                "residual": np.array(self.residual, float)}


__all__ = ["TIME_TOL", "ControlSampler", "SampleClock", "divergence_limit", "diverged_detail"]
