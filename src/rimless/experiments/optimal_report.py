"""Outputs of the energy-optimal gaits: one gait (``rimless optimal-gait --out``), the
efficiency frontier study and its report (``rimless optimal-gait frontier``), and the
reference section of ``rimless reproduce 2d`` (SR_min at the paper's walking speed and every
controller's SR as a ratio to it).

The computations are :mod:`rimless.optimal`'s; this module runs them, writes the files
(atomically, :mod:`rimless.outputs`) and renders Markdown from the results.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rimless.optimal.check import CheckedGait
from rimless.optimal.collocation import GaitSettings, GaitSolution, optimal_gait
from rimless.optimal.frontier import (
    ControllerPoint,
    FrontierPoint,
    TorquePoint,
    controller_cycles,
    controller_disturbed,
    frontier_curve,
    torque_sweep,
    with_sr_min,
)
from rimless.outputs import atomic_write_bytes, atomic_write_text, fmt, write_csv, write_json
from rimless.params import Config

#: speeds of the frontier [m/s]
FRONTIER_SPEEDS = tuple(round(0.40 + 0.05 * i, 2) for i in range(15))  # 0.40 .. 1.10
#: torso angles of the OZC cycles on the frontier figure (the lean sets OZC's speed) [rad]
OZC_THETA2D = (0.20, 0.25, 0.30, 0.35, 0.40, 0.45, 0.50)
#: NMPC input weights on the frontier figure
NMPC_R = (0.01, 0.045, 0.1, 0.5)
#: torque limits of the torque sweep at the paper speed [N m] (None: unbounded)
TORQUE_LIMITS: tuple[float | None, ...] = (5.0, 10.0, 15.0, 20.0, 30.0, None)
#: the disturbance sigma of the paper-2d study [N m], as calibrated by ``rimless reproduce 2d``
#: (docs/paper-notes.md); ``rimless optimal-gait frontier --sigma`` overrides it
PAPER_SIGMA = 2.733

TRAJ_COLUMNS = ["t_s", "theta1_rad", "theta2_rad", "dtheta1_rad_s", "dtheta2_rad_s", "u1_nm"]


# ------------------------------------------------------------------------------ one gait
def columns_inputs(sol: GaitSolution) -> int:
    """The number of inputs of an optimal gait."""
    return 1 if np.ndim(sol.u) == 1 else int(np.shape(sol.u)[1])


def trajectory_columns(sol: GaitSolution) -> list[str]:
    """The CSV columns of an optimal gait: time, the coordinates [rad], their rates [rad/s],
    the inputs [N m] (the paper's robot: :data:`TRAJ_COLUMNS`)."""
    names = list(sol.state_names)
    n_q = len(names) // 2
    return (["t_s"] + [f"{n}_rad" for n in names[:n_q]] + [f"{n}_rad_s" for n in names[n_q:]]
            + [f"u{i + 1}_nm" for i in range(columns_inputs(sol))])


def write_gait(out: Path, checked: CheckedGait) -> list[str]:
    """``gait.csv`` (the collocation polynomial, dense), ``gait_nodes.csv``, ``gait.npz``,
    ``gait.json`` and ``fig_optimal_gait.png`` into ``out``; the names written."""
    from rimless.viz import optimal_figs

    sol = checked.solution
    summary = checked.summary()
    write_json(out / "gait.json", summary)
    names = ["gait.json"]
    if not sol.ok:
        return names
    t, x, u = sol.dense(10)
    columns = trajectory_columns(sol)
    write_csv(out / "gait.csv", columns, np.column_stack([t, x, u]).tolist())
    u_nodes = np.vstack([sol.u.reshape(len(sol.u), -1), np.full((1, columns_inputs(sol)), np.nan)])
    write_csv(out / "gait_nodes.csv", columns,
              np.column_stack([sol.t, sol.x, u_nodes]).tolist())
    buf = io.BytesIO()
    np.savez_compressed(buf, t=sol.t, x=sol.x, u=sol.u, xc=sol.xc, tau=sol.tau, pp=sol.pp,
                        pm=sol.pm, period=sol.period, speed=sol.speed,
                        specific_resistance=sol.specific_resistance)
    atomic_write_bytes(out / "gait.npz", buf.getvalue())
    names += ["gait.csv", "gait_nodes.csv", "gait.npz"]
    rp = checked.replay_open
    optimal_figs.gait(out / "fig_optimal_gait.png", t, x, u, names=sol.state_names,
                      replay=(rp.t[:-1], rp.x[:-1], rp.u[:-1]) if rp is not None else None,
                      torque_limit=sol.settings.torque_limit,
                      title=f"Optimal step: v = {sol.speed:.3f} m/s, SR = "
                            f"{sol.specific_resistance:.4f}, "
                            f"|u{'1' if columns_inputs(sol) == 1 else ''}| <= "
                            f"{sol.settings.torque_limit} N m")
    names.append("fig_optimal_gait.png")
    return names


# ------------------------------------------------------------------------------ frontier
@dataclass
class FrontierStudy:
    """Everything the frontier report shows."""

    settings: GaitSettings
    curve: list[FrontierPoint]
    controllers: list[ControllerPoint]
    torque: list[TorquePoint]
    paper_speed: float
    sr_min_paper: float
    sigma: float
    seeds: tuple[int, ...]
    timings: dict[str, float] = field(default_factory=dict)
    checked: CheckedGait | None = None


def frontier_study(config: Config, *, speeds: Sequence[float] = FRONTIER_SPEEDS,
                   settings: GaitSettings | None = None, sigma: float = PAPER_SIGMA,
                   seeds: Sequence[int] = tuple(range(1, 11)),
                   ozc_theta2d: Sequence[float] = OZC_THETA2D, nmpc_r: Sequence[float] = NMPC_R,
                   torque_limits: Sequence[float | None] = TORQUE_LIMITS,
                   nmpc: bool = True, log: Callable[[str], None] | None = None
                   ) -> FrontierStudy:
    """SR_min over ``speeds``, the controllers (undisturbed cycles; disturbed means over
    ``seeds`` at ``sigma`` when seeds are given), SR_min at each controller's speed, the
    torque sweep at the paper speed, and the checked gait at the paper speed."""
    from rimless.optimal.check import gait_with_checks
    from rimless.sim import simulate

    s = settings or GaitSettings()
    tm: dict[str, float] = {}
    t0 = time.perf_counter()
    paper = simulate(config.replace(controller="ozc"))
    paper_speed = float(paper.summary()["speed_mps"])
    curve, sols = frontier_curve(config, speeds, s, log=log)
    tm["frontier_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cases = [(f"OZC theta2d={th:g}", "ozc", {"ozc.theta2d": th}) for th in ozc_theta2d]
    if nmpc:
        cases += [(f"NMPC R={r:g}", "nmpc", {"nmpc.R": r}) for r in nmpc_r]
    ctrl = controller_cycles(config, cases)
    if seeds:
        dcases = [("OZC paper gains", "ozc", {})]
        if nmpc:
            dcases += [(f"NMPC R={r:g}", "nmpc", {"nmpc.R": r}) for r in nmpc_r]
        ctrl += controller_disturbed(config, dcases, sigma=sigma, seeds=seeds)
    tm["controllers_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ctrl = with_sr_min(config, ctrl, s, sols)
    tm["sr_min_at_controllers_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    checked = gait_with_checks(config, replace(s, speed=paper_speed), second_start="nmpc"
                               if nmpc else None)
    tm["paper_speed_gait_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    from rimless.optimal.collocation import guess_from_solution

    g = guess_from_solution(checked.solution) if checked.solution.ok else None
    torque = torque_sweep(config, paper_speed, torque_limits, s, guess=g)
    tm["torque_sweep_s"] = time.perf_counter() - t0
    return FrontierStudy(settings=s, curve=curve, controllers=ctrl, torque=torque,
                         paper_speed=paper_speed,
                         sr_min_paper=checked.solution.specific_resistance,
                         sigma=sigma, seeds=tuple(seeds), timings=tm, checked=checked)


CURVE_COLUMNS = ["speed", "sr_min", "status", "solver_status", "period", "step_length",
                 "intervals", "rel_change", "converged", "net_work", "negative_work",
                 "max_torque", "wall_s"]
CTRL_COLUMNS = ["label", "controller", "overrides", "disturbed", "sigma", "n_runs", "n_ok",
                "speed", "sr", "max_torque", "sr_min", "sr_min_status", "ratio"]
TORQUE_COLUMNS = ["torque_limit", "sr_min", "status", "intervals", "converged", "max_torque"]


def write_frontier(out: Path, st: FrontierStudy) -> list[str]:
    """frontier.csv, controllers.csv, torque_sweep.csv, frontier.json, the figures, the gait
    at the paper speed and report.md into ``out``; the names written."""
    from rimless.viz import optimal_figs

    curve = [p.as_dict() for p in st.curve]
    ctrl = [c.as_dict() for c in st.controllers]
    torque = [t.as_dict() for t in st.torque]
    write_csv(out / "frontier.csv", CURVE_COLUMNS, [[r[c] for c in CURVE_COLUMNS]
                                                    for r in curve])
    write_csv(out / "controllers.csv", CTRL_COLUMNS, [[r[c] for c in CTRL_COLUMNS]
                                                      for r in ctrl])
    write_csv(out / "torque_sweep.csv", TORQUE_COLUMNS, [[r[c] for c in TORQUE_COLUMNS]
                                                         for r in torque])
    write_json(out / "frontier.json", _finite({
        "torque_limit_nm": st.settings.torque_limit, "paper_speed_mps": st.paper_speed,
        "sr_min_paper_speed": st.sr_min_paper, "sigma_nm": st.sigma, "seeds": list(st.seeds),
        "curve": curve, "controllers": ctrl, "torque_sweep": torque, "timings": st.timings}),
        default=_json_default)
    names = ["frontier.csv", "controllers.csv", "torque_sweep.csv", "frontier.json"]
    ok = [p for p in curve if p["status"] == "ok"]
    optimal_figs.frontier(out / "fig_frontier.png", ok, ctrl,
                          title=f"Efficiency frontier, |u1| <= {st.settings.torque_limit} N m"
                                + (f"; disturbed: sigma {st.sigma:g} N m, {len(st.seeds)} "
                                   "seeds" if st.seeds else ""))
    names.append("fig_frontier.png")
    if st.checked is not None:
        names += write_gait(out, st.checked)
    atomic_write_text(out / "report.md", frontier_report(st, names))
    names.append("report.md")
    return names


def _finite(o: Any) -> Any:
    """``o`` with NaN/inf floats as None (strict JSON)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    return o


def _json_default(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)


def frontier_report(st: FrontierStudy, files: Sequence[str]) -> str:
    s = st.settings
    L = ["# Energy-optimal periodic gaits: the efficiency frontier\n",
         f"Generated by `rimless optimal-gait frontier`.  Torque limit |u1| <= "
         f"{s.torque_limit} N m, torso bounds {list(s.torso_bounds)} rad, Legendre collocation "
         f"of degree {s.degree}, intervals doubled from {s.n_intervals} until SR changes by "
         "< 0.5%.\n",
         f"**SR_min at the paper's walking speed** (the OZC paper-2d walk, "
         f"{st.paper_speed:.4f} m/s): **{fmt(st.sr_min_paper, '.4f')}**.\n",
         "## SR_min against speed\n", "| speed [m/s] | SR_min | period [s] | intervals | "
         "last change | negative work [J] | max abs u1 [N m] | status |",
         "|---|---|---|---|---|---|---|---|"]
    for p in st.curve:
        L.append(f"| {p.speed:.2f} | {fmt(p.sr_min, '.4f')} | {fmt(p.period, '.4f')} | "
                 f"{p.intervals} | {fmt(p.rel_change, '.1e')} | {fmt(p.negative_work, '.4f')}"
                 f" | {fmt(p.max_torque, '.2f')} | {p.status} |")
    L += ["", "## Controllers against the frontier\n",
          "Undisturbed: the controller's limit cycle (SR and speed over steps 31-40 of a "
          "40-step walk).  Disturbed: mean of 20-step walks over "
          f"{len(st.seeds)} seeds at sigma = {st.sigma:g} N m.  SR_min is at the "
          "controller's own speed; max abs u1 is the controller's largest torque.\n",
          "| controller | disturbed | speed [m/s] | SR | SR_min | SR / SR_min | max abs u1 "
          "[N m] | walks ok |", "|---|---|---|---|---|---|---|---|"]
    for c in st.controllers:
        L.append(f"| {c.label} | {'yes' if c.disturbed else 'no'} | {fmt(c.speed, '.4f')} | "
                 f"{fmt(c.sr, '.4f')} | {fmt(c.sr_min, '.4f')} | {fmt(c.ratio, '.3f')} | "
                 f"{fmt(c.max_torque, '.1f')} | {c.n_ok}/{c.n_runs} |")
    L += ["", "## SR_min against the torque limit (paper speed)\n",
          "| torque limit [N m] | SR_min | intervals | mesh converged | max abs u1 [N m] |",
          "|---|---|---|---|---|"]
    for t in st.torque:
        lim = "none" if t.torque_limit is None else f"{t.torque_limit:g}"
        L.append(f"| {lim} | {fmt(t.sr_min, '.4f')} | {t.intervals} | "
                 f"{'yes' if t.converged else 'no'} | {fmt(t.max_torque, '.1f')} |")
    ck = st.checked
    if ck is not None and ck.solution.ok:
        sm = ck.summary()
        rp, en = sm["replay"], sm["energy"]
        L += ["", "## Checks at the paper speed\n",
              f"- Energy: net actuator work {en['net_work_j']:.6f} J, impact loss "
              f"{en['impact_loss_j']:.6f} J, PE released {en['pe_released_j']:.6f} J "
              f"(balance error {en['balance_error_j']:.1e} J); absolute work "
              f"{en['absolute_work_j']:.6f} J, negative work {en['negative_work_j']:.6f} J.",
              f"- Replay in the hybrid simulator, one step open loop: SR "
              f"{rp['specific_resistance']:.6f} (relative difference "
              f"{rp['sr_rel_diff']:.1e}), periodicity error {rp['periodicity_error']:.1e}."]
        cl = rp.get("closed_loop")
        if cl:
            L.append(f"- {cl['steps']} steps with the weak torso feedback (Kp "
                     f"{cl['feedback_kp']:g}, Kd {cl['feedback_kd']:g}): {cl['status']}, SR "
                     f"{fmt(cl['specific_resistance'], '.6f')}, drift "
                     f"{fmt(cl['drift'], '.1e')}.")
        if sm.get("second_start"):
            ss = sm["second_start"]
            L.append(f"- Second start from the {ss['start'].upper()} cycle: SR "
                     f"{fmt(ss['specific_resistance'], '.6f')} (relative difference "
                     f"{fmt(ss['sr_rel_diff'], '.1e')}).")
    L += ["", "## Files\n", ", ".join(f"`{f}`" for f in files) + ", `report.md`.\n",
          "Timings [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in st.timings.items()) + ".\n"]
    return "\n".join(L)


# ------------------------------------------------------------------------------ tracking
TRACK_COLUMNS = ["seed", "constant_status", "constant_sr", "constant_speed", "constant_sr_min",
                 "constant_ratio", "tracking_status", "tracking_sr", "tracking_speed",
                 "tracking_sr_min", "tracking_ratio"]


def write_tracking(out: Path, st: Any) -> list[str]:
    """tracking.csv (per seed), tracking.json and tracking.md of a
    :class:`rimless.optimal.tracking.TrackingStudy`."""
    write_csv(out / "tracking.csv", TRACK_COLUMNS, [[r[c] for c in TRACK_COLUMNS]
                                                    for r in st.rows])
    write_json(out / "tracking.json", _finite(st.as_dict()))
    atomic_write_text(out / "tracking.md", tracking_report(st))
    return ["tracking.csv", "tracking.json", "tracking.md"]


def tracking_report(st: Any) -> str:
    n0, n1 = st.nominal["constant"], st.nominal["tracking"]
    L = ["# NMPC tracking the energy-optimal torso trajectory\n",
         f"Reference: the optimal gait at {st.reference_speed:.4f} m/s, theta2*(s) fitted by a "
         f"degree-{len(st.coefficients) - 1} polynomial in s = theta1 / (alpha / 2) (largest "
         f"fit error {st.fit_error:.4f} rad).  Paired against the paper's constant-angle NMPC "
         f"(same weights) on {len(st.seeds)} disturbance seeds at sigma = {st.sigma:g} N m, "
         "20-step walks.  SR_min at each walk's own speed interpolated on the frontier.\n",
         "| | constant theta2d | tracking | difference (tracking - constant) [95% CI] | "
         "seeds lower |", "|---|---|---|---|---|"]
    L.append(f"| SR, no disturbance | {fmt(n0['sr'], '.4f')} | {fmt(n1['sr'], '.4f')} | "
             f"{fmt(n1['sr'] - n0['sr'], '+.4f')} | |")
    L.append(f"| speed [m/s], no disturbance | {fmt(n0['speed'], '.3f')} | "
             f"{fmt(n1['speed'], '.3f')} | {fmt(n1['speed'] - n0['speed'], '+.3f')} | |")
    L.append(f"| SR / SR_min(own speed), no disturbance | {fmt(n0['ratio'], '.3f')} | "
             f"{fmt(n1['ratio'], '.3f')} | {fmt(n1['ratio'] - n0['ratio'], '+.3f')} | |")
    names = {"sr": ("SR, disturbed", ".4f"), "speed": ("speed [m/s], disturbed", ".3f"),
             "ratio": ("SR / SR_min(own speed), disturbed", ".3f")}
    for q, (name, f) in names.items():
        p = st.paired[q]
        a = np.nanmean([r[f"constant_{q}"] for r in st.rows])
        b = np.nanmean([r[f"tracking_{q}"] for r in st.rows])
        L.append(f"| {name} | {fmt(float(a), f)} | {fmt(float(b), f)} | "
                 f"{fmt(p.mean, '+' + f)} [{fmt(p.lo, '+' + f)}, {fmt(p.hi, '+' + f)}], "
                 f"p = {p.p_value:.2g} | {p.n_lower}/{p.n} |")
    L += ["", f"Walks that finished: constant {st.n_ok['constant']}/{len(st.seeds)}, tracking "
              f"{st.n_ok['tracking']}/{len(st.seeds)}.  Files: `tracking.csv`, "
              "`tracking.json`.\n"]
    return "\n".join(L)


# ------------------------------------------------------------------------------ reproduce
@dataclass(frozen=True)
class OptimalReference:
    """SR_min at the paper's walking speed and the Table IV rows as ratios to it (for
    ``rimless reproduce 2d``)."""

    paper_speed: float
    torque_limit: float | None
    sr_min: float
    status: str
    intervals: int
    rel_change: float
    rows: tuple[dict[str, Any], ...]  # label, sr, speed, ratio, sr_min_own, ratio_own
    wall_s: float

    def as_dict(self) -> dict[str, Any]:
        return {"paper_speed_mps": self.paper_speed, "torque_limit_nm": self.torque_limit,
                "sr_min": self.sr_min, "status": self.status, "intervals": self.intervals,
                "mesh_rel_change": self.rel_change, "rows": list(self.rows),
                "wall_s": self.wall_s}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> OptimalReference:
        """The inverse of :meth:`as_dict` (JSON nulls back to NaN)."""
        def num(v: Any) -> float:
            return math.nan if v is None else float(v)

        rows = tuple({k: (v if k == "label" else num(v)) for k, v in r.items()}
                     for r in d["rows"])
        return cls(paper_speed=num(d["paper_speed_mps"]), torque_limit=d["torque_limit_nm"],
                   sr_min=num(d["sr_min"]), status=str(d["status"]),
                   intervals=int(d["intervals"]), rel_change=num(d["mesh_rel_change"]),
                   rows=rows, wall_s=num(d["wall_s"]))


def optimal_reference(config: Config, paper_speed: float,
                      rows: Sequence[tuple[str, float, float]], *,
                      torque_limit: float | None = 10.0) -> OptimalReference:
    """SR_min at ``paper_speed`` and at each row's own speed; ``rows`` = [(label, SR,
    speed)]."""
    t0 = time.perf_counter()
    s = GaitSettings(speed=paper_speed, torque_limit=torque_limit)
    sol, hist = optimal_gait(config, s)
    from rimless.optimal.collocation import guess_from_solution

    g = guess_from_solution(sol) if sol.ok else None
    out = []
    for label, sr, v in rows:
        own: GaitSolution | None = None
        if math.isfinite(v) and v > 0:
            own, _ = optimal_gait(config, replace(s, speed=float(v)), guess=g)
        sr_own = own.specific_resistance if own is not None and own.ok else math.nan
        out.append({"label": label, "sr": sr, "speed_mps": v,
                    "ratio": sr / sol.specific_resistance if sol.ok else math.nan,
                    "sr_min_own_speed": sr_own,
                    "ratio_own_speed": sr / sr_own if sr_own > 0 else math.nan})
    return OptimalReference(paper_speed=paper_speed, torque_limit=torque_limit,
                            sr_min=sol.specific_resistance if sol.ok else math.nan,
                            status=sol.status, intervals=sol.n_intervals,
                            rel_change=hist.rel_change, rows=tuple(out),
                            wall_s=time.perf_counter() - t0)


def write_reference(out: Path, ref: OptimalReference, *,
                    inputs: dict[str, Any] | None = None) -> list[str]:
    """``optimal_reference.json`` (with the ``inputs`` it was computed from, for reuse) and
    ``optimal_reference.csv``."""
    write_json(out / "optimal_reference.json", _finite({**ref.as_dict(), "inputs": inputs}))
    cols = ["label", "sr", "speed_mps", "ratio", "sr_min_own_speed", "ratio_own_speed"]
    write_csv(out / "optimal_reference.csv", cols, [[r[c] for c in cols] for r in ref.rows])
    return ["optimal_reference.json", "optimal_reference.csv"]


def reference_section(ref: OptimalReference | None) -> list[str]:
    """The report section (Markdown lines) of :func:`optimal_reference`."""
    if ref is None:
        return []
    lim = "unbounded" if ref.torque_limit is None else f"|u1| <= {ref.torque_limit:g} N m"
    L = ["## Energy-optimal gait: the lower bound on SR\n",
         f"SR_min at the paper's walking speed (OZC's undisturbed walk, "
         f"{ref.paper_speed:.4f} m/s), {lim}: **{fmt(ref.sr_min, '.4f')}** ({ref.status}, "
         f"{ref.intervals} collocation intervals, last mesh change "
         f"{fmt(ref.rel_change, '.1e')}; `rimless optimal-gait`, docs/optimal-gait.md).  Each "
         "row's SR as a ratio to it, and to SR_min at the row's own mean speed:\n",
         "| | SR | speed [m/s] | SR / SR_min(paper speed) | SR_min(own speed) | "
         "SR / SR_min(own speed) |", "|---|---|---|---|---|---|"]
    for r in ref.rows:
        L.append(f"| {r['label']} | {fmt(r['sr'], '.4f')} | {fmt(r['speed_mps'], '.3f')} | "
                 f"{fmt(r['ratio'], '.2f')} | {fmt(r['sr_min_own_speed'], '.4f')} | "
                 f"{fmt(r['ratio_own_speed'], '.2f')} |")
    L += ["", "The optimum is a periodic gait without disturbance; the disturbed rows are "
              "compared with the same undisturbed bound.  The controllers' own torques are not "
              "limited (OZC with the paper's gains peaks near 15 N m); "
              "`optimal_reference.csv`, `optimal_reference.json`.\n"]
    return L


__all__ = ["FRONTIER_SPEEDS", "NMPC_R", "OZC_THETA2D", "PAPER_SIGMA", "TORQUE_LIMITS",
           "FrontierStudy", "OptimalReference", "frontier_report", "frontier_study",
           "optimal_reference", "reference_section", "tracking_report", "write_frontier",
           "write_gait", "write_reference", "write_tracking"]
