"""``rimless reproduce 2d``: the paper's Section 4 with statistics over seeds.

Pipeline (every sweep goes through the sweep engine, results are kept under ``OUT/sweeps`` and
reused by a re-run into the same directory):

1. Calibrate the disturbance sigma (same sigma at contact and hip, paper notes 13) so that
   output-zeroing control's mean disturbed SR is the paper's 0.158, on calibration seeds
   1000..1000+K-1 (unless ``sigma`` is given).  Cached in ``OUT/calibration.json``.
2. One sweep over: OZC without disturbance; OZC with disturbance on evaluation seeds 1..K; NMPC
   without and with disturbance for every R of the grid; the OZC gain grid (Kp, Kd) with
   disturbance (the fair baseline).  A run without disturbance is deterministic, so it is run
   once (seed 0).
3. Table IV (``table4.csv``, ``table4.md``), Figs 2-10 (PNG + CSV), the calibration curve, the
   paired comparison NMPC - OZC per seed (t-test and sign test), SR against torso tracking error
   for both controllers, and ``report.md`` stating what reproduces and what does not.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rimless.experiments.calibrate import (
    CALIBRATION_SEED0,
    SIGMA_GRID,
    TARGET_SR,
    Calibration,
    calibrate,
    load_calibration,
    ok_values,
    save_calibration,
    sigma_overrides,
)
from rimless.experiments.engine import dask_client, sweep_rows
from rimless.experiments.spec import Run, _known_controllers, runs_from_overrides
from rimless.experiments.stats import MeanCI, mean_ci, paired
from rimless.outputs import prepare_output_dir
from rimless.params import ParameterError

#: NMPC input weights of Figs 6-9 (the paper does not list its grid).
R_GRID = (0.005, 0.01, 0.015, 0.02, 0.03, 0.045, 0.06, 0.1, 0.2, 0.5, 1.0)
#: The R values whose range makes Table IV's NMPC rows.  The paper's disturbed NMPC SR is lowest
#: (0.084, Fig 10) at R = 0.045 and "monotonically decreases with increasing input weight"
#: (Section 4.4), so 0.045 is the top of its grid; its range 0.084-0.107 spans a factor of
#: about 1.3 in SR, which ours covers from R = 0.01.
TABLE_R = (0.01, 0.045)
R_REF = 0.045  # Table III, Fig 10
#: OZC gain grid of the fair baseline (the paper's Kp = 5000, Kd = 90 included).  It reaches
#: down to Kp = 25, Kd = 5 so that the lowest disturbed SR is an interior point: at the
#: calibrated sigma (20 seeds) it is Kp = 100, Kd = 15, and softer gains cost more again as the
#: torso swings far and some seeds fall (at Kp = 25 or Kd = 5; below Kp = 25 most fall).
KP_GRID = (25.0, 50.0, 100.0, 300.0, 1000.0, 3000.0, 5000.0)
KD_GRID = (5.0, 10.0, 15.0, 25.0, 45.0, 90.0)
PAPER_GAINS = (5000.0, 90.0)

#: Table IV and Sections 4.3-4.4 of the paper: (SR, speed); NMPC rows are (lo, hi) ranges, and
#: the NMPC values at R = 0.045 come from Section 4.4's text.
PAPER = {
    "ozc": (0.071, 0.757),
    "ozc_dist": (0.158, 0.806),
    "nmpc": ((0.073, 0.078), (0.759, 0.782)),
    "nmpc_dist": ((0.084, 0.107), (0.796, 0.852)),
    "nmpc_ref": (0.076, 0.772),
    "nmpc_ref_dist": (0.084, 0.824),
}
ROW_NAMES = {
    "ozc": "Output-zeroing control",
    "ozc_dist": "Output-zeroing control in disturbance",
    "nmpc": "Proposed NMPC",
    "nmpc_dist": "Proposed NMPC in disturbance",
}
#: "Reproduces" when ours is within this relative distance of the paper's value (or the paper's
#: value lies inside our 95% CI / our range overlaps the paper's range).
REL_TOL = 0.05


@dataclass(frozen=True)
class Reproduce2D:
    """What :func:`reproduce_2d` wrote and measured."""

    out: Path
    wall_s: float
    sigma: float
    nmpc: bool
    table: list[dict[str, Any]]
    timings: dict[str, float] = field(default_factory=dict)


# ------------------------------------------------------------------------------ helpers
def _ci(rows: Sequence[dict[str, Any]], key: str) -> MeanCI:
    return mean_ci(ok_values(rows, key))


def _n_ok(rows: Sequence[dict[str, Any]]) -> int:
    return sum(r["status"] == "ok" for r in rows)


def _fmt(x: float | None, fmt: str = ".3f") -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:{fmt}}"


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b) if b else math.inf



def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class _Groups:
    """Named groups of runs collected into one sweep (ids unique across groups)."""

    def __init__(self) -> None:
        self.groups: dict[Any, list[Run]] = {}

    def add(self, key: Any, runs: list[Run]) -> None:
        self.groups[key] = runs

    def all_runs(self) -> list[Run]:
        seen: dict[str, Run] = {}
        for runs in self.groups.values():
            for r in runs:
                seen.setdefault(r.id, r)
        return list(seen.values())

    def rows(self, by_id: dict[str, dict[str, Any]]) -> dict[Any, list[dict[str, Any]]]:
        return {k: [by_id[r.id] for r in runs] for k, runs in self.groups.items()}


# ------------------------------------------------------------------------------ pipeline
def reproduce_2d(*, out: str | Path, seeds: int = 20, workers: int = 1,
                 scheduler: str | None = None, sigma: float | None = None, steps: int = 20,
                 sigma_ratio: float = 1.0, r_grid: Sequence[float] = R_GRID,
                 table_r: tuple[float, float] = TABLE_R, kp_grid: Sequence[float] = KP_GRID,
                 kd_grid: Sequence[float] = KD_GRID,
                 sigma_grid: Sequence[float] = SIGMA_GRID, progress: bool = True,
                 client: Any = None) -> Reproduce2D:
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
    """
    t_start = time.perf_counter()
    out = Path(out)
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
    prepare_output_dir(out)
    has_nmpc = "nmpc" in _known_controllers()
    controllers = ["ozc", "nmpc"] if has_nmpc else ["ozc"]
    r_ref = R_REF if R_REF in r_grid else r_grid[len(r_grid) // 2]
    base = {"sim.steps": steps}
    eval_seeds = list(range(1, seeds + 1))
    timings: dict[str, float] = {}
    if client is not None:
        ctx: Any = contextlib.nullcontext(client)
    elif workers > 1 or scheduler is not None:
        ctx = dask_client(workers, scheduler)
    else:
        ctx = contextlib.nullcontext(None)
    with ctx as cl:
        kw: dict[str, Any] = {"client": cl, "progress": progress}
        # 1. calibration ------------------------------------------------------------------
        t0 = time.perf_counter()
        cal: Calibration | None = None
        if sigma is None:
            cal_seeds = list(range(CALIBRATION_SEED0, CALIBRATION_SEED0 + seeds))
            want = {"base": base, "sigma_grid": list(sigma_grid), "controllers": controllers,
                    "tol": 5e-4}
            cal = load_calibration(out / "calibration.json")
            if cal is None or cal.seeds != cal_seeds or cal.settings != want or \
                    cal.ratio != sigma_ratio or cal.target_sr != TARGET_SR:
                cal = calibrate(out=out / "sweeps" / "calibration", seeds=cal_seeds,
                                ratio=sigma_ratio, base=base, sigma_grid=sigma_grid,
                                controllers=controllers, **kw)
                save_calibration(cal, out / "calibration.json")
            sigma = cal.sigma
        timings["calibration_s"] = time.perf_counter() - t0
        # 2. the main sweep ---------------------------------------------------------------
        t0 = time.perf_counter()
        dist = sigma_overrides(sigma, sigma_ratio)
        nominal = sigma_overrides(0.0)
        g = _Groups()
        g.add("ozc", runs_from_overrides([{**base, "controller": "ozc", **nominal}], [0]))
        g.add("ozc_dist", runs_from_overrides([{**base, "controller": "ozc", **dist}],
                                              eval_seeds))
        if has_nmpc:
            for R in r_grid:
                pt = {**base, "controller": "nmpc", "nmpc.R": R}
                g.add(("nmpc", R), runs_from_overrides([{**pt, **nominal}], [0]))
                g.add(("nmpc_dist", R), runs_from_overrides([{**pt, **dist}], eval_seeds))
        for kp in kp_grid:
            for kd in kd_grid:
                g.add(("gain", kp, kd), runs_from_overrides(
                    [{**base, "controller": "ozc", "ozc.kp": kp, "ozc.kd": kd, **dist}],
                    eval_seeds))
        runs = g.all_runs()
        rows = sweep_rows(runs, out / "sweeps" / "main", label="reproduce 2d", **kw)
        by_id = {r["id"]: r for r in rows}
        groups = g.rows(by_id)
        timings["main_sweep_s"] = time.perf_counter() - t0
        timings["main_sweep_runs"] = float(len(runs))
    # 3. outputs ----------------------------------------------------------------------------
    t0 = time.perf_counter()
    table = _table4(groups, has_nmpc, r_grid, table_r, r_ref, len(eval_seeds))
    _write_table4(out, table, sigma, len(eval_seeds), table_r, r_ref)
    figs = _figures(out, groups, has_nmpc, r_grid, table_r, r_ref, sigma, sigma_ratio, steps,
                    cal)
    pair = _paired(out, groups, has_nmpc, r_ref, eval_seeds)
    gains = _gain_sweep(out, groups, has_nmpc, r_grid, kp_grid, kd_grid, len(eval_seeds), r_ref)
    timings["outputs_s"] = time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    timings["total_s"] = wall
    _report(out, table=table, cal=cal, sigma=sigma, ratio=sigma_ratio, seeds=len(eval_seeds),
            steps=steps, has_nmpc=has_nmpc, groups=groups, r_grid=r_grid, table_r=table_r,
            r_ref=r_ref, pair=pair, gains=gains, figs=figs, timings=timings,
            workers=workers, scheduler=scheduler, kp_grid=kp_grid, kd_grid=kd_grid)
    _write_text(out / "timings.json", json.dumps(timings, indent=2) + "\n")
    return Reproduce2D(out=out, wall_s=wall, sigma=sigma, nmpc=has_nmpc, table=table,
                       timings=timings)


# ------------------------------------------------------------------------------ Table IV
def _table4(groups, has_nmpc: bool, r_grid, table_r, r_ref, n_seeds: int) -> list[dict]:
    out: list[dict[str, Any]] = []
    qty = (("SR", "specific_resistance", 0), ("speed_mps", "speed_mps", 1))

    def point(row: str, rows, deterministic: bool) -> None:
        for q, key, i in qty:
            paper = PAPER[row][i]
            ci = _ci(rows, key)
            out.append({"row": ROW_NAMES[row], "key": row, "quantity": q, "paper": paper,
                        "paper_lo": paper, "paper_hi": paper, "paper_at_R": None,
                        "ours": ci.mean, "ours_ci_lo": ci.lo, "ours_ci_hi": ci.hi,
                        "ours_range_lo": None, "ours_range_hi": None,
                        "difference": ci.mean - paper, "n": len(rows), "n_ok": ci.n,
                        "reproduces": _reproduces(paper, paper, ci, None),
                        "reproduces_at_R": None,
                        "note": "deterministic (no disturbance), one run" if deterministic
                        else f"mean and 95% CI over {n_seeds} seeds"})

    point("ozc", groups["ozc"], True)
    point("ozc_dist", groups["ozc_dist"], False)
    if not has_nmpc:
        return out
    in_range = [R for R in r_grid if table_r[0] - 1e-12 <= R <= table_r[1] + 1e-12]
    for row, ref_key in (("nmpc", "nmpc_ref"), ("nmpc_dist", "nmpc_ref_dist")):
        for q, key, i in qty:
            plo, phi = PAPER[row][i]
            means = [_ci(groups[(row, R)], key).mean for R in in_range]
            walked = [m for m in means if math.isfinite(m)]
            rlo, rhi = (min(walked), max(walked)) if walked else (math.nan, math.nan)
            ref = _ci(groups[(row, r_ref)], key)
            p_ref = PAPER[ref_key][i]
            fell = [R for R, m in zip(in_range, means, strict=True) if not math.isfinite(m)]
            what = f"means over {n_seeds} seeds" if row == "nmpc_dist" else "deterministic runs"
            note = (f"range of {what} over R in "
                    f"[{table_r[0]:g}, {table_r[1]:g}] ({len(in_range)} values); "
                    f"'ours' is R = {r_ref:g}")
            if fell:
                note += f"; no walk at R = {', '.join(f'{r:g}' for r in fell)}"
            out.append({"row": ROW_NAMES[row], "key": row, "quantity": q, "paper": None,
                        "paper_lo": plo, "paper_hi": phi, "paper_at_R": p_ref,
                        "ours": ref.mean, "ours_ci_lo": ref.lo, "ours_ci_hi": ref.hi,
                        "ours_range_lo": rlo, "ours_range_hi": rhi,
                        "difference": ref.mean - p_ref,
                        "n": len(groups[(row, r_ref)]), "n_ok": ref.n,
                        "reproduces": _reproduces(plo, phi, ref, (rlo, rhi)),
                        "reproduces_at_R": _reproduces(p_ref, p_ref, ref, None), "note": note})
    return out


def _reproduces(plo: float, phi: float, ci: MeanCI, rng: tuple[float, float] | None) -> bool:
    """Paper inside our CI or range (or ranges overlap), or within REL_TOL of ours."""
    if not math.isfinite(ci.mean):
        return False
    if rng is not None and math.isfinite(rng[0]):
        return rng[0] <= phi * (1 + REL_TOL) and rng[1] >= plo * (1 - REL_TOL)
    if math.isfinite(ci.lo) and ci.lo <= plo <= ci.hi:
        return True
    return _rel(ci.mean, plo) <= REL_TOL


def _write_table4(out: Path, table, sigma: float, n_seeds: int, table_r, r_ref) -> None:
    from rimless.viz.paper_figs import write_csv

    cols = ["row", "quantity", "paper", "paper_lo", "paper_hi", "paper_at_R", "ours",
            "ours_ci_lo", "ours_ci_hi", "ours_range_lo", "ours_range_hi", "difference", "n",
            "n_ok", "reproduces", "reproduces_at_R", "note"]
    write_csv(out / "table4.csv", cols, [[r[c] for c in cols] for r in table])
    _write_text(out / "table4.md", table4_markdown(table, sigma, n_seeds, table_r, r_ref))


def _cell(r: dict[str, Any]) -> tuple[str, str, str]:
    """(paper, ours, difference) text of one Table IV entry."""
    f = ".3f"
    if r["paper"] is not None:
        paper = _fmt(r["paper"], f)
    else:
        paper = f"{_fmt(r['paper_lo'], f)} - {_fmt(r['paper_hi'], f)}"
    ci = MeanCI(r["ours"], r["ours_ci_lo"], r["ours_ci_hi"], math.nan, r["n_ok"])
    if r["ours_range_lo"] is not None:
        ours = (f"{_fmt(r['ours_range_lo'], f)} - {_fmt(r['ours_range_hi'], f)} "
                f"(R=0.045: {ci.text(f)})")
        diff = f"{r['difference']:+.3f} vs {_fmt(r['paper_at_R'], f)}" if math.isfinite(
            r["difference"]) else "n/a"
    else:
        ours = ci.text(f)
        diff = f"{r['difference']:+.3f}" if math.isfinite(r["difference"]) else "n/a"
    return paper, ours, diff


def table4_markdown(table, sigma: float, n_seeds: int, table_r, r_ref) -> str:
    """Table IV, paper next to ours, as Markdown."""
    lines = ["| | SR paper | SR ours | SR diff | Speed paper [m/s] | Speed ours [m/s] | "
             "Speed diff |", "|---|---|---|---|---|---|---|"]
    for key in ROW_NAMES:
        rs = {r["quantity"]: r for r in table if r["key"] == key}
        if not rs:
            continue
        sp, so, sd = _cell(rs["SR"])
        vp, vo, vd = _cell(rs["speed_mps"])
        lines.append(f"| {ROW_NAMES[key]} | {sp} | {so} | {sd} | {vp} | {vo} | {vd} |")
    lines.append("")
    lines.append(f"Disturbed rows: mean [95% CI] over {n_seeds} seeds, sigma = {sigma:.4g} N m "
                 f"at contact and hip.  NMPC rows: range over R in [{table_r[0]:g}, "
                 f"{table_r[1]:g}] as in the paper, with the value at R = {r_ref:g} in "
                 f"parentheses and its difference from the paper's R = {r_ref:g} value "
                 f"(Section 4.4).")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ figures
def _trajectories(steps: int, sigma: float, ratio: float, r_ref: float, has_nmpc: bool):
    from rimless.params import make_config
    from rimless.sim import simulate

    out = {}
    for ctrl in ["ozc"] + (["nmpc"] if has_nmpc else []):
        for dist in (False, True):
            over = {"controller": ctrl, "sim.steps": steps, "nmpc.R": r_ref, "sim.seed": 1,
                    **sigma_overrides(sigma if dist else 0.0, ratio)}
            out[(ctrl, dist)] = simulate(make_config("paper-2d", over))
    return out


def _series(groups, row: str, r_grid, key: str) -> list[dict[str, Any]]:
    out = []
    for R in r_grid:
        rows = groups[(row, R)]
        ci = _ci(rows, key)
        out.append({"R": R, "mean": ci.mean, "lo": ci.lo, "hi": ci.hi, "n": len(rows),
                    "n_ok": ci.n})
    return out


def _figures(out: Path, groups, has_nmpc, r_grid, table_r, r_ref, sigma, ratio, steps,
             cal: Calibration | None) -> list[str]:
    from rimless.viz import paper_figs as pf

    written: list[str] = []
    trajs = _trajectories(steps, sigma, ratio, r_ref, has_nmpc)
    names = {("ozc", False): ("fig02_ozc_torso", "Fig. 2 (ours): OZC, no disturbance"),
             ("ozc", True): ("fig03_ozc_torso_disturbed",
                             f"Fig. 3 (ours): OZC, disturbance (seed 1, sigma {sigma:.3g})"),
             ("nmpc", False): ("fig04_nmpc_torso",
                               f"Fig. 4 (ours): NMPC R={r_ref:g}, no disturbance"),
             ("nmpc", True): ("fig05_nmpc_torso_disturbed",
                              f"Fig. 5 (ours): NMPC R={r_ref:g}, disturbance (seed 1)")}
    for key, traj in trajs.items():
        name, title = names[key]
        theta2d = 0.35
        params = traj.metadata.get("params", {})
        theta2d = params.get("nmpc" if key[0] == "nmpc" else "ozc", {}).get("theta2d", theta2d)
        pf.torso_angle(out / f"{name}.png", traj.t, traj.x[:, 1], theta2d=theta2d,
                       title=f"{title}: {traj.status}, {traj.steps} steps")
        written.append(f"{name}.png")
    ozc_n = {"sr": _ci(groups["ozc"], "specific_resistance"),
             "speed": _ci(groups["ozc"], "speed_mps")}
    ozc_d = {"sr": _ci(groups["ozc_dist"], "specific_resistance"),
             "speed": _ci(groups["ozc_dist"], "speed_mps")}

    def ref(ci: MeanCI, rows) -> dict[str, Any]:
        return {"mean": ci.mean, "lo": ci.lo, "hi": ci.hi, "n": len(rows), "n_ok": ci.n}

    if has_nmpc:
        specs = [("fig06_sr_vs_R", "nmpc", "specific_resistance", "SR", "sr", 0, False),
                 ("fig07_speed_vs_R", "nmpc", "speed_mps", "Walking speed [m/s]", "speed", 1,
                  False),
                 ("fig08_sr_vs_R_disturbed", "nmpc_dist", "specific_resistance", "SR", "sr",
                  0, True),
                 ("fig09_speed_vs_R_disturbed", "nmpc_dist", "speed_mps",
                  "Walking speed [m/s]", "speed", 1, True)]
        for no, (name, row, key, ylabel, short, i, dist) in enumerate(specs, start=6):
            base = ozc_d if dist else ozc_n
            title = (f"Fig. {no} (ours): {ylabel.split(' [')[0]} vs R, "
                     + (f"disturbance (sigma {sigma:.3g}, mean of seeds)" if dist
                        else "no disturbance"))
            pf.versus_r(out / f"{name}.png", _series(groups, row, r_grid, key), ylabel=ylabel,
                        title=title, reference=ref(base[short], groups[
                            "ozc_dist" if dist else "ozc"]),
                        paper_range=PAPER[row][i], paper_span=table_r)
            written.append(f"{name}.png")
        bars = []
        for label, ctrl, rows, pk in (("OZC", "ozc", groups["ozc"], "ozc"),
                                      ("OZC dist.", "ozc", groups["ozc_dist"], "ozc_dist"),
                                      ("NMPC", "nmpc", groups[("nmpc", r_ref)], "nmpc_ref"),
                                      ("NMPC dist.", "nmpc", groups[("nmpc_dist", r_ref)],
                                       "nmpc_ref_dist")):
            sr, sp = _ci(rows, "specific_resistance"), _ci(rows, "speed_mps")
            bars.append({"label": label, "controller": ctrl, "sr": sr.mean, "sr_lo": sr.lo,
                         "sr_hi": sr.hi, "speed": sp.mean, "speed_lo": sp.lo,
                         "speed_hi": sp.hi, "paper_sr": PAPER[pk][0],
                         "paper_speed": PAPER[pk][1]})
        pf.comparison(out / "fig10_comparison.png", bars,
                      title=f"Fig. 10 (ours): comparison at R = {r_ref:g}")
        written.append("fig10_comparison.png")
    if cal is not None:
        pf.sr_vs_sigma(out / "fig_calibration.png", cal.curve, target=cal.target_sr,
                       sigma=cal.sigma, title="Calibration: SR against disturbance sigma "
                                              f"({len(cal.seeds)} seeds)")
        written.append("fig_calibration.png")
    return written


# ------------------------------------------------------------------------------ paired
def _paired(out: Path, groups, has_nmpc, r_ref, seeds) -> dict[str, Any] | None:
    from rimless.viz import paper_figs as pf

    if not has_nmpc:
        return None
    a = ok_values(groups["ozc_dist"], "specific_resistance")
    b = ok_values(groups[("nmpc_dist", r_ref)], "specific_resistance")
    sr = paired(a, b)
    sp = paired(ok_values(groups["ozc_dist"], "speed_mps"),
                ok_values(groups[("nmpc_dist", r_ref)], "speed_mps"))
    pf.paired_differences(out / "fig_paired.png", seeds, a, b, label_a="ozc", label_b="nmpc",
                          title=f"Per-seed SR under the same disturbance (NMPC R = {r_ref:g})")
    res = {"R": r_ref, "sr": sr.as_dict(), "speed": sp.as_dict()}
    _write_text(out / "paired.json", json.dumps(res, indent=2) + "\n")
    pf.write_csv(out / "paired.csv", ["seed", "ozc_sr", "nmpc_sr", "diff_sr", "ozc_speed",
                                      "nmpc_speed"],
                 [(s, x, y, (y - x) if x is not None and y is not None else None,
                   r1["speed_mps"] if r1["status"] == "ok" else None,
                   r2["speed_mps"] if r2["status"] == "ok" else None)
                  for s, x, y, r1, r2 in zip(seeds, a, b, groups["ozc_dist"],
                                             groups[("nmpc_dist", r_ref)], strict=True)])
    return res


# ------------------------------------------------------------------------------ gain sweep
def _gain_sweep(out: Path, groups, has_nmpc, r_grid, kp_grid, kd_grid, n_seeds, r_ref):
    from rimless.viz import paper_figs as pf

    points: list[dict[str, Any]] = []

    def point(ctrl: str, label: str, rows, **extra: Any) -> dict[str, Any]:
        sr, rms = _ci(rows, "specific_resistance"), _ci(rows, "torso_rms_error_rad")
        p = {"controller": ctrl, "label": label, "sr": sr.mean, "sr_lo": sr.lo, "sr_hi": sr.hi,
             "rms": rms.mean, "rms_lo": rms.lo, "rms_hi": rms.hi,
             "speed": _ci(rows, "speed_mps").mean, "n": len(rows), "n_ok": sr.n, **extra}
        points.append(p)
        return p

    for kp in kp_grid:
        for kd in kd_grid:
            point("ozc", f"{kp:g}/{kd:g}", groups[("gain", kp, kd)], kp=kp, kd=kd,
                  paper=(kp, kd) == PAPER_GAINS)
    if has_nmpc:
        for R in r_grid:
            point("nmpc", f"R={R:g}", groups[("nmpc_dist", R)], R=R, paper=r_ref == R)
    pf.sr_vs_tracking(out / "fig_gain_sweep.png", points,
                      title="Fair baseline: SR vs torso tracking error (disturbed, mean of "
                            f"{n_seeds} seeds)")
    res: dict[str, Any] = {"points": points}
    complete = [p for p in points if p["controller"] == "ozc" and p["n_ok"] == n_seeds]
    # gain sets where some seeds fell or stalled: their mean SR is over the survivors only, so
    # they are left out of the search for the lowest SR (and counted in the report)
    partial = [p for p in points if p["controller"] == "ozc" and p["n_ok"] < n_seeds]
    res["excluded_ozc"] = {"gain_sets": len(partial),
                           "runs_not_ok": sum(n_seeds - p["n_ok"] for p in partial),
                           "labels": [p["label"] for p in partial]}
    if complete:
        best = min(complete, key=lambda p: p["sr"])
        res["best_ozc"] = best
        if has_nmpc:
            nm = next(p for p in points if p["controller"] == "nmpc" and p["R"] == r_ref)
            res["nmpc_ref"] = nm
            res["best_vs_nmpc"] = paired(
                ok_values(groups[("gain", best["kp"], best["kd"])], "specific_resistance"),
                ok_values(groups[("nmpc_dist", r_ref)], "specific_resistance")).as_dict()
            if math.isfinite(nm["rms"]):
                matched = min(complete, key=lambda p: abs(math.log(p["rms"] / nm["rms"])))
                res["matched_ozc"] = matched
                res["matched_vs_nmpc"] = paired(
                    ok_values(groups[("gain", matched["kp"], matched["kd"])],
                              "specific_resistance"),
                    ok_values(groups[("nmpc_dist", r_ref)], "specific_resistance")).as_dict()
    _write_text(out / "gain_sweep.json", json.dumps(res, indent=2, default=str) + "\n")
    return res


# ------------------------------------------------------------------------------ report
def _grid_position(best: dict[str, Any], kp_grid, kd_grid) -> str:
    """Where the lowest-SR gain set sits in the grid, as the end of a sentence."""
    sides = [f"{'lowest' if v == min(grid) else 'highest'} {name}"
             for name, v, grid in (("Kp", best["kp"], kp_grid), ("Kd", best["kd"], kd_grid))
             if len(grid) > 1 and v in (min(grid), max(grid))]
    if sides:
        return (f" (on the edge of the grid, at its {' and '.join(sides)}: gains beyond it "
                f"may do better still).")
    return " (inside the grid: softer and stiffer Kp and Kd were tested around it)."


def _verdict(ok: bool) -> str:
    return "reproduces" if ok else "does not reproduce"


def _report(out: Path, *, table, cal, sigma, ratio, seeds, steps, has_nmpc, groups, r_grid,
            table_r, r_ref, pair, gains, figs, timings, workers, scheduler, kp_grid,
            kd_grid) -> None:
    L: list[str] = []
    w = L.append
    w("# Reproduction of Section 4 (2D walking) of Hanazawa et al. 2024\n")
    w(f"Generated by `rimless reproduce 2d` with {seeds} seeds per disturbed setting, "
      f"{steps}-step walks, disturbance sigma = {sigma:.4g} N m at the contact and "
      f"{ratio * sigma:.4g} N m at the hip (paper notes 13), "
      + ("a Dask scheduler " + scheduler if scheduler else f"{workers} worker(s)")
      + f"; wall time {timings['total_s']:.1f} s.\n")
    if not has_nmpc:
        w("**NMPC ('nmpc') is not available in this installation: only the output-zeroing "
          "rows, the gain sweep and the calibration were produced.**\n")
    w("## Table IV\n")
    w(table4_markdown(table, sigma, seeds, table_r, r_ref))
    w(f"A value *reproduces* when the paper's number lies in our 95% CI or within "
      f"{REL_TOL:.0%} of our mean (ranges: when our range overlaps the paper's, with the same "
      f"tolerance).\n")
    for r in table:
        p, o, d = _cell(r)
        at_r = "" if r["reproduces_at_R"] is None else (
            f"; the value at R = {r_ref:g} against the paper's {_fmt(r['paper_at_R'])} "
            f"**{_verdict(r['reproduces_at_R'])}**")
        w(f"- {r['row']}, {r['quantity']}: paper {p}, ours {o} ({d}): range "
          f"**{_verdict(r['reproduces'])}**{at_r}; n_ok = {r['n_ok']}/{r['n']}. {r['note']}."
          if r["reproduces_at_R"] is not None else
          f"- {r['row']}, {r['quantity']}: paper {p}, ours {o} ({d}): "
          f"**{_verdict(r['reproduces'])}**; n_ok = {r['n_ok']}/{r['n']}. {r['note']}.")
    w("")
    # calibration
    w("## Disturbance calibration\n")
    if cal is None:
        w(f"sigma = {sigma:.4g} N m was given (`--sigma`); no calibration was run.\n")
    else:
        w(f"sigma = **{cal.sigma:.4g} N m** (hip/contact ratio {cal.ratio:g}) gives "
          f"output-zeroing control a mean disturbed SR of {cal.achieved_sr:.4f} "
          f"(95% CI [{cal.achieved_ci[0]:.4f}, {cal.achieved_ci[1]:.4f}], {cal.n_ok} seeds "
          f"{cal.seeds[0]}..{cal.seeds[-1]}) against the paper's {cal.target_sr}.  "
          f"Found by a coarse grid and Illinois regula falsi in "
          f"{len(cal.evaluations) - len(cal.settings['sigma_grid'])} refinement evaluations "
          f"(each the mean over the same seeds, common random numbers).  "
          f"The OZC mean SR(sigma) on the grid is "
          f"{'monotone increasing' if cal.monotone else 'NOT monotone'}.  On the evaluation "
          f"seeds (1..{seeds}, not used for calibration) OZC's disturbed SR is "
          f"{_ci(groups['ozc_dist'], 'specific_resistance').text('.4f')}.\n")
        if cal.advantage:
            w("NMPC - OZC per-seed SR difference (paired, calibration seeds) across sigma:\n")
            w("| sigma [N m] | OZC SR | NMPC SR | NMPC - OZC [95% CI] | sign test p |")
            w("|---|---|---|---|---|")
            by = {(c["controller"], c["sigma"]): c for c in cal.curve}
            for a in cal.advantage:
                s = a["sigma"]
                ci = MeanCI(a["diff_mean"], a["diff_lo"], a["diff_hi"], math.nan, a["n"])
                w(f"| {s:.3g} | {_fmt(by[('ozc', s)]['sr_mean'], '.4f')} | "
                  f"{_fmt(by[(a['controller'], s)]['sr_mean'], '.4f')} | {ci.text('+.4f')} | "
                  f"{_fmt(a['sign_pvalue'], '.3g')} |")
            holds = [a["sigma"] for a in cal.advantage
                     if math.isfinite(a["diff_hi"]) and a["diff_hi"] < 0]
            not_holds = [a["sigma"] for a in cal.advantage if a["sigma"] not in holds]
            diffs = [a["diff_mean"] for a in cal.advantage]
            grows = all(b <= a for a, b in zip(diffs, diffs[1:], strict=False))
            w("")
            w(f"NMPC's SR is lower than OZC's with 95% confidence at sigma = "
              f"{', '.join(f'{s:.3g}' for s in holds) or 'none'}"
              + (f"; not at sigma = {', '.join(f'{s:.3g}' for s in not_holds)}"
                 if not_holds else "")
              + ".  The mean difference "
              + ("becomes more negative with every step up in sigma."
                 if grows else "is not monotone in sigma.")
              + f"  (t-intervals over {len(cal.seeds)} calibration seeds.)\n")
    # paired
    if pair is not None:
        s = pair["sr"]
        ci = MeanCI(s["diff_mean"], s["diff_lo"], s["diff_hi"], math.nan, s["n"])
        w("## Paired comparison (evaluation seeds, same disturbance)\n")
        spd = pair["speed"]
        spd_ci = MeanCI(spd["diff_mean"], spd["diff_lo"], spd["diff_hi"], math.nan, spd["n"])
        w(f"NMPC (R = {r_ref:g}) - OZC, per-seed SR difference: {ci.text('+.4f')} over "
          f"{s['n']} seeds; paired t-test t = {_fmt(s['t_statistic'], '.2f')}, "
          f"p = {_fmt(s['t_pvalue'], '.2g')}; sign test {s['n_negative']} seeds lower, "
          f"{s['n_positive']} higher, p = {_fmt(s['sign_pvalue'], '.2g')}.  Paper: "
          f"0.084 - 0.158 = -0.074 (one run).  Speed difference: {spd_ci.text('+.3f')} m/s.  "
          f"Data: `paired.csv`, `paired.json`, `fig_paired.png`.\n")
    # gains
    w("## Fair baseline: output-zeroing gain sweep\n")
    best = gains.get("best_ozc")
    if best is not None:
        paper_pt = next((p for p in gains["points"] if p["controller"] == "ozc" and
                         p.get("paper")), None)
        w(f"Kp x Kd grid under the same disturbance and seeds (`fig_gain_sweep.png`, "
          f"`fig_gain_sweep.csv`).  Paper gains (Kp = 5000, Kd = 90): SR "
          f"{_fmt(paper_pt['sr'] if paper_pt else None, '.4f')}, torso RMS error "
          f"{_fmt(paper_pt['rms'] if paper_pt else None, '.4f')} rad.  Lowest mean SR of "
          f"the grid (all seeds walking): Kp = {best['kp']:g}, Kd = {best['kd']:g}, SR "
          f"{best['sr']:.4f} [{_fmt(best['sr_lo'], '.4f')}, {_fmt(best['sr_hi'], '.4f')}], "
          f"RMS {best['rms']:.4f} rad" + _grid_position(best, kp_grid, kd_grid))
        ex = gains.get("excluded_ozc", {})
        if ex.get("gain_sets"):
            w(f"{ex['gain_sets']} of {len(kp_grid) * len(kd_grid)} gain sets (Kp/Kd "
              f"{', '.join(ex['labels'])}) had seeds that did not finish the walk "
              f"({ex['runs_not_ok']} runs in all, status not ok) and are left out of that "
              f"search.")
        if "nmpc_ref" in gains:
            nm = gains["nmpc_ref"]
            bv = gains["best_vs_nmpc"]
            w(f"NMPC at R = {r_ref:g}: SR {nm['sr']:.4f} [{_fmt(nm['sr_lo'], '.4f')}, "
              f"{_fmt(nm['sr_hi'], '.4f')}], RMS {_fmt(nm['rms'], '.4f')} rad.  "
              f"NMPC - best OZC per seed: {bv['diff_mean']:+.4f} "
              f"[{_fmt(bv['diff_lo'], '+.4f')}, {_fmt(bv['diff_hi'], '+.4f')}], sign test "
              f"p = {_fmt(bv['sign_pvalue'], '.2g')}.")
            if "matched_ozc" in gains:
                m, mv = gains["matched_ozc"], gains["matched_vs_nmpc"]
                w(f"The OZC gains with the torso RMS error closest to NMPC's "
                  f"(Kp = {m['kp']:g}, Kd = {m['kd']:g}, RMS {m['rms']:.4f} rad) have SR "
                  f"{m['sr']:.4f}; NMPC - that OZC: {mv['diff_mean']:+.4f} "
                  f"[{_fmt(mv['diff_lo'], '+.4f')}, {_fmt(mv['diff_hi'], '+.4f')}].")
            ozc_sr = paper_pt["sr"] if paper_pt else math.nan
            gap = ozc_sr - nm["sr"]
            closed = (ozc_sr - best["sr"]) / gap if gap > 0 else math.nan
            tighter = nm["rms"] / paper_pt["rms"] if paper_pt and paper_pt["rms"] else math.nan
            not_worse = math.isfinite(bv["diff_lo"]) and bv["diff_lo"] <= 0 <= bv["diff_hi"]
            w("")
            w(f"**Gap closed by retuning OZC: {_fmt(100 * closed, '.0f')}%** of the SR gap "
              f"between OZC with the paper's gains ({_fmt(ozc_sr, '.4f')}) and NMPC "
              f"({nm['sr']:.4f})"
              + (" (over 100%: the best OZC gains have a lower mean SR than NMPC).  "
                 if math.isfinite(closed) and closed > 1 else ".  ")
              + ("NMPC and the best OZC gains are not distinguishable at 95% (paired). "
                 if not_worse else
                 ("NMPC is still lower than the best OZC gains at 95% (paired). "
                  if bv["diff_hi"] < 0 else
                  "The best OZC gains are lower than NMPC at 95% (paired). "))
              + f"The paper's gains hold the torso about {_fmt(tighter, '.2g')} times more "
                f"tightly (RMS error) than NMPC does"
              + (": most of NMPC's advantage under disturbance is the softer torso tracking "
                 "its weights choose, which OZC can also be tuned to.\n"
                 if math.isfinite(closed) and closed > 0.5 else
                 "; softer OZC gains recover less than half of the gap.\n"))
        else:
            w("")
    # NMPC trends (Figs 6-9)
    if has_nmpc:
        w("## SR and speed against R (Figs 6-9)\n")
        for row, text in (("nmpc", "without disturbance"), ("nmpc_dist", "with disturbance")):
            sr = [(R, _ci(groups[(row, R)], "specific_resistance").mean) for R in r_grid]
            sp = [(R, _ci(groups[(row, R)], "speed_mps").mean) for R in r_grid]
            fin = [(R, v) for R, v in sr if math.isfinite(v)]
            fsp = [(R, v) for R, v in sp if math.isfinite(v)]

            def trend(pts, lo=-math.inf, hi=math.inf) -> str:
                v = [y for x, y in pts if lo - 1e-12 <= x <= hi + 1e-12]
                if len(v) < 2:
                    return "n/a"
                if all(b >= a for a, b in zip(v, v[1:], strict=False)):
                    return "increasing"
                if all(b <= a for a, b in zip(v, v[1:], strict=False)):
                    return "decreasing"
                return "not monotone"

            w(f"- {text}: SR "
              + ", ".join(f"{v:.4f} (R={R:g})" for R, v in fin)
              + "; speed " + ", ".join(f"{v:.3f}" for _, v in fsp) + " m/s.  Over the whole "
                f"grid SR is {trend(fin)} and speed {trend(fsp)} in R; over Table IV's span "
                f"[{table_r[0]:g}, {table_r[1]:g}] SR is {trend(fin, *table_r)} and speed "
                f"{trend(fsp, *table_r)}."
              + ("  Paper: SR and speed increase slightly with R." if row == "nmpc" else
                 "  Paper: SR decreases and speed increases monotonically with R."))
        fell = [R for R in r_grid if _n_ok(groups[("nmpc", R)]) == 0]
        if fell:
            w(f"- NMPC does not walk without disturbance at R = "
              f"{', '.join(f'{r:g}' for r in fell)}.")
        w("")
    ozc_n, ozc_d = _ci(groups["ozc"], "speed_mps"), _ci(groups["ozc_dist"], "speed_mps")
    w("## Known differences and why\n")
    nm_n = _ci(groups[("nmpc", r_ref)], "speed_mps") if has_nmpc else None
    nm_d = _ci(groups[("nmpc_dist", r_ref)], "speed_mps") if has_nmpc else None
    w(f"- Disturbed walking speed: the paper reports that the disturbance *raises* the speed "
      f"(OZC 0.757 -> 0.806 m/s, NMPC 0.772 -> 0.824 m/s, +6-7%); with zero-mean torques "
      f"redrawn every 5 ms (paper notes 13) ours goes {ozc_n.mean:.3f} -> {ozc_d.text('.3f')} m/s "
      f"for OZC"
      + (f" and {nm_n.mean:.3f} -> {nm_d.text('.3f')} m/s for NMPC" if nm_n else "")
      + ".  The paper does not state its disturbance's magnitude, redraw period or whether "
        "it has a bias, so the cause of its speed-up cannot be recovered from the text; a "
        "zero-mean disturbance as specified by paper notes 13 does not produce it here.")
    w("- The undisturbed numbers depend only on the model and controllers (no noise), so "
      "their differences from the paper come from the model, the impact handling (paper notes "
      "11-12) and the NMPC's cost scaling (paper notes 6), not from statistics.")
    spd = next((r for r in table if r["key"] == "nmpc" and r["quantity"] == "speed_mps"),
               None)
    w(f"- Table IV's NMPC ranges depend on which R the paper swept, which it does not state. "
      f"Its disturbed NMPC SR is lowest (0.084) at R = 0.045 (Fig 10) and decreases "
      f"monotonically with R (Section 4.4), so R = 0.045 is the top of its grid; ours span R "
      f"in [{table_r[0]:g}, {table_r[1]:g}]"
      + (f", over which our undisturbed NMPC speed is {_fmt(spd['ours_range_lo'])} - "
         f"{_fmt(spd['ours_range_hi'])} m/s against the paper's 0.759 - 0.782 m/s" if spd
         else "")
      + f"; the figures span R = {min(r_grid):g} - {max(r_grid):g}.")
    w("")
    w("## Files\n")
    w("`table4.csv`, `table4.md`, " + ", ".join(f"`{f}`" for f in figs)
      + " (each PNG with its CSV), `fig_gain_sweep.png`, `gain_sweep.json`, "
      + ("`paired.csv`, `paired.json`, `fig_paired.png`, " if pair else "")
      + ("`calibration.json`, " if cal else "")
      + "`timings.json`, raw rows in `sweeps/*/runs.parquet`.\n")
    w("Timings [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()) + ".\n")
    _write_text(out / "report.md", "\n".join(L))


__all__ = ["KD_GRID", "KP_GRID", "PAPER", "R_GRID", "R_REF", "TABLE_R", "Reproduce2D",
           "reproduce_2d", "table4_markdown"]
