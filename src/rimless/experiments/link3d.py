"""Section 5 as a prediction: the simulator-controller link identified from one row of the
paper, the other rows predicted with it.

The paper's controller ran in MATLAB and exchanged data with Unity over a link whose rate and
latency it does not state (:mod:`rimless.sim3d.link` models one).  Without a link our
output-zeroing walk on flat ground has about half the paper's SR; a few milliseconds of delay
raise it to the paper's level.  This stage makes that a reproduction that can fail:

1. **Identification** (:func:`fit_sweep`, :func:`fit_delay`): one parameter, the link's
   measurement-to-actuation delay ``mujoco.sensing_delay``, from one number, the SR of
   output-zeroing control on flat ground (Table VIII, 0.383).  The flat walk is deterministic;
   the delay grid :data:`FIT_DELAYS` brackets the target, and the delay is the linear
   interpolation of the SR between the bracketing grid points (the curve is smooth and rises
   monotonically there).  The speed of the same row (0.562 m/s) is not fitted: no link setting
   lowers it (a delay raises it), see the report.
2. **Prediction** (:func:`prediction_sweep`): every other row of Tables VIII-X with the fitted
   delay: output-zeroing control on the fixed terrains 1-3, NMPC (with the horizon fix, and
   Table VII as printed) on flat ground and terrains 1-3, each controller's mean with its 95%
   confidence interval over the random terrains, and the fitted row itself (its residual).
   Table X's NMPC column at R = 1 is Table IX (Fig 25 is drawn at R = 1).
3. **Verdicts** (:func:`analyse_link`): each predicted number against the paper's, "within
   10%" or "paper inside the CI", and the paper's two claims tested on the prediction: NMPC
   below output-zeroing control in SR, and NMPC's SR nearly unchanged by the terrain while
   output-zeroing control's rises.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

from rimless.experiments.paper3d import (
    FIXED,
    PAPER_3D,
    SPEED,
    SR,
    Paper3D,
    Setup3D,
    Table3DRow,
    Tables3D,
    controller_overrides,
    rel_change,
    tables_3d,
)
from rimless.experiments.spec import runs_from_overrides
from rimless.experiments.study import GroupRows, Sweep
from rimless.params import PAPER_3D_LINK_DELAY

#: The delays of the identification [s]: coarse to 2 ms, fine where the SR crosses 0.383.
FIT_DELAYS = (0.0, 0.001, 0.0015, 0.002, 0.0021, 0.0022, 0.0023, 0.0024, 0.0025, 0.0026,
              0.0028, 0.003)
#: A prediction "lands" when it is within this fraction of the paper's value.
TOLERANCE = 0.10
#: "Rises" in the paper's claim on the terrain: by more than this fraction.
RISE = 0.05
#: Delays are fitted to this resolution [s].
DELAY_RESOLUTION = 1e-5


def _base(setup: Setup3D) -> dict[str, Any]:
    return {"preset": "paper-3d", "sim.duration": float(setup.duration)}


def fit_sweep(setup: Setup3D) -> Sweep:
    """The identification runs: output-zeroing control on flat ground at every delay of
    :data:`FIT_DELAYS` (group ``link_fit``, keyed by the delay)."""
    groups: dict[str, dict[Hashable, list]] = {"link_fit": {
        d: runs_from_overrides([{**controller_overrides("ozc"), "terrain": "flat",
                                 "sensing_delay": d}], base=_base(setup), simulator="3d")
        for d in FIT_DELAYS}}
    return Sweep("link_fit", groups, label="reproduce 3d: link identification")


@dataclass(frozen=True)
class FitPoint:
    delay: float
    status: str
    sr: float | None
    speed: float | None


@dataclass(frozen=True)
class LinkFit:
    """The delay identified from the paper's output-zeroing SR on flat ground."""

    target: str  # which paper number
    target_sr: float
    points: tuple[FitPoint, ...]
    delay: float | None  # None: no grid interval brackets the target
    bracket: tuple[float, float] | None
    preset_delay: float  # the paper-3d-link preset's

    @property
    def agrees_with_preset(self) -> bool:
        return self.delay is not None and abs(self.delay - self.preset_delay) <= 5e-5


