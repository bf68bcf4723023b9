"""The efficiency frontier: SR_min against speed, next to the simulated controllers.

* :func:`frontier_curve`: the optimal gait at each speed of a grid, by continuation (the first
  speed solved from a simulated OZC cycle, each next speed from its neighbour's solution).
* :func:`controller_cycles`: the controllers' simulated walks.  Undisturbed, a controller's
  *limit cycle* is measured: ``steps`` steps from the preset's x0 and SR and speed over the last
  ``tail`` steps (the initial transient excluded, so that a periodic lower bound applies).
  Disturbed: the mean over seeds of ``steps``-step walks from x0, as Table IV measures.
* :func:`sr_min_at`: the optimum at exactly a controller's speed, for the side-by-side ratio.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from rimless.model import WalkerModel, build_model
from rimless.optimal.collocation import (
    GaitSettings,
    GaitSolution,
    Guess,
    MeshHistory,
    guess_from_solution,
    guess_from_walk,
    optimal_gait,
)
from rimless.params import Config, apply_overrides


@dataclass(frozen=True)
class FrontierPoint:
    """SR_min at one speed (NaN where the request is infeasible)."""

    speed: float
    sr_min: float
    status: str
    solver_status: str
    period: float
    step_length: float
    intervals: int
    rel_change: float
    converged: bool
    net_work: float
    negative_work: float
    max_torque: float
    wall_s: float

    @classmethod
    def of(cls, speed: float, sol: GaitSolution, hist: MeshHistory) -> FrontierPoint:
        ok = sol.ok
        nan = float("nan")
        return cls(speed=float(speed), sr_min=sol.specific_resistance if ok else nan,
                   status=sol.status, solver_status=sol.solver_status,
                   period=sol.period if ok else nan, step_length=sol.step_length if ok else nan,
                   intervals=sol.n_intervals, rel_change=hist.rel_change,
                   converged=hist.converged, net_work=sol.net_work() if ok else nan,
                   negative_work=sol.negative_work() if ok else nan,
                   max_torque=float(np.max(np.abs(sol.u))) if ok else nan, wall_s=sol.wall_s)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class ControllerPoint:
    """A controller's simulated SR and speed and the optimum at that speed."""

    label: str
    controller: str
    overrides: dict[str, Any]
    disturbed: bool
    sigma: float
    n_runs: int
    n_ok: int
    speed: float
    sr: float
    max_torque: float
    sr_min: float = float("nan")  # SR_min at ``speed`` (same torque limit)
    sr_min_status: str = ""

    @property
    def ratio(self) -> float:
        """SR / SR_min at the controller's speed."""
        return self.sr / self.sr_min if self.sr_min > 0 else float("nan")

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["overrides"] = ";".join(f"{k}={v}" for k, v in self.overrides.items())
        d["ratio"] = self.ratio
        return d


def frontier_curve(config: Config, speeds: Sequence[float], settings: GaitSettings, *,
                   model: WalkerModel | None = None, guess: Guess | None = None,
                   mesh_tol: float = 5e-3, log: Any = None
                   ) -> tuple[list[FrontierPoint], dict[float, GaitSolution]]:
    """SR_min at every speed of ``speeds`` (continuation outward from the speed nearest to the
    initial guess's)."""
    from dataclasses import replace

    model = model or build_model(config.model, config.robot, config.ground)
    guess = guess or guess_from_walk(config, "ozc")
    v0 = float(model.front_foot(guess.x[-1, :2])[0]) / guess.period
    order = sorted(speeds)
    i0 = int(np.argmin([abs(v - v0) for v in order]))
    sols: dict[float, GaitSolution] = {}
    points: dict[float, FrontierPoint] = {}

    def solve(v: float, g: Guess) -> GaitSolution:
        sol, hist = optimal_gait(config, replace(settings, speed=float(v)), guess=g,
                                 mesh_tol=mesh_tol, model=model)
        points[v] = FrontierPoint.of(v, sol, hist)
        if log:
            log(f"v = {v:.3f} m/s: {sol.status}, SR_min {sol.specific_resistance:.5f}, "
                f"N = {sol.n_intervals}, {sol.wall_s:.2f} s")
        return sol

    first = solve(order[i0], guess)
    sols[order[i0]] = first
    for rng in (range(i0 + 1, len(order)), range(i0 - 1, -1, -1)):
        prev = first
        for i in rng:
            g = guess_from_solution(prev) if prev.ok else guess
            sol = solve(order[i], g)
            if not sol.ok and prev.ok:  # one retry from the simulated cycle
                sol = solve(order[i], guess)
            sols[order[i]] = sol
            if sol.ok:
                prev = sol
    return [points[v] for v in order], sols


def nearest_guess(sols: dict[float, GaitSolution], speed: float) -> Guess | None:
    ok = [(abs(v - speed), v) for v, s in sols.items() if s.ok]
    if not ok:
        return None
    return guess_from_solution(sols[min(ok)[1]])


def sr_min_at(config: Config, speed: float, settings: GaitSettings, *,
              sols: dict[float, GaitSolution] | None = None, model: WalkerModel | None = None
              ) -> tuple[GaitSolution, MeshHistory]:
    """The optimum at ``speed``, started from the nearest solved frontier point if any."""
    from dataclasses import replace

    g = nearest_guess(sols or {}, speed)
    return optimal_gait(config, replace(settings, speed=float(speed)), guess=g, model=model)


