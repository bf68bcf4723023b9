"""``rimless gait frontier``: efficiency against robustness, the disturbed SR against the mean
first-passage time, for every controller family, and the Pareto front of each.

For a designer the question after "which controller is more efficient" is the frontier: for a
given mean time between falls, what is the lowest SR any controller reaches, and which
controller gets there?  For each family

* **OZC** over the gains Kp x Kd (:data:`OZC_GRID`), and optionally the torso angle theta2d
  the law holds (a third entry of a grid point; the default grid keeps the preset's),
* **NMPC** over the input weight R, a scale of the torso weights (Q and Sf on theta2 and its
  rate) and the horizon Tf (:data:`NMPC_GRID`),

and for the paper's three controllers (marked), each point is walked by Monte Carlo at each
sigma: ``walks`` disturbed walks of at most ``max_steps`` steps from the point's own fixed point
(the analysis configuration of the gait tools, paper notes 28-29), all of them in one sweep
through the engine (both cores, one cluster start).  Per point and sigma:

* **MFPT** = exposure / failures with its exact 95% Poisson interval
  (:func:`rimless.gait.mfpt.mfpt_from_walks`); no failure gives a lower bound only;
* **the disturbed SR** as the first-passage value's ratio: the actuator work of *whole walks*
  over M g times their hub advance, failing walks counted up to their failure
  (:func:`rimless.gait.mfpt.first_passage_values`).  A mean of SR over the walks that survived
  would flatter fragile controllers (half of the retuned OZC's 20-step walks stall at
  sigma = 8 N m); this ratio cannot.  Its 95% interval is a bootstrap over the walks (2000
  resamples, seeded).

The front of a family (and of all points) is the set of points that no other point beats in
both: an SR at most as high and an MFPT at least as long, one of them strictly.  A point
*dominates the paper's controllers* when its MFPT is at least the longest of theirs and its SR
at most the lowest of theirs; a dominating point is reported with whether its intervals clear
theirs.  The bound drawn is SR_min of the energy-optimal periodic gait (undisturbed, torque
limit 10 N m, at the undisturbed OZC walk's speed;
:func:`rimless.optimal.collocation.optimal_gait`); a disturbance does work of its own, so it
bounds the undisturbed walk, and the disturbed points are read against it.

**Another robot** (``preset``): the references are the preset's own controller (its OZC, with
the preset's gains) instead of the paper's three, and the family is OZC's (the NMPC family's
torso weights are the paper robot's).  Its preset's controller must be OZC.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rimless.experiments.engine import read_runs, run_sweep
from rimless.experiments.gait_study import (
    GAIT_CONTROLLERS,
    finite_or_none,
    montecarlo_result,
    montecarlo_runs,
    walk_values,
    write_dict_csv,
)
from rimless.gait.fixedpoint import find_fixed_point
from rimless.metrics import specific_resistance
from rimless.model import build_model
from rimless.outputs import atomic_write_text, write_json
from rimless.params import Config, ParameterError, make_config

__all__ = ["NMPC_GRID", "OZC_GRID", "RobustFrontier", "RobustPoint", "family_points",
           "gait_frontier", "pareto", "point_config", "reference_points", "references_name",
           "render_frontier", "reproduction_section", "walk_points", "write_frontier"]

#: OZC gains (Kp, Kd) of the OZC family (a point may add a third entry, theta2d [rad]).
OZC_GRID: tuple[tuple[float, float], ...] = tuple(
    (kp, kd) for kp in (100.0, 300.0, 1000.0, 5000.0) for kd in (15.0, 40.0, 90.0))
#: NMPC settings (R, torso weight scale, Tf) of the NMPC family.
NMPC_GRID: tuple[tuple[float, float, float], ...] = tuple(
    (R, q, tf) for R in (0.01, 0.045, 0.2) for q in (0.3, 1.0) for tf in (0.05, 0.1))
#: The paper's controllers (GAIT_CONTROLLERS), by family.
PAPER_FAMILY = {"OZC (Kp 5000, Kd 90)": "ozc", "OZC retuned (Kp 100, Kd 15)": "ozc",
                "NMPC (R 0.045)": "nmpc"}
BOOTSTRAP = 2000


def _nmpc_overrides(base: Config, R: float, q: float, tf: float) -> dict[str, Any]:
    Q, Sf = list(base.nmpc.Q), list(base.nmpc.Sf)
    for k in (1, 3):  # theta2 and its rate (the torso's weights)
        Q[k] *= q
        Sf[k] *= q
    return {"controller": "nmpc", "nmpc.R": R, "nmpc.Q": tuple(Q), "nmpc.Sf": tuple(Sf),
            "nmpc.Tf": tf}


#: The paper robot's preset: its references are the paper's three controllers.
PAPER_PRESET = "paper-2d"


def point_config(preset: str, overrides: Mapping[str, Any] | None = None,
                 sets: Mapping[str, Any] | None = None) -> Config:
    """The configuration of a point: ``preset``, then ``sets`` (the command line's ``--set``,
    common to every point), then the point's own ``overrides``."""
    return make_config(preset, {**(sets or {}), **(overrides or {})})


