"""Gait analysis as a study: fixed points and multipliers, basins, MFPT against disturbance, for
the paper's controllers, written as CSV/Parquet/JSON, figures and ``report.md``.

The Monte Carlo cross-check of the MFPT runs its censored walks through the sweep engine
(:func:`rimless.experiments.engine.run_sweep`), started at the fixed point's plant state with
the controller reset there, under the analysis configuration (paper notes 28, 29).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rimless.experiments.engine import read_runs, run_sweep
from rimless.experiments.spec import Run
from rimless.gait.basin import CLASSES, BasinResult, basin_slice, check_axes, default_axes
from rimless.gait.fixedpoint import FixedPoint, find_fixed_point
from rimless.gait.mfpt import MFPTResult, first_passage_values, mfpt_from_walks, mfpt_markov
from rimless.gait.returnmap import analysis_config
from rimless.outputs import atomic_path, atomic_write_text, write_csv, write_json
from rimless.params import Config, ParameterError, make_config
from rimless.sim import simulate
from rimless.simulators import get_simulator

__all__ = ["CALIBRATED_SIGMA", "GAIT_CONTROLLERS", "gait_report", "mfpt", "mfpt_montecarlo",
           "montecarlo_result", "montecarlo_runs", "walk_values", "write_basin"]

#: The paper's controllers as the gait report analyses them: OZC with Table II's gains, the
#: retuned OZC of the gain sweep (paper notes 26) and the NMPC at R = 0.045 (Table III).
GAIT_CONTROLLERS: dict[str, dict[str, Any]] = {
    "OZC (Kp 5000, Kd 90)": {"controller": "ozc"},
    "OZC retuned (Kp 100, Kd 15)": {"controller": "ozc", "ozc.kp": 100.0, "ozc.kd": 15.0},
    "NMPC (R 0.045)": {"controller": "nmpc", "nmpc.R": 0.045},
}
#: The calibrated disturbance of the 2D reproduction [N m] (paper notes 27).
CALIBRATED_SIGMA = 2.733


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    return obj


def write_dict_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    header: list[str] = []
    for r in rows:
        header += [k for k in r if k not in header]
    write_csv(path, header, [[r.get(k) for k in header] for r in rows])


def write_basin(config: Config, out: Path, *, fp: FixedPoint | None = None,
                axes: tuple[str, str] | None = None, ranges: Any = None,
                n: tuple[int, int] = (100, 100), max_steps: int = 60, workers: int = 2,
                title: str | None = None) -> BasinResult:
    """A basin slice written to ``out``: basin.csv, basin.parquet, basin.json, fig_basin.png."""
    from rimless.viz.gait_figs import plot_basins

    if axes is not None:
        check_axes(config.model, axes)
    fp = fp or find_fixed_point(config)
    res = basin_slice(config, fp, axes=axes, ranges=ranges, n=n, max_steps=max_steps,
                      workers=workers)
    out.mkdir(parents=True, exist_ok=True)
    rows = res.rows()
    write_dict_csv(out / "basin.csv", rows)
    with atomic_path(out / "basin.parquet") as tmp:
        pq.write_table(pa.Table.from_pylist(rows), tmp)
    write_json(out / "basin.json", finite_or_none(basin_summary(res)))
    i0, i1 = check_axes(config.model, res.axes)
    plot_basins([{"title": title or config.controller, "xs": res.xs, "ys": res.ys,
                  "cls": res.cls, "axes": res.axes, "fixed_point": (fp.x[i0], fp.x[i1])}],
                out / "fig_basin.png", CLASSES)
    return res


def basin_summary(res: BasinResult) -> dict[str, Any]:
    return {"axes": list(res.axes), "grid": [len(res.xs), len(res.ys)],
            "range": [[float(res.xs[0]), float(res.xs[-1])], [float(res.ys[0]),
                                                                float(res.ys[-1])]],
            "counts": {c: int(np.sum(res.cls == i)) for i, c in enumerate(CLASSES)},
            "converged_fraction": res.converged_fraction, "basin_area": res.basin_area(),
            "wall_s": res.wall_s, "workers": res.workers,
            "fixed_point": res.fixed_point.to_json()}


def mfpt_montecarlo(config: Config, fp: FixedPoint, sigma: float, *, walks: int = 200,
                    max_steps: int = 2000, workers: int = 2, out: Path | None = None,
                    seed0: int = 1, rel_tol: float | None = None, max_walks: int = 20_000
                    ) -> MFPTResult:
    """Censored walks through the sweep engine: ``walks`` disturbed walks of at most
    ``max_steps`` steps from the fixed point (analysis configuration), MFPT = exposure /
    failures with its exact Poisson interval.

    ``rel_tol``: walk until the interval's half-width is at most ``rel_tol`` of the estimate.
    The first ``walks`` are a pilot; each further round adds the walks that the failures per
    walk so far say the precision needs (5% more), seeds continuing, up to ``max_walks`` in
    all.  A pilot without a failure ends it (the MFPT is beyond what walks resolve there: the
    Markov chain is the method).  ``detail`` reports ``rel_half_width``, ``converged`` and the
    walks of every round."""
    if rel_tol is not None and not 0 < rel_tol < 1:
        raise ParameterError(f"rel_tol: must be in (0, 1), got {rel_tol}")
    if max_walks < walks:
        raise ParameterError(f"max_walks: must be >= walks ({walks}), got {max_walks}")
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        where = out if out is not None else Path(tmp) / "walks"
        n, rounds = walks, []
        while True:
            base, runs = montecarlo_runs(config, fp, sigma, walks=n, max_steps=max_steps,
                                         seed0=seed0)
            # later rounds run only the new seeds (the runs stored so far are skipped)
            run_sweep(runs, where, workers=workers, progress=False, label="mfpt",
                      resume=bool(rounds))
            rounds.append(n - sum(rounds))
            rows = read_runs(where)
            res = montecarlo_result(base, rows, sigma, max_steps=max_steps)
            k = res.detail["failures"]
            half = ((res.interval[1] - res.interval[0]) / (2 * res.mfpt_steps)
                    if k else math.inf)
            res.detail.update({"rel_half_width": half if k else None, "rounds": rounds})
            if rel_tol is None:
                break
            res.detail.update({"rel_tol": rel_tol, "converged": bool(half <= rel_tol)})
            if half <= rel_tol or k == 0 or n >= max_walks or len(rounds) >= 6:
                break
            # the half-width falls as 1 / sqrt(failures): walks for the failures it needs
            need = (half / rel_tol) ** 2 * n
            n = min(max_walks, max(n + 1, math.ceil(1.05 * need)))
    return dataclasses.replace(res, wall_s=time.perf_counter() - start)


def montecarlo_runs(config: Config, fp: FixedPoint, sigma: float, *, walks: int,
                    max_steps: int, seed0: int = 1, prefix: str = "mfpt"
                    ) -> tuple[Config, list[Run]]:
    """The censored walks of a Monte Carlo MFPT as sweep runs (ids ``prefix-SEED``): from the
    fixed point's plant state under the analysis configuration, seeds ``seed0`` on; and that
    configuration."""
    if walks < 1 or max_steps < 1:
        raise ParameterError(f"walks, max_steps: must be >= 1, got {walks}, {max_steps}")
    # the time budget per step: 1 s, or two periods of the gait when that is longer (a slow
    # robot, or one in other time units), so that the walks end by failure or by the step limit
    per_step = max(1.0, 2.0 * fp.period) if math.isfinite(fp.period) else 1.0
    base = analysis_config(config).replace(**{
        "sim.x0": tuple(float(v) for v in fp.x), "sim.steps": max_steps, "sim.duration": None,
        "sim.max_duration": per_step * max_steps, "sim.disturbance_std_contact": sigma,
        "sim.disturbance_std_hip": sigma})
    sim2d = get_simulator("2d")
    runs = [Run(id=f"{prefix}-{seed0 + k}",
                settings=sim2d.settings(base.replace(**{"sim.seed": seed0 + k})))
            for k in range(walks)]
    return base, runs


def walk_values(rows: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Each walk's actuator work [J] and hub advance [m], whole (a failing walk up to its
    failure), from the sweep rows."""
    duration = np.array([float(r["duration_s"] or 0.0) for r in rows])
    power = np.nan_to_num(np.array([r["mean_power_w"] for r in rows], float))
    speed = np.nan_to_num(np.array([r["speed_mps"] for r in rows], float))
    return power * duration, speed * duration


