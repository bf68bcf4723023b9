"""``report.md`` and ``table4.md`` of ``rimless reproduce 2d``, rendered from the analysis.

The functions here format :class:`~rimless.experiments.paper2d.Analysis2D` as Markdown: every
number they print is a field of the analysis objects or of
:data:`~rimless.experiments.paper2d.PAPER_2D`.  They compute nothing (no means, intervals or
comparisons), run no walk and write no file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from rimless.experiments.optimal_report import OptimalReference, reference_section
from rimless.experiments.paper2d import (
    PAPER_2D,
    ROW_NAMES,
    Analysis2D,
    CalibrationSummary,
    GainSweep,
    Paired2D,
    RSweep,
    SpeedEffect,
    Table4,
    Table4Entry,
)
from rimless.experiments.robust_frontier import RobustFrontier, reproduction_section
from rimless.outputs import fmt


def _verdict(ok: bool | None) -> str:
    return "reproduces" if ok else "does not reproduce"


def _cell(e: Table4Entry, r_ref: float) -> tuple[str, str, str]:
    """(paper, ours, difference) text of one Table IV entry."""
    f = ".3f"
    if e.paper is not None:
        paper = fmt(e.paper, f)
    else:
        paper = f"{fmt(e.paper_lo, f)} - {fmt(e.paper_hi, f)}"
    if e.ours_range_lo is not None:
        ours = (f"{fmt(e.ours_range_lo, f)} - {fmt(e.ours_range_hi, f)} "
                f"(R={r_ref:g}: {e.ci.text(f)})")
        diff = (f"{fmt(e.difference, '+.3f')} vs {fmt(e.paper_at_R, f)}"
                if math.isfinite(e.difference) else "n/a")
    else:
        ours = e.ci.text(f)
        diff = fmt(e.difference, "+.3f")
    return paper, ours, diff


def table4_markdown(t: Table4) -> str:
    """Table IV, paper next to ours, as Markdown."""
    lines = ["| | SR paper | SR ours | SR diff | Speed paper [m/s] | Speed ours [m/s] | "
             "Speed diff |", "|---|---|---|---|---|---|---|"]
    for key, name in ROW_NAMES.items():
        sr, speed = t.get(key, "SR"), t.get(key, "speed_mps")
        if sr is None or speed is None:
            continue
        sp, so, sd = _cell(sr, t.r_ref)
        vp, vo, vd = _cell(speed, t.r_ref)
        lines.append(f"| {name} | {sp} | {so} | {sd} | {vp} | {vo} | {vd} |")
    lines.append("")
    lo, hi = t.table_r
    lines.append(f"Disturbed rows: mean [95% CI] over {t.n_seeds} seeds, sigma = {t.sigma:.4g} "
                 f"N m at contact and hip.  NMPC rows: range over R in [{lo:g}, {hi:g}] as in "
                 f"the paper, with the value at R = {t.r_ref:g} in parentheses and its "
                 f"difference from the paper's R = {t.r_ref:g} value (Section 4.4).")
    return "\n".join(lines) + "\n"


def _table4_section(t: Table4) -> list[str]:
    L = ["## Table IV\n", table4_markdown(t),
         f"A value *reproduces* when the paper's number lies in our 95% CI or within "
         f"{t.rel_tol:.0%} of our mean (ranges: when our range overlaps the paper's, with the "
         f"same tolerance).\n"]
    for e in t.entries:
        p, o, d = _cell(e, t.r_ref)
        head = f"- {e.row}, {e.quantity}: paper {p}, ours {o} ({d}): "
        tail = f"; n_ok = {e.n_ok}/{e.n}. {e.note}."
        if e.reproduces_at_R is None:
            L.append(f"{head}**{_verdict(e.reproduces)}**{tail}")
        else:
            L.append(f"{head}range **{_verdict(e.reproduces)}**; the value at R = "
                     f"{t.r_ref:g} against the paper's {fmt(e.paper_at_R)} "
                     f"**{_verdict(e.reproduces_at_R)}**{tail}")
    L.append("")
    return L


def _calibration_section(c: CalibrationSummary | None, sigma: float) -> list[str]:
    L = ["## Disturbance calibration\n"]
    if c is None:
        return [*L, f"sigma = {sigma:.4g} N m was given (`--sigma`); no calibration was run.\n"]
    cal = c.calibration
    L.append(
        f"sigma = **{cal.sigma:.4g} N m** (hip/contact ratio {cal.ratio:g}) gives "
        f"output-zeroing control a mean disturbed SR of {cal.achieved_sr:.4f} "
        f"(95% CI [{cal.achieved_ci[0]:.4f}, {cal.achieved_ci[1]:.4f}], {cal.n_ok} seeds "
        f"{cal.seeds[0]}..{cal.seeds[-1]}) against the paper's {cal.target_sr}.  "
        f"Found by a coarse grid and Illinois regula falsi in {c.refinements} refinement "
        f"evaluations (each the mean over the same seeds, common random numbers).  "
        f"The OZC mean SR(sigma) on the grid is "
        f"{'monotone increasing' if cal.monotone else 'NOT monotone'}.  On the evaluation "
        f"seeds (1..{c.n_evaluation_seeds}, not used for calibration) OZC's disturbed SR is "
        f"{c.evaluation_sr.text('.4f')}.\n")
    if not c.advantage:
        return L
    L += ["NMPC - OZC per-seed SR difference (paired, calibration seeds) across sigma:\n",
          "| sigma [N m] | OZC SR | NMPC SR | NMPC - OZC [95% CI] | sign test p |",
          "|---|---|---|---|---|"]
    L += [f"| {a.sigma:.3g} | {fmt(a.ozc_sr, '.4f')} | {fmt(a.nmpc_sr, '.4f')} | "
          f"{a.diff.text('+.4f')} | {fmt(a.sign_pvalue, '.3g')} |" for a in c.advantage]
    L.append("")
    L.append(f"NMPC's SR is lower than OZC's with 95% confidence at sigma = "
             f"{', '.join(f'{s:.3g}' for s in c.holds) or 'none'}"
             + (f"; not at sigma = {', '.join(f'{s:.3g}' for s in c.not_holds)}"
                if c.not_holds else "")
             + ".  The mean difference "
             + ("becomes more negative with every step up in sigma."
                if c.grows else "is not monotone in sigma.")
             + f"  (t-intervals over {len(cal.seeds)} calibration seeds.)\n")
    return L


def _paired_section(p: Paired2D | None) -> list[str]:
    if p is None:
        return []
    s, v = p.sr, p.speed
    return ["## Paired comparison (evaluation seeds, same disturbance)\n",
            f"NMPC (R = {p.r:g}) - OZC, per-seed SR difference: {s.diff.text('+.4f')} over "
            f"{s.n} seeds; paired t-test t = {fmt(s.t_statistic, '.2f')}, "
            f"p = {fmt(s.t_pvalue, '.2g')}; sign test {s.n_negative} seeds lower, "
            f"{s.n_positive} higher, p = {fmt(s.sign_pvalue, '.2g')}.  Paper: "
            f"{fmt(p.paper_nmpc_sr)} - {fmt(p.paper_ozc_sr)} = {fmt(p.paper_diff_sr, '+.3f')} "
            f"(one run).  Speed difference: {v.diff.text('+.3f')} m/s.  "
            f"Data: `paired.csv`, `paired.json`, `fig_paired.png`.\n"]


def grid_position_text(edges: Sequence[str]) -> str:
    """Where the lowest-SR gain set sits in the grid, as the end of a sentence."""
    if edges:
        return (f" (on the edge of the grid, at its {' and '.join(edges)}: gains beyond it "
                f"may do better still).")
    return " (inside the grid: softer and stiffer Kp and Kd were tested around it)."


_GAIN_VERDICT = {
    "indistinguishable": "NMPC and the best OZC gains are not distinguishable at 95% (paired). ",
    "nmpc_lower": "NMPC is still lower than the best OZC gains at 95% (paired). ",
    "ozc_lower": "The best OZC gains are lower than NMPC at 95% (paired). ",
}


def _gain_section(g: GainSweep, r_ref: float) -> list[str]:
    L = ["## Fair baseline: output-zeroing gain sweep\n"]
    best, pp = g.best, g.paper_point
    if best is None:
        return L
    kp, kd = PAPER_2D.gains
    L.append(f"Kp x Kd grid under the same disturbance and seeds (`fig_gain_sweep.png`, "
             f"`fig_gain_sweep.csv`).  Paper gains (Kp = {kp:g}, Kd = {kd:g}): SR "
             f"{fmt(pp.sr if pp else None, '.4f')}, torso RMS error "
             f"{fmt(pp.rms if pp else None, '.4f')} rad.  Lowest mean SR of the grid (all seeds "
             f"walking): Kp = {best.kp:g}, Kd = {best.kd:g}, SR {best.sr:.4f} "
             f"[{fmt(best.sr_lo, '.4f')}, {fmt(best.sr_hi, '.4f')}], RMS {best.rms:.4f} rad"
             + grid_position_text(g.best_edges))
    if g.excluded_labels:
        L.append(f"{len(g.excluded_labels)} of {g.n_gain_sets} gain sets (Kp/Kd "
                 f"{', '.join(g.excluded_labels)}) had seeds that did not finish the walk "
                 f"({g.excluded_runs} runs in all, status not ok) and are left out of that "
                 f"search.")
    nm, bv = g.nmpc_ref, g.best_vs_nmpc
    if nm is None or bv is None:
        return [*L, ""]
    L.append(f"NMPC at R = {r_ref:g}: SR {nm.sr:.4f} [{fmt(nm.sr_lo, '.4f')}, "
             f"{fmt(nm.sr_hi, '.4f')}], RMS {fmt(nm.rms, '.4f')} rad.  NMPC - best OZC per "
             f"seed: {bv.diff.mean:+.4f} [{fmt(bv.diff.lo, '+.4f')}, {fmt(bv.diff.hi, '+.4f')}], "
             f"sign test p = {fmt(bv.sign_pvalue, '.2g')}.")
    if g.matched is not None and g.matched_vs_nmpc is not None:
        m, mv = g.matched, g.matched_vs_nmpc.diff
        L.append(f"The OZC gains with the torso RMS error closest to NMPC's (Kp = {m.kp:g}, "
                 f"Kd = {m.kd:g}, RMS {m.rms:.4f} rad) have SR {m.sr:.4f}; NMPC - that OZC: "
                 f"{mv.mean:+.4f} [{fmt(mv.lo, '+.4f')}, {fmt(mv.hi, '+.4f')}].")
    closed = g.gap_closed
    most = math.isfinite(closed) and closed > 0.5
    L += ["", f"**Gap closed by retuning OZC: {fmt(100 * closed, '.0f')}%** of the SR gap "
          f"between OZC with the paper's gains ({fmt(pp.sr if pp else None, '.4f')}) and NMPC "
          f"({nm.sr:.4f})"
          + (" (over 100%: the best OZC gains have a lower mean SR than NMPC).  "
             if math.isfinite(closed) and closed > 1 else ".  ")
          + _GAIN_VERDICT[g.verdict or "ozc_lower"]
          + f"The paper's gains hold the torso about {fmt(g.tighter, '.2g')} times more "
            f"tightly (RMS error) than NMPC does"
          + (": most of NMPC's advantage under disturbance is the softer torso tracking "
             "its weights choose, which OZC can also be tuned to.\n" if most else
             "; softer OZC gains recover less than half of the gap.\n")]
    return L


def _r_section(r: RSweep | None) -> list[str]:
    if r is None:
        return []
    L = ["## SR and speed against R (Figs 6-9)\n"]
    lo, hi = r.table_r
    for c, text, paper in ((r.nominal, "without disturbance",
                            "  Paper: SR and speed increase slightly with R."),
                           (r.disturbed, "with disturbance",
                            "  Paper: SR decreases and speed increases monotonically with R.")):
        sr = ", ".join(f"{p.sr.mean:.4f} (R={p.R:g})" for p in c.points
                       if math.isfinite(p.sr.mean))
        sp = ", ".join(f"{p.speed.mean:.3f}" for p in c.points if math.isfinite(p.speed.mean))
        L.append(f"- {text}: SR {sr}; speed {sp} m/s.  Over the whole grid SR is "
                 f"{c.sr_trend} and speed {c.speed_trend} in R; over Table IV's span "
                 f"[{lo:g}, {hi:g}] SR is {c.sr_trend_table} and speed {c.speed_trend_table}."
                 + paper)
    if r.no_walk:
        L.append(f"- NMPC does not walk without disturbance at R = "
                 f"{', '.join(f'{x:g}' for x in r.no_walk)}.")
    L.append("")
    return L


def _differences_section(s: SpeedEffect, t: Table4, r_grid: Sequence[float]) -> list[str]:
    (po0, po1), (pn0, pn1) = s.paper_ozc, s.paper_nmpc
    up_o, up_n = s.paper_speedup
    nm = (f" and {s.nmpc_nominal.mean:.3f} -> {s.nmpc_disturbed.text('.3f')} m/s for NMPC"
          if s.nmpc_nominal is not None and s.nmpc_disturbed is not None else "")
    spd = t.get("nmpc", "speed_mps")
    lo, hi = t.table_r
    plo, phi = PAPER_2D.nmpc[1]
    return [
        "## Known differences and why\n",
        f"- Disturbed walking speed: the paper reports that the disturbance *raises* the speed "
        f"(OZC {po0:.3f} -> {po1:.3f} m/s, NMPC {pn0:.3f} -> {pn1:.3f} m/s, "
        f"{fmt(up_o, '+.0%')} / {fmt(up_n, '+.0%')}); with zero-mean torques redrawn every "
        f"5 ms (paper notes 13) ours goes {s.ozc_nominal.mean:.3f} -> "
        f"{s.ozc_disturbed.text('.3f')} m/s for OZC{nm}.  The paper does not state its "
        "disturbance's magnitude, redraw period or whether it has a bias, so the cause of its "
        "speed-up cannot be recovered from the text; a zero-mean disturbance as specified by "
        "paper notes 13 does not produce it here.",
        "- The undisturbed numbers depend only on the model and controllers (no noise), so "
        "their differences from the paper come from the model, the impact handling (paper "
        "notes 11-12) and the NMPC's cost scaling (paper notes 6), not from statistics.",
        f"- Table IV's NMPC ranges depend on which R the paper swept, which it does not state. "
        f"Its disturbed NMPC SR is lowest ({PAPER_2D.nmpc_disturbed_at_r[0]:.3f}) at R = "
        f"{PAPER_2D.r:g} (Fig 10) and decreases monotonically with R (Section 4.4), so R = "
        f"{PAPER_2D.r:g} is the top of its grid; ours span R in [{lo:g}, {hi:g}]"
        + (f", over which our undisturbed NMPC speed is {fmt(spd.ours_range_lo)} - "
           f"{fmt(spd.ours_range_hi)} m/s against the paper's {plo:.3f} - {phi:.3f} m/s"
           if spd is not None else "")
        + f"; the figures span R = {min(r_grid):g} - {max(r_grid):g}.",
        ""]


def render_report(a: Analysis2D, *, figures: Sequence[str], timings: Mapping[str, float],
                  workers: int = 1, scheduler: str | None = None,
                  optimal: OptimalReference | None = None,
                  frontier: RobustFrontier | None = None) -> str:
    """``report.md``: what reproduces and what does not, from the analysis ``a``.

    ``figures``: the figure files written (named in the file list); ``timings``: wall times of
    the stages [s] (``total_s`` is the report's wall time); ``optimal``: SR_min at the paper
    speed and the rows' ratios to it (a section of its own, when given); ``frontier``: the
    disturbed SR against the MFPT of the paper's controllers and a few others (a section).
    """
    s = a.setup
    L = ["# Reproduction of Section 4 (2D walking) of Hanazawa et al. 2024\n",
         f"Generated by `rimless reproduce 2d` with {s.n_seeds} seeds per disturbed setting, "
         f"{s.steps}-step walks, disturbance sigma = {s.sigma:.4g} N m at the contact and "
         f"{s.sigma_hip:.4g} N m at the hip (paper notes 13), "
         + ("a Dask scheduler " + scheduler if scheduler else f"{workers} worker(s)")
         + f"; wall time {timings['total_s']:.1f} s.\n"]
    if not s.nmpc:
        L.append("**NMPC ('nmpc') is not available in this installation: only the "
                 "output-zeroing rows, the gain sweep and the calibration were produced.**\n")
    L += _table4_section(a.table4)
    L += _calibration_section(a.calibration, s.sigma)
    L += _paired_section(a.paired)
    L += _gain_section(a.gains, s.r_ref)
    L += _r_section(a.r_sweep)
    L += _differences_section(a.speed, a.table4, s.r_grid)
    L += reference_section(optimal)  # SR_min at the paper speed (rimless.optimal)
    if frontier is not None:
        L += reproduction_section(frontier, table_sigma=s.sigma)
    L += ["## Files\n",
          "`table4.csv`, `table4.md`, " + ", ".join(f"`{f}`" for f in figures)
          + " (each PNG with its CSV), `fig_gain_sweep.png`, `gain_sweep.json`, "
          + ("`paired.csv`, `paired.json`, `fig_paired.png`, " if a.paired else "")
          + ("`calibration.json`, " if a.calibration else "")
          + ("`frontier/` (`frontier.csv`, `.json`, `.md`, `fig_sr_mfpt.png`), "
             if frontier is not None else "")
          + "`timings.json`, raw rows in `sweeps/*/runs.parquet` (reference walks with their "
            "trajectories in `sweeps/walks`).\n",
          "Timings [s]: " + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()) + ".\n"]
    return "\n".join(L)


__all__ = ["grid_position_text", "render_report", "table4_markdown"]