def reference_points(preset: str, sets: Mapping[str, Any] | None = None
                     ) -> list[tuple[str, str, dict[str, Any]]]:
    """(family, label, overrides) of the controllers a preset's points are compared with: the
    paper's three for the paper's robot, the preset's own OZC for another robot (a one-line
    error when its controller is not OZC); ``sets`` as in :func:`point_config`."""
    if preset == PAPER_PRESET:
        return [(PAPER_FAMILY[label], label, dict(ov)) for label, ov in GAIT_CONTROLLERS.items()]
    cfg = point_config(preset, sets=sets)
    if cfg.controller != "ozc":
        raise ParameterError(f"--preset {preset}: its controller is {cfg.controller!r}; the "
                             f"frontier of another robot compares OZC gains with the preset's "
                             f"own OZC")
    return [("ozc", f"OZC of the preset (Kp {cfg.ozc.kp:g}, Kd {cfg.ozc.kd:g})",
             {"controller": "ozc"})]


def references_name(preset: str) -> str:
    """How the text names the references of ``preset``."""
    return ("the paper's three controllers" if preset == PAPER_PRESET
            else "the preset's controller")


def _ozc_overrides(kp: float, kd: float, theta2d: float | None = None) -> dict[str, Any]:
    ov: dict[str, Any] = {"controller": "ozc", "ozc.kp": kp, "ozc.kd": kd}
    if theta2d is not None:
        ov["ozc.theta2d"] = theta2d
    return ov


def _ozc_label(kp: float, kd: float, theta2d: float | None = None) -> str:
    return f"OZC Kp {kp:g} Kd {kd:g}" + ("" if theta2d is None else f" theta2d {theta2d:g}")


def family_points(preset: str, ozc_grid: Sequence[tuple[float, ...]] = OZC_GRID,
                  nmpc_grid: Sequence[tuple[float, float, float]] = NMPC_GRID,
                  sets: Mapping[str, Any] | None = None,
                  ) -> list[tuple[str, str, dict[str, Any]]]:
    """(family, label, overrides) of every point: the references (:func:`reference_points`),
    then the families' grids without the points that are a reference's configuration (no NMPC
    family for another robot); ``sets`` as in :func:`point_config`."""
    base = point_config(preset, sets=sets)
    pts = reference_points(preset, sets)
    if preset != PAPER_PRESET:
        nmpc_grid = ()
    seen = [point_config(preset, ov, sets) for _, _, ov in pts]
    grid = [("ozc", _ozc_label(*g), _ozc_overrides(*g)) for g in ozc_grid]
    grid += [("nmpc", f"NMPC R {R:g} torso x{q:g} Tf {tf:g}", _nmpc_overrides(base, R, q, tf))
             for R, q, tf in nmpc_grid]
    for fam, label, ov in grid:
        cfg = point_config(preset, ov, sets)
        if cfg not in seen:
            pts.append((fam, label, ov))
            seen.append(cfg)
    return pts