def montecarlo_result(base: Config, rows: list[dict[str, Any]], sigma: float, *,
                      max_steps: int, wall_s: float = math.nan) -> MFPTResult:
    """The MFPT of the rows of :func:`montecarlo_runs` and the first-passage values beside it
    (every walk whole, the failing ones up to their failure)."""
    steps = np.array([int(r["steps"] or 0) for r in rows])
    failed = np.array([r["status"] != "ok" for r in rows])
    res = mfpt_from_walks(steps, failed, sigma, wall_s=wall_s)
    res.detail["max_steps"] = max_steps
    w, d = walk_values(rows)
    work, distance = float(w.sum()), float(d.sum())
    k = int(failed.sum())
    res.detail.update({"work_J": work, "distance_m": distance,
                       **first_passage_values(base, work, distance, 1.0 / k if k else None)})
    res.detail["reasons"] = sorted({str(r["reason"]) for r in rows if r["status"] != "ok"})
    return res


def mfpt(config: Config, sigma: float, *, method: str = "markov", fp: FixedPoint | None = None,
         workers: int = 2, radii: tuple[float, ...] = (1.0, 0.7, 0.5), samples: int = 40,
         walks: int = 200, max_steps: int = 2000, kernel: str = "gaussian",
         rel_tol: float | None = None, max_walks: int = 20_000) -> MFPTResult:
    """MFPT of ``config``'s gait at ``sigma`` by ``method`` ("markov" or "montecarlo";
    ``rel_tol`` and ``max_walks``: the Monte Carlo's precision target, see
    :func:`mfpt_montecarlo`)."""
    if method not in ("markov", "montecarlo"):
        raise ParameterError(f"method: {method!r} is not one of 'markov', 'montecarlo'")
    if not sigma > 0:
        raise ParameterError(f"disturbance_std: must be > 0, got {sigma}")
    fp = fp or find_fixed_point(config)
    if fp.status != "ok":
        raise ParameterError(f"fixed point: none found ({fp.message})")
    if method == "markov":
        return mfpt_markov(config, fp, sigma, radii=radii, samples=samples, workers=workers,
                           kernel=kernel)
    return mfpt_montecarlo(config, fp, sigma, walks=walks, max_steps=max_steps,
                           workers=workers, rel_tol=rel_tol, max_walks=max_walks)


