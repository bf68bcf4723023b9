"""The paper's Section 4 as a study: its numbers, its runs, and the analysis of their rows.

* :data:`PAPER_2D` holds every number of the paper this study compares with (Table IV, the text
  of Sections 4.3-4.4, Tables II-III); the analysis and the report read them from there.
* :func:`study_2d` builds the named run groups (one sweep ``main`` and the reference walks of
  Figs 2-5, ``walks``, whose trajectories are kept).  A run without disturbance is
  deterministic, so it is run once (seed 0); disturbed settings run on the evaluation seeds.
* The analysis functions (:func:`table4`, :func:`paired_2d`, :func:`gain_sweep`,
  :func:`r_sweep`, :func:`calibration_summary`, :func:`speed_effect`, all gathered by
  :func:`analyse_2d`) are pure: rows in, frozen result objects out.  They run no walk and write
  no file; the figures (:mod:`rimless.viz.paper_figs`) and the report
  (:mod:`rimless.experiments.report2d`) only read the objects.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

from rimless.experiments.calibrate import Calibration, ok_values, sigma_overrides
from rimless.experiments.spec import runs_from_overrides
from rimless.experiments.stats import MeanCI, PairedComparison, mean_ci, paired
from rimless.experiments.study import GroupRows, Sweep

Range = tuple[float, float]


@dataclass(frozen=True)
class Paper2D:
    """The paper's Section 4 numbers: (SR, speed [m/s]) pairs; Table IV's NMPC rows are ranges
    ``((SR lo, hi), (speed lo, hi))`` over an input-weight grid the paper does not state."""

    #: Table IV, Section 4.3: output-zeroing control without and with disturbance.
    ozc: tuple[float, float] = (0.071, 0.757)
    ozc_disturbed: tuple[float, float] = (0.158, 0.806)
    #: Table IV: NMPC without and with disturbance (ranges).
    nmpc: tuple[Range, Range] = ((0.073, 0.078), (0.759, 0.782))
    nmpc_disturbed: tuple[Range, Range] = ((0.084, 0.107), (0.796, 0.852))
    #: Section 4.4 and Fig 10: NMPC at the input weight ``r`` without and with disturbance.
    nmpc_at_r: tuple[float, float] = (0.076, 0.772)
    nmpc_disturbed_at_r: tuple[float, float] = (0.084, 0.824)
    #: Table III: the input weight R of Figs 4, 5 and 10.
    r: float = 0.045
    #: Table II: output-zeroing gains (Kp, Kd).
    gains: tuple[float, float] = (5000.0, 90.0)


PAPER_2D = Paper2D()

#: Table IV's rows: study group -> the paper's label.
ROW_NAMES = {
    "ozc": "Output-zeroing control",
    "ozc_disturbed": "Output-zeroing control in disturbance",
    "nmpc": "Proposed NMPC",
    "nmpc_disturbed": "Proposed NMPC in disturbance",
}

#: NMPC input weights of Figs 6-9 (the paper does not list its grid).
R_GRID = (0.005, 0.01, 0.015, 0.02, 0.03, 0.045, 0.06, 0.1, 0.2, 0.5, 1.0)
#: The R values whose range makes Table IV's NMPC rows.  The paper's disturbed NMPC SR is lowest
#: (0.084, Fig 10) at R = 0.045 and "monotonically decreases with increasing input weight"
#: (Section 4.4), so 0.045 is the top of its grid; its range 0.084-0.107 spans a factor of
#: about 1.3 in SR, which ours covers from R = 0.01.
TABLE_R = (0.01, 0.045)
#: OZC gain grid of the fair baseline (the paper's Kp = 5000, Kd = 90 included).  It reaches
#: down to Kp = 25, Kd = 5 so that the lowest disturbed SR is an interior point: at the
#: calibrated sigma (20 seeds) it is Kp = 100, Kd = 15, and softer gains cost more again as the
#: torso swings far and some seeds fall (at Kp = 25 or Kd = 5; below Kp = 25 most fall).
KP_GRID = (25.0, 50.0, 100.0, 300.0, 1000.0, 3000.0, 5000.0)
KD_GRID = (5.0, 10.0, 15.0, 25.0, 45.0, 90.0)
#: "Reproduces" when ours is within this relative distance of the paper's value (or the paper's
#: value lies inside our 95% CI / our range overlaps the paper's range).
REL_TOL = 0.05
#: The seed of the disturbed reference walks (Figs 3 and 5).
WALK_SEED = 1

SR, SPEED, RMS = "specific_resistance", "speed_mps", "torso_rms_error_rad"


# ------------------------------------------------------------------------------ the study
@dataclass(frozen=True)
class Setup2D:
    """The settings of one reproduction (what the runs were, not what they gave)."""

    seeds: tuple[int, ...]
    steps: int
    sigma: float
    sigma_ratio: float
    nmpc: bool
    r_grid: tuple[float, ...] = R_GRID
    table_r: Range = TABLE_R
    r_ref: float = PAPER_2D.r
    kp_grid: tuple[float, ...] = KP_GRID
    kd_grid: tuple[float, ...] = KD_GRID

    @property
    def n_seeds(self) -> int:
        return len(self.seeds)

    @property
    def sigma_hip(self) -> float:
        return self.sigma_ratio * self.sigma


def reference_r(r_grid: Sequence[float]) -> float:
    """The paper's R (Table III) when the grid has it, else the grid's middle value."""
    return PAPER_2D.r if PAPER_2D.r in r_grid else r_grid[len(r_grid) // 2]


def study_2d(setup: Setup2D) -> list[Sweep]:
    """The run groups of Section 4, as two sweeps.

    ``main`` (directory ``sweeps/main``): ``ozc`` and ``ozc_disturbed`` (key None), ``nmpc`` and
    ``nmpc_disturbed`` (key R), ``gains`` (key (Kp, Kd), disturbed).  ``walks``
    (``sweeps/walks``, trajectories saved): the reference walks of Figs 2-5, key
    (controller, disturbed).
    """
    base = {"sim.steps": setup.steps}
    seeds = list(setup.seeds)
    dist = sigma_overrides(setup.sigma, setup.sigma_ratio)
    nominal = sigma_overrides(0.0)
    ozc = {**base, "controller": "ozc"}

    def runs(over: dict[str, Any], seed_list: list[int]):
        return runs_from_overrides([over], seed_list)

    main: dict[str, dict[Hashable, list]] = {
        "ozc": {None: runs({**ozc, **nominal}, [0])},
        "ozc_disturbed": {None: runs({**ozc, **dist}, seeds)},
    }
    walks: dict[Hashable, list] = {("ozc", False): runs({**ozc, **nominal}, [0]),
                                   ("ozc", True): runs({**ozc, **dist}, [WALK_SEED])}
    if setup.nmpc:
        nm = {**base, "controller": "nmpc"}
        main["nmpc"] = {R: runs({**nm, "nmpc.R": R, **nominal}, [0]) for R in setup.r_grid}
        main["nmpc_disturbed"] = {R: runs({**nm, "nmpc.R": R, **dist}, seeds)
                                  for R in setup.r_grid}
        ref = {**nm, "nmpc.R": setup.r_ref}
        walks[("nmpc", False)] = runs({**ref, **nominal}, [0])
        walks[("nmpc", True)] = runs({**ref, **dist}, [WALK_SEED])
    main["gains"] = {(kp, kd): runs({**ozc, "ozc.kp": kp, "ozc.kd": kd, **dist}, seeds)
                     for kp in setup.kp_grid for kd in setup.kd_grid}
    return [Sweep("sweeps/main", main, label="reproduce 2d"),
            Sweep("sweeps/walks", {"walks": walks}, label="reproduce 2d: walks",
                  save_traj=True)]


# ------------------------------------------------------------------------------ helpers
def _ci(rows: Sequence[dict[str, Any]], key: str) -> MeanCI:
    return mean_ci(ok_values(rows, key))


def _rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b) if b else math.inf


def _reproduces(plo: float, phi: float, ci: MeanCI, rng: Range | None) -> bool:
    """Paper inside our CI or range (or ranges overlap), or within REL_TOL of ours."""
    if not math.isfinite(ci.mean):
        return False
    if rng is not None and math.isfinite(rng[0]):
        return rng[0] <= phi * (1 + REL_TOL) and rng[1] >= plo * (1 - REL_TOL)
    if math.isfinite(ci.lo) and ci.lo <= plo <= ci.hi:
        return True
    return _rel(ci.mean, plo) <= REL_TOL


Trend = Literal["increasing", "decreasing", "not monotone", "n/a"]


def trend(values: Sequence[float]) -> Trend:
    """Whether ``values`` never fall, never rise, or neither (n/a for fewer than two)."""
    v = list(values)
    if len(v) < 2:
        return "n/a"
    if all(b >= a for a, b in zip(v, v[1:], strict=False)):
        return "increasing"
    if all(b <= a for a, b in zip(v, v[1:], strict=False)):
        return "decreasing"
    return "not monotone"


# ------------------------------------------------------------------------------ Table IV
@dataclass(frozen=True)
class Table4Entry:
    """One quantity of one Table IV row, paper against ours (a row of ``table4.csv``)."""

    row: str
    key: str
    quantity: Literal["SR", "speed_mps"]
    paper: float | None  # None for a range
    paper_lo: float
    paper_hi: float
    paper_at_R: float | None  # NMPC rows: the paper's value at R = r_ref
    ours: float
    ours_ci_lo: float
    ours_ci_hi: float
    ours_range_lo: float | None  # NMPC rows: range of ours over TABLE_R
    ours_range_hi: float | None
    difference: float
    n: int
    n_ok: int
    reproduces: bool
    reproduces_at_R: bool | None
    note: str

    @property
    def ci(self) -> MeanCI:
        return MeanCI(self.ours, self.ours_ci_lo, self.ours_ci_hi, math.nan, self.n_ok)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


TABLE4_COLUMNS = ["row", "quantity", "paper", "paper_lo", "paper_hi", "paper_at_R", "ours",
                  "ours_ci_lo", "ours_ci_hi", "ours_range_lo", "ours_range_hi", "difference",
                  "n", "n_ok", "reproduces", "reproduces_at_R", "note"]


@dataclass(frozen=True)
class Table4:
    """Table IV, paper next to ours, with what it was computed over."""

    entries: tuple[Table4Entry, ...]
    sigma: float
    n_seeds: int
    table_r: Range
    r_ref: float
    rel_tol: float = REL_TOL

    def get(self, key: str, quantity: str) -> Table4Entry | None:
        return next((e for e in self.entries if e.key == key and e.quantity == quantity), None)


_QTY = (("SR", SR, 0), ("speed_mps", SPEED, 1))


def table4(rows: GroupRows, setup: Setup2D, paper: Paper2D = PAPER_2D) -> Table4:
    """Table IV from the rows of ``ozc``, ``ozc_disturbed``, ``nmpc`` and ``nmpc_disturbed``."""
    out: list[Table4Entry] = []
    n_seeds = setup.n_seeds
    for key, value, deterministic in (("ozc", paper.ozc, True),
                                      ("ozc_disturbed", paper.ozc_disturbed, False)):
        rs = rows[key][None]
        for q, col, i in _QTY:
            p = value[i]
            ci = _ci(rs, col)
            out.append(Table4Entry(
                row=ROW_NAMES[key], key=key, quantity=q, paper=p, paper_lo=p, paper_hi=p,
                paper_at_R=None, ours=ci.mean, ours_ci_lo=ci.lo, ours_ci_hi=ci.hi,
                ours_range_lo=None, ours_range_hi=None, difference=ci.mean - p, n=len(rs),
                n_ok=ci.n, reproduces=_reproduces(p, p, ci, None), reproduces_at_R=None,
                note="deterministic (no disturbance), one run" if deterministic
                else f"mean and 95% CI over {n_seeds} seeds"))
    if setup.nmpc:
        lo, hi = setup.table_r
        in_range = [R for R in setup.r_grid if lo - 1e-12 <= R <= hi + 1e-12]
        for key, ranges, at_r in (("nmpc", paper.nmpc, paper.nmpc_at_r),
                                  ("nmpc_disturbed", paper.nmpc_disturbed,
                                   paper.nmpc_disturbed_at_r)):
            for q, col, i in _QTY:
                plo, phi = ranges[i]
                means = [_ci(rows[key][R], col).mean for R in in_range]
                walked = [m for m in means if math.isfinite(m)]
                rlo, rhi = (min(walked), max(walked)) if walked else (math.nan, math.nan)
                ref_rows = rows[key][setup.r_ref]
                ref = _ci(ref_rows, col)
                p_ref = at_r[i]
                fell = [R for R, m in zip(in_range, means, strict=True) if not math.isfinite(m)]
                what = (f"means over {n_seeds} seeds" if key == "nmpc_disturbed"
                        else "deterministic runs")
                note = (f"range of {what} over R in [{lo:g}, {hi:g}] ({len(in_range)} values); "
                        f"'ours' is R = {setup.r_ref:g}")
                if fell:
                    note += f"; no walk at R = {', '.join(f'{r:g}' for r in fell)}"
                out.append(Table4Entry(
                    row=ROW_NAMES[key], key=key, quantity=q, paper=None, paper_lo=plo,
                    paper_hi=phi, paper_at_R=p_ref, ours=ref.mean, ours_ci_lo=ref.lo,
                    ours_ci_hi=ref.hi, ours_range_lo=rlo, ours_range_hi=rhi,
                    difference=ref.mean - p_ref, n=len(ref_rows), n_ok=ref.n,
                    reproduces=_reproduces(plo, phi, ref, (rlo, rhi)),
                    reproduces_at_R=_reproduces(p_ref, p_ref, ref, None), note=note))
    return Table4(entries=tuple(out), sigma=setup.sigma, n_seeds=n_seeds,
                  table_r=setup.table_r, r_ref=setup.r_ref)


# ------------------------------------------------------------------------------ paired
@dataclass(frozen=True)
class Paired2D:
    """NMPC (R = ``r``) - OZC per evaluation seed under the same disturbance."""

    r: float
    seeds: tuple[int, ...]
    ozc_sr: tuple[float | None, ...]
    nmpc_sr: tuple[float | None, ...]
    diff_sr: tuple[float | None, ...]
    ozc_speed: tuple[float | None, ...]
    nmpc_speed: tuple[float | None, ...]
    sr: PairedComparison
    speed: PairedComparison
    #: the paper's one-run difference: NMPC's disturbed SR at R = 0.045 minus OZC's
    paper_nmpc_sr: float
    paper_ozc_sr: float
    paper_diff_sr: float

    def as_dict(self) -> dict[str, Any]:
        """The contents of ``paired.json``."""
        return {"R": self.r, "sr": self.sr.as_dict(), "speed": self.speed.as_dict()}


def paired_2d(rows: GroupRows, setup: Setup2D, paper: Paper2D = PAPER_2D) -> Paired2D | None:
    """The paired comparison at ``setup.r_ref`` (None without NMPC)."""
    if not setup.nmpc:
        return None
    oz, nm = rows["ozc_disturbed"][None], rows["nmpc_disturbed"][setup.r_ref]
    a, b = ok_values(oz, SR), ok_values(nm, SR)
    return Paired2D(
        r=setup.r_ref, seeds=tuple(setup.seeds), ozc_sr=tuple(a), nmpc_sr=tuple(b),
        diff_sr=tuple((y - x) if x is not None and y is not None else None
                      for x, y in zip(a, b, strict=True)),
        ozc_speed=tuple(ok_values(oz, SPEED)), nmpc_speed=tuple(ok_values(nm, SPEED)),
        sr=paired(a, b), speed=paired(ok_values(oz, SPEED), ok_values(nm, SPEED)),
        paper_nmpc_sr=paper.nmpc_disturbed_at_r[0], paper_ozc_sr=paper.ozc_disturbed[0],
        paper_diff_sr=paper.nmpc_disturbed_at_r[0] - paper.ozc_disturbed[0])


# ------------------------------------------------------------------------------ gain sweep
@dataclass(frozen=True)
class GainPoint:
    """Mean SR and torso RMS error of one OZC gain set or one NMPC input weight (disturbed)."""

    controller: str
    label: str
    sr: float
    sr_lo: float
    sr_hi: float
    rms: float
    rms_lo: float
    rms_hi: float
    speed: float
    n: int
    n_ok: int
    kp: float | None = None
    kd: float | None = None
    R: float | None = None
    paper: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items()
                if not (k in ("kp", "kd", "R") and v is None)}


GainVerdict = Literal["indistinguishable", "nmpc_lower", "ozc_lower"]


@dataclass(frozen=True)
class GainSweep:
    """The fair baseline: OZC retuned over the gain grid, against NMPC at ``r_ref``."""

    points: tuple[GainPoint, ...]
    n_gain_sets: int
    #: gain sets with seeds that did not walk (status not ok): left out of the search
    excluded_labels: tuple[str, ...]
    excluded_runs: int
    paper_point: GainPoint | None  # OZC at the paper's gains
    best: GainPoint | None  # lowest mean SR among gain sets whose seeds all walked
    #: where ``best`` sits: () inside the grid, else e.g. ("lowest Kp", "highest Kd")
    best_edges: tuple[str, ...]
    nmpc_ref: GainPoint | None
    best_vs_nmpc: PairedComparison | None  # per seed, NMPC - best OZC
    matched: GainPoint | None  # OZC gains with the RMS error closest to NMPC's
    matched_vs_nmpc: PairedComparison | None
    #: share of the SR gap OZC (paper's gains) - NMPC that the best gains close
    gap_closed: float
    #: NMPC's RMS error over OZC's at the paper's gains
    tighter: float
    verdict: GainVerdict | None

    def as_dict(self) -> dict[str, Any]:
        """The contents of ``gain_sweep.json``."""
        res: dict[str, Any] = {
            "points": [p.as_dict() for p in self.points],
            "excluded_ozc": {"gain_sets": len(self.excluded_labels),
                             "runs_not_ok": self.excluded_runs,
                             "labels": list(self.excluded_labels)}}
        for name, v in (("best_ozc", self.best), ("nmpc_ref", self.nmpc_ref),
                        ("best_vs_nmpc", self.best_vs_nmpc), ("matched_ozc", self.matched),
                        ("matched_vs_nmpc", self.matched_vs_nmpc)):
            if v is not None:
                res[name] = v.as_dict()
        return res


def grid_edges(kp: float, kd: float, kp_grid: Sequence[float],
               kd_grid: Sequence[float]) -> tuple[str, ...]:
    """The grid edges (Kp, Kd) the gain set sits on: e.g. ``("lowest Kp", "highest Kd")``;
    empty inside the grid."""
    return tuple(f"{'lowest' if v == min(grid) else 'highest'} {name}"
                 for name, v, grid in (("Kp", kp, kp_grid), ("Kd", kd, kd_grid))
                 if len(grid) > 1 and v in (min(grid), max(grid)))


def _gain_point(ctrl: str, label: str, rows: Sequence[dict[str, Any]], **extra: Any
                ) -> GainPoint:
    sr, rms = _ci(rows, SR), _ci(rows, RMS)
    return GainPoint(controller=ctrl, label=label, sr=sr.mean, sr_lo=sr.lo, sr_hi=sr.hi,
                     rms=rms.mean, rms_lo=rms.lo, rms_hi=rms.hi, speed=_ci(rows, SPEED).mean,
                     n=len(rows), n_ok=sr.n, **extra)


def gain_sweep(rows: GroupRows, setup: Setup2D, paper: Paper2D = PAPER_2D) -> GainSweep:
    """The gain grid (``gains``) and NMPC's R grid (``nmpc_disturbed``), disturbed."""
    n_seeds = setup.n_seeds
    gains = rows["gains"]
    points = [_gain_point("ozc", f"{kp:g}/{kd:g}", gains[(kp, kd)], kp=kp, kd=kd,
                          paper=(kp, kd) == paper.gains)
              for kp in setup.kp_grid for kd in setup.kd_grid]
    if setup.nmpc:
        points += [_gain_point("nmpc", f"R={R:g}", rows["nmpc_disturbed"][R], R=R,
                               paper=setup.r_ref == R) for R in setup.r_grid]
    ozc = [p for p in points if p.controller == "ozc"]
    complete = [p for p in ozc if p.n_ok == n_seeds]
    # gain sets where some seeds fell or stalled: their mean SR is over the survivors only, so
    # they are left out of the search for the lowest SR
    partial = [p for p in ozc if p.n_ok < n_seeds]
    paper_point = next((p for p in ozc if p.paper), None)
    best = min(complete, key=lambda p: p.sr) if complete else None
    nm = bv = matched = mv = verdict = None
    gap_closed = tighter = math.nan
    if best is not None and setup.nmpc:
        nm = next(p for p in points if p.controller == "nmpc" and setup.r_ref == p.R)
        nm_sr = ok_values(rows["nmpc_disturbed"][setup.r_ref], SR)
        bv = paired(ok_values(gains[(best.kp, best.kd)], SR), nm_sr)
        if math.isfinite(nm.rms):
            matched = min(complete, key=lambda p: abs(math.log(p.rms / nm.rms)))
            mv = paired(ok_values(gains[(matched.kp, matched.kd)], SR), nm_sr)
        ozc_sr = paper_point.sr if paper_point else math.nan
        gap = ozc_sr - nm.sr
        gap_closed = (ozc_sr - best.sr) / gap if gap > 0 else math.nan
        tighter = nm.rms / paper_point.rms if paper_point and paper_point.rms else math.nan
        d = bv.diff
        if math.isfinite(d.lo) and d.lo <= 0 <= d.hi:
            verdict = "indistinguishable"
        elif d.hi < 0:
            verdict = "nmpc_lower"
        else:
            verdict = "ozc_lower"
    return GainSweep(
        points=tuple(points), n_gain_sets=len(ozc),
        excluded_labels=tuple(p.label for p in partial),
        excluded_runs=sum(n_seeds - p.n_ok for p in partial), paper_point=paper_point,
        best=best, best_edges=(grid_edges(best.kp, best.kd, setup.kp_grid, setup.kd_grid)
                               if best is not None else ()),
        nmpc_ref=nm, best_vs_nmpc=bv, matched=matched, matched_vs_nmpc=mv,
        gap_closed=gap_closed, tighter=tighter, verdict=verdict)


