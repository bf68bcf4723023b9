"""The hybrid loop: the one Python place where a walk's time is cut and its events are located.

A walk under sampled control is a sequence of *cuts* (the next control sample, the next
disturbance redraw, the end of the run, whichever comes first) and *touchdowns* inside them.
:class:`HybridLoop` holds the state of that sequence (time, [x, u, E], input rate, disturbance,
stance foot, the clocks, the terrain offset of the step under way) and does the rest:

* :meth:`~HybridLoop.redraw`: at a new time, the disturbance row of a redraw that is due;
* :meth:`~HybridLoop.hold`: the input of a control sample from now on (u, ramping by du);
* :meth:`~HybridLoop.check`: the hybrid system's terminal rules, then the time rule;
* :meth:`~HybridLoop.advance`: one compiled integrator call to the next cut; when the guard
  minus the step's terrain offset crosses zero from above inside it, the crossing is located
  by Brent's method on the same interval (scipy's ``brentq``; |g - c| above the guard
  tolerance takes the bracket's end) and the loop stops there, the reset pending
  (``impact_detection = "next_sample"``: at the cut instead).  With a continuous extension
  (DOP853: :class:`rimless.sim.integrator.Stepper`'s ``guard_at``) Brent's method runs on it
  and the state at the crossing is one ``state_at``; without one (RK4) each trial time
  integrates the interval again to it;
* :meth:`~HybridLoop.touchdown`: the reset (impact map, relabelling, foot advance), then the
  clocks restarted when ``sim.sample_clock = "impact"`` (paper notes 28) and the next step's
  terrain offset.

Who samples the controller is the caller's: the simulator (:func:`rimless.sim.simulator.run`,
through :class:`~rimless.sim.loop.ControlSampler`, whose clock is this loop's), the Gymnasium
environment (the action is the sample) and the return map (the controller's generated sample
and its Jacobian).  All three advance the same object, so they cut time, locate touchdowns and
restart clocks alike to the last bit.  The tolerances are :data:`rimless.status.LOOP`; the C
twin of this loop is ``rimless/native/loop.c``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import brentq

from rimless.sim.loop import SampleClock
from rimless.status import LOOP, Stop, time_stop

if TYPE_CHECKING:
    from rimless.codegen import CompiledFunction
    from rimless.hybrid import HybridSystem, Reset

__all__ = ["HybridLoop"]


class HybridLoop:
    """The state of one walk's cuts and touchdowns (module docstring).

    Parameters
    ----------
    system : HybridSystem
    stepper : CompiledFunction
        The integrator's interval ``step(xs, du, w, h) -> (xs_next, g)`` of
        :func:`rimless.sim.integrator.build_stepper` (cloned: the loop owns its buffers).
    dt_d : float
        Period of the disturbance redraws [s].
    clock : SampleClock
        The control clock (shared with the caller's sampler: the loop restarts it in place).
    exact : bool
        Locate touchdowns (True) or apply them at the cut where the guard is not positive.
    resync : bool
        Restart the control and redraw clocks at every touchdown.

    Attributes (read by the callers; written only through the methods): ``t``, ``xs``
    ([x, u, E], the buffer the stepper reads), ``du``, ``w``, ``foot``, ``steps`` (touchdowns),
    ``clock``, ``redraws`` (the redraw clock), ``last_h`` (the length of the last interval:
    up to the crossing when it ended at a touchdown), ``cut_h`` (the length of the last
    interval integrated, to its cut), ``dense`` (touchdowns on the continuous extension).
    """

    def __init__(self, system: HybridSystem, stepper: CompiledFunction, *, dt_d: float,
                 clock: SampleClock, exact: bool = True, resync: bool = False) -> None:
        self.system = system
        self.n_x, self.n_u, self.n_w = system.n_x, system.n_u, system.n_w
        nxs = self.n_x + self.n_u + 1
        self.dt_d = float(dt_d)
        self.clock = clock
        self.exact, self.resync = bool(exact), bool(resync)
        self.xs, self.du, self.w = np.zeros(nxs), np.zeros(self.n_u), np.zeros(self.n_w)
        self._h, self._hb = np.zeros(1), np.zeros(1)
        self._xs_next, self._g = np.zeros(nxs), np.zeros(1)
        self._xs_b, self._g_b = np.zeros(nxs), np.zeros(1)
        step = stepper.clone()
        self._step = step  # keeps the work arrays of the bindings
        self.dense = getattr(step, "guard_at", None) is not None
        if self.dense:  # the crossing on the interval's continuous extension
            self._ext = np.zeros(step.n_ext)
            self._run = step.bind([self.xs, self.du, self.w, self._h],
                                  [self._xs_next, self._g, self._ext])
            self._guard_run = step.guard_at.bind([self._ext, self._h, self._hb], [self._g_b])
            self._run_b = step.state_at.bind([self._ext, self._h, self._hb],
                                             [self._xs_b, self._g_b])
        else:  # the crossing by integrating the interval again
            self._run = step.bind([self.xs, self.du, self.w, self._h], [self._xs_next, self._g])
            self._run_b = step.bind([self.xs, self.du, self.w, self._hb],
                                    [self._xs_b, self._g_b])
            self._guard_run = self._run_b
        self.t = 0.0
        self.steps = 0
        self.last_h = self.cut_h = 0.0
        self.foot = np.zeros(2)
        self.redraws = SampleClock(0.0, self.dt_d)

    def start(self, x0: np.ndarray, *, t0: float, t_stop: float, has_duration: bool = False,
              steps_limit: int | None = None, foot0: np.ndarray | None = None,
              disturbance: np.ndarray | None = None, n_dist: int | None = None,
              extend: Callable[[], np.ndarray] | None = None,
              terrain: np.ndarray | None = None) -> None:
        """Start a walk from ``x0`` at ``t0`` (input, work and input rate zero).

        ``disturbance``: the rows held for ``dt_d`` each (redraw k reads row min(k, n_dist - 1);
        ``n_dist`` defaults to its length; ``extend()`` returns the whole sequence when a
        redraw reads beyond the rows given); None: no disturbance.  ``terrain``: the guard
        offsets of rough ground (:func:`rimless.sim.simulator.terrain_offsets`; touchdown k
        is where the guard minus entry (k - 1) mod n crosses zero); None or empty: flat.
        ``steps_limit``: the walk is complete at this many touchdowns (:attr:`complete`)."""
        x0 = np.asarray(x0, float)
        n_x = self.n_x
        self.xs[:] = 0.0
        self.xs[:n_x] = x0
        self.du[:] = 0.0
        self.w[:] = 0.0
        self.t = float(t0)
        self.t_stop = float(t_stop)
        self.has_duration = bool(has_duration)
        self.steps_limit = steps_limit
        self.foot = np.zeros(2) if foot0 is None else np.array(foot0, float)
        self.steps = 0
        self.last_h = 0.0
        self.clock.restart(t0)
        self.redraws = SampleClock(t0, self.dt_d)
        self._dist = np.zeros((1, self.n_w)) if disturbance is None else disturbance
        self._n_dist = len(self._dist) if n_dist is None else int(n_dist)
        self._extend = extend
        self._row = 0
        self._offs = np.zeros(0) if terrain is None else np.asarray(terrain, float).reshape(-1)
        self.offset = self._offs[0] if len(self._offs) else 0.0
        self.g_now = float(self.system.guard(self.xs[:n_x]))

    # -- the loop's steps -----------------------------------------------------------------
    def redraw(self) -> None:
        """At a new time: the next disturbance row when a redraw is due."""
        if self.redraws.due(self.t):
            k = min(self._row, self._n_dist - 1)
            if k >= len(self._dist):  # beyond the rows given: the whole sequence
                self._dist = self._extend()
            self.w[:] = self._dist[k]
            self._row += 1
            self.redraws.advance()

    def hold(self, u: np.ndarray, du: np.ndarray) -> None:
        """The input of the control sample now: u from here on, ramping by du; the control
        clock moves to the next sample.  (A caller whose sampler advances the shared clock
        itself writes ``xs`` and ``du`` directly.)"""
        self.xs[self.n_x:self.n_x + self.n_u] = u
        self.du[:] = du
        self.clock.advance()

    def check(self) -> Stop | None:
        """The hybrid system's terminal rules at the state now, then the time rule."""
        return (self.system.terminal(self.xs[:self.n_x], self.foot)
                or time_stop(self.t, self.t_stop, self.has_duration))

    def assess(self) -> tuple[Stop | None, np.ndarray]:
        """:meth:`check` and the base position now (one evaluation of the system's checks
        where it offers ``assess``)."""
        x = self.xs[:self.n_x]
        assess = getattr(self.system, "assess", None)
        if assess is not None:
            stop, base = assess(x, self.foot)
        else:
            stop, base = (self.system.terminal(x, self.foot),
                          self.system.base_position(x, self.foot))
        return stop or time_stop(self.t, self.t_stop, self.has_duration), base

    def advance(self) -> bool:
        """Integrate to the next cut, or to the touchdown inside it; True at a touchdown (the
        state is the pre-impact one and the reset is pending: :meth:`touchdown`)."""
        t = self.t
        t_next = min(self.clock.next_time, self.redraws.next_time, self.t_stop)
        h = t_next - t
        self._h[0] = h
        self.cut_h = h
        self._run()
        g_next = float(self._g[0])
        c = self.offset
        xs = self.xs
        if self.g_now - c > 0.0 and g_next - c <= 0.0:
            if self.exact:
                s = brentq(self._guard_at, 0.0, h, xtol=LOOP.brent_xtol, rtol=LOOP.brent_rtol,
                           maxiter=LOOP.brent_maxiter)
                if self.dense and s == h:  # the interval's own end (not its extension's)
                    self._xs_b[:] = self._xs_next
                    self._g_b[0] = g_next
                else:
                    self._hb[0] = s
                    self._run_b()
                if abs(self._g_b[0] - c) > LOOP.guard:  # the bracket's end is the better root
                    s = h
                    xs[:] = self._xs_next
                else:
                    xs[:] = self._xs_b
                self.t = t + s
                self.last_h = s
            else:
                xs[:] = self._xs_next
                self.t = t_next
                self.last_h = h
            return True
        xs[:] = self._xs_next
        self.t = t_next
        self.last_h = h
        self.g_now = g_next
        return False

    def _guard_at(self, s: float) -> float:
        """The guard minus the step's terrain offset ``s`` seconds into the interval (at its
        end: the interval's own guard)."""
        if self.dense and s == self._h[0]:
            return float(self._g[0]) - self.offset
        self._hb[0] = s
        self._guard_run()
        return float(self._g_b[0]) - self.offset

    def touchdown(self) -> tuple[np.ndarray, Reset]:
        """Apply the pending reset; returns the pre-impact state and the reset.  Then the
        clocks restart (``resync``) and the next step's terrain offset applies."""
        n_x = self.n_x
        x_minus = self.xs[:n_x].copy()
        rs = self.system.reset(x_minus, self.foot)
        self.foot = rs.foot
        self.xs[:n_x] = rs.x
        self.g_now = float(self.system.guard(self.xs[:n_x]))
        self.steps += 1
        n_off = len(self._offs)
        self.offset = float(self._offs[self.steps % n_off]) if n_off else 0.0
        if self.resync:
            self.clock.restart(self.t)
            self.redraws.restart(self.t)
        return x_minus, rs

    @property
    def disturbance(self) -> np.ndarray:
        """The disturbance rows the walk has (those given to :meth:`start`, or the whole
        sequence once a redraw read beyond them)."""
        return self._dist

    @property
    def complete(self) -> bool:
        """The walk has made its ``steps_limit`` touchdowns."""
        return self.steps_limit is not None and self.steps >= self.steps_limit
