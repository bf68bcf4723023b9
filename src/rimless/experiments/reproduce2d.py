"""``rimless reproduce 2d``: the paper's Section 4 with statistics over seeds.

The pipeline, one stage after the other (every sweep goes through the sweep engine; results are
kept under ``OUT/sweeps`` and reused by a re-run into the same directory):

1. **Calibration** (:mod:`rimless.experiments.calibrate`): the disturbance sigma (the same at
   contact and hip, paper notes 13) at which output-zeroing control's mean disturbed SR is the
   paper's 0.158, on calibration seeds 1000..1000+K-1 (unless ``sigma`` is given).  Cached in
   ``OUT/calibration.json``.
2. **Study** (:func:`rimless.experiments.paper2d.study_2d`): the named run groups: OZC without
   and with disturbance (evaluation seeds 1..K), NMPC without and with disturbance for every R
   of the grid, the OZC gain grid with disturbance (the fair baseline), and the reference walks
   of Figs 2-5 with their trajectories saved.
3. **Analysis** (:func:`rimless.experiments.paper2d.analyse_2d`): Table IV, the paired
   comparison NMPC - OZC per seed, the gain sweep, SR and speed against R, the calibration.
4. **Efficiency against robustness** (beyond the paper, :mod:`rimless.experiments.
   robust_frontier`): the paper's three controllers and two OZC gains of the gain grid at
   sigma = 8 N m, the SR of whole walks against the MFPT (Monte Carlo), into ``OUT/frontier``.
5. **Outputs**: ``table4.csv``/``table4.md``, ``paired.*``, ``gain_sweep.json``, Figs 2-10 and
   ours (:mod:`rimless.viz.paper_figs`, PNG + CSV) and ``report.md``
   (:mod:`rimless.experiments.report2d`), all written atomically.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from rimless.control import available_controllers
from rimless.experiments.calibrate import (
    CALIBRATION_SEED0,
    SIGMA_GRID,
    Calibration,
    calibrate,
    load_calibration,
    save_calibration,
)
from rimless.experiments.engine import dask_client
from rimless.experiments.paper2d import (
    KD_GRID,
    KP_GRID,
    PAPER_2D,
    R_GRID,
    TABLE4_COLUMNS,
    TABLE_R,
    Analysis2D,
    Setup2D,
    analyse_2d,
    reference_r,
    study_2d,
)
from rimless.experiments.report2d import render_report, table4_markdown
from rimless.experiments.robust_frontier import RobustFrontier, gait_frontier, write_frontier
from rimless.experiments.study import StudyRows, run_study
from rimless.outputs import atomic_write_text, prepare_output_dir, write_csv, write_json
from rimless.params import ParameterError
from rimless.sim.trajectory import Trajectory


@dataclass(frozen=True)
class Reproduce2D:
    """What :func:`reproduce_2d` wrote and measured."""

    out: Path
    wall_s: float
    sigma: float
    nmpc: bool
    table: list[dict[str, Any]]
    timings: dict[str, float] = field(default_factory=dict)
    analysis: Analysis2D | None = field(default=None, compare=False, repr=False)


def _check(seeds: int, sigma: float | None, steps: int, sigma_ratio: float, workers: int
           ) -> None:
    if seeds < 2:
        raise ParameterError(f"--seeds: must be >= 2 for a confidence interval, got {seeds}")
    if sigma is not None and not (math.isfinite(sigma) and sigma >= 0):
        raise ParameterError(f"--sigma: must be a number >= 0, got {sigma}")
    if steps < 2:
        raise ParameterError(f"--steps: must be >= 2, got {steps}")
    if not (math.isfinite(sigma_ratio) and sigma_ratio >= 0):
        raise ParameterError(f"--sigma-ratio: must be a number >= 0, got {sigma_ratio}")
    if workers < 1:
        raise ParameterError(f"--workers: must be >= 1, got {workers}")


def _calibration(out: Path, *, seeds: int, steps: int, ratio: float,
                 sigma_grid: Sequence[float], controllers: list[str], **kw: Any) -> Calibration:
    """The stored calibration when it was made with the same settings, else a new one."""
    base = {"sim.steps": steps}
    cal_seeds = list(range(CALIBRATION_SEED0, CALIBRATION_SEED0 + seeds))
    target = PAPER_2D.ozc_disturbed[0]
    want = {"base": base, "sigma_grid": list(sigma_grid), "controllers": controllers,
            "tol": 5e-4}
    cal = load_calibration(out / "calibration.json")
    if cal is None or cal.seeds != cal_seeds or cal.settings != want or cal.ratio != ratio \
            or cal.target_sr != target:
        cal = calibrate(out=out / "sweeps" / "calibration", seeds=cal_seeds, target_sr=target,
                        ratio=ratio, base=base, sigma_grid=sigma_grid, controllers=controllers,
                        **kw)
        save_calibration(cal, out / "calibration.json")
    return cal


# ------------------------------------------------------------------------------ pipeline
#: The robustness section: at this sigma [N m] falls are frequent enough to count with a few
#: hundred walks (at the calibrated sigma the paper's controllers walk 1e5 to 1e8 steps between
#: falls); beside the paper's three controllers, two OZC gains of the Table IV gain grid that
#: ``rimless gait frontier`` finds on or near its front there, and the retuned gains holding
#: the torso at 0.6 rad instead of 0.35 (docs/stability.md: the angle is the stronger lever);
#: walks per controller.
FRONTIER_SIGMA = 8.0
FRONTIER_OZC: tuple[tuple[float, ...], ...] = ((100.0, 45.0), (300.0, 45.0), (100.0, 15.0, 0.6))
FRONTIER_WALKS = 200


def reproduce_2d(*, out: str | Path, seeds: int = 20, workers: int = 1,
                 scheduler: str | None = None, sigma: float | None = None, steps: int = 20,
                 sigma_ratio: float = 1.0, r_grid: Sequence[float] = R_GRID,
                 table_r: tuple[float, float] = TABLE_R, kp_grid: Sequence[float] = KP_GRID,
                 kd_grid: Sequence[float] = KD_GRID,
                 sigma_grid: Sequence[float] = SIGMA_GRID, progress: bool = True,
                 client: Any = None, frontier_walks: int = FRONTIER_WALKS,
                 frontier_ozc: Sequence[tuple[float, ...]] = FRONTIER_OZC) -> Reproduce2D:
    """Run the Section 4 reproduction into ``out`` (see the module docstring).

    Parameters
    ----------
    seeds : int
        Seeds per disturbed setting (evaluation seeds 1..K; calibration seeds 1000..).
    sigma : float, optional
        Disturbance sigma [N m]; skips the calibration.
    steps : int
        Impacts per walk (the paper: 20).
    r_grid, kp_grid, kd_grid, sigma_grid
        The NMPC input weights, the OZC gain grid and the calibration's coarse sigma grid.
    client : distributed.Client, optional
        Run every sweep on this client (else ``workers``/``scheduler`` as the sweep engine).
    frontier_walks, frontier_ozc
        Walks per controller of the robustness section (0: no section) and its OZC gains
        (Kp, Kd, optionally theta2d) beside the paper's controllers.
    """
    t_start = time.perf_counter()
    out = Path(out)
    _check(seeds, sigma, steps, sigma_ratio, workers)
    prepare_output_dir(out)
    has_nmpc = "nmpc" in available_controllers()
    controllers = ["ozc", "nmpc"] if has_nmpc else ["ozc"]
    timings: dict[str, float] = {}
    if client is not None:
        ctx: Any = contextlib.nullcontext(client)
    elif workers > 1 or scheduler is not None:
        ctx = dask_client(workers, scheduler)
    else:
        ctx = contextlib.nullcontext(None)
    with ctx as cl:
        kw: dict[str, Any] = {"client": cl, "progress": progress}
        t0 = time.perf_counter()
        cal = None
        if sigma is None:
            cal = _calibration(out, seeds=seeds, steps=steps, ratio=sigma_ratio,
                               sigma_grid=sigma_grid, controllers=controllers, **kw)
            sigma = cal.sigma
        timings["calibration_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        setup = Setup2D(seeds=tuple(range(1, seeds + 1)), steps=steps, sigma=sigma,
                        sigma_ratio=sigma_ratio, nmpc=has_nmpc, r_grid=tuple(r_grid),
                        table_r=tuple(table_r), r_ref=reference_r(r_grid),
                        kp_grid=tuple(kp_grid), kd_grid=tuple(kd_grid))
        sweeps = study_2d(setup)
        rows = run_study(sweeps, out, **kw)
        timings["main_sweep_s"] = time.perf_counter() - t0
        timings["main_sweep_runs"] = float(len(sweeps[0].runs()))
        t0 = time.perf_counter()
        frontier = None
        if has_nmpc and frontier_walks:
            frontier = gait_frontier(sigmas=(FRONTIER_SIGMA,), walks=frontier_walks,
                                     max_steps=100, workers=workers,
                                     ozc_grid=tuple(frontier_ozc), nmpc_grid=(), bound=False,
                                     client=cl)
        timings["frontier_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    analysis = analyse_2d(rows.rows, setup, cal)
    _write_data(out, analysis)
    figs = _figures(out, analysis, rows, cal)
    timings["outputs_s"] = time.perf_counter() - t0
    optimal = _optimal_reference(out, analysis)
    if frontier is not None:
        frontier = _with_bound(frontier, optimal)
        write_frontier(frontier, out / "frontier")
    wall = time.perf_counter() - t_start
    timings["total_s"] = wall
    atomic_write_text(out / "report.md", render_report(analysis, figures=figs, timings=timings,
                                                       workers=workers, scheduler=scheduler,
                                                       optimal=optimal, frontier=frontier))
    write_json(out / "timings.json", timings)
    table = [e.as_dict() for e in analysis.table4.entries]
    return Reproduce2D(out=out, wall_s=wall, sigma=sigma, nmpc=has_nmpc, table=table,
                       timings=timings, analysis=analysis)


# ------------------------------------------------------------------------------ outputs
def _write_data(out: Path, a: Analysis2D) -> None:
    """table4.csv/.md, paired.json/.csv, gain_sweep.json."""
    entries = [e.as_dict() for e in a.table4.entries]
    write_csv(out / "table4.csv", TABLE4_COLUMNS, [[r[c] for c in TABLE4_COLUMNS]
                                                   for r in entries])
    atomic_write_text(out / "table4.md", table4_markdown(a.table4))
    p = a.paired
    if p is not None:
        write_json(out / "paired.json", p.as_dict())
        write_csv(out / "paired.csv", ["seed", "ozc_sr", "nmpc_sr", "diff_sr", "ozc_speed",
                                       "nmpc_speed"],
                  list(zip(p.seeds, p.ozc_sr, p.nmpc_sr, p.diff_sr, p.ozc_speed, p.nmpc_speed,
                           strict=True)))
    write_json(out / "gain_sweep.json", a.gains.as_dict(), default=str)


def _with_bound(frontier: RobustFrontier, optimal: Any) -> RobustFrontier:
    """The frontier with SR_min of the optimal reference (the same bound at the same speed,
    computed once) drawn as its bound."""
    if optimal is None or not math.isfinite(optimal.sr_min):
        return frontier
    return replace(frontier, sr_min=float(optimal.sr_min),
                               sr_min_speed=float(optimal.paper_speed))


def _optimal_reference(out: Path, a: Analysis2D) -> Any:
    """SR_min at the paper's walking speed (OZC's undisturbed walk) and the Table IV rows as
    ratios to it (:mod:`rimless.experiments.optimal_report`): ``optimal_reference.json`` and
    ``.csv``, reused when a re-run asks for the same speeds and rows.  None (and no file) when
    it cannot be computed."""
    import json

    from rimless.experiments.optimal_report import (
        OptimalReference,
        optimal_reference,
        write_reference,
    )
    from rimless.params import make_config

    t4, r_ref = a.table4, a.setup.r_ref
    labels = {"ozc": "OZC", "ozc_disturbed": "OZC in disturbance",
              "nmpc": f"NMPC (R = {r_ref:g})",
              "nmpc_disturbed": f"NMPC in disturbance (R = {r_ref:g})"}
    rows = []
    for key, label in labels.items():
        sr, sp = t4.get(key, "SR"), t4.get(key, "speed_mps")
        if sr is not None and sp is not None:
            rows.append((label, float(sr.ours), float(sp.ours)))
    ozc = t4.get("ozc", "speed_mps")
    if ozc is None or not (math.isfinite(ozc.ours) and ozc.ours > 0):
        return None
    want = {"paper_speed_mps": float(ozc.ours), "rows": [list(r) for r in rows],
            "torque_limit_nm": 10.0}
    path = out / "optimal_reference.json"
    if path.exists():
        with contextlib.suppress(ValueError, KeyError, TypeError):
            old = json.loads(path.read_text())
            if old.get("inputs") == json.loads(json.dumps(want)):
                return OptimalReference.from_dict(old)
    try:
        ref = optimal_reference(make_config("paper-2d"), float(ozc.ours), rows,
                                torque_limit=10.0)
    except (ParameterError, RuntimeError, ValueError):
        return None
    write_reference(out, ref, inputs=want)
    return ref


def _ci_dict(ci, n: int) -> dict[str, Any]:
    return {"mean": ci.mean, "lo": ci.lo, "hi": ci.hi, "n": n, "n_ok": ci.n}


def _figures(out: Path, a: Analysis2D, rows: StudyRows, cal: Calibration | None) -> list[str]:
    """Figs 2-10 and ours from the analysis and the saved reference walks; the names written."""
    # matplotlib (~0.5 s) only where figures are drawn: the studies' analysis never needs it
    from rimless.viz import paper_figs as pf

    s = a.setup
    written: list[str] = []
    names = {("ozc", False): ("fig02_ozc_torso", "Fig. 2 (ours): OZC, no disturbance"),
             ("ozc", True): ("fig03_ozc_torso_disturbed",
                             f"Fig. 3 (ours): OZC, disturbance (seed 1, sigma {s.sigma:.3g})"),
             ("nmpc", False): ("fig04_nmpc_torso",
                               f"Fig. 4 (ours): NMPC R={s.r_ref:g}, no disturbance"),
             ("nmpc", True): ("fig05_nmpc_torso_disturbed",
                              f"Fig. 5 (ours): NMPC R={s.r_ref:g}, disturbance (seed 1)")}
    for key, (path,) in rows.traj.get("walks", {}).items():
        row = rows["walks"][key][0]
        if path is None:
            continue
        traj = Trajectory.load(path)
        name, title = names[key]
        theta2d = traj.metadata.get("params", {}).get(key[0], {}).get("theta2d", 0.35)
        pf.torso_angle(out / f"{name}.png", traj.t, traj.x[:, 1], theta2d=theta2d,
                       title=f"{title}: {row['status']}, {row['steps']} steps")
        written.append(f"{name}.png")
    t4, rs = a.table4, a.r_sweep
    if rs is not None:
        ozc = {q: t4.get("ozc", q) for q in ("SR", "speed_mps")}
        ozc_d = {q: t4.get("ozc_disturbed", q) for q in ("SR", "speed_mps")}
        for no, name, curve, q, ylabel, base in (
                (6, "fig06_sr_vs_R", rs.nominal, "SR", "SR", ozc),
                (7, "fig07_speed_vs_R", rs.nominal, "speed_mps", "Walking speed [m/s]", ozc),
                (8, "fig08_sr_vs_R_disturbed", rs.disturbed, "SR", "SR", ozc_d),
                (9, "fig09_speed_vs_R_disturbed", rs.disturbed, "speed_mps",
                 "Walking speed [m/s]", ozc_d)):
            dist = curve is rs.disturbed
            sr = q == "SR"
            title = (f"Fig. {no} (ours): {ylabel.split(' [')[0]} vs R, "
                     + (f"disturbance (sigma {s.sigma:.3g}, mean of seeds)" if dist
                        else "no disturbance"))
            series = [{"R": p.R, **_ci_dict(p.sr if sr else p.speed, p.n)} for p in curve.points]
            ref = base[q]
            pf.versus_r(out / f"{name}.png", series, ylabel=ylabel, title=title,
                        reference={"mean": ref.ours, "lo": ref.ours_ci_lo, "hi": ref.ours_ci_hi,
                                   "n": ref.n, "n_ok": ref.n_ok},
                        paper_range=curve.paper_sr if sr else curve.paper_speed,
                        paper_span=s.table_r)
            written.append(f"{name}.png")
        bars = []
        for label, ctrl, key in (("OZC", "ozc", "ozc"), ("OZC dist.", "ozc", "ozc_disturbed"),
                                 ("NMPC", "nmpc", "nmpc"),
                                 ("NMPC dist.", "nmpc", "nmpc_disturbed")):
            e_sr, e_sp = t4.get(key, "SR"), t4.get(key, "speed_mps")
            bars.append({"label": label, "controller": ctrl, "sr": e_sr.ours,
                         "sr_lo": e_sr.ours_ci_lo, "sr_hi": e_sr.ours_ci_hi,
                         "speed": e_sp.ours, "speed_lo": e_sp.ours_ci_lo,
                         "speed_hi": e_sp.ours_ci_hi,
                         "paper_sr": e_sr.paper if e_sr.paper is not None else e_sr.paper_at_R,
                         "paper_speed": (e_sp.paper if e_sp.paper is not None
                                         else e_sp.paper_at_R)})
        pf.comparison(out / "fig10_comparison.png", bars,
                      title=f"Fig. 10 (ours): comparison at R = {s.r_ref:g}")
        written.append("fig10_comparison.png")
    if cal is not None:
        pf.sr_vs_sigma(out / "fig_calibration.png", cal.curve, target=cal.target_sr,
                       sigma=cal.sigma, title="Calibration: SR against disturbance sigma "
                                              f"({len(cal.seeds)} seeds)")
        written.append("fig_calibration.png")
    if a.paired is not None:
        pf.paired_differences(out / "fig_paired.png", a.paired.seeds, a.paired.ozc_sr,
                              a.paired.nmpc_sr, label_a="ozc", label_b="nmpc",
                              title="Per-seed SR under the same disturbance "
                                    f"(NMPC R = {a.paired.r:g})")
    pf.sr_vs_tracking(out / "fig_gain_sweep.png", [p.as_dict() for p in a.gains.points],
                      title="Fair baseline: SR vs torso tracking error (disturbed, mean of "
                            f"{s.n_seeds} seeds)")
    return written


__all__ = ["KD_GRID", "KP_GRID", "R_GRID", "TABLE_R", "Reproduce2D", "reproduce_2d",
           "table4_markdown"]