# ------------------------------------------------------------------------------ R sweep
@dataclass(frozen=True)
class RPoint:
    R: float
    sr: MeanCI
    speed: MeanCI
    n: int


@dataclass(frozen=True)
class RCurve:
    """SR and speed against R for one NMPC group (Figs 6-7 or 8-9), with their trends."""

    group: str  # "nmpc" or "nmpc_disturbed"
    points: tuple[RPoint, ...]
    sr_trend: Trend  # over the whole grid (R where the mean is finite)
    speed_trend: Trend
    sr_trend_table: Trend  # over Table IV's span of R
    speed_trend_table: Trend
    paper_sr: Range  # Table IV's range
    paper_speed: Range


@dataclass(frozen=True)
class RSweep:
    nominal: RCurve
    disturbed: RCurve
    table_r: Range
    #: R at which NMPC does not walk without disturbance
    no_walk: tuple[float, ...]


def _r_curve(group: str, rows: GroupRows, setup: Setup2D, paper_ranges: tuple[Range, Range]
             ) -> RCurve:
    pts = tuple(RPoint(R=R, sr=_ci(rows[group][R], SR), speed=_ci(rows[group][R], SPEED),
                       n=len(rows[group][R])) for R in setup.r_grid)
    lo, hi = setup.table_r

    def tr(attr: str, span: bool) -> Trend:
        return trend([getattr(p, attr).mean for p in pts if math.isfinite(getattr(p, attr).mean)
                      and (not span or lo - 1e-12 <= p.R <= hi + 1e-12)])

    return RCurve(group=group, points=pts, sr_trend=tr("sr", False),
                  speed_trend=tr("speed", False), sr_trend_table=tr("sr", True),
                  speed_trend_table=tr("speed", True), paper_sr=paper_ranges[0],
                  paper_speed=paper_ranges[1])