def fit_delay(rows: GroupRows, paper: Paper3D = PAPER_3D) -> LinkFit:
    """The delay at which the SR of the ``link_fit`` rows crosses the paper's flat-ground
    output-zeroing SR: linear interpolation between the first two neighbouring walks that
    finished (from zero delay up, skipping those that did not) and bracket it."""
    target = paper.ozc["flat"][0]
    pts = []
    for d, (r,) in sorted(rows["link_fit"].items()):
        ok = r["status"] == "ok"
        pts.append(FitPoint(delay=float(d), status=r["status"], sr=r[SR] if ok else None,
                            speed=r[SPEED] if ok else None))
    delay = bracket = None
    walked = [p for p in pts if p.sr is not None]
    for a, b in zip(walked, walked[1:], strict=False):
        if (a.sr - target) * (b.sr - target) <= 0 and a.sr != b.sr:
            x = a.delay + (target - a.sr) * (b.delay - a.delay) / (b.sr - a.sr)
            delay = round(x / DELAY_RESOLUTION) * DELAY_RESOLUTION
            bracket = (a.delay, b.delay)
            break
    return LinkFit(target="Table VIII, output-zeroing control on flat ground: SR",
                   target_sr=target, points=tuple(pts), delay=delay, bracket=bracket,
                   preset_delay=PAPER_3D_LINK_DELAY)


def prediction_sweep(setup: Setup3D, delay: float) -> Sweep:
    """Tables VIII-IX with the link's delay (group ``table``, keyed (controller, terrain) as
    the study's own table)."""
    groups: dict[str, dict[Hashable, list]] = {"table": {
        (c, t): runs_from_overrides([{**controller_overrides(c), "terrain": t,
                                      "sensing_delay": float(delay)}], base=_base(setup),
                                    simulator="3d")
        for c in setup.controllers for t in (*FIXED, *setup.randoms)}}
    return Sweep("link_predict", groups, label="reproduce 3d: prediction with the link")


# ------------------------------------------------------------------------------ verdicts
@dataclass(frozen=True)
class Verdict:
    """One predicted number against the paper's."""

    controller: str
    terrain: str
    quantity: str  # "SR" or "speed"
    predicted: float | None
    lo: float | None
    hi: float | None
    paper: float | None
    fitted: bool  # the number the link was fitted to

    @property
    def error(self) -> float:
        return rel_change(self.predicted, self.paper)

    @property
    def inside_ci(self) -> bool:
        return (self.lo is not None and self.hi is not None and self.paper is not None
                and self.lo <= self.paper <= self.hi)

    @property
    def lands(self) -> bool:
        e = self.error
        return (math.isfinite(e) and abs(e) <= TOLERANCE) or self.inside_ci


@dataclass(frozen=True)
class Claim:
    text: str
    holds: bool | None  # None: not testable (a row did not walk)
    evidence: str


@dataclass(frozen=True)
class LinkAnalysis:
    fit: LinkFit
    tables: Tables3D | None
    verdicts: tuple[Verdict, ...]
    claims: tuple[Claim, ...]
    speed_at_zero_delay: float | None  # the fit's flat walk without delay [m/s]


def _verdicts(t: Tables3D) -> list[Verdict]:
    out = []
    for r in t.rows:
        fitted = r.controller == "ozc" and r.terrain == "flat"
        for q, v, lo, hi, p in (("SR", r.sr, r.sr_lo, r.sr_hi, r.paper_sr),
                                ("speed", r.speed, r.speed_lo, r.speed_hi, r.paper_speed)):
            out.append(Verdict(controller=r.controller, terrain=r.terrain, quantity=q,
                               predicted=v, lo=lo, hi=hi, paper=p,
                               fitted=fitted and q == "SR"))
    return out


def _fmt(r: Table3DRow | None) -> str:
    if r is None or r.sr is None:
        return "did not walk"
    ci = f" [{r.sr_lo:.3f}, {r.sr_hi:.3f}]" if r.sr_lo is not None else ""
    return f"{r.sr:.3f}{ci}"