# ------------------------------------------------------------------------------ the report
def gait_report(out: Path, *, sigmas: tuple[float, ...] = (0.5, 1.0, 2.0, CALIBRATED_SIGMA, 4.0,
                                                           6.0, 8.0, 10.0),
                mc_sigmas: tuple[float, ...] = (8.0, 10.0), basin_grid: int = 60,
                radii: tuple[float, ...] = (1.0, 0.7), samples: int = 40, mc_walks: int = 200,
                workers: int = 2, controllers: dict[str, dict[str, Any]] | None = None,
                preset: str = "paper-2d") -> dict[str, Any]:
    """The gait study of the paper's controllers (see the module docstring)."""
    from rimless.viz.gait_figs import plot_basins, plot_mfpt

    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    controllers = controllers or GAIT_CONTROLLERS
    results: dict[str, Any] = {}
    panels, series = [], []
    mfpt_rows: list[dict[str, Any]] = []
    for label, over in controllers.items():
        cfg = make_config(preset, over)
        fp = find_fixed_point(cfg)
        paper = simulate(cfg).summary()  # the paper's walk: free clock, growing horizon
        entry: dict[str, Any] = {"fixed_point": fp.to_json(), "paper_walk": {
            k: paper.get(k) for k in ("status", "speed_mps", "specific_resistance",
                                      "step_period_s")}}
        if fp.status != "ok":
            results[label] = entry
            continue
        axes = default_axes(cfg.model)
        b = basin_slice(cfg, fp, axes=axes, n=(basin_grid, basin_grid), workers=workers)
        entry["basin"] = basin_summary(b)
        i0, i1 = check_axes(cfg.model, axes)
        panels.append({"title": label, "xs": b.xs, "ys": b.ys, "cls": b.cls, "axes": axes,
                       "fixed_point": (fp.x[i0], fp.x[i1])})
        s: dict[str, Any] = {"label": label, "sigma": [], "mfpt": [], "lo": [], "hi": [],
                             "mc_sigma": [], "mc": [], "mc_lo": [], "mc_hi": []}
        for sigma in sigmas:
            r = mfpt_markov(cfg, fp, sigma, radii=radii, samples=samples, workers=workers)
            s["sigma"].append(sigma)
            s["mfpt"].append(r.mfpt_steps)
            s["lo"].append(r.interval[0])
            s["hi"].append(r.interval[1])
            row = {"controller": label, "sigma": sigma, "method": "markov",
                   "mfpt_steps": r.mfpt_steps, "lo": r.interval[0], "hi": r.interval[1],
                   "states": r.detail["mesh_size"], "wall_s": r.wall_s}
            mfpt_rows.append(row)
            if sigma in mc_sigmas:
                # serial: a few hundred short walks take seconds, less than a cluster's start
                mc = mfpt_montecarlo(cfg, fp, sigma, walks=mc_walks, workers=1)
                s["mc_sigma"].append(sigma)
                s["mc"].append(mc.mfpt_steps)
                s["mc_lo"].append(mc.interval[0])
                s["mc_hi"].append(mc.interval[1])
                mfpt_rows.append({"controller": label, "sigma": sigma, "method": "montecarlo",
                                  "mfpt_steps": mc.mfpt_steps, "lo": mc.interval[0],
                                  "hi": mc.interval[1], "states": None, "wall_s": mc.wall_s,
                                  "failures": mc.detail["failures"],
                                  "reasons": "; ".join(mc.detail["reasons"])})
        series.append(s)
        results[label] = entry
    plot_basins(panels, out / "fig_basins.png", CLASSES)
    write_dict_csv(out / "basins.csv", [
        {"controller": p["title"], p["axes"][0]: float(x), p["axes"][1]: float(y),
         "class": CLASSES[int(p["cls"][j, i])]}
        for p in panels for j, y in enumerate(p["ys"]) for i, x in enumerate(p["xs"])])
    plot_mfpt(series, out / "fig_mfpt.png", calibrated=CALIBRATED_SIGMA)
    write_dict_csv(out / "mfpt.csv", mfpt_rows)
    summary = {"controllers": results, "mfpt": mfpt_rows, "sigmas": list(sigmas),
               "answers": _answers(results, mfpt_rows), "wall_s": time.perf_counter() - start}
    write_json(out / "gait_report.json", finite_or_none(summary))
    atomic_write_text(out / "report.md", _report_md(summary, radii, samples, basin_grid))
    return summary


