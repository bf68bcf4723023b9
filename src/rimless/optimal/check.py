"""One optimal gait with the checks that cannot be faked: the energy balance over the step, the
replay in the hybrid simulator, a second start.  :func:`gait_with_checks` is what
``rimless optimal-gait`` prints."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rimless.model import WalkerModel, build_model
from rimless.optimal.collocation import GaitSettings, GaitSolution, MeshHistory, optimal_gait
from rimless.optimal.replay import ReplayResult, replay
from rimless.params import Config

#: weak torso feedback of the multi-step replay (the open-loop playback of an optimal gait is
#: unstable: the torso is an inverted pendulum); Kp [N m/rad], Kd [N m s/rad]
REPLAY_KP, REPLAY_KD = 20.0, 2.0


@dataclass(frozen=True)
class EnergyBalance:
    """Energy over one optimal step, each term computed on its own.

    ``net_work``: int u1 (dtheta2 - dtheta1) dt (every input's power) from the collocation
    points; ``impact_loss``:
    T(x-) - T(x+) from the model's energy function before and after the impact map;
    ``pe_released``: the drop of the potential energy M g z over the step, from the world
    heights of hub and torso at the start of the step and at the start of the next one (the
    stance foot moved by the front foot's offset); ``absolute_work``: SR M g D."""

    net_work: float
    impact_loss: float
    pe_released: float
    absolute_work: float
    negative_work: float

    @property
    def balance_error(self) -> float:
        """net work - (impact loss - PE released): zero for a periodic step."""
        return self.net_work - (self.impact_loss - self.pe_released)

    def as_dict(self) -> dict[str, float]:
        return {"net_work_j": self.net_work, "impact_loss_j": self.impact_loss,
                "pe_released_j": self.pe_released, "absolute_work_j": self.absolute_work,
                "negative_work_j": self.negative_work, "balance_error_j": self.balance_error}


def energy_balance(model: WalkerModel, sol: GaitSolution) -> EnergyBalance:
    x_minus = sol.x[-1]
    res = model.impact(x_minus)
    T_minus = float(model.energy(x_minus)[0])
    T_plus = float(model.energy(res.x_plus)[0])
    n_q = model.n_x // 2

    if getattr(model, "has_torso", False):
        r = model.robot

        def pe(x: np.ndarray, foot: np.ndarray) -> float:
            q = x[:n_q]
            hub = foot + np.asarray(model.hub(q)).ravel()
            torso = foot + np.asarray(model.torso_com(q)).ravel()
            return r.m1 * r.g * hub[1] + r.m2 * r.g * torso[1]
    else:
        def pe(x: np.ndarray, foot: np.ndarray) -> float:
            # the stance energy V(x) is measured from the stance foot: add M g of its height
            return float(model.energy(x)[1]) + sol.total_mass * sol.g * float(foot[1])

    foot0 = np.zeros(2)
    foot1 = foot0 + res.foot_shift
    pe0 = pe(sol.x[0], foot0)
    pe1 = pe(res.x_plus, foot1)
    mgD = sol.total_mass * sol.g * sol.step_length
    return EnergyBalance(net_work=sol.net_work(), impact_loss=T_minus - T_plus,
                         pe_released=pe0 - pe1, absolute_work=sol.specific_resistance * mgD,
                         negative_work=sol.negative_work())


@dataclass
class CheckedGait:
    """An optimal gait, its mesh history, energy balance and replays."""

    solution: GaitSolution
    mesh: MeshHistory
    balance: EnergyBalance | None
    replay_open: ReplayResult | None  # one step, open loop
    replay_closed: ReplayResult | None  # several steps with the weak torso feedback
    second: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``rimless optimal-gait --json``.

        ``status``: the mesh refinement's verdict (:class:`MeshHistory`): "ok", "unbounded" or
        "not_converged" (the torque peak diverges under refinement: the numbers are those of the
        finest mesh, not an optimum; ``reason`` says what was observed), "infeasible" or
        "failed" (``solver_status`` says why)."""
        sol = self.solution
        s = sol.summary()
        out: dict[str, Any] = {
            "status": self.mesh.status or sol.status,
            "reason": self.mesh.reason or None, "solver_status": sol.solver_status,
            "speed_mps": s["speed_mps"] if sol.ok else sol.settings.speed,
            "speed_fixed": sol.settings.speed is not None,
            "specific_resistance": s["specific_resistance"] if sol.ok else None,
            "period_s": s["period_s"] if sol.ok else None,
            "step_length_m": s["step_length_m"] if sol.ok else None,
            "torque_limit_nm": sol.settings.torque_limit,
            "torso_bounds_rad": list(sol.settings.torso_bounds),
            "max_abs_torque_nm": s["max_abs_torque_nm"],
            "max_defect": s["max_defect"] if sol.ok else None,
            "periodicity_error": s["periodicity_error"] if sol.ok else None,
            "mesh": {**self.mesh.as_dict(), "degree": sol.degree},
            "energy": self.balance.as_dict() if self.balance else None,
            "replay": None, "solve_wall_s": self.extra.get("solve_wall_s"),
        }
        if self.replay_open is not None:
            o, c = self.replay_open, self.replay_closed
            rel = (o.specific_resistance - sol.specific_resistance) / sol.specific_resistance
            out["replay"] = {
                "specific_resistance": _num(o.specific_resistance),
                "sr_rel_diff": _num(rel), "periodicity_error": _num(o.periodicity_error),
                "status": o.status,
                "closed_loop": c.as_dict() if c is not None else None,
            }
        if self.second is not None:
            out["second_start"] = self.second
        out["x0"] = sol.x[0].tolist() if sol.ok else None
        return out


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def gait_with_checks(config: Config, settings: GaitSettings, *, start: str = "ozc",
                     replay_steps: int = 20, second_start: str | None = None,
                     mesh_tol: float = 5e-3) -> CheckedGait:
    """Solve (with mesh refinement), then the energy balance and the replays; with
    ``second_start`` ("nmpc" or "ozc") the same problem from that controller's cycle."""
    import time

    model = build_model(config.model, config.robot, config.ground)
    t0 = time.perf_counter()
    sol, hist = optimal_gait(config, settings, start=start, mesh_tol=mesh_tol, model=model)
    wall = time.perf_counter() - t0
    out = CheckedGait(solution=sol, mesh=hist, balance=None, replay_open=None,
                      replay_closed=None, extra={"solve_wall_s": wall})
    if not sol.ok:
        return out
    out.balance = energy_balance(model, sol)
    out.replay_open = replay(config, sol, steps=1, model=model)
    if replay_steps > 1:
        out.replay_closed = replay(config, sol, steps=replay_steps, kp=REPLAY_KP,
                                   kd=REPLAY_KD, model=model)
    if second_start is not None:
        sol2, hist2 = optimal_gait(config, settings, start=second_start, mesh_tol=mesh_tol,
                                   model=model)
        out.second = {"start": second_start, "status": hist2.status or sol2.status,
                      "specific_resistance": _num(sol2.specific_resistance),
                      "intervals": sol2.n_intervals,
                      "sr_rel_diff": _num((sol2.specific_resistance - sol.specific_resistance)
                                          / sol.specific_resistance),
                      "max_state_diff": _num(float(np.max(np.abs(sol2.x[0] - sol.x[0]))))
                      if sol2.n_intervals == sol.n_intervals else None}
    return out


__all__ = ["REPLAY_KD", "REPLAY_KP", "CheckedGait", "EnergyBalance", "energy_balance",
           "gait_with_checks"]