def _claims(t: Tables3D, paper: Paper3D) -> list[Claim]:
    rl = t.random_label
    oz_f, oz_r = t.get("ozc", "flat"), t.get("ozc", rl)
    nm_f, nm_r = t.get("nmpc", "flat"), t.get("nmpc", rl)
    out = []
    if nm_f is None:
        return out
    walked = all(r is not None and r.sr is not None for r in (oz_f, oz_r, nm_f, nm_r))
    below = None
    if walked:
        below = bool(nm_f.sr < oz_f.sr and nm_r.sr_hi is not None and oz_r.sr_lo is not None
                     and nm_r.sr_hi < oz_r.sr_lo)
    out.append(Claim(
        "NMPC walks with a lower SR than output-zeroing control (flat ground, and the random "
        "terrains' means with their 95% CIs apart)", below,
        f"flat: NMPC {_fmt(nm_f)} against OZC {_fmt(oz_f)}; random terrains: NMPC "
        f"{_fmt(nm_r)} against OZC {_fmt(oz_r)}"))
    steady = None
    ev = "a row did not walk"
    if walked:
        d_oz, d_nm = rel_change(oz_r.sr, oz_f.sr), rel_change(nm_r.sr, nm_f.sr)
        steady = bool(d_oz > RISE and abs(d_nm) < 0.5 * d_oz)
        p_oz = rel_change(paper.ozc["1"][0], paper.ozc["flat"][0])
        p_nm = rel_change(paper.nmpc["1"][0], paper.nmpc["flat"][0])
        ev = (f"SR on the random terrains against flat ground: OZC {d_oz:+.1%}, NMPC "
              f"{d_nm:+.1%} (paper, terrain 1: OZC {p_oz:+.1%}, NMPC {p_nm:+.1%})")
    out.append(Claim(f"NMPC's SR is nearly unchanged by the terrain while output-zeroing "
                     f"control's rises (OZC's mean over the random terrains more than "
                     f"{RISE:.0%} above its flat-ground SR, NMPC's change less than half of "
                     f"OZC's)", steady, ev))
    return out


def analyse_link(fit: LinkFit, rows: GroupRows | None, setup: Setup3D,
                 paper: Paper3D = PAPER_3D) -> LinkAnalysis:
    """The verdicts and claims of the prediction rows (``rows`` None: nothing was predicted,
    because the fit found no delay)."""
    zero = next((p.speed for p in fit.points if p.delay == 0.0), None)
    if rows is None:
        return LinkAnalysis(fit=fit, tables=None, verdicts=(), claims=(),
                            speed_at_zero_delay=zero)
    t = tables_3d({"table": rows["table"]}, setup, paper)
    t = Tables3D(rows=t.rows, table10=(), random_label=t.random_label)
    return LinkAnalysis(fit=fit, tables=t, verdicts=tuple(_verdicts(t)),
                        claims=tuple(_claims(t, paper)), speed_at_zero_delay=zero)


# ------------------------------------------------------------------------------ report
def _n_random(t: Tables3D) -> int:
    """The random terrains behind the tables' mean row."""
    r = t.get("ozc", t.random_label)
    return r.n if r is not None else 0