@dataclass(frozen=True)
class RobustPoint:
    """One controller at one sigma."""

    family: str
    label: str
    overrides: dict[str, Any]
    paper: bool
    sigma: float
    status: str  # "ok", or why there is no point ("no fixed point: ...")
    sr: float | None = None  # whole walks: work / (M g distance)
    sr_lo: float | None = None
    sr_hi: float | None = None
    mfpt: float | None = None  # steps (None with no failure: see mfpt_lo)
    mfpt_lo: float | None = None
    mfpt_hi: float | None = None
    failures: int = 0
    walks: int = 0
    exposure: float = 0.0
    fixed_point_sr: float | None = None  # the undisturbed gait's

    def as_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["parameters"] = d.pop("overrides")
        d["method"] = "montecarlo"
        return d


def _mfpt_or_bound(p: RobustPoint) -> float:
    """The MFPT, or its lower bound when the point had no failure."""
    return p.mfpt if p.mfpt is not None else (p.mfpt_lo or 0.0)


def pareto(points: Sequence[RobustPoint]) -> list[RobustPoint]:
    """The points no other beats in both SR (lower) and MFPT (longer; an unbounded MFPT,
    no failure, counts as its lower bound), sorted by SR."""
    pts = [p for p in points if p.status == "ok" and p.sr is not None]
    mf = _mfpt_or_bound
    front = [p for p in pts if not any(
        (q.sr <= p.sr and mf(q) >= mf(p)) and (q.sr < p.sr or mf(q) > mf(p)) for q in pts)]
    return sorted(front, key=lambda p: p.sr)


@dataclass
class RobustFrontier:
    sigmas: tuple[float, ...]
    points: list[RobustPoint]
    sr_min: float | None
    sr_min_speed: float | None
    wall_s: float
    settings: dict[str, Any] = field(default_factory=dict)

    def at(self, sigma: float) -> list[RobustPoint]:
        return [p for p in self.points if p.sigma == sigma]

    def fronts(self, sigma: float) -> dict[str, list[RobustPoint]]:
        pts = self.at(sigma)
        out = {f: pareto([p for p in pts if p.family == f])
               for f in dict.fromkeys(p.family for p in pts)}
        out["all"] = pareto(pts)
        return out

    def dominating(self, sigma: float) -> dict[str, Any]:
        """The points (not the paper's) that dominate all three paper controllers at
        ``sigma``, best SR first, with whether their intervals clear the paper's."""
        pts = [p for p in self.at(sigma) if p.status == "ok" and p.sr is not None]
        paper = [p for p in pts if p.paper]
        if not paper or len(paper) < sum(p.paper for p in self.at(sigma)):
            return {"found": None, "why": "not every reference controller has a point"}
        mf = _mfpt_or_bound
        best_mfpt = max(paper, key=mf)
        best_sr = min(paper, key=lambda p: p.sr)
        dom = sorted((p for p in pts if not p.paper and mf(p) >= mf(best_mfpt)
                      and p.sr <= best_sr.sr), key=lambda p: p.sr)
        out: dict[str, Any] = {
            "target": {"mfpt_at_least": mf(best_mfpt), "of": best_mfpt.label,
                       "sr_at_most": best_sr.sr, "of_sr": best_sr.label}}
        if not dom:
            out["found"] = None
            out["why"] = ("no point has both an MFPT at least the references' longest and an "
                          "SR at most their lowest")
            return out
        d = dom[0]
        out["found"] = d.label
        out["point"] = d.as_dict()
        out["intervals_clear"] = bool(
            d.sr_hi is not None and best_sr.sr_lo is not None and d.sr_hi < best_sr.sr_lo
            and d.mfpt_lo is not None and best_mfpt.mfpt_hi is not None
            and d.mfpt_lo > best_mfpt.mfpt_hi)
        return out

    def to_json(self) -> dict[str, Any]:
        return finite_or_none({
            "sigmas": list(self.sigmas), "method": "montecarlo", "settings": self.settings,
            "sr_definition": "actuator work of whole walks (failing ones up to the failure) "
                             "over M g times their hub advance",
            "sr_min_optimal_gait": self.sr_min, "sr_min_speed_mps": self.sr_min_speed,
            "by_sigma": {str(s): {"fronts": {f: [p.as_dict() for p in front]
                                             for f, front in self.fronts(s).items()},
                                  "paper": [p.as_dict() for p in self.at(s) if p.paper],
                                  "dominating": self.dominating(s)}
                         for s in self.sigmas},
            "points": len(self.points), "wall_s": self.wall_s})