def r_sweep(rows: GroupRows, setup: Setup2D, paper: Paper2D = PAPER_2D) -> RSweep | None:
    """Figs 6-9 (None without NMPC)."""
    if not setup.nmpc:
        return None
    nominal = _r_curve("nmpc", rows, setup, paper.nmpc)
    return RSweep(nominal=nominal,
                  disturbed=_r_curve("nmpc_disturbed", rows, setup, paper.nmpc_disturbed),
                  table_r=setup.table_r,
                  no_walk=tuple(R for R in setup.r_grid
                                if not any(r["status"] == "ok" for r in rows["nmpc"][R])))


# ------------------------------------------------------------------------------ calibration
@dataclass(frozen=True)
class AdvantageRow:
    """NMPC - OZC per-seed SR at one sigma of the calibration curve (calibration seeds)."""

    sigma: float
    ozc_sr: float
    nmpc_sr: float
    diff: MeanCI
    sign_pvalue: float


@dataclass(frozen=True)
class CalibrationSummary:
    """What the calibration found, and NMPC's advantage across sigma."""

    calibration: Calibration
    refinements: int  # evaluations beyond the coarse grid
    evaluation_sr: MeanCI  # OZC's disturbed SR on the evaluation seeds (out of sample)
    n_evaluation_seeds: int
    advantage: tuple[AdvantageRow, ...]
    holds: tuple[float, ...]  # sigma where NMPC < OZC at 95%
    not_holds: tuple[float, ...]
    grows: bool  # the mean difference never rises with sigma


