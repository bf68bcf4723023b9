"""Replaying an optimal gait in rimless' own hybrid simulator (:func:`rimless.sim.run`).

:class:`PlaybackController` plays the optimal torque of each collocation interval back as a
zero-order hold with the control period h = T / N, indexed by the time since its reset, plus an
optional weak PD feedback on the torso towards the optimal node states:

    u = u*_k + kp (theta2*_k - theta2) + kd (dtheta2*_k - dtheta2),   k = round((t - t0) / h).

:func:`replay` walks step by step: each step is one :func:`rimless.sim.run` call with
``steps = 1`` started at the previous touchdown (time, state and stance foot), so the control
samples fall on the collocation nodes of every step, whatever clock the simulator runs (the
guard, the impact map, the integration and the work integral are the simulator's).  The SR
is computed from the simulator's own work integral and hub positions over the whole replay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rimless.control.base import ControlAction
from rimless.hybrid import WalkerHybridSystem
from rimless.model import WalkerModel, build_model
from rimless.optimal.collocation import GaitSolution, torso_coordinate
from rimless.params import Config
from rimless.sim import run


class PlaybackController:
    """The optimal gait's torque, interval by interval, with optional torso feedback."""

    name = "optimal-playback"

    def __init__(self, sol: GaitSolution, *, kp: float = 0.0, kd: float = 0.0,
                 torque_limit: float | None = None, torso: int | None = 1) -> None:
        self.u_ff = np.asarray(sol.u, float)
        self.x_ref = np.asarray(sol.x, float)
        self.period = sol.period / sol.n_intervals
        self.n_u = 1 if self.u_ff.ndim == 1 else self.u_ff.shape[1]
        self.kp, self.kd = float(kp), float(kd)
        self.limit = torque_limit
        self.t0 = 0.0
        self._zero = np.zeros(self.n_u)
        # a robot with several inputs: the torso feedback as the smallest inputs that give it
        # as the torque on the torso coordinate, B[torso]^T / |B[torso]|^2 (one input: 1)
        self._torso = torso
        self._n_q = self.x_ref.shape[1] // 2
        if sol.B is not None and torso is not None:
            row = np.asarray(sol.B, float)[torso]
            self._split = row / float(row @ row)
        else:
            self._split = None

    def reset(self, t0: float, x0: np.ndarray) -> None:
        self.t0 = float(t0)

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        k = int(round((t - self.t0) / self.period))
        k = min(max(k, 0), len(self.u_ff) - 1)
        ref = self.x_ref[k]
        if self.n_u == 1:
            u = self.u_ff[k] + self.kp * (ref[1] - x[1]) + self.kd * (ref[3] - x[3])
            if self.limit is not None:
                u = min(max(u, -self.limit), self.limit)
            return ControlAction(u=np.array([u]), du=self._zero)
        u = np.array(self.u_ff[k], float)
        if self._split is not None and (self.kp or self.kd):
            j, nq = self._torso, self._n_q
            u = u + self._split * (self.kp * (ref[j] - x[j]) + self.kd * (ref[nq + j] - x[nq + j]))
        if self.limit is not None:
            u = np.clip(u, -self.limit, self.limit)
        return ControlAction(u=u, du=self._zero)


@dataclass
class ReplayResult:
    """The replayed walk: per-step post-impact states, the simulator's SR and speed."""

    steps: int
    status: str
    reason: str
    specific_resistance: float
    speed: float
    period: float
    x_plus: np.ndarray  # (steps, 4) post-impact state after each step
    periodicity_error: float  # max |x+ after step 1 - x*(0)| (open-loop, one step)
    drift: float  # max |x+ after the last step - x*(0)|
    sr_first_step: float
    kp: float
    kd: float
    t: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    x: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 4)))
    u: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def as_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"steps": self.steps, "status": self.status, "reason": self.reason,
                "specific_resistance": num(self.specific_resistance),
                "speed_mps": num(self.speed), "period_s": num(self.period),
                "periodicity_error": num(self.periodicity_error), "drift": num(self.drift),
                "sr_first_step": num(self.sr_first_step), "feedback_kp": self.kp,
                "feedback_kd": self.kd}


def replay(config: Config, sol: GaitSolution, *, steps: int = 1, kp: float = 0.0,
           kd: float = 0.0, model: WalkerModel | None = None) -> ReplayResult:
    """Walk ``steps`` steps of the optimal gait in the simulator (undisturbed) from x*(0)."""
    model = model or build_model(config.model, config.robot, config.ground)
    system = WalkerHybridSystem(model)
    ctrl = PlaybackController(sol, kp=kp, kd=kd, torque_limit=sol.settings.torque_limit,
                              torso=torso_coordinate(model))
    sim = replace(config.sim, steps=1, duration=None, disturbance_std_contact=0.0,
                  disturbance_std_hip=0.0, max_duration=max(10.0, 5 * sol.period))
    x = np.asarray(sol.x[0], float)
    t0, foot = 0.0, np.zeros(2)
    work, hub0, hub1 = 0.0, None, None
    xp, ts, xs, us = [], [], [], []
    status, reason, sr1 = "ok", "", float("nan")
    mg = sol.total_mass * sol.g
    for k in range(steps):
        traj = run(system, ctrl, x0=x, sim=sim, t0=t0, foot0=foot)
        if hub0 is None:
            hub0 = traj.hub[0, 0]
        ts.append(traj.t)
        xs.append(traj.x)
        us.append(traj.u[:, 0] if traj.u.shape[1] == 1 else traj.u)
        work += float(traj.work[-1] - traj.work[0])
        if traj.status != "ok" or not traj.impacts:
            status, reason = str(traj.status), traj.reason or "no touchdown"
            break
        imp = traj.impacts[-1]
        hub1 = traj.hub[-1, 0]
        if k == 0:
            adv = float(traj.hub[-1, 0] - traj.hub[0, 0])
            sr1 = float(traj.work[-1] - traj.work[0]) / (mg * adv) if adv > 0 else math.nan
        x, t0, foot = imp.x_plus.copy(), float(imp.t), imp.foot.copy()
        xp.append(x)
    n = len(xp)
    dur = t0
    dist = float(hub1 - hub0) if (hub1 is not None and hub0 is not None) else math.nan
    speed = dist / dur if n and dur > 0 else math.nan
    sr = work / (mg * dist) if n and dist > 0 else math.nan
    xp_arr = np.array(xp).reshape(-1, model.n_x)
    x0 = np.asarray(sol.x[0])
    per = float(np.max(np.abs(xp_arr[0] - x0))) if n else math.nan
    drift = float(np.max(np.abs(xp_arr[-1] - x0))) if n else math.nan
    return ReplayResult(steps=n, status=status, reason=reason, specific_resistance=sr,
                        speed=speed, period=dur / n if n else math.nan, x_plus=xp_arr,
                        periodicity_error=per, drift=drift, sr_first_step=sr1, kp=kp, kd=kd,
                        t=np.concatenate(ts), x=np.vstack(xs), u=np.concatenate(us))


__all__ = ["PlaybackController", "ReplayResult", "replay"]