def _bootstrap_sr(work: np.ndarray, dist: np.ndarray, mass: float, g: float,
                  seed: int) -> tuple[float, float]:
    n = len(work)
    if n < 2:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(BOOTSTRAP, n))
    w, d = work[idx].sum(axis=1), dist[idx].sum(axis=1)
    # eq 33 on each resample's totals (NaN where it does not advance)
    r = np.array([specific_resistance(wk, mass, g, dk) for wk, dk in zip(w, d, strict=True)])
    r = r[np.isfinite(r)]
    if len(r) < 0.9 * BOOTSTRAP:
        return math.nan, math.nan
    lo, hi = np.percentile(r, [2.5, 97.5])
    return float(lo), float(hi)


def _sr_min(preset: str, sets: Mapping[str, Any] | None = None
            ) -> tuple[float | None, float | None]:
    """SR_min of the energy-optimal periodic gait at the speed of the preset's undisturbed
    OZC walk (torque limit 10 N m; at free speed the optimum creeps and its mesh does not
    converge), and that speed."""
    from rimless.optimal.collocation import GaitSettings, optimal_gait
    from rimless.sim import simulate

    cfg = point_config(preset, {"controller": "ozc"}, sets)
    speed = simulate(cfg).summary().get("speed_mps")
    if speed is None or not math.isfinite(speed):
        return None, None
    sol, hist = optimal_gait(cfg, GaitSettings(speed=float(speed), torque_limit=10.0))
    if not sol.ok or hist.status != "ok":
        return None, None
    return float(sol.specific_resistance), float(speed)


def walk_points(pts: Sequence[tuple[str, str, dict[str, Any]]], sigmas: Sequence[float], *,
                walks: int, max_steps: int, workers: int = 2, preset: str = "paper-2d",
                client: Any = None, seed0: int = 1, log: Any = None,
                sets: Mapping[str, Any] | None = None) -> list[RobustPoint]:
    """The :class:`RobustPoint` of every ``(family, label, overrides)`` at every sigma, in
    that order (point by point, sigma by sigma): its fixed point, then ``walks`` walks of at
    most ``max_steps`` steps from it on the seeds ``seed0`` on, all points' walks in one sweep
    (module docstring); ``sets`` as in :func:`point_config`."""
    def say(msg: str) -> None:
        if log is not None:
            log(msg)

    refs = {label for _, label, _ in reference_points(preset, sets)}
    runs, plan = [], []
    points: dict[tuple[int, int], RobustPoint] = {}
    for i, (fam, label, ov) in enumerate(pts):
        cfg = point_config(preset, ov, sets)
        say(f"fixed point {i + 1}/{len(pts)}: {label}")
        fp = find_fixed_point(cfg)
        model = build_model(cfg.model, cfg.robot, cfg.ground)
        for j, sigma in enumerate(sigmas):
            if fp.status != "ok":
                points[i, j] = RobustPoint(fam, label, ov, label in refs, sigma,
                                           status=f"no fixed point: {fp.message}")
                continue
            base, rr = montecarlo_runs(cfg, fp, sigma, walks=walks, max_steps=max_steps,
                                       seed0=seed0, prefix=f"p{i}-s{j}")
            runs += rr
            plan.append((i, j, fam, label, ov, base, fp, model))
    say(f"{len(runs)} walks of at most {max_steps} steps through the sweep engine")
    with tempfile.TemporaryDirectory() as tmp:
        run_sweep(runs, Path(tmp) / "walks", workers=workers, client=client, progress=False,
                  label="gait frontier")
        rows = read_runs(Path(tmp) / "walks")
    by_prefix: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_prefix.setdefault(r["id"].rsplit("-", 1)[0], []).append(r)
    for i, j, fam, label, ov, base, fp, model in plan:
        rr = by_prefix.get(f"p{i}-s{j}", [])
        sigma = sigmas[j]
        res = montecarlo_result(base, rr, sigma, max_steps=max_steps)
        work, dist = walk_values(rr)
        sr = res.detail.get("specific_resistance_whole_walks")
        lo, hi = _bootstrap_sr(work, dist, model.total_mass, model.g, seed=1000 * i + j)
        k = res.detail["failures"]
        points[i, j] = RobustPoint(
            fam, label, ov, label in refs, sigma, status="ok",
            sr=sr, sr_lo=lo if math.isfinite(lo) else None,
            sr_hi=hi if math.isfinite(hi) else None,
            mfpt=res.mfpt_steps if math.isfinite(res.mfpt_steps) else None,
            mfpt_lo=res.interval[0], mfpt_hi=res.interval[1] if math.isfinite(
                res.interval[1]) else None,
            failures=k, walks=len(rr), exposure=res.detail["exposure_steps"],
            fixed_point_sr=fp.specific_resistance)
    return [points[i, j] for i in range(len(pts)) for j in range(len(sigmas))]