def calibration_summary(cal: Calibration | None, rows: GroupRows, setup: Setup2D
                        ) -> CalibrationSummary | None:
    if cal is None:
        return None
    by = {(c["controller"], c["sigma"]): c for c in cal.curve}
    adv = tuple(AdvantageRow(sigma=a["sigma"], ozc_sr=by[("ozc", a["sigma"])]["sr_mean"],
                             nmpc_sr=by[(a["controller"], a["sigma"])]["sr_mean"],
                             diff=MeanCI(a["diff_mean"], a["diff_lo"], a["diff_hi"], math.nan,
                                         a["n"]),
                             sign_pvalue=a["sign_pvalue"]) for a in cal.advantage)
    holds = tuple(a.sigma for a in adv if math.isfinite(a.diff.hi) and a.diff.hi < 0)
    diffs = [a.diff.mean for a in adv]
    return CalibrationSummary(
        calibration=cal, refinements=len(cal.evaluations) - len(cal.settings["sigma_grid"]),
        evaluation_sr=_ci(rows["ozc_disturbed"][None], SR), n_evaluation_seeds=setup.n_seeds,
        advantage=adv, holds=holds, not_holds=tuple(a.sigma for a in adv if a.sigma not in holds),
        grows=all(b <= a for a, b in zip(diffs, diffs[1:], strict=False)))


