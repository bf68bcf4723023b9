"""Four solvers on one problem: C/GMRES (``nmpc``: single and multiple shooting, with and without
the torque bound ``nmpc.u_max``), impact-aware C/GMRES (``nmpc-hybrid``), IPOPT and FATROP, each
on the smooth discretised OCP of the paper and on the impact-aware one
(:mod:`rimless.control.ocp_hybrid`).

Usage::

    .venv/bin/python benchmarks/bench_solvers.py            # table
    .venv/bin/python benchmarks/bench_solvers.py --json     # one JSON object

For every solver and problem (preset paper-2d, Table III, no disturbance, 20 steps):

* ``update_us``: microseconds per sample (median, p99).  C/GMRES: its generated sample timed in
  the native walk (median over ``--repeats`` walks of each walk's median and p99) and from the
  Python simulator; IPOPT and FATROP: one warm-started solve in the closed loop (Python).
* ``distance``: the relative distance ||U - U*|| / ||U*|| of the input sequence the controller
  applies at a sample to the exact optimum U* of the same problem at the same state and time,
  by samples after an impact (0, 1, 2, 5; "settled": >= 5), median over the walk's impacts.
  U* is IPOPT's (tol 1e-12); for IPOPT's own walk it is FATROP's and for FATROP's IPOPT's, so
  those rows give the agreement of the two exact solvers.  With the bound (``u_max`` = 5 N m,
  active on the cycle) U* is IPOPT's optimum of the bounded problem the controller solves
  (the condensed barrier of :func:`rimless.control.nmpc.walker_ocp`).
* ``SR`` and ``speed``: the closed loop's specific resistance and speed.

IPOPT: single shooting on U (N unknowns, exact Hessian).  FATROP: multiple shooting (states and
inputs per stage, the Euler steps as equality constraints, the hybrid one with the event flag as
a sixth state; ``structure_detection = "auto"``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from typing import Any

import casadi as ca
import numpy as np

from rimless.control.base import ControlAction
from rimless.control.nmpc import (
    NMPCController,
    U1Integrator,
    horizon,
    ocp_parameters,
    walker_ocp,
)
from rimless.control.nmpc_hybrid import HybridNMPCController
from rimless.control.ocp import discrete_cost
from rimless.control.ocp_hybrid import HybridWalkerProblem
from rimless.model import build_model
from rimless.native import simulate_native
from rimless.params import make_config
from rimless.sim import simulate

SINCE = (0, 1, 2, 5)
BOUND = 5.0  # N m: the torque bound of the bounded rows (the unbounded walk peaks at 7.5)
_TOL = 1e-12
# FATROP stops without success at 1e-12 on the shortest horizons of the start (T ~ 2e-4 s)
_TOL_FATROP = 1e-10


class ExactSolver:
    """min_U J(U; xa, T, p) of one discretised problem by IPOPT (single shooting) or FATROP
    (multiple shooting), warm started from its previous solution."""

    def __init__(self, model: Any, N: int, problem: str, plugin: str,
                 params: Any = None) -> None:
        self.N, self.plugin, self.problem = N, plugin, problem
        self.failures = 0  # solves that did not report success (their iterate is used)
        ocp = walker_ocp(model, params)  # with params.u_max: the bounded problem
        hyb = HybridWalkerProblem(ocp, model, N) if problem == "hybrid" else None
        x0, T, p = ca.SX.sym("x0", 5), ca.SX.sym("T"), ca.SX.sym("p", ocp.np)
        self._par = ca.vertcat(x0, T, p)
        if plugin == "ipopt":
            U = ca.SX.sym("U", N)
            J = (hyb.cost if hyb else discrete_cost(ocp, N))(U, x0, T, p)
            self._solver = ca.nlpsol(f"bench_{problem}_ipopt", "ipopt",
                                     {"x": U, "p": self._par, "f": J},
                                     {"ipopt.tol": _TOL, "ipopt.acceptable_tol": 1e-10,
                                      "ipopt.print_level": 0, "ipopt.sb": "yes",
                                      "ipopt.max_iter": 200, "print_time": False})
            self._guess = np.zeros(N)
            self._u_index = np.arange(N)
        else:
            nx = 6 if hyb else 5
            X = [ca.SX.sym(f"x{i}", nx) for i in range(N + 1)]
            Us = [ca.SX.sym(f"u{i}") for i in range(N)]
            w, g, J = [], [], 0
            g.append(X[0] - (ca.vertcat(x0, 0.0) if hyb else x0))
            for i in range(N):
                w += [X[i], Us[i]]
                if hyb:
                    xn, mn, ell = hyb.step_function(i)(X[i][:5], X[i][5], Us[i], T, p)
                    g.append(X[i + 1] - ca.vertcat(xn, mn))
                else:
                    g.append(X[i + 1] - (X[i] + T / N * ocp.dynamics(X[i], Us[i], p)))
                    ell = T / N * ocp.stage_cost(X[i], Us[i], p)
                J += ell
            w.append(X[N])
            J += ocp.terminal_cost(X[N][:5], p)
            gg = ca.vertcat(*g)
            self._solver = ca.nlpsol(f"bench_{problem}_fatrop", "fatrop",
                                     {"x": ca.vertcat(*w), "p": self._par, "f": J, "g": gg},
                                     {"structure_detection": "auto",
                                      "equality": [True] * gg.numel(), "expand": True,
                                      "fatrop.tol": _TOL_FATROP, "fatrop.print_level": 0,
                                      "print_time": False})
            self._guess = np.zeros(ca.vertcat(*w).numel())
            self._u_index = np.arange(N) * (nx + 1) + nx
            # the states of the start: the prediction of the previous U (a feasible start)
            Ug = ca.SX.sym("Ug", N)
            xs, x = [], ca.vertcat(x0, 0.0) if hyb else x0
            for i in range(N):
                xs += [x, Ug[i]]
                if hyb:
                    xn, mn, _ = hyb.step_function(i)(x[:5], x[5], Ug[i], T, p)
                    x = ca.vertcat(xn, mn)
                else:
                    x = x + T / N * ocp.dynamics(x, Ug[i], p)
            xs.append(x)
            self._start = ca.Function("start", [Ug, self._par], [ca.vertcat(*xs)])

    def solve(self, xa: np.ndarray, T: float, p: np.ndarray) -> tuple[np.ndarray, float]:
        if T == 0.0:  # J does not depend on U; the limit T -> 0 of the optimum is U = 0
            return np.zeros(self.N), 0.0
        par = np.concatenate([xa, [T], p])
        start = time.perf_counter()
        if self.plugin == "ipopt":
            sol = self._solver(x0=self._guess, p=par)
        else:
            guess = np.asarray(self._start(self._guess[self._u_index], par)).ravel()
            sol = self._solver(x0=guess, p=par, lbg=0.0, ubg=0.0)
        elapsed = time.perf_counter() - start
        if not self._solver.stats()["success"]:
            self.failures += 1
        self._guess = np.asarray(sol["x"]).ravel()
        return self._guess[self._u_index].copy(), elapsed


class ExactNMPC:
    """NMPC solving the problem exactly at every sample (the u1 handling of ``nmpc``)."""

    def __init__(self, model: Any, params: Any, problem: str, plugin: str) -> None:
        self.name, self.period, self.n_u = f"{plugin}-{problem}", params.dt, 1
        self.params, self.p, self.hz = params, ocp_parameters(params), horizon(params)
        self.solver = ExactSolver(model, params.N, problem, plugin)
        self._u1 = U1Integrator(params)
        self.U = np.zeros(params.N)

    @property
    def u1(self) -> float:
        return self._u1.u1

    def reset(self, t0: float, x0: np.ndarray) -> None:
        self._t0, self._u1.u1 = float(t0), 0.0

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        xa = self._u1.augment(x).copy()
        self.U, elapsed = self.solver.solve(xa, float(self.hz.length(t - self._t0)), self.p)
        u, du = self._u1.apply(float(self.U[0]))
        return ControlAction(u=u, du=du, update_s=elapsed)


def _recorded_walk(cfg: Any, ctrl: Any) -> tuple[Any, list[tuple]]:
    samples: list[tuple] = []
    inner = ctrl.update

    def rec(t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        samples.append((t, np.append(x, ctrl.u1), np.asarray(ctrl.U, float).copy(), impact))
        act = inner(t, x, impact=impact)
        if isinstance(ctrl, ExactNMPC):  # its applied U is the one it just solved
            samples[-1] = (*samples[-1][:2], ctrl.U.copy(), impact)
        return act

    ctrl.update = rec
    return simulate(cfg, controller=ctrl), samples


def _distances(samples: list[tuple], ref: ExactSolver, p: np.ndarray, hz: Any
               ) -> dict[str, float]:
    rel, since, k = [], [], 10**6
    for t, xa, U, impact in samples:
        k = 0 if impact else k + 1
        U_opt, _ = ref.solve(xa, float(hz.length(t)), p)
        if t == 0.0:
            continue
        rel.append(np.linalg.norm(U - U_opt) / max(np.linalg.norm(U_opt), 1e-300))
        since.append(k)
    r, s = np.asarray(rel), np.asarray(since)
    out = {str(j): float(np.median(r[s == j])) for j in SINCE}
    out["settled"] = float(np.median(r[s >= 5]))
    out["settled_p90"] = float(np.percentile(r[s >= 5], 90))
    out["max"] = float(r.max())
    return out


def _loadavg() -> list[str]:
    with open("/proc/loadavg") as fh:
        return fh.read().split()[:3]


def _pct(a: np.ndarray) -> dict[str, float]:
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99))}


def run(repeats: int = 5, dt: float | None = None) -> dict[str, Any]:
    """The table.  ``dt``: instead, only the C/GMRES rows of the smooth and bounded problems
    with the sample period nmpc.dt = dt and zeta = 1 / dt (the paper: 5 ms, 200 1/s)."""
    period = {} if dt is None else {"nmpc.dt": dt, "nmpc.zeta": 1.0 / dt}
    base = make_config("paper-2d", {"controller": "nmpc", **period})
    model = build_model(base.model, base.robot, base.ground)
    params, p, hz = base.nmpc, ocp_parameters(base.nmpc), horizon(base.nmpc)
    refs = {(prob, plug): ExactSolver(model, params.N, prob, plug)
            for prob in ("smooth", "hybrid") for plug in ("ipopt", "fatrop")}
    bounded_ref = ExactSolver(model, params.N, "smooth", "ipopt",
                              dataclasses.replace(params, u_max=BOUND))
    rows: dict[str, Any] = {}
    for name, prob in (("nmpc", "smooth"), ("nmpc-multiple", "smooth"),
                       ("nmpc-bounded", "bounded"), ("nmpc-multiple-bounded", "bounded"),
                       ("nmpc-hybrid", "hybrid"))[:4 if dt else 5]:
        sets = {"nmpc.shooting": "multiple" if "multiple" in name else "single", **period}
        if prob == "bounded":
            sets["nmpc.u_max"] = BOUND
        cfg = make_config("paper-2d", {"controller": name.split("-multiple")[0]
                                       .replace("-bounded", ""), **sets})
        ctrl = (HybridNMPCController(model, params) if name == "nmpc-hybrid" else
                NMPCController(model, cfg.nmpc))
        walk, samples = _recorded_walk(cfg, ctrl)
        samples = [(t, xa, U[:params.N], imp) for t, xa, U, imp in samples]  # du1 only
        ref = bounded_ref if prob == "bounded" else refs[(prob, "ipopt")]
        s = walk.summary()
        simulate_native(cfg)  # compile / load
        nat = [simulate_native(cfg).summary()["controller_update_us"] for _ in range(repeats)]
        py = simulate(cfg).summary()["controller_update_us"]
        rows[name] = {
            "problem": prob, "status": s["status"], "steps": s["steps"],
            "SR": s["specific_resistance"], "speed": s["speed_mps"],
            "torso_rms": s["torso_rms_error_rad"],
            "update_us": {"native_median": float(np.median([u["median"] for u in nat])),
                          "native_p99": float(np.median([u["p99"] for u in nat])),
                          "python_median": py["median"], "python_p99": py["p99"]},
            "distance": _distances(samples, ref, p, hz),
            "reference_failures": ref.failures}
    for prob in () if dt else ("smooth", "hybrid"):
        for plug, other in (("ipopt", "fatrop"), ("fatrop", "ipopt")):
            ctrl = ExactNMPC(model, params, prob, plug)
            times: list[float] = []
            inner = ctrl.update

            def timed(t: float, x: np.ndarray, *, impact: bool = False, inner: Any = inner,
                      times: list[float] = times) -> ControlAction:
                act = inner(t, x, impact=impact)
                times.append(act.update_s)
                return act

            ctrl.update = timed
            walk, samples = _recorded_walk(base, ctrl)
            s = walk.summary()
            rows[f"{plug}-{prob}"] = {
                "problem": prob, "status": s["status"], "steps": s["steps"],
                "SR": s["specific_resistance"], "speed": s["speed_mps"],
                "torso_rms": s["torso_rms_error_rad"],
                "update_us": {"python_" + k: v * 1e6 for k, v in
                              _pct(np.asarray(times)).items()},
                "distance": _distances(samples, refs[(prob, other)], p, hz),
                "failures": ctrl.solver.failures,
                "reference_failures": refs[(prob, other)].failures}
    return {"loadavg": _loadavg(), "cpus": os.cpu_count(),
            "rows": rows}


VARIANTS: dict[str, dict[str, Any]] = {
    "hybrid prediction alone, GMRES from dU = 0 (default)": {},
    "hybrid prediction alone, GMRES warm started from the previous dU": {"warm_start": True},
    "warm started, dU reset to 0 at the impact": {"warm_start": True, "impact_reset_dU": True},
    "1 Newton step at the impact": {"impact_newton": 1},
    "2 Newton steps at the impact": {"impact_newton": 2},
}


def impact_variants() -> dict[str, Any]:
    """What to do with U and its warm start dU at the real impact (controller nmpc-hybrid):
    distance of the applied U to the exact optimum by samples after an impact, SR, speed and
    the update time of each variant's generated sample (called from the Python simulator)."""
    from rimless.control.nmpc_hybrid import impact_correction_function

    base = make_config("paper-2d", {"controller": "nmpc-hybrid"})
    model = build_model(base.model, base.robot, base.ground)
    params, p, hz = base.nmpc, ocp_parameters(base.nmpc), horizon(base.nmpc)
    ref = ExactSolver(model, params.N, "hybrid", "ipopt")
    out: dict[str, Any] = {}
    for label, kw in VARIANTS.items():
        ctrl = HybridNMPCController(model, params, **kw)
        newton = (impact_correction_function(ctrl.solver, kw["impact_newton"])
                  if kw.get("impact_newton") else None)
        walk, samples = _recorded_walk(base, ctrl)
        if newton is not None:  # the U applied at an impact sample is the corrected one
            samples = [(t, xa, np.asarray(newton(t, xa, U, p)).ravel() if imp else U, imp)
                       for t, xa, U, imp in samples]
        s = walk.summary()
        out[label] = {"SR": s["specific_resistance"], "speed": s["speed_mps"],
                      "torso_rms": s["torso_rms_error_rad"], "status": s["status"],
                      "steps": s["steps"],
                      "update_us_python_median": s["controller_update_us"]["median"],
                      "distance": _distances(samples, ref, p, hz)}
    out["loadavg"] = _loadavg()
    return out