def render_link(a: LinkAnalysis, *, speed_2d: float | None = None) -> str:
    """The report's section (Markdown)."""
    f = a.fit
    L = ["## Section 5 as a prediction: the link identified from one row", ""]
    L.append("The paper's controller talked to Unity over a link whose rate and latency it "
             "does not state. One parameter of our link, the measurement-to-actuation delay "
             "(`mujoco.sensing_delay`), is fitted to one number of the paper, and every other "
             "row of Tables VIII-X is then predicted with it.")
    L.append("")
    L.append(f"**Identification.** Fitted: the delay, to {f.target} = {f.target_sr:.3f} "
             f"(output-zeroing control on flat ground, {len(f.points)} walks over the delays "
             f"{', '.join(f'{p.delay * 1e3:g}' for p in f.points)} ms).")
    L.append("")
    L.append("| delay [ms] | status | SR | speed [m/s] |")
    L.append("|---|---|---|---|")
    for p in f.points:
        L.append(f"| {p.delay * 1e3:g} | {p.status} | "
                 f"{'-' if p.sr is None else f'{p.sr:.4f}'} | "
                 f"{'-' if p.speed is None else f'{p.speed:.3f}'} |")
    L.append("")
    if f.delay is None:
        L.append("No interval of the grid brackets the paper's SR, so there is no fitted link "
                 "and no prediction.")
        return "\n".join(L) + "\n"
    L.append(f"The SR crosses {f.target_sr:.3f} between {f.bracket[0] * 1e3:g} and "
             f"{f.bracket[1] * 1e3:g} ms: **fitted delay {f.delay * 1e3:.2f} ms** (linear "
             f"interpolation; the `paper-3d-link` preset carries {f.preset_delay * 1e3:.2f} ms, "
             f"which this fit {'confirms' if f.agrees_with_preset else 'does not confirm'} to "
             f"0.05 ms).")
    t = a.tables
    fit_row = t.get("ozc", "flat") if t is not None else None
    if fit_row is not None and fit_row.sr is not None:
        L.append(f"The walk at the fitted delay has SR {fit_row.sr:.4f} (residual "
                 f"{rel_change(fit_row.sr, f.target_sr):+.1%}) and speed {fit_row.speed:.3f} "
                 f"m/s against the paper's {fit_row.paper_speed:.3f} "
                 f"({rel_change(fit_row.speed, fit_row.paper_speed):+.1%}, not fitted).")
    L.append("")
    z = a.speed_at_zero_delay
    if z is not None:
        at_fit = (f", {fit_row.speed:.3f} at the fitted delay"
                  if fit_row is not None and fit_row.speed is not None else "")
        two_d = (f"; our 2D model of the same robot walks at {speed_2d:.3f} m/s"
                 if speed_2d else "")
        L.append(f"**Why the speed is not fitted.** No link setting slows the walk: the delay "
                 f"raises the speed (flat ground: {z:.3f} m/s without delay{at_fit}){two_d}. "
                 f"The paper's Unity robot is slower than these, by a cause in its physics "
                 f"(contact, foot shape, time step) that a model of the link cannot represent; "
                 f"every speed prediction below carries that offset.")
        L.append("")
    if t is not None:
        L.append(f"**Prediction** (delay {f.delay * 1e3:.2f} ms; random terrains: mean "
                 f"[95% CI] over {_n_random(t)} terrains against the paper's terrain "
                 f"no. 1; our terrains 1-3 are drawn with our terrain statistics, they are not "
                 f"the paper's own):")
        L.append("")
        L.append("| controller | terrain | quantity | predicted | paper | error | lands |")
        L.append("|---|---|---|---|---|---|---|")
        for v in a.verdicts:
            if v.predicted is None:
                pred = "did not walk"
            elif v.lo is not None:
                pred = f"{v.predicted:.3f} [{v.lo:.3f}, {v.hi:.3f}]"
            else:
                pred = f"{v.predicted:.3f}"
            paper = "-" if v.paper is None else f"{v.paper:.3f}"
            err = "-" if not math.isfinite(v.error) else f"{v.error:+.1%}"
            lands = "fitted" if v.fitted else ("yes" if v.lands else "no")
            L.append(f"| {v.controller} | {v.terrain} | {v.quantity} | {pred} | {paper} | "
                     f"{err} | {lands} |")
        L.append("")
        sr_v = [v for v in a.verdicts if v.quantity == "SR" and not v.fitted and v.paper]
        sp_v = [v for v in a.verdicts if v.quantity == "speed" and v.paper]
        L.append("Table X compares the controllers at R = 1 (Fig 25), which is Table VII's R: "
                 "its rows are the OZC and NMPC rows above.")
        L.append("")
        L.append(f"Of {len(sr_v)} predicted SRs, {sum(v.lands for v in sr_v)} land within "
                 f"{TOLERANCE:.0%} of the paper (or hold it inside their CI); of "
                 f"{len(sp_v)} speeds, {sum(v.lands for v in sp_v)} do.")
        L.append("")
        for c in a.claims:
            word = {True: "holds", False: "does not hold", None: "cannot be tested"}[c.holds]
            L.append(f"* Paper's claim: {c.text}: **{word}** on the prediction ({c.evidence}).")
        L.append("")
        L.extend(_why(a, t))
    return "\n".join(L) + "\n"