def gait_frontier(*, sigmas: Sequence[float] = (4.0, 8.0), walks: int = 100,
                  max_steps: int = 100, workers: int = 2, preset: str = "paper-2d",
                  ozc_grid: Sequence[tuple[float, ...]] = OZC_GRID,
                  nmpc_grid: Sequence[tuple[float, float, float]] = NMPC_GRID,
                  bound: bool = True, client: Any = None, seed0: int = 1,
                  log: Any = None, sets: Mapping[str, Any] | None = None) -> RobustFrontier:
    """Walk every point of the families and the paper's controllers at every sigma (module
    docstring); the walks of every point use the disturbance seeds ``seed0`` on (common random
    numbers: points differ by their controller, not by their draws); ``sets``: settings every
    point starts from (:func:`point_config`)."""
    sigmas = tuple(float(s) for s in sigmas)
    if not sigmas or any(not (math.isfinite(s) and s > 0) for s in sigmas):
        raise ParameterError(f"--sigma: expected numbers > 0, got {list(sigmas)}")
    if walks < 2 or max_steps < 1:
        raise ParameterError(f"--walks: must be >= 2 and --max-steps >= 1, got {walks}, "
                             f"{max_steps}")
    if workers < 1:
        raise ParameterError(f"--workers: must be >= 1, got {workers}")
    if seed0 < 0:
        raise ParameterError(f"--seed0: must be >= 0, got {seed0}")

    def say(msg: str) -> None:
        if log is not None:
            log(msg)

    start = time.perf_counter()
    pts = family_points(preset, ozc_grid, nmpc_grid, sets)
    points = walk_points(pts, sigmas, walks=walks, max_steps=max_steps, workers=workers,
                         preset=preset, client=client, seed0=seed0, log=log, sets=sets)
    sr_min = speed = None
    if bound:
        say("SR_min of the energy-optimal gait (torque limit 10 N m, OZC's speed)")
        sr_min, speed = _sr_min(preset, sets)
    return RobustFrontier(sigmas=sigmas, points=points, sr_min=sr_min, sr_min_speed=speed,
                          wall_s=time.perf_counter() - start,
                          settings={"walks": walks, "max_steps": max_steps, "seed0": seed0,
                                    "workers": workers, "preset": preset,
                                    "set": dict(sets or {}),
                                    "ozc_grid": [list(g) for g in ozc_grid],
                                    "nmpc_grid": [list(g) for g in nmpc_grid]
                                    if preset == PAPER_PRESET else []})


def write_frontier(res: RobustFrontier, out: Path) -> list[str]:
    """``frontier.csv`` (every point), ``frontier.json`` (:meth:`RobustFrontier.to_json`),
    ``fig_sr_mfpt.png`` and ``frontier.md``; returns the files written."""
    from rimless.viz.gait_figs import plot_sr_mfpt

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for p in res.points:
        d = p.as_dict()
        d["parameters"] = "; ".join(f"{k}={v}" for k, v in p.overrides.items())
        d["on_front"] = any(p is q for q in res.fronts(p.sigma)["all"])
        rows.append(d)
    write_dict_csv(out / "frontier.csv", rows)
    write_json(out / "frontier.json", res.to_json())
    plot_sr_mfpt(out / "fig_sr_mfpt.png", res)
    atomic_write_text(out / "frontier.md", render_frontier(res))
    return ["frontier.csv", "frontier.json", "fig_sr_mfpt.png", "frontier.md"]


