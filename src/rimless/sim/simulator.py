"""Event-driven simulation of a :class:`~rimless.hybrid.HybridSystem` under sampled control.

The time axis is cut at every control sample (period of the controller) and every disturbance
redraw (``sim.disturbance_dt``).  Between cuts the input ramps as the controller asked (zero-order
hold when du = 0), the disturbance is constant, and one compiled integrator call integrates
[x, u, E].  When the guard crosses zero from above inside an interval the crossing time is
located by Brent's method on the same integrator, the reset is applied, and the interval is
finished from the event (paper notes 11).  ``impact_detection="next_sample"`` applies the reset
at the first cut where the guard is not positive instead.  ``sample_clock="impact"`` restarts
the control and disturbance clocks at every touchdown (a sample at the touchdown instant; paper
notes 28).  The cuts, the touchdowns and the clocks are :class:`rimless.sim.hybrid_loop.HybridLoop`
(shared with the Gymnasium environment and the return map); :func:`run` adds the control
samples and the recorded rows.

A control sample (when it is due, the impact flag, what ends the walk, the diagnostics) is
:class:`rimless.sim.loop.ControlSampler`, the one definition the MuJoCo loop uses as well; the
terminal rules are the hybrid system's (:mod:`rimless.status`).  The simulator knows the
HybridSystem and Controller protocols only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from rimless.control import make_controller
from rimless.hybrid import HybridSystem, WalkerHybridSystem
from rimless.model import build_model
from rimless.params import Config, GroundParams, SimParams
from rimless.sim.disturbance import disturbance_sequence
from rimless.sim.hybrid_loop import HybridLoop
from rimless.sim.integrator import build_stepper
from rimless.sim.loop import ControlSampler
from rimless.sim.trajectory import Impact, Trajectory
from rimless.status import Status, Stop

if TYPE_CHECKING:
    from rimless.control import Controller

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


def _stepper(system: HybridSystem, h_max: float, substep: float, method: str):
    key = (id(system), round(h_max, 12), substep, method)
    hit = _STEPPERS.get(key)
    if hit is None or hit[0] is not system:
        hit = (system, *build_stepper(system, h_max, substep, method))
        _STEPPERS[key] = hit
    return hit[1]


def disturbance_rows(span: float, dt_d: float, resync: bool) -> int:
    """Rows of the disturbance sequence a run of ``span`` seconds may read: one per redraw,
    and, when the clocks restart at every touchdown, at most one more per step (a step is
    longer than a redraw period)."""
    n = int(math.ceil(span / dt_d)) + 2
    return 2 * n if resync else n


def simulate(config: Config, *, controller: Controller | None = None,
             stepper_for: Callable[[HybridSystem], Any] | None = None) -> Trajectory:
    """Build the model, hybrid system and controller of ``config`` and run it.

    ``controller`` overrides the one named in the config (e.g. a remote controller);
    ``stepper_for(system)`` the integration between cuts (:func:`run`'s ``stepper``; the
    reference of :mod:`rimless.sim.reference`)."""
    model = build_model(config.model, config.robot, config.ground)
    system = WalkerHybridSystem(model)
    if controller is None:
        controller = make_controller(config, model)
    traj = run(system, controller, x0=config.initial_state(), sim=config.sim,
               terrain=terrain_offsets(config.ground, config.sim.steps),
               stepper=None if stepper_for is None else stepper_for(system))
    traj.metadata.update({"controller": controller.name, "model": config.model,
                          "total_mass": model.total_mass, "g": model.g,
                          "torso_index": getattr(model, "torso_index", None),
                          "params": config.to_dict()})
    return traj


def run(system: HybridSystem, controller: Controller, *, x0: np.ndarray, sim: SimParams,
        t0: float = 0.0, foot0: np.ndarray | None = None,
        disturbance: np.ndarray | None = None,
        terrain: np.ndarray | None = None, stepper: Any = None) -> Trajectory:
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
    stepper : optional
        The integration between cuts, with the interface of
        :func:`rimless.sim.integrator.build_stepper`'s function (``clone``, ``bind``); by
        default that integration interval (the reference of :mod:`rimless.sim.reference`
        measures it).
    """
    n_x, n_u, n_w = system.n_x, system.n_u, system.n_w
    x0 = np.asarray(x0, float)
    if x0.shape != (n_x,):
        raise ValueError(f"x0: expected shape ({n_x},), got {x0.shape}")
    dt_d = float(sim.disturbance_dt)
    t_stop = t0 + (sim.duration if sim.duration is not None else sim.max_duration)
    resync = sim.sample_clock == "impact"
    if disturbance is None:
        disturbance = disturbance_sequence(sim.seed, disturbance_rows(t_stop - t0, dt_d, resync),
                                           sim.disturbance_std_contact,
                                           sim.disturbance_std_hip)
    if disturbance.shape[1] != n_w:
        disturbance = disturbance[:, :n_w]
    sampler = ControlSampler(controller, t0=t0, n_u=n_u)
    if stepper is None:
        stepper = _stepper(system, min(sampler.clock.period, dt_d), sim.substep, sim.integrator)
    loop = HybridLoop(system, stepper,
                      dt_d=dt_d, clock=sampler.clock, exact=sim.impact_detection == "exact",
                      resync=resync)
    has_duration = sim.duration is not None
    loop.start(x0, t0=t0, t_stop=t_stop, has_duration=has_duration,
               steps_limit=sim.steps if (sim.steps is not None and not has_duration) else None,
               foot0=foot0, disturbance=disturbance, terrain=terrain)
    xs, w = loop.xs, loop.w
    T, X, U, Wl, E, H, F = [], [], [], [], [], [], []
    impacts: list[Impact] = []

    def record() -> None:
        x = xs[:n_x]
        T.append(loop.t)
        X.append(x.copy())
        U.append(xs[n_x:n_x + n_u].copy())
        Wl.append(w.copy())
        E.append(xs[-1])
        F.append(loop.foot.copy())
        H.append(system.base_position(x, loop.foot))

    sampler.reset(t0, x0)
    while True:
        loop.redraw()
        if sampler.due(loop.t):
            stop = sampler.sample(loop.t, xs[:n_x].copy())
            if stop is not None:
                record()
                break
            xs[n_x:n_x + n_u] = sampler.u
            loop.du[:] = sampler.du
        record()
        stop = loop.check()
        if stop is not None:
            break
        if loop.advance():
            record()  # pre-impact row
            x_minus, rs = loop.touchdown()
            impacts.append(Impact(t=loop.t, index=len(T) - 1, x_minus=x_minus,
                                  x_plus=rs.x.copy(),
                                  impulse=np.asarray(rs.info.get("impulse", np.zeros(2))),
                                  foot=loop.foot.copy()))
            sampler.note_impact()
            if loop.complete:
                record()
                stop = Stop(Status.OK)
                break
    traj = Trajectory(
        t=np.array(T), x=np.array(X).reshape(-1, n_x), u=np.array(U).reshape(len(T), n_u),
        w=np.array(Wl).reshape(len(T), n_w), work=np.array(E), hub=np.array(H).reshape(-1, 2),
        foot=np.array(F).reshape(-1, 2), impacts=impacts, status=stop.status,
        reason=stop.reason, state_names=tuple(system.state_names), **sampler.diagnostics())
    if stop.detail:
        traj.metadata["detail"] = stop.detail
    return traj