def _why(a: LinkAnalysis, t: Tables3D) -> list[str]:
    """Why the predictions that miss do (the reasons the numbers show)."""
    miss = [v for v in a.verdicts if not v.fitted and v.paper and not v.lands]
    L = ["**Why the misses miss.**", ""]
    speeds = [v for v in miss if v.quantity == "speed"]
    if speeds:
        lo, hi = min(v.error for v in speeds), max(v.error for v in speeds)
        how = "all faster than the paper's" if lo > 0 else "off the paper's"
        L.append(f"* {len(speeds)} speeds, {how} ({lo:+.0%} to {hi:+.0%}): the offset above.")
    single = [v for v in miss if v.quantity == "SR" and v.terrain in FIXED[1:]]
    if single:
        spread = [(r.controller, r.sr_hi - r.sr) for r in t.rows
                  if r.terrain == t.random_label and r.sr is not None and r.sr_hi is not None]
        sp = ", ".join(f"{c} +-{h:.3f}" for c, h in spread)
        L.append(f"* {len(single)} SRs on a single terrain "
                 f"({', '.join(f'{v.controller} {v.terrain}' for v in single)}): one walk on one "
                 f"of our terrains, which are not the paper's; a walk on bumpy ground is chaotic, "
                 f"so a single terrain lands or misses by chance (the random-terrain means' 95% "
                 f"intervals: {sp}).")
    printed = [v for v in miss if v.quantity == "SR" and v.controller == "nmpc-preset"]
    if printed:
        L.append(f"* {len(printed)} SRs of NMPC with Table VII as printed: its horizon grows as "
                 f"1 - exp(-0.9 t), so during the fast start it is milliseconds long and the "
                 f"start costs energy (the deviations explain it); with the horizon fix NMPC's "
                 f"rows are the ones above.")
    flat = [v for v in miss if v.quantity == "SR" and v.controller == "nmpc"
            and v.terrain == "flat"]
    if flat:
        v = flat[0]
        p_rough = [a_ for a_, _ in (PAPER_3D.nmpc[k] for k in FIXED[1:])]
        rough = t.get("nmpc", t.random_label)
        ours = (f"ours walks flat ground more cheaply than bumpy ground ({v.predicted:.3f} "
                f"against {rough.sr:.3f} on the random terrains), "
                if rough is not None and rough.sr is not None and rough.sr > v.predicted
                else "")
        L.append(f"* NMPC on flat ground ({v.predicted:.3f} against {v.paper:.3f}): {ours}the "
                 f"paper's NMPC is as costly on flat ground as on its terrains ({v.paper:.3f} "
                 f"against {min(p_rough):.3f}-{max(p_rough):.3f}).")
    if len(L) == 2:
        L.append("* None miss.")
    return L


def link_csv_rows(a: LinkAnalysis) -> tuple[list[str], list[list[Any]]]:
    """``link_prediction.csv``: one row per predicted number."""
    head = ["controller", "terrain", "quantity", "predicted", "ci_lo", "ci_hi", "paper",
            "relative_error", "lands", "fitted", "delay_s"]
    rows = [[v.controller, v.terrain, v.quantity, v.predicted, v.lo, v.hi, v.paper,
             v.error if math.isfinite(v.error) else None, v.lands, v.fitted, a.fit.delay]
            for v in a.verdicts]
    return head, rows


__all__ = ["FIT_DELAYS", "TOLERANCE", "Claim", "FitPoint", "LinkAnalysis", "LinkFit",
           "Verdict", "analyse_link", "fit_delay", "fit_sweep", "link_csv_rows",
           "prediction_sweep", "render_link"]
