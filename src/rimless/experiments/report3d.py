"""``table8.md`` - ``table10.md`` and ``report3d.md`` of ``rimless reproduce 3d``, rendered from
the analysis.

The functions here format :class:`~rimless.experiments.paper3d.Analysis3D` as Markdown: every
number they print is a field of the analysis objects or of
:data:`~rimless.experiments.paper3d.PAPER_3D`.  They compute nothing (no means, intervals or
comparisons), run no walk and write no file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from rimless.experiments.paper3d import (
    DELAYS,
    FIXED,
    LABELS,
    NMPC_3D_OVERRIDES,
    PAPER_3D,
    Analysis3D,
    StudyCurve,
    Table3DRow,
    Tables3D,
)
from rimless.outputs import fmt


def _cell(t: Table3DRow, key: str) -> str:
    """Ours: the value, with its 95% CI when it is a mean over random terrains."""
    v, lo, hi = getattr(t, key), getattr(t, f"{key}_lo"), getattr(t, f"{key}_hi")
    if v is None:
        return "n/a"
    if lo is not None and math.isfinite(lo):
        return f"{fmt(v)} [{fmt(lo)}, {fmt(hi)}]"
    return fmt(v)


def _range(r: tuple[float, float]) -> str:
    return fmt(r[0]) if r[0] == r[1] else f"{r[0]}-{r[1]}"


def table_md(t: Tables3D, controllers: Sequence[str], title: str) -> str:
    """Table VIII (``("ozc",)``) or IX (``("nmpc", "nmpc-preset")``) as Markdown."""
    lines = [f"## {title}", "", "| controller | terrain | SR paper | SR ours | SR ours "
             "after 5 s | speed paper [m/s] | speed ours [m/s] | status |",
             "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {LABELS[r.controller]} | {r.terrain} | {fmt(r.paper_sr)} | {_cell(r, 'sr')} | "
              f"{fmt(r.sr_late)} | {fmt(r.paper_speed)} | {_cell(r, 'speed')} | {r.status}"
              f"{' (' + r.reason + ')' if r.reason else ''} |"
              for r in t.rows if r.controller in controllers]
    return "\n".join(lines) + "\n"


def table10_md(t: Tables3D) -> str:
    """Table X as Markdown: both controllers, with NMPC's range over the R grid."""
    lines = ["## Table X: both controllers", "", "| row | SR paper | SR ours | speed paper | "
             "speed ours | ours over R = " + ", ".join(f"{R:g}" for R in t.r_grid)
             + " (SR; speed) |", "|---|---|---|---|---|---|"]
    for x in t.table10:
        o = x.over_r
        rng = "" if not x.label.startswith("NMPC") else (
            "n/a" if o is None else
            f"{o.sr_lo:.3f}-{o.sr_hi:.3f}; {o.speed_lo:.3f}-{o.speed_hi:.3f} "
            f"({o.n_walked}/{o.n} walked)")
        lines.append(f"| {x.label} | {_range(x.paper_sr)} | {_cell(x.ours, 'sr')} | "
                     f"{_range(x.paper_speed)} | {_cell(x.ours, 'speed')} | {rng} |")
    return "\n".join(lines) + "\n"


def _at(curve: StudyCurve, c: str, x: float) -> str:
    p = curve.at(c, x)
    if p is None:
        return "n/a"
    return fmt(p.sr.mean) + (f", {p.fell}/{p.n} fell" if p.fell else "")


def _pct(x: float) -> str:
    return fmt(x, "+.0%")


