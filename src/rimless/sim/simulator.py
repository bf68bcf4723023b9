"""Event-driven simulation of a :class:`~rimless.hybrid.HybridSystem` under sampled control.

The time axis is cut at every control sample (period of the controller) and every disturbance
redraw (``sim.disturbance_dt``).  Between cuts the input ramps as the controller asked (zero-order
hold when du = 0), the disturbance is constant, and one compiled RK4 call integrates
[x, u, E].  When the guard crosses zero from above inside an interval the crossing time is
located by Brent's method on the same integrator (|g| < 1e-10), the reset is applied, and the
interval is finished from the event (paper notes 11).  ``impact_detection="next_sample"``
applies the reset at the first cut where the guard is not positive instead.
``sample_clock="impact"`` restarts the control and disturbance clocks at every touchdown (a
sample at the touchdown instant; paper notes 28).

A control sample (when it is due, the impact flag, what ends the walk, the diagnostics) is
:class:`rimless.sim.loop.ControlSampler`, the one definition the MuJoCo loop uses as well; the
terminal rules are the hybrid system's (:mod:`rimless.status`).  The simulator knows the
HybridSystem and Controller protocols only.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import brentq

from rimless.control import make_controller
from rimless.hybrid import HybridSystem, WalkerHybridSystem
from rimless.model import build_model
from rimless.params import Config, GroundParams, SimParams
from rimless.sim.disturbance import disturbance_sequence
from rimless.sim.integrator import build_stepper
from rimless.sim.loop import ControlSampler, SampleClock
from rimless.sim.trajectory import Impact, Trajectory
from rimless.status import Status, Stop, time_stop

if TYPE_CHECKING:
    from rimless.control import Controller

GUARD_TOL = 1e-10
#: Footholds of a drawn terrain; a walk with more touchdowns meets them again (periodic).
TERRAIN_STEPS = 4096
_STEPPERS: dict[tuple, tuple] = {}


def terrain_offsets(ground: GroundParams, steps: int | None = None) -> np.ndarray:
    """The guard offsets of rough ground (docs/rough-ground.md): entry k - 1 is
    c_k = dh_k cos(slope) [m], the height of touchdown k's foothold above the stance foot's
    ground line along its normal (dh_k vertical), so that step k ends where g(x) - c_k crosses
    zero from above.  Touchdown k reads entry (k - 1) mod n: ``ground.terrain_heights``
    repeated, or max(:data:`TERRAIN_STEPS`, ``steps``) heights drawn i.i.d.
    N(0, roughness^2) by ``np.random.default_rng(terrain_seed)``.  Empty on flat ground
    (roughness 0, no heights): the loops then subtract 0.0, which changes no bit."""
    if ground.terrain_heights:
        dh = np.asarray(ground.terrain_heights, float)
    elif ground.roughness > 0.0:
        n = max(TERRAIN_STEPS, int(steps or 0))
        dh = np.random.default_rng(ground.terrain_seed).normal(0.0, ground.roughness, n)
    else:
        return np.zeros(0)
    return np.ascontiguousarray(dh * math.cos(ground.slope))


def _stepper(system: HybridSystem, h_max: float, substep: float):
    key = (id(system), round(h_max, 12), substep)
    hit = _STEPPERS.get(key)
    if hit is None or hit[0] is not system:
        hit = (system, *build_stepper(system, h_max, substep))
        _STEPPERS[key] = hit
    return hit[1]


def disturbance_rows(span: float, dt_d: float, resync: bool) -> int:
    """Rows of the disturbance sequence a run of ``span`` seconds may read: one per redraw,
    and, when the clocks restart at every touchdown, at most one more per step (a step is
    longer than a redraw period)."""
    n = int(math.ceil(span / dt_d)) + 2
    return 2 * n if resync else n


def simulate(config: Config, *, controller: Controller | None = None) -> Trajectory:
    """Build the model, hybrid system and controller of ``config`` and run it.

    ``controller`` overrides the one named in the config (e.g. a remote controller)."""
    model = build_model(config.model, config.robot, config.ground)
    system = WalkerHybridSystem(model)
    if controller is None:
        controller = make_controller(config, model)
    traj = run(system, controller, x0=config.initial_state(), sim=config.sim,
               terrain=terrain_offsets(config.ground, config.sim.steps))
    traj.metadata.update({"controller": controller.name, "model": config.model,
                          "params": config.to_dict()})
    return traj


def run(system: HybridSystem, controller: Controller, *, x0: np.ndarray, sim: SimParams,
        t0: float = 0.0, foot0: np.ndarray | None = None,
        disturbance: np.ndarray | None = None,
        terrain: np.ndarray | None = None) -> Trajectory:
    """Simulate from ``x0`` at ``t0`` until ``sim.steps`` impacts or ``sim.duration``.

    Parameters
    ----------
    system : HybridSystem
    controller : Controller
        Sampled every ``controller.period``.
    x0 : (n_x,) array
    sim : SimParams
    disturbance : (k, n_w) array, optional
        Disturbance rows held for ``sim.disturbance_dt`` each; by default drawn from
        ``sim.seed`` with ``sim.disturbance_std_contact`` / ``sim.disturbance_std_hip``.
    terrain : (n,) array, optional
        Rough ground (:func:`terrain_offsets`): touchdown k is where the guard minus
        ``terrain[(k - 1) % n]`` crosses zero from above.  None or empty: flat.  The terminal
        rules stay those of the stance foot's ground line.
    """
    n_x, n_u, n_w = system.n_x, system.n_u, system.n_w
    x0 = np.asarray(x0, float)
    if x0.shape != (n_x,):
        raise ValueError(f"x0: expected shape ({n_x},), got {x0.shape}")
    dt_d = float(sim.disturbance_dt)
    t_stop = t0 + (sim.duration if sim.duration is not None else sim.max_duration)
    resync = sim.sample_clock == "impact"
    n_dist = disturbance_rows(t_stop - t0, dt_d, resync)
    if disturbance is None:
        disturbance = disturbance_sequence(sim.seed, n_dist, sim.disturbance_std_contact,
                                           sim.disturbance_std_hip)
    if disturbance.shape[1] != n_w:
        disturbance = disturbance[:, :n_w]
    sampler = ControlSampler(controller, t0=t0, n_u=n_u)
    redraw = SampleClock(t0, dt_d)
    step = _stepper(system, min(sampler.clock.period, dt_d), sim.substep)
    exact = sim.impact_detection == "exact"
    has_duration = sim.duration is not None
    steps_limit = sim.steps if (sim.steps is not None and not has_duration) else None

    foot = np.zeros(2) if foot0 is None else np.asarray(foot0, float)
    xs = np.concatenate([x0, np.zeros(n_u), [0.0]])
    t = t0
    w = np.zeros(n_w)
    row = 0  # the next disturbance row (the redraw count: one clock or one per step)
    T, X, U, Wl, E, H, F = [], [], [], [], [], [], []
    impacts: list[Impact] = []
    offs = np.zeros(0) if terrain is None else np.asarray(terrain, float).reshape(-1)
    n_off = len(offs)
    c = float(offs[0]) if n_off else 0.0  # the offset of the step under way

    def record() -> None:
        x = xs[:n_x]
        T.append(t)
        X.append(x.copy())
        U.append(xs[n_x:n_x + n_u].copy())
        Wl.append(w.copy())
        E.append(xs[-1])
        F.append(foot.copy())
        H.append(system.base_position(x, foot))

    sampler.reset(t0, x0)
    g_now = float(system.guard(xs[:n_x]))
    while True:
        if redraw.due(t):
            w = disturbance[min(row, len(disturbance) - 1)]
            row += 1
            redraw.advance()
        if sampler.due(t):
            stop = sampler.sample(t, xs[:n_x].copy())
            if stop is not None:
                record()
                break
            xs[n_x:n_x + n_u] = sampler.u
        record()
        stop = system.terminal(xs[:n_x], foot) or time_stop(t, t_stop, has_duration)
        if stop is not None:
            break
        t_next = min(sampler.clock.next_time, redraw.next_time, t_stop)
        h = t_next - t
        du = sampler.du
        xs_next, g_next = step.call_into((xs, du, w, np.array([h])))
        g_next = float(g_next[0])
        fired = False
        if g_now - c > 0.0 and g_next - c <= 0.0 and exact:
            xs_end = np.array(xs_next)  # the step's buffers are overwritten by brentq's calls

            def gfun(s: float, xs=xs, du=du, w=w, c=c) -> float:
                return float(step.call_into((xs, du, w, np.array([s])))[1][0]) - c

            s_ev = brentq(gfun, 0.0, h, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=200)
            xs_ev, g_ev = step.call_into((xs, du, w, np.array([s_ev])))
            if abs(g_ev[0] - c) > GUARD_TOL:  # the bracket end is the better root
                s_ev = h
                xs_ev, g_ev = xs_end, np.array([g_next])
            xs = np.array(xs_ev)
            t = t + s_ev
            fired = True
        elif g_next - c <= 0.0 and g_now - c > 0.0 and not exact:
            xs = np.array(xs_next)
            t = t_next
            fired = True
        else:
            xs = np.array(xs_next)
            t = t_next
            g_now = g_next
        if fired:
            record()  # pre-impact row
            x_minus = xs[:n_x].copy()
            rs = system.reset(x_minus, foot)
            foot = rs.foot
            xs[:n_x] = rs.x
            impacts.append(Impact(t=t, index=len(T) - 1, x_minus=x_minus, x_plus=rs.x.copy(),
                                  impulse=np.asarray(rs.info.get("impulse", np.zeros(2))),
                                  foot=foot.copy()))
            g_now = float(system.guard(xs[:n_x]))
            c = float(offs[len(impacts) % n_off]) if n_off else 0.0
            sampler.note_impact()
            if resync:
                sampler.restart(t)
                redraw = SampleClock(t, dt_d)
            if steps_limit is not None and len(impacts) >= steps_limit:
                record()
                stop = Stop(Status.OK)
                break
    traj = Trajectory(
        t=np.array(T), x=np.array(X).reshape(-1, n_x), u=np.array(U).reshape(len(T), n_u),
        w=np.array(Wl).reshape(-1, n_w), work=np.array(E), hub=np.array(H).reshape(-1, 2),
        foot=np.array(F).reshape(-1, 2), impacts=impacts, status=stop.status,
        reason=stop.reason, state_names=tuple(system.state_names), **sampler.diagnostics())
    if stop.detail:
        traj.metadata["detail"] = stop.detail
    return traj