# ------------------------------------------------------------------------------ controllers
def _cycle_metrics(traj, tail: int, mg: float) -> tuple[float, float, float]:
    """(speed, SR, max |u1|) over the last ``tail`` steps of a walk."""
    imp = traj.impacts
    if traj.status != "ok" or len(imp) < tail + 1:
        return math.nan, math.nan, math.nan
    a = imp[-tail - 1].index + 1
    b = imp[-1].index
    dt = traj.t[b] - traj.t[a]
    dx = traj.hub[b, 0] - traj.hub[a, 0]
    work = traj.work[b] - traj.work[a]
    return float(dx / dt), float(work / (mg * dx)), float(np.max(np.abs(traj.u[a:b + 1])))


def controller_cycles(config: Config, cases: Sequence[tuple[str, str, dict[str, Any]]], *,
                      steps: int = 40, tail: int = 10) -> list[ControllerPoint]:
    """Undisturbed limit cycles of ``cases`` = [(label, controller, overrides)]."""
    from rimless.sim import simulate

    mg = config.robot.total_mass * config.robot.g
    out = []
    for label, ctrl, ov in cases:
        cfg = apply_overrides(config, {"controller": ctrl, **ov, "sim.steps": steps,
                                       "sim.duration": None, "sim.disturbance_std_contact": 0.0,
                                       "sim.disturbance_std_hip": 0.0})
        traj = simulate(cfg)
        v, sr, um = _cycle_metrics(traj, tail, mg)
        ok = int(math.isfinite(sr))
        out.append(ControllerPoint(label=label, controller=ctrl, overrides=dict(ov),
                                   disturbed=False, sigma=0.0, n_runs=1, n_ok=ok, speed=v,
                                   sr=sr, max_torque=um))
    return out


def controller_disturbed(config: Config, cases: Sequence[tuple[str, str, dict[str, Any]]], *,
                         sigma: float, seeds: Sequence[int], steps: int = 20
                         ) -> list[ControllerPoint]:
    """Mean SR and speed of ``steps``-step disturbed walks over ``seeds`` (walks that do not
    finish are left out of the means and counted in ``n_ok``)."""
    from rimless.sim import simulate

    out = []
    for label, ctrl, ov in cases:
        srs, vs, ums = [], [], []
        for seed in seeds:
            cfg = apply_overrides(config, {"controller": ctrl, **ov, "sim.steps": steps,
                                           "sim.duration": None, "sim.seed": int(seed),
                                           "sim.disturbance_std_contact": sigma,
                                           "sim.disturbance_std_hip": sigma})
            traj = simulate(cfg)
            s = traj.summary()
            if traj.status == "ok" and s["specific_resistance"] is not None:
                srs.append(float(s["specific_resistance"]))
                vs.append(float(s["speed_mps"]))
                ums.append(float(np.max(np.abs(traj.u))))
        n = len(srs)
        out.append(ControllerPoint(
            label=label, controller=ctrl, overrides=dict(ov), disturbed=True, sigma=sigma,
            n_runs=len(seeds), n_ok=n, speed=float(np.mean(vs)) if n else math.nan,
            sr=float(np.mean(srs)) if n else math.nan,
            max_torque=float(np.max(ums)) if n else math.nan))
    return out


def with_sr_min(config: Config, points: Sequence[ControllerPoint], settings: GaitSettings,
                sols: dict[float, GaitSolution], model: WalkerModel | None = None
                ) -> list[ControllerPoint]:
    """Each point with SR_min at its own speed."""
    from dataclasses import replace

    out = []
    for p in points:
        if not math.isfinite(p.speed):
            out.append(p)
            continue
        sol, _ = sr_min_at(config, p.speed, settings, sols=sols, model=model)
        out.append(replace(p, sr_min=sol.specific_resistance if sol.ok else math.nan,
                           sr_min_status=sol.status))
    return out


@dataclass
class TorquePoint:
    torque_limit: float | None
    sr_min: float
    status: str
    intervals: int
    converged: bool
    max_torque: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def torque_sweep(config: Config, speed: float, limits: Sequence[float | None],
                 settings: GaitSettings, *, guess: Guess | None = None,
                 model: WalkerModel | None = None) -> list[TorquePoint]:
    """SR_min at ``speed`` for each torque limit (None: unbounded; its status is the mesh
    refinement's, "unbounded", and its SR that of the finest mesh, not a minimum)."""
    from dataclasses import replace

    out = []
    for U in limits:
        sol, hist = optimal_gait(config, replace(settings, speed=float(speed), torque_limit=U),
                                 guess=guess, model=model)
        out.append(TorquePoint(torque_limit=U, sr_min=sol.specific_resistance if sol.ok
                               else math.nan, status=hist.status or sol.status,
                               intervals=sol.n_intervals,
                               converged=hist.converged,
                               max_torque=float(np.max(np.abs(sol.u))) if sol.ok
                               else math.nan))
    return out


@dataclass
class Timer:
    t0: float = field(default_factory=time.perf_counter)

    def __call__(self) -> float:
        return time.perf_counter() - self.t0


__all__ = ["ControllerPoint", "FrontierPoint", "Timer", "TorquePoint", "controller_cycles",
           "controller_disturbed", "frontier_curve", "nearest_guess", "sr_min_at",
           "torque_sweep", "with_sr_min"]