# ------------------------------------------------------------------------------ speed
@dataclass(frozen=True)
class SpeedEffect:
    """What the disturbance does to the walking speed, ours against the paper's."""

    ozc_nominal: MeanCI
    ozc_disturbed: MeanCI
    nmpc_nominal: MeanCI | None
    nmpc_disturbed: MeanCI | None
    paper_ozc: tuple[float, float]  # speed without, with disturbance
    paper_nmpc: tuple[float, float]
    paper_speedup: tuple[float, float]  # relative, OZC and NMPC


def speed_effect(rows: GroupRows, setup: Setup2D, paper: Paper2D = PAPER_2D) -> SpeedEffect:
    po = (paper.ozc[1], paper.ozc_disturbed[1])
    pn = (paper.nmpc_at_r[1], paper.nmpc_disturbed_at_r[1])
    return SpeedEffect(
        ozc_nominal=_ci(rows["ozc"][None], SPEED),
        ozc_disturbed=_ci(rows["ozc_disturbed"][None], SPEED),
        nmpc_nominal=_ci(rows["nmpc"][setup.r_ref], SPEED) if setup.nmpc else None,
        nmpc_disturbed=_ci(rows["nmpc_disturbed"][setup.r_ref], SPEED) if setup.nmpc else None,
        paper_ozc=po, paper_nmpc=pn, paper_speedup=(po[1] / po[0] - 1, pn[1] / pn[0] - 1))