def _fmt_mfpt(p: RobustPoint) -> str:
    if p.mfpt is None:
        return f"> {p.mfpt_lo:.3g} (no failure)"
    hi = "inf" if p.mfpt_hi is None else f"{p.mfpt_hi:.3g}"
    return f"{p.mfpt:.3g} [{p.mfpt_lo:.3g}, {hi}]"


def _fmt_sr(p: RobustPoint) -> str:
    if p.sr is None:
        return "-"
    ci = f" [{p.sr_lo:.4f}, {p.sr_hi:.4f}]" if p.sr_lo is not None else ""
    return f"{p.sr:.4f}{ci}"


def _dominates(q: RobustPoint, p: RobustPoint) -> bool:
    """q beats p in both SR and MFPT (point estimates; an unbounded MFPT as its bound)."""
    mf = _mfpt_or_bound
    return (q.sr is not None and p.sr is not None and q.sr <= p.sr and mf(q) >= mf(p)
            and (q.sr < p.sr or mf(q) > mf(p)))


def reproduction_section(res: RobustFrontier, *, table_sigma: float | None = None,
                         directory: str = "frontier") -> list[str]:
    """The report section of ``rimless reproduce 2d`` (Markdown lines): the first sigma's
    points, its front, and what they say about the paper's claim that NMPC walks with a lower
    SR than OZC in disturbance, every sentence from the numbers."""
    sigma = res.sigmas[0]
    s = res.settings
    pts = [p for p in res.at(sigma) if p.status == "ok" and p.sr is not None]
    front = res.fronts(sigma)["all"]
    cal = (f" (Table IV's sigma is {table_sigma:.4g} N m; at the calibrated sigma the "
           f"paper's controllers fall too rarely for walks to count: `rimless gait mfpt`, "
           f"docs/stability.md)" if table_sigma else "")
    L = ["## Efficiency against robustness (beyond the paper)\n",
         f"The paper compares the controllers' energy under disturbance, not how often the "
         f"robot falls. At sigma = {sigma:g} N m{cal}, each controller walks {s['walks']} "
         f"times from its own fixed point, at most {s['max_steps']} steps, on the same "
         f"disturbance seeds: the SR of whole walks (the work of every walk, a failing one up "
         f"to its fall, over M g times the distance, so falls cannot flatter it) against the "
         f"mean first-passage time (MFPT, steps per fall), with 95% intervals (bootstrap and "
         f"Poisson).\n",
         "| controller | SR (whole walks) | MFPT [steps] | falls / walks | on the front |",
         "|---|---|---|---|---|"]
    for p in sorted(pts, key=lambda p: p.sr):
        on = "yes" if any(p is q for q in front) else "no"
        L.append(f"| {p.label}{' (paper)' if p.paper else ''} | {_fmt_sr(p)} | "
                 f"{_fmt_mfpt(p)} | {p.failures} / {p.walks} | {on} |")
    for p in res.at(sigma):
        if p.status != "ok":
            L.append(f"| {p.label} | {p.status} | | | |")
    if res.sr_min:
        L.append(f"\nThe energy-optimal undisturbed gait's SR_min at the paper's speed, "
                 f"{res.sr_min:.4f}, is the bound on every SR above.")
    by = {p.label: p for p in pts}
    nmpc, ozc = by.get("NMPC (R 0.045)"), by.get("OZC (Kp 5000, Kd 90)")
    L.append("\n**What it says about the paper's claim.**")
    if nmpc is not None and ozc is not None:
        lower = nmpc.sr < ozc.sr
        overlap = (nmpc.mfpt_lo is not None and ozc.mfpt_lo is not None
                   and nmpc.mfpt_lo <= (ozc.mfpt_hi or math.inf)
                   and ozc.mfpt_lo <= (nmpc.mfpt_hi or math.inf))
        more = _mfpt_or_bound(nmpc) < _mfpt_or_bound(ozc)
        L.append(f"NMPC's SR is {'below' if lower else 'above'} that of the paper's OZC "
                 f"({nmpc.sr:.3f} against {ozc.sr:.3f}), "
                 f"{'as the paper says' if lower else 'unlike the paper'}; it falls "
                 f"{'more' if more else 'less'} often (MFPT {_mfpt_or_bound(nmpc):.3g} against "
                 f"{_mfpt_or_bound(ozc):.3g} steps"
                 + ("; the intervals overlap)." if overlap else "; the intervals are apart)."))
    for p in (q for q in pts if q.paper and not any(q is f for f in front)):
        beat = [q.label for q in pts if _dominates(q, p)]
        L.append(f"{p.label} is off the front: {', '.join(beat)} "
                 f"{'has' if len(beat) == 1 else 'have'} both a lower SR and a longer MFPT.")
    d = res.dominating(sigma)
    if d.get("found"):
        L.append(f"{d['found']} dominates all three paper controllers (intervals "
                 f"{'clear' if d['intervals_clear'] else 'do not clear'} theirs).")
    else:
        L.append(f"No controller here dominates all three paper controllers: {d.get('why')}.")
    L.append(f"\nFigure `{directory}/fig_sr_mfpt.png`, every point `{directory}/frontier.csv`; "
             "the frontier over both controller families: `rimless gait frontier` "
             "(docs/stability.md).\n")
    return L