def render_report(a: Analysis3D, *, figures: Sequence[str], wall_s: float,
                  notes: Sequence[str] = (), n_runs: int | None = None) -> str:
    """``report3d.md``: the tables and what the numbers say, from the analysis ``a``.

    ``figures``: the files written (the file list); ``notes``: lines added under "Files" (e.g.
    why the stills are missing)."""
    s, t, f, w = a.setup, a.tables, a.findings, a.setup.world
    m2 = a.model2d
    oz_flat, oz_rand = t.get("ozc", "flat"), t.get("ozc", t.random_label)
    paper_oz_flat = PAPER_3D.ozc["flat"][0]
    kp, kd = w.ozc_gains
    L = [
        "# Section 5 in MuJoCo: what reproduces and what explains the rest", "",
        f"{s.duration:g} s walks of the Table V robot (MuJoCo, soft contact, "
        f"{w.timestep * 1e3:g} ms physics, rims {w.rim_spacing:g} m apart), the registry's "
        f"controllers with the 2D model as their internal model. Random terrains: Gaussian "
        f"fields, RMS {w.roughness_rms * 1e3:g} mm, correlation length "
        f"{w.roughness_correlation:g} m; terrains 1-3 are seeds 1-3, the intervals are 95% "
        f"t-intervals over {s.seeds} further seeds (walks that did not fall). Speeds are along "
        f"x, the walking direction at the start. "
        f"{a.n_runs if n_runs is None else n_runs} runs in {wall_s:.0f} s.", "",
        table_md(t, ("ozc",), "Table VIII: output-zeroing control"),
        table_md(t, ("nmpc", "nmpc-preset"), "Table IX: NMPC") if s.nmpc else "",
        table10_md(t), "",
        "Figs 17 and 20 (paper against ours per terrain): `fig17_ozc_comparison.png`"
        + (", `fig20_nmpc_comparison.png`" if s.nmpc else "") + ".", "",
        "## What the numbers say", "",
        f"* **3D against 2D, same parameters (OZC at 1 ms, flat).** Speed "
        f"{fmt(oz_flat.speed)} m/s in MuJoCo against {fmt(m2['ozc'].speed)} m/s in the "
        f"rigid-impact 2D model ({_pct(f.speed_3d_vs_2d)}); SR {fmt(oz_flat.sr)} against "
        f"{fmt(m2['ozc'].sr)}. Step length {fmt(a.flat_step_length, '.4f')} m against "
        f"{fmt(m2['ozc'].step_length, '.4f')} m: the spherical feet roll, which lengthens a "
        f"step by r alpha = {w.foot_roll * 1e3:.1f} mm; the soft contact spreads each impact "
        f"over a few milliseconds of double support instead of an instantaneous inelastic "
        f"collision.",
        f"* **OZC and sampling.** The paper's flat-ground OZC SR is {paper_oz_flat}; ours with "
        f"the torque recomputed every 1 ms is {fmt(oz_flat.sr)}. Mean SR over flat and "
        f"terrains 1-3 against the control period (zero-order hold): "
        + "; ".join(f"{p.x * 1e3:g} ms {_at(a.period, 'ozc', p.x)}"
                    for p in a.period.of("ozc"))
        + ". Against a measurement delay (1 ms control): "
        + "; ".join(f"{p.x * 1e3:g} ms {_at(a.delay, 'ozc', p.x)}" for p in a.delay.of("ozc"))
        + f". The terrain changes OZC's SR by {_pct(f.ozc_terrain)} (paper "
        f"{_pct(f.paper_ozc_terrain)}); sampling and delay of a few milliseconds change it by "
        f"far more, up to the paper's level, before the walk fails (Kp = {kp:g}, Kd = {kd:g} "
        f"leave little phase margin). A MATLAB-Unity link that samples or delays the state by "
        f"a few milliseconds would explain the paper's OZC SR; the paper does not state its "
        f"rate.",
    ]
    rough = a.roughness.of("ozc")
    if rough and f.roughness_sr is not None and f.roughness_speed is not None:
        L.append(
            f"* **OZC and roughness.** From RMS {rough[0].x * 1e3:g} to "
            f"{rough[-1].x * 1e3:g} mm the mean SR of the walks that did not fall spans "
            f"{fmt(f.roughness_sr[0])}-{fmt(f.roughness_sr[1])}; "
            + ", ".join(f"{p.fell}/{p.n}" for p in rough)
            + f" walks fell; the x-speed drops from {fmt(f.roughness_speed[0])} to "
            f"{fmt(f.roughness_speed[1])} m/s. Rough ground turns the robot (no steering) more "
            f"than it costs energy.")
    if s.nmpc:
        nm_flat, nm_rand = t.get("nmpc", "flat"), t.get("nmpc", t.random_label)
        pre_flat = t.get("nmpc-preset", "flat")
        pre = [t.get("nmpc-preset", x) for x in FIXED]
        weights = {(p.terrain, p.R): p for p in a.weights}
        L += [
            f"* **NMPC against OZC.** Flat: NMPC SR {fmt(nm_flat.sr)} vs OZC {fmt(oz_flat.sr)} "
            f"({_pct(f.nmpc_vs_ozc_flat)}); random terrain {fmt(nm_rand.sr)} vs "
            f"{fmt(oz_rand.sr)} ({_pct(f.nmpc_vs_ozc_random)}). Paper: NMPC "
            f"{_pct(f.paper_nmpc_vs_ozc_flat)} on flat ground; NMPC at 10 ms against OZC at "
            f"5 ms here: {_pct(f.nmpc_10ms_vs_ozc_5ms)}. In the 2D model the same NMPC has SR "
            f"{fmt(m2['nmpc'].sr)} ({m2['nmpc'].status}) against OZC's {fmt(m2['ozc'].sr)}. "
            f"NMPC against its own period: "
            + "; ".join(f"{p.x * 1e3:g} ms {_at(a.period, 'nmpc', p.x)}"
                        for p in a.period.of("nmpc"))
            + "; against a delay: "
            + "; ".join(f"{dl * 1e3:g} ms {_at(a.delay, 'nmpc', dl)}" for dl in DELAYS)
            + ". The ranking of the paper (NMPC below OZC) holds here only when OZC is sampled "
            "or delayed by a few milliseconds.",
            "* **NMPC input weight (Figs 21-24).** SR against R on flat / terrain 1: "
            + "; ".join(f"R = {R:g}: " + " / ".join(
                (fmt(p.sr) if p.status == "ok" else p.status)
                for p in (weights.get((x, R)) for x in ("flat", "1")) if p is not None)
                for R in t.r_grid) + ".",
            f"* **NMPC preset.** With the paper-3d preset's horizon growth (horizon_alpha = "
            f"{w.preset_horizon_alpha:g} 1/s) the walks on flat, 1, 2, 3: "
            + ", ".join(f"{p.terrain} {p.status}" for p in pre if p is not None)
            + f"; in the 2D model the preset ends '{m2['nmpc-preset'].status}' after "
            f"{m2['nmpc-preset'].steps} impacts (SR {fmt(m2['nmpc-preset'].sr)}). Flat-ground "
            f"SR of the preset in 3D: {fmt(pre_flat.sr)} over the whole walk, "
            f"{fmt(pre_flat.sr_late)} after 5 s (with {NMPC_3D_OVERRIDES}: {fmt(nm_flat.sr)}, "
            f"{fmt(nm_flat.sr_late)}): with a horizon of a few milliseconds the 8 rad/s start "
            f"costs most of the energy. The steady walk is the same; the rows marked NMPC "
            f"{NMPC_3D_OVERRIDES} reach the full horizon in 0.3 s.",
        ]
    ended = (", ".join(f"{x.status} ({x.reason or 'no reason given'}): {x.count}"
                       for x in a.failures) or "none")
    if a.heading is not None:
        h = a.heading
        L.append(f"* **Heading.** On uneven ground the robot turns (median largest yaw "
                 f"{h.median_yaw_max_rad:.2f} rad over the {h.n} walks that did not fall); its "
                 f"x-speed is on average {h.speed_ratio:.0%} of its speed along its own "
                 f"heading, and SR = p / (M g v_x) rises by the inverse.")
    lo, hi = PAPER_3D.speed_span
    L += [
        f"* **Runs that ended early**, by status and reason (each run once): {ended}.",
        f"* **Not explained.** The paper's speeds ({lo:.2f}-{hi:.2f} m/s) are below the 2D "
        f"model's ({fmt(m2['ozc'].speed, '.2f')} m/s) and ours at every control period; "
        f"Unity's contact model and feet are not described.",
        "", "## Speed", "",
        f"Simulated seconds per wall second of the loop, {s.duration:g} s walk on flat ground, "
        "one core: " + ", ".join(f"{c} {fmt(a.realtime.get(c), '.0f')}x" for c in s.studied)
        + ".", "",
        "## Files", "",
        "table8.md, table9.md, table10.md, tables.csv; " + ", ".join(figures)
        + " (each figure with its CSV where it has data); runs/runs.parquet "
        "(the tables and studies), walks/ (the walks of the torso figures and the stills, "
        "trajectories kept), model2d/ (the 2D model).",
        *notes,
    ]
    return "\n".join(L) + "\n"


__all__ = ["render_report", "table10_md", "table_md"]