PAIRED_KEYS = ("specific_resistance", "speed_mps", "torso_rms_error_rad")


def paired(seeds: range = range(1, 21), sigma: float = 2.733,
           controllers: tuple[str, str] = ("nmpc", "nmpc-hybrid")) -> dict[str, Any]:
    """Both controllers on the same disturbance sequences (native walks, seeds paired): per
    controller the mean and the 95% interval of each metric over the seeds that walked, and
    the per-seed difference (second minus first) with its 95% interval and sign count."""
    from scipy import stats

    walks: dict[str, list[dict[str, Any]]] = {c: [] for c in controllers}
    for c in controllers:
        for seed in seeds:
            cfg = make_config("paper-2d", {"controller": c, "sim.disturbance_std_contact": sigma,
                                           "sim.disturbance_std_hip": sigma, "sim.seed": seed})
            walks[c].append(simulate_native(cfg).summary())

    def ci(a: np.ndarray) -> list[float]:
        m, h = float(np.mean(a)), float(stats.sem(a) * stats.t.ppf(0.975, a.size - 1))
        return [m, m - h, m + h]

    ok = [all(walks[c][i]["status"] == "ok" for c in controllers) for i in range(len(seeds))]
    out: dict[str, Any] = {"sigma": sigma, "seeds": [seeds.start, seeds.stop - 1],
                           "walked": {c: sum(w["status"] == "ok" for w in walks[c])
                                      for c in controllers},
                           "paired_walked": int(sum(ok)), "metrics": {}}
    for k in PAIRED_KEYS:
        a = np.array([w[k] for w, o in zip(walks[controllers[0]], ok, strict=True) if o])
        b = np.array([w[k] for w, o in zip(walks[controllers[1]], ok, strict=True) if o])
        d = b - a
        out["metrics"][k] = {controllers[0]: ci(a), controllers[1]: ci(b), "difference": ci(d),
                             "p_paired_t": float(stats.ttest_rel(b, a).pvalue),
                             "second_lower": int((d < 0).sum()), "n": int(d.size)}
    out["loadavg"] = _loadavg()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=5, help="native walks per C/GMRES row")
    ap.add_argument("--paired", action="store_true",
                    help="instead: nmpc against nmpc-hybrid under the calibrated disturbance "
                         "(sigma = 2.733 N m, seeds 1-20, paired)")
    ap.add_argument("--dt", type=float, default=None,
                    help="instead: the C/GMRES rows only, at this sample period [s] with "
                         "zeta = 1/dt")
    ap.add_argument("--impact-variants", action="store_true",
                    help="instead: what nmpc-hybrid does with U and dU at the real impact")
    args = ap.parse_args()
    if args.impact_variants:
        print(json.dumps(impact_variants(), indent=1))
        return
    if args.paired:
        print(json.dumps(paired(), indent=1))
        return
    res = run(args.repeats, args.dt)
    if args.json:
        print(json.dumps(res, indent=1))
        return
    print(f"load average {' '.join(res['loadavg'])}")
    print(f"{'solver':16s} {'problem':7s} {'us med':>8s} {'us p99':>8s} "
          + " ".join(f"{'d' + str(j):>8s}" for j in SINCE) + f" {'settled':>8s} {'SR':>7s} "
          f"{'speed':>6s}")
    for name, r in res["rows"].items():
        u = r["update_us"]
        med, p99 = u.get("native_median", u["python_median"]), u.get("native_p99",
                                                                      u["python_p99"])
        d = r["distance"]
        print(f"{name:16s} {r['problem']:7s} {med:8.2f} {p99:8.2f} "
              + " ".join(f"{d[str(j)]:8.2e}" for j in SINCE)
              + f" {d['settled']:8.2e} {r['SR']:7.4f} {r['speed']:6.3f}")


if __name__ == "__main__":
    main()