def render_frontier(res: RobustFrontier) -> str:
    s = res.settings
    refs = references_name(s.get("preset", PAPER_PRESET))
    ref = "paper" if s.get("preset", PAPER_PRESET) == PAPER_PRESET else "reference"
    L = ["# Efficiency against robustness: disturbed SR against MFPT", "",
         f"Monte Carlo at each sigma: {s['walks']} walks of at most {s['max_steps']} steps "
         f"per point from its own fixed point (analysis configuration), disturbance seeds "
         f"{s['seed0']} to {s['seed0'] + s['walks'] - 1} for every point. SR: the actuator work "
         f"of whole walks over M g times their advance (failures cannot flatter it), 95% "
         f"bootstrap interval; MFPT: exposure / failures, 95% Poisson interval. "
         + (f"SR_min of the energy-optimal undisturbed gait: {res.sr_min:.4f} (at "
            f"{res.sr_min_speed:.3f} m/s, torque limit 10 N m)." if res.sr_min else ""),
         "", "Figure: `fig_sr_mfpt.png`; every point: `frontier.csv`.", ""]
    for sigma in res.sigmas:
        L += [f"## sigma = {sigma:g} N m", "",
              "| | controller | SR (whole walks) | MFPT [steps] | failures / walks |",
              "|---|---|---|---|---|"]
        front = res.fronts(sigma)["all"]
        for p in sorted((p for p in res.at(sigma) if p.status == "ok"),
                        key=lambda p: (p.sr if p.sr is not None else math.inf)):
            mark = (ref if p.paper else "") + (" front" if any(p is q for q in front)
                                               else "")
            L.append(f"| {mark.strip()} | {p.label} | {_fmt_sr(p)} | {_fmt_mfpt(p)} | "
                     f"{p.failures} / {p.walks} |")
        for p in res.at(sigma):
            if p.status != "ok":
                L.append(f"| | {p.label} | {p.status} | | |")
        d = res.dominating(sigma)
        L.append("")
        if d.get("found"):
            L.append(f"**Dominates {refs}:** {d['found']} (MFPT at "
                     f"least {d['target']['mfpt_at_least']:.3g} steps of {d['target']['of']}, "
                     f"SR at most {d['target']['sr_at_most']:.4f} of {d['target']['of_sr']}); "
                     f"intervals {'clear' if d['intervals_clear'] else 'do not clear'} "
                     f"theirs.")
        else:
            L.append(f"**No point dominates {refs}**: {d.get('why')}.")
        L.append("")
    L.append(f"Wall time {res.wall_s:.0f} s.")
    return "\n".join(L) + "\n"