# ------------------------------------------------------------------------------ all
@dataclass(frozen=True)
class Analysis2D:
    """Everything the figures and the report of Section 4 show."""

    setup: Setup2D
    table4: Table4
    r_sweep: RSweep | None
    paired: Paired2D | None
    gains: GainSweep
    calibration: CalibrationSummary | None
    speed: SpeedEffect


def analyse_2d(rows: GroupRows, setup: Setup2D, cal: Calibration | None = None,
               paper: Paper2D = PAPER_2D) -> Analysis2D:
    """The analysis of the ``main`` sweep's groups (and the calibration, when one was run)."""
    return Analysis2D(setup=setup, table4=table4(rows, setup, paper),
                      r_sweep=r_sweep(rows, setup, paper), paired=paired_2d(rows, setup, paper),
                      gains=gain_sweep(rows, setup, paper),
                      calibration=calibration_summary(cal, rows, setup),
                      speed=speed_effect(rows, setup, paper))


__all__ = ["KD_GRID", "KP_GRID", "PAPER_2D", "REL_TOL", "ROW_NAMES", "R_GRID", "TABLE4_COLUMNS",
           "TABLE_R", "Analysis2D", "CalibrationSummary", "GainPoint", "GainSweep", "Paired2D",
           "Paper2D", "RSweep", "Setup2D", "SpeedEffect", "Table4", "Table4Entry",
           "analyse_2d", "calibration_summary", "gain_sweep", "grid_edges", "paired_2d",
           "r_sweep", "reference_r", "speed_effect", "study_2d", "table4", "trend"]
