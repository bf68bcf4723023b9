"""``rimless reproduce 3d``: Section 5 of the paper in MuJoCo, with the studies that explain it.

The pipeline, one stage after the other:

1. **Study** (:func:`rimless.experiments.paper3d.study_3d`): the named run groups, through the
   sweep engine (serial or Dask, crash-safe Parquet parts, resume by run id: a rerun into the
   same directory simulates nothing it has): ``runs/`` (tables, input weight, roughness,
   control period, sensing delay), ``walks/`` (the walks of the torso figures and the stills,
   trajectories and poses kept), ``model2d/`` (the same controllers in the 2D model),
   ``link_fit/`` (the link's identification) and, with the fitted link, ``link_predict/``
   (:mod:`rimless.experiments.link3d`).
2. **Analysis** (:func:`rimless.experiments.paper3d.analyse_3d`,
   :func:`rimless.experiments.link3d.analyse_link`): Tables VIII-X, the studies, the
   identification and the prediction's verdicts.
3. **Outputs**, written to ``out`` (atomically):

   * ``table8.md``, ``table9.md``, ``table10.md`` and ``tables.csv``: SR and speed of
     output-zeroing control and NMPC on flat ground, on the fixed terrains 1-3, and the mean
     with a 95% confidence interval over ``seeds`` random terrains, next to the paper's values;
   * ``fig17_ozc_comparison.png``, ``fig20_nmpc_comparison.png``: the same as bars, paper
     against ours per terrain (Figs 17 and 20);
   * ``fig13_flat_stills.png``, ``fig14_terrain1_stills.png``, ``fig14_hills_stills.png``:
     frames of the walk on flat ground, on terrain 1 and on terrain 1 with 0.6 m hills (Figs
     13-14, offscreen MuJoCo rendering);
   * ``fig15_16_18_19_torso.png``: torso angle on flat ground and terrain 1, both controllers;
   * ``fig21_24_input_weight.png``: NMPC's SR and speed against R on flat ground and terrain 1;
   * ``sr_vs_roughness.png``, ``sr_vs_relief.png``, ``sr_vs_control_period.png``,
     ``sr_vs_sensing_delay.png``: SR (and falls) against the terrain's RMS height, the hills'
     altitude difference, the control period and a measurement delay, both controllers;
   * ``terrain_1.png`` ... ``terrain_3.png``, ``terrain_hills.png``: the terrains, hill-shaded
     with contour lines (terrain 1 with OZC's hub path, the hills with the stills' walk);
   * ``link_fit.png`` (and ``.csv``), ``link_prediction.csv``: the simulator-controller link
     identified from one row of the paper and the other rows predicted with it
     (:mod:`rimless.experiments.link3d`), also a section of the report;
   * every figure's data as CSV beside it, and ``report3d.md``
     (:mod:`rimless.experiments.report3d`): what reproduces and what explains the rest.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rimless.control import available_controllers
from rimless.experiments.engine import dask_client
from rimless.experiments.link3d import (
    LinkAnalysis,
    analyse_link,
    fit_delay,
    fit_sweep,
    link_csv_rows,
    prediction_sweep,
    render_link,
)
from rimless.experiments.paper3d import (
    FIXED,
    HILLS,
    LABELS,
    PAPER_3D,
    Analysis3D,
    Setup3D,
    World3D,
    analyse_3d,
    controller_overrides,
    study_3d,
    terrain_overrides,
)
from rimless.experiments.report3d import render_report, table10_md, table_md
from rimless.experiments.study import StudyRows, run_study
from rimless.metrics import controller_target
from rimless.outputs import atomic_write_text, prepare_output_dir, write_csv
from rimless.params import ParameterError, make_config
from rimless.sim.trajectory import Trajectory
from rimless.sim3d.render import render_stills
from rimless.sim3d.terrain import make_terrain, save_preview

#: Fraction of the walk at which the stills are taken.
STILL_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


@dataclass
class Reproduce3D:
    """What :func:`reproduce_3d` wrote and measured."""

    out: Path
    wall_s: float
    n_runs: int
    tables: list[dict[str, Any]] = field(default_factory=list)
    realtime: dict[str, float] = field(default_factory=dict)
    analysis: Analysis3D | None = field(default=None, repr=False)
    link: LinkAnalysis | None = field(default=None, repr=False)


def reproduce_3d(*, out: str | Path, seeds: int = 10, workers: int = 1,
                 scheduler: str | None = None, duration: float = 20.0,
                 progress: bool = True) -> Reproduce3D:
    """Run the Section 5 study into ``out`` (see the module docstring).

    Parameters
    ----------
    out : path
        Output directory (created; rerunning resumes the stored runs).
    seeds : int
        Random terrains per roughness (for the confidence intervals), >= 2.
    workers : int
        1: serial; N > 1: a Dask LocalCluster of N processes.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask cluster.
    duration : float
        Simulated seconds per walk (paper: 20).
    """
    out = Path(out)
    if seeds < 2:
        raise ParameterError(f"--seeds: must be >= 2 for a confidence interval, got {seeds}")
    if workers < 1:
        raise ParameterError(f"--workers: must be >= 1, got {workers}")
    prepare_output_dir(out)
    t0 = time.perf_counter()
    setup = Setup3D(seeds=seeds, duration=float(duration),
                    nmpc="nmpc" in available_controllers(), world=World3D.of_preset())
    ctx: Any = (dask_client(workers, scheduler) if workers > 1 or scheduler is not None
                else contextlib.nullcontext(None))
    with ctx as client:
        rows = run_study([*study_3d(setup), fit_sweep(setup)], out, client=client,
                         progress=progress)
        fit = fit_delay(rows.rows)
        predicted = None if fit.delay is None else run_study(
            [prediction_sweep(setup, fit.delay)], out, client=client, progress=progress)
    analysis = analyse_3d(rows.rows, setup)
    link = analyse_link(fit, None if predicted is None else predicted.rows, setup)
    _write_tables(out, analysis)
    figures, notes = _figures(out, analysis, rows)
    figures += _link_outputs(out, link)
    wall = time.perf_counter() - t0
    n_runs = analysis.n_runs + len(fit.points) + (
        0 if predicted is None else sum(len(v) for v in predicted["table"].values()))
    speed_2d = analysis.model2d["ozc"].speed if "ozc" in analysis.model2d else None
    atomic_write_text(out / "report3d.md",
                      render_report(analysis, figures=figures, wall_s=wall, notes=notes,
                                    n_runs=n_runs)
                      + "\n" + render_link(link, speed_2d=speed_2d))
    return Reproduce3D(out=out, wall_s=wall, n_runs=n_runs,
                       tables=[r.as_dict() for r in analysis.tables.rows],
                       realtime=dict(analysis.realtime), analysis=analysis, link=link)


def _link_outputs(out: Path, link: LinkAnalysis) -> list[str]:
    """The identification's curve (``link_fit.csv``, ``link_fit.png``) and the predicted
    numbers (``link_prediction.csv``)."""
    from rimless.viz import paper3d_figs as f3

    pts = [{"delay_s": p.delay, "status": p.status, "sr": p.sr, "speed_mps": p.speed}
           for p in link.fit.points]
    f3.link_fit(out / "link_fit.png", pts, fitted=link.fit.delay,
                target_sr=link.fit.target_sr, paper_speed=PAPER_3D.ozc["flat"][1])
    head, rows = link_csv_rows(link)
    write_csv(out / "link_prediction.csv", head, rows)
    return ["link_fit.png", "link_prediction.csv"]


def _write_tables(out: Path, a: Analysis3D) -> None:
    rows = [r.as_dict() for r in a.tables.rows]
    write_csv(out / "tables.csv", list(rows[0]), [list(r.values()) for r in rows])
    atomic_write_text(out / "table8.md",
                      table_md(a.tables, ("ozc",), "Table VIII: output-zeroing control"))
    atomic_write_text(out / "table9.md",
                      table_md(a.tables, ("nmpc", "nmpc-preset"), "Table IX: NMPC"))
    atomic_write_text(out / "table10.md", table10_md(a.tables))


def _comparison_bars(a: Analysis3D, controller: str) -> list[dict[str, Any]]:
    """Paper against ours per terrain (the random terrains' bar against the paper's no. 1)."""
    bars = []
    for terrain in (*FIXED, a.tables.random_label):
        r = a.tables.get(controller, terrain)
        if r is None:
            continue
        bars.append({"label": "flat" if terrain == "flat" else (
            f"terrain {terrain}" if terrain in FIXED else f"{terrain} (mean)"),
            "controller": controller, "sr": r.sr, "sr_lo": r.sr_lo, "sr_hi": r.sr_hi,
            "speed": r.speed, "speed_lo": r.speed_lo, "speed_hi": r.speed_hi,
            "paper_sr": r.paper_sr, "paper_speed": r.paper_speed})
    return [{k: (np.nan if v is None else v) for k, v in b.items()} for b in bars]


def _figures(out: Path, a: Analysis3D, rows: StudyRows) -> tuple[list[str], list[str]]:
    """Every figure from the analysis and the saved walks; (files written, notes)."""
    # matplotlib (~0.5 s) only where figures are drawn: the study and its analysis never need it
    from rimless.viz import paper3d_figs as f3
    from rimless.viz.paper_figs import comparison

    s = a.setup
    written: list[str] = []
    notes: list[str] = []
    for c, no in (("ozc", 17), ("nmpc", 20)):
        if c in s.controllers:
            name = f"fig{no}_{c}_comparison.png"
            comparison(out / name, _comparison_bars(a, c),
                       title=f"Fig. {no} (ours): {LABELS[c]} in MuJoCo, paper against ours")
            written.append(name)
    walks = {k: Trajectory.load(p) for k, (p,) in rows.traj.get("walks", {}).items()
             if p is not None}
    panels = []
    for (c, terrain), traj in walks.items():
        if terrain not in ("flat", "1"):  # Figs 15-19: flat ground and terrain no. 1
            continue
        panels.append({"controller": c, "terrain": terrain, "t": traj.t,
                       "theta2": traj.x[:, 1], "status": rows["walks"][(c, terrain)][0]["status"],
                       "theta2d": controller_target(traj.metadata["params"])})
    if panels:
        f3.torso_grid(out / "fig15_16_18_19_torso.png", panels)
        written.append("fig15_16_18_19_torso.png")
    if a.weights:
        f3.input_weight(out / "fig21_24_input_weight.png", [vars(p) for p in a.weights],
                        title="NMPC in MuJoCo against the input weight (Figs 21-24)")
        written.append("fig21_24_input_weight.png")
    for curve, xlabel, name, scale in (
            (a.roughness, "terrain RMS height [mm]", "sr_vs_roughness", 1e3),
            (a.relief, "hills: largest altitude difference of the field [m]", "sr_vs_relief",
             1.0),
            (a.period, "control period [ms]", "sr_vs_control_period", 1e3),
            (a.delay, "sensing delay [ms]", "sr_vs_sensing_delay", 1e3)):
        f3.study_curve(out / f"{name}.png", [p.as_dict() for p in curve.points], xlabel=xlabel,
                       scale=scale)
        written.append(f"{name}.png")
    ozc1 = walks.get(("ozc", "1"))
    path_xy = np.asarray(ozc1.metadata["qpos"])[:, :2] if ozc1 is not None else None
    for terr in ("1", "2", "3"):
        save_preview(make_terrain(make_config("paper-3d", {"terrain": terr}).mujoco),
                     out / f"terrain_{terr}.png", path_xy=path_xy if terr == "1" else None)
    hills = walks.get(("nmpc" if s.nmpc else "ozc", "hills"))
    save_preview(make_terrain(make_config("paper-3d", terrain_overrides("hills")).mujoco),
                 out / "terrain_hills.png",
                 path_xy=np.asarray(hills.metadata["qpos"])[:, :2] if hills else None)
    written.append("terrain_1.png - terrain_3.png, terrain_hills.png")
    # Figs 13-14: the paper's method (NMPC) when it is available
    still_ctrl = "nmpc" if s.nmpc else "ozc"
    for terrain, name, what, fig in (
            ("flat", "fig13_flat_stills.png", "flat surface", "13"),
            ("1", "fig14_terrain1_stills.png", "uneven terrain no. 1", "14"),
            ("hills", "fig14_hills_stills.png",
             f"uneven terrain no. 1 with {HILLS:g} m hills", "14")):
        traj = walks.get((still_ctrl, terrain))
        if traj is None:
            continue
        config = make_config("paper-3d", {**controller_overrides(still_ctrl),
                                          **terrain_overrides(terrain),
                                          "sim.duration": s.duration})
        try:
            render_stills(config, out / name,
                          times=[x * s.duration for x in STILL_FRACTIONS],
                          qpos=np.asarray(traj.metadata["qpos"]),
                          pose_fps=traj.metadata["pose_fps"],
                          title=f"Fig. {fig} (ours): {LABELS[still_ctrl]} on the {what}")
            written.append(name)
        except RuntimeError as e:  # no offscreen GL in this environment
            notes.append(f"{name} was not rendered: {e}.")
    return written, notes


__all__ = ["Reproduce3D", "reproduce_3d"]