def _answers(results: dict[str, Any], mfpt_rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Which controller is the most contractive limit cycle, has the largest basin, and
    survives longest at each sigma (Markov chain; ties and unresolved values said so)."""
    ok = {k: e for k, e in results.items() if e["fixed_point"]["status"] == "ok"}
    out: dict[str, Any] = {}
    if ok:
        out["most_stable"] = min(ok, key=lambda k: ok[k]["fixed_point"]["spectral_radius"])
        basins = {k: e["basin"]["converged_fraction"] for k, e in ok.items() if "basin" in e}
        if basins:
            out["largest_basin"] = max(basins, key=basins.get)  # type: ignore[arg-type]
    longest: dict[str, Any] = {}
    for sigma in sorted({r["sigma"] for r in mfpt_rows}):
        rows = [r for r in mfpt_rows if r["sigma"] == sigma and r["method"] == "markov"]
        finite = [r for r in rows if math.isfinite(r["mfpt_steps"])]
        if len(finite) < len(rows) and len(rows) - len(finite) > 1:
            longest[str(sigma)] = "unresolved (several beyond the chain's reach)"
        elif len(finite) < len(rows):
            longest[str(sigma)] = next(r["controller"] for r in rows
                                       if not math.isfinite(r["mfpt_steps"]))
        elif finite:
            best = max(finite, key=lambda r: r["mfpt_steps"])
            rest = [r for r in finite if r is not best]
            overlap = any(r["hi"] >= best["lo"] for r in rest)
            longest[str(sigma)] = best["controller"] + (" (intervals overlap)" if overlap
                                                        else "")
    out["longest_mfpt"] = longest
    return out


def _num(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "inf" if isinstance(v, float) and v > 0 else "-"
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def _report_md(summary: dict[str, Any], radii: tuple[float, ...], samples: int,
               basin_grid: int) -> str:
    L = ["# Gait analysis of the paper's controllers", "",
         "Closed loop analysed with the sample and disturbance clocks restarted at every "
         "touchdown (paper notes 28) and the NMPC horizon at full length, T = Tf "
         "(paper notes 29). 'Paper walk' is the paper's 20-step walk (free clock, growing "
         "horizon) for comparison.", "",
         "## Fixed points and Floquet multipliers", "",
         "| controller | spectral radius | multipliers (largest 3, modulus) | speed [m/s] | SR "
         "| period [s] | paper walk SR | paper walk speed |", "|---|---|---|---|---|---|---|---|"]
    for label, e in summary["controllers"].items():
        fp = e["fixed_point"]
        pw = e["paper_walk"]
        if fp["status"] != "ok":
            L.append(f"| {label} | not found: {fp['message']} | | | | | | |")
            continue
        mods = ", ".join(_num(math.hypot(*m), 3) for m in fp["multipliers"][:3])
        L.append(f"| {label} | {_num(fp['spectral_radius'])} | {mods} | "
                 f"{_num(fp['speed_mps'])} | {_num(fp['specific_resistance'])} | "
                 f"{_num(fp['period_s'])} | {_num(pw['specific_resistance'])} | "
                 f"{_num(pw['speed_mps'])} |")
    L += ["", f"## Basins of attraction ({basin_grid} x {basin_grid} slice)", "",
          "Starts on the post-impact section, the other coordinates and the controller's "
          "memory at the fixed point; converged = within 1e-6 of the fixed point in at most 60 "
          "steps. Figure: `fig_basins.png`.", "",
          "| controller | axes | range | converged fraction | basin area | stalled | fell |",
          "|---|---|---|---|---|---|---|"]
    for label, e in summary["controllers"].items():
        b = e.get("basin")
        if not b:
            continue
        rng = "; ".join(f"{a} {_num(lo, 3)}..{_num(hi, 3)}" for a, (lo, hi)
                        in zip(b["axes"], b["range"], strict=True))
        L.append(f"| {label} | {', '.join(b['axes'])} | {rng} | "
                 f"{_num(b['converged_fraction'], 3)} | {_num(b['basin_area'], 3)} | "
                 f"{b['counts']['stalled']} | {b['counts']['fell']} |")
    L += ["", "## Mean first-passage time", "",
          f"Markov chain on a mesh of reachable post-impact states, radii {list(radii)} "
          f"standard deviations, {samples} one-step walks per state, Gaussian transition "
          f"kernel fitted to them (paper notes 30); the "
          "interval is the range over the finest two meshes. Monte Carlo: censored walks "
          "(at most 2000 steps) from the fixed point through the sweep engine, 95% Poisson "
          "interval. 'inf': no path to failure was resolved (beyond the chain's reach). "
          "Figure: `fig_mfpt.png`.", "",
          "| controller | sigma [N m] | method | MFPT [steps] | interval | states / failures |",
          "|---|---|---|---|---|---|"]
    for r in summary["mfpt"]:
        extra = r.get("states") if r["method"] == "markov" else r.get("failures")
        L.append(f"| {r['controller']} | {_num(r['sigma'], 4)} | {r['method']} | "
                 f"{_num(r['mfpt_steps'])} | {_num(r['lo'])} .. {_num(r['hi'])} | {extra} |")
    ans = summary.get("answers", {})
    L += ["", "## Answers", "",
          f"* Most contractive limit cycle (smallest spectral radius): "
          f"{ans.get('most_stable', '-')}.",
          f"* Largest basin in the slice: {ans.get('largest_basin', '-')}.",
          "* Survives longest (largest MFPT, Markov chain):"]
    L += [f"  * sigma = {sig} N m: {who}" for sig, who in ans.get("longest_mfpt", {}).items()]
    L += ["", f"Wall time: {summary['wall_s']:.0f} s.", ""]
    return "\n".join(L)
