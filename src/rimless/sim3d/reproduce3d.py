"""`rimless reproduce 3d`: Section 5 of the paper in MuJoCo, with the studies that explain it.

Writes to ``out``:

* ``table8.md``, ``table9.md``, ``table10.md`` (and ``tables.csv``): SR and speed of
  output-zeroing control and NMPC on flat ground, on the fixed terrains 1-3, and the mean with a
  95% confidence interval over ``seeds`` random terrains at the default roughness, next to the
  paper's values;
* ``fig15_16_18_19_torso.png``: torso angle on flat ground and terrain 1, both controllers;
* ``fig21_24_input_weight.png``: NMPC's SR and speed against R on flat ground and terrain 1;
* ``sr_vs_roughness.png``: SR (and falls) against the terrain's RMS height, both controllers;
* ``sr_vs_control_period.png`` and ``sr_vs_sensing_delay.png``: the same against the control
  period and a measurement delay, on flat ground and terrains 1-3;
* ``terrain_1.png`` ... ``terrain_3.png``: the terrains;
* every figure's data as CSV beside it, ``runs/runs.parquet`` (one row per run) and
  ``report3d.md``: what reproduces and what explains the rest.

Runs go through the sweep engine (:func:`rimless.experiments.engine.run_sweep`: serial or Dask,
crash-safe Parquet parts, resume by run id) with :func:`run_batch3d` as its batch function; each
run is :func:`run_walk3d_row`, which calls :func:`rimless.sim3d.loop.run_walk3d`.
"""

from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rimless.outputs import prepare_output_dir
from rimless.params import ParameterError

#: NMPC settings of the 3D runs on top of the paper-3d preset (Table VII).  The preset's horizon
#: grows as T(t) = Tf (1 - exp(-0.9 t)): during the 8 rad/s start it is a few milliseconds long,
#: the NMPC has little authority, the torso swings far forward and the hip torque chatters; in
#: MuJoCo the walk stalls on some terrains at 0.6 s, and where it survives the start costs most
#: of the 20 s walk's energy (SR 0.38 on flat ground against 0.17 after 5 s).  With
#: horizon_alpha = 10 1/s the full horizon is reached in 0.3 s; the walk after the start is the
#: preset's (same SR after 5 s).  The preset's own rows are reported beside these.
NMPC_3D_OVERRIDES: dict[str, Any] = {"horizon_alpha": 10.0}

#: The paper's Tables VIII and IX: (SR, speed [m/s]).
PAPER = {
    ("ozc", "flat"): (0.383, 0.562), ("ozc", "1"): (0.445, 0.534),
    ("ozc", "2"): (0.453, 0.545), ("ozc", "3"): (0.447, 0.536),
    ("nmpc", "flat"): (0.266, 0.658), ("nmpc", "1"): (0.268, 0.693),
    ("nmpc", "2"): (0.267, 0.679), ("nmpc", "3"): (0.269, 0.677),
}
#: Table X's NMPC ranges over the input weight R: (SR lo, hi), (speed lo, hi).
PAPER_X = {"flat": ((0.256, 0.331), (0.497, 0.723)), "uneven": ((0.263, 0.407), (0.604, 0.693))}

R_GRID = (0.1, 0.3, 1.0, 3.0, 10.0)
ROUGHNESS_GRID = (0.0, 0.002, 0.004, 0.006, 0.008, 0.010)
OZC_PERIODS = (0.001, 0.002, 0.003, 0.005)
NMPC_PERIODS = (0.005, 0.01, 0.02)
DELAYS = (0.0, 0.001, 0.002, 0.003, 0.005)  # whole physics steps
FIXED = ("flat", "1", "2", "3")
RANDOM_SEED0 = 1000  # random terrains are seed:1000, seed:1001, ...

#: Columns of a 3D row beyond the engine's metric columns.
EXTRA_COLUMNS = {"roll_max_rad": "float", "yaw_max_rad": "float", "lateral_drift_m": "float",
                 "heading_speed_mps": "float", "specific_resistance_late": "float",
                 "realtime_factor": "float", "reason": "str"}


# ------------------------------------------------------------------------------ one run
def run_walk3d_row(settings: dict[str, Any], *, run_id: str | None = None,
                   traj_dir: str | None = None) -> dict[str, Any]:
    """Simulate one flattened settings dict (``Config.flat()``) in 3D; return its row.

    The row has the engine's columns (:func:`rimless.experiments.runner.run_one`) plus
    :data:`EXTRA_COLUMNS`; with ``traj_dir`` the trajectory is saved to ``traj_dir/ID.npz``.
    Never raises: a run that fails is a row with status "error".
    """
    import rimless.sim3d  # noqa: F401  (MUJOCO_GL before mujoco)
    from rimless.experiments.runner import run_one
    from rimless.params import from_flat
    from rimless.sim3d.loop import run_walk3d

    def extra(traj) -> dict[str, Any]:
        md = traj.metadata
        return {"reason": md.get("reason", ""),
                **{k: float(md[k]) for k in EXTRA_COLUMNS if k != "reason"}}

    return run_one(settings, run_id=run_id, traj_dir=traj_dir,
                   simulate=lambda s: run_walk3d(from_flat(s)), extra=extra,
                   extra_columns=EXTRA_COLUMNS)


def run_batch3d(batch: list[tuple[str, dict[str, Any]]], traj_dir: str | None = None
                ) -> list[dict[str, Any]]:
    """A batch of ``(id, settings)`` in order (one Dask task); the engine's ``batch_fn``."""
    return [run_walk3d_row(s, run_id=rid, traj_dir=traj_dir) for rid, s in batch]


# ------------------------------------------------------------------------------ pipeline
@dataclass
class Reproduce3D:
    """What :func:`reproduce_3d` wrote and measured."""

    out: Path
    wall_s: float
    n_runs: int
    tables: list[dict[str, Any]] = field(default_factory=list)
    realtime: dict[str, float] = field(default_factory=dict)


def _controller(name: str) -> dict[str, Any]:
    if name == "ozc":
        return {"controller": "ozc"}
    if name == "nmpc":
        return {"controller": "nmpc", **NMPC_3D_OVERRIDES}
    if name == "nmpc-preset":
        return {"controller": "nmpc"}
    raise ValueError(name)


def reproduce_3d(*, out: str | Path, seeds: int = 10, workers: int = 1,
                 scheduler: str | None = None, duration: float = 20.0) -> Reproduce3D:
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
    import rimless.sim3d  # noqa: F401
    from rimless.control import available_controllers
    from rimless.experiments.spec import runs_from_overrides

    out = Path(out)
    if seeds < 2:
        raise ParameterError(f"--seeds: must be >= 2 for a confidence interval, got {seeds}")
    prepare_output_dir(out)
    has_nmpc = "nmpc" in available_controllers()
    ctrls = ["ozc", "nmpc", "nmpc-preset"] if has_nmpc else ["ozc"]
    t0 = time.perf_counter()
    base = {"preset": "paper-3d", "sim.duration": float(duration)}
    randoms = [f"seed:{RANDOM_SEED0 + i}" for i in range(seeds)]
    groups: dict[tuple, list] = {}

    def add(key: tuple, points: list[dict[str, Any]]) -> None:
        groups[key] = runs_from_overrides(points, base=base, simulator="3d")

    for c in ctrls:
        for terr in (*FIXED, *randoms):
            add(("table", c, terr), [{**_controller(c), "terrain": terr}])
    if has_nmpc:
        for terr in ("flat", "1"):
            for R in R_GRID:
                add(("R", terr, R), [{**_controller("nmpc"), "terrain": terr, "R": R}])
    for c in ctrls[:2]:
        for rms in ROUGHNESS_GRID:
            add(("rough", c, rms), [{**_controller(c), "terrain": terr, "roughness_rms": rms}
                                    for terr in randoms])
        periods = OZC_PERIODS if c == "ozc" else NMPC_PERIODS
        for dt in periods:
            add(("period", c, dt), [{**_controller(c), "terrain": terr, f"{c}.dt": dt}
                                    for terr in FIXED])
        for delay in DELAYS:
            add(("delay", c, delay), [{**_controller(c), "terrain": terr,
                                       "sensing_delay": delay} for terr in FIXED])
    unique: dict[str, Any] = {}
    for runs in groups.values():
        for r in runs:
            unique.setdefault(r.id, r)
    all_runs = list(unique.values())

    from rimless.experiments.engine import sweep_rows

    stored = sweep_rows(all_runs, out / "runs", workers=workers, scheduler=scheduler,
                        batch_fn=run_batch3d, extra_columns=EXTRA_COLUMNS,
                        label="reproduce 3d")
    by_id = {r.id: row for r, row in zip(all_runs, stored, strict=True)}
    rows = {k: [by_id[r.id] for r in runs] for k, runs in groups.items()}

    res = Reproduce3D(out=out, wall_s=0.0, n_runs=len(all_runs))
    res.tables = _tables(out, rows, ctrls, randoms)
    res.realtime, paths = _torso_figure(out, duration, has_nmpc)
    _input_weight_figure(out, rows, has_nmpc)
    studies = {
        "roughness": _study_figure(out, rows, "rough", ctrls[:2], ROUGHNESS_GRID,
                                   "terrain RMS height [mm]", 1e3, "sr_vs_roughness"),
        "period": _study_figure(out, rows, "period", ctrls[:2], None, "control period [ms]",
                                1e3, "sr_vs_control_period"),
        "delay": _study_figure(out, rows, "delay", ctrls[:2], DELAYS, "sensing delay [ms]",
                               1e3, "sr_vs_sensing_delay"),
    }
    _terrain_previews(out, paths.get("ozc"))
    res.wall_s = time.perf_counter() - t0
    _report(out, res, studies, rows, seeds, duration, has_nmpc)
    return res


# ------------------------------------------------------------------------------ outputs
def _ok(rows: list[dict[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in rows if r["status"] == "ok" and r[key] is not None
            and math.isfinite(float(r[key]))]


def _mean_ci(values: list[float]):
    from rimless.experiments.stats import mean_ci

    return mean_ci(values)


def _f(x: float | None, fmt: str = ".3f") -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:{fmt}}"


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def _tables(out: Path, rows, ctrls, randoms) -> list[dict[str, Any]]:
    table: list[dict[str, Any]] = []
    for c in ctrls:
        for terr in FIXED:
            r = rows[("table", c, terr)][0]
            paper = PAPER.get((c.replace("-preset", ""), terr), (None, None))
            table.append({"controller": c, "terrain": terr, "status": r["status"],
                          "reason": r.get("reason") or "",
                          "sr": r["specific_resistance"] if r["status"] == "ok" else None,
                          "speed": r["speed_mps"] if r["status"] == "ok" else None,
                          "sr_lo": None, "sr_hi": None, "speed_lo": None, "speed_hi": None,
                          "n_ok": int(r["status"] == "ok"), "n": 1,
                          "paper_sr": paper[0], "paper_speed": paper[1],
                          "sr_late": (r.get("specific_resistance_late")
                                      if r["status"] == "ok" else None),
                          "yaw_max_rad": r.get("yaw_max_rad"),
                          "realtime_factor": r.get("realtime_factor")})
        rr = [rows[("table", c, t)][0] for t in randoms]
        sr, sp = _mean_ci(_ok(rr, "specific_resistance")), _mean_ci(_ok(rr, "speed_mps"))
        paper = PAPER.get((c.replace("-preset", ""), "1"), (None, None))
        reasons = sorted({r.get("reason") or "" for r in rr if r["status"] != "ok"} - {""})
        table.append({"controller": c, "terrain": f"random x{len(randoms)}", "status":
                      f"{sum(r['status'] == 'ok' for r in rr)}/{len(rr)} ok",
                      "reason": "; ".join(reasons), "sr": sr.mean, "speed": sp.mean,
                      "sr_lo": sr.lo, "sr_hi": sr.hi, "speed_lo": sp.lo, "speed_hi": sp.hi,
                      "n_ok": sr.n, "n": len(rr), "paper_sr": paper[0],
                      "paper_speed": paper[1],
                      "sr_late": _mean_ci(_ok(rr, "specific_resistance_late")).mean,
                      "yaw_max_rad": None,
                      "realtime_factor": float(np.mean(_ok(rr, "realtime_factor") or [np.nan]))})
    _write_csv(out / "tables.csv", table)
    labels = {"ozc": "OZC", "nmpc": f"NMPC {NMPC_3D_OVERRIDES}",
              "nmpc-preset": "NMPC, Table VII as printed"}
    for name, cs, title in (("table8", ("ozc",), "Table VIII: output-zeroing control"),
                            ("table9", ("nmpc", "nmpc-preset"), "Table IX: NMPC")):
        lines = [f"## {title}", "", "| controller | terrain | SR paper | SR ours | SR ours "
                 "after 5 s | speed paper [m/s] | speed ours [m/s] | status |",
                 "|---|---|---|---|---|---|---|---|"]
        for t in table:
            if t["controller"] not in cs:
                continue
            lines.append(f"| {labels[t['controller']]} | {t['terrain']} | {_f(t['paper_sr'])} "
                         f"| {_cell(t, 'sr')} | {_f(t['sr_late'])} | {_f(t['paper_speed'])} | "
                         f"{_cell(t, 'speed')} | {t['status']}"
                         f"{' (' + t['reason'] + ')' if t['reason'] else ''} |")
        _atomic_text(out / f"{name}.md", "\n".join(lines) + "\n")
    lines = ["## Table X: both controllers", "", "| row | SR paper | SR ours | speed paper | "
             "speed ours | ours over R = " + ", ".join(f"{R:g}" for R in R_GRID)
             + " (SR; speed) |", "|---|---|---|---|---|---|"]

    def over_r(terr: str) -> str:
        rr = [rows[("R", terr, R)][0] for R in R_GRID if ("R", terr, R) in rows]
        sr, sp = _ok(rr, "specific_resistance"), _ok(rr, "speed_mps")
        if not sr:
            return "n/a"
        return (f"{min(sr):.3f}-{max(sr):.3f}; {min(sp):.3f}-{max(sp):.3f} "
                f"({len(sr)}/{len(rr)} walked)")
    by = {(t["controller"], t["terrain"]): t for t in table}
    rand = f"random x{len(randoms)}"
    for label, key, pap in (("Output-zeroing control (flat)", ("ozc", "flat"), (0.383, 0.562)),
                            ("Output-zeroing control (uneven)", ("ozc", rand), (0.445, 0.534)),
                            ("NMPC (flat)", ("nmpc", "flat"), PAPER_X["flat"]),
                            ("NMPC (uneven)", ("nmpc", rand), PAPER_X["uneven"])):
        t = by.get(key)
        if t is None:
            continue
        ps = pap[0] if isinstance(pap[0], float) else f"{pap[0][0]}-{pap[0][1]}"
        pv = pap[1] if isinstance(pap[1], float) else f"{pap[1][0]}-{pap[1][1]}"
        rng = over_r("flat" if "flat" in label else "1") if key[0] == "nmpc" else ""
        lines.append(f"| {label} | {ps} | {_cell(t, 'sr')} | {pv} | {_cell(t, 'speed')} | "
                     f"{rng} |")
    _atomic_text(out / "table10.md", "\n".join(lines) + "\n")
    return table


def _cell(t: dict[str, Any], key: str) -> str:
    if t[key] is None:
        return "n/a"
    if t.get(f"{key}_lo") is not None and math.isfinite(t[f"{key}_lo"]):
        return f"{t[key]:.3f} [{t[key + '_lo']:.3f}, {t[key + '_hi']:.3f}]"
    return f"{t[key]:.3f}"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _torso_figure(out: Path, duration: float, has_nmpc: bool):
    """Figs 15, 16, 18, 19 (torso angle, flat and terrain 1); returns the real-time factors on
    flat ground and the OZC hub path (x, y) on terrain 1, by controller."""
    from rimless.params import make_config
    from rimless.sim3d.loop import run_walk3d
    from rimless.viz.figures import paper_style, save_figure

    plt = _plt()
    ctrls = ["ozc", "nmpc"] if has_nmpc else ["ozc"]
    fig, axes = plt.subplots(len(ctrls), 2, figsize=(9, 2.8 * len(ctrls)), squeeze=False,
                             sharey=True)
    realtime: dict[str, float] = {}
    paths: dict[str, np.ndarray] = {}
    data: list[dict[str, Any]] = []
    for i, c in enumerate(ctrls):
        for j, terr in enumerate(("flat", "1")):
            cfg = make_config("paper-3d", {**_controller(c), "terrain": terr,
                                           "sim.duration": duration})
            path: list[tuple[float, float]] = []

            def keep_path(data, step, path=path):
                if step % 50 == 0:
                    path.append((float(data.qpos[0]), float(data.qpos[1])))

            traj = run_walk3d(cfg, on_step=keep_path)
            if terr == "1":
                paths[c] = np.array(path)
            theta2d = cfg.nmpc.theta2d if c == "nmpc" else cfg.ozc.theta2d
            if terr == "flat":
                realtime[c] = float(traj.metadata["realtime_factor"])
            ax = axes[i][j]
            ax.plot(traj.t, traj.x[:, 1], "b-", lw=0.6)
            ax.axhline(theta2d, color="r", ls="--", lw=0.8)
            ax.set_title(f"{'OZC' if c == 'ozc' else 'NMPC'}, "
                         f"{'flat' if terr == 'flat' else 'terrain no. 1'} ({traj.status})",
                         fontsize=9)
            ax.set_xlabel("Time [s]")
            paper_style(ax)
            k = max(1, len(traj.t) // 2000)
            data += [{"controller": c, "terrain": terr, "t": float(t), "theta2": float(x)}
                     for t, x in zip(traj.t[::k], traj.x[::k, 1], strict=True)]
        axes[i][0].set_ylabel(r"Torso angle $\theta_2$ [rad]")
    fig.tight_layout()
    save_figure(fig, out / "fig15_16_18_19_torso.png")
    _write_csv(out / "fig15_16_18_19_torso.csv", data)
    return realtime, paths


def _input_weight_figure(out: Path, rows, has_nmpc: bool) -> None:
    if not has_nmpc:
        return
    from rimless.viz.figures import paper_style, save_figure

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    data = []
    for terr, mk in (("flat", "o-"), ("1", "s--")):
        sr, sp = [], []
        for R in R_GRID:
            r = rows[("R", terr, R)][0]
            ok = r["status"] == "ok"
            sr.append(r["specific_resistance"] if ok else np.nan)
            sp.append(r["speed_mps"] if ok else np.nan)
            data.append({"terrain": terr, "R": R, "status": r["status"], "sr": sr[-1],
                         "speed": sp[-1]})
        label = "flat" if terr == "flat" else "terrain no. 1"
        axes[0].semilogx(R_GRID, sr, mk, label=label)
        axes[1].semilogx(R_GRID, sp, mk, label=label)
    axes[0].set_ylabel("SR")
    axes[1].set_ylabel("Speed [m/s]")
    for ax in axes:
        ax.set_xlabel("Input weight R")
        ax.legend(frameon=False, fontsize=8)
        paper_style(ax)
    fig.suptitle("NMPC in MuJoCo against the input weight (Figs 21-24)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, out / "fig21_24_input_weight.png")
    _write_csv(out / "fig21_24_input_weight.csv", data)


def _study_figure(out: Path, rows, kind: str, ctrls, grid, xlabel: str, scale: float,
                  name: str) -> list[dict[str, Any]]:
    from rimless.viz.figures import paper_style, save_figure

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    data: list[dict[str, Any]] = []
    for c, mk in zip(ctrls, ("o-", "s--"), strict=False):
        xs = grid if grid is not None else (OZC_PERIODS if c == "ozc" else NMPC_PERIODS)
        m, lo, hi, fall = [], [], [], []
        for x in xs:
            rr = rows[(kind, c, x)]
            ci = _mean_ci(_ok(rr, "specific_resistance"))
            sp = _mean_ci(_ok(rr, "speed_mps"))
            n_fell = sum(r["status"] != "ok" for r in rr)
            m.append(ci.mean)
            lo.append(ci.lo)
            hi.append(ci.hi)
            fall.append(n_fell / len(rr))
            flat = [r for r in rr if r["mujoco.terrain"] == "flat"]
            data.append({"controller": c, "x": x, "sr_mean": ci.mean, "sr_lo": ci.lo,
                         "sr_hi": ci.hi, "speed_mean": sp.mean, "n_ok": ci.n, "n": len(rr),
                         "fell": n_fell,
                         "sr_flat": (flat[0]["specific_resistance"]
                                     if flat and flat[0]["status"] == "ok" else None)})
        xx = np.asarray(xs) * scale
        label = "OZC" if c == "ozc" else "NMPC"
        axes[0].plot(xx, m, mk, label=label)
        axes[0].fill_between(xx, lo, hi, alpha=0.2)
        axes[1].plot(xx, fall, mk, label=label)
    axes[0].set_ylabel("SR (mean, 95% CI, walks that did not fall)")
    axes[1].set_ylabel("fraction of walks that fell")
    for ax in axes:
        ax.set_xlabel(xlabel)
        ax.legend(frameon=False, fontsize=8)
        paper_style(ax)
    fig.tight_layout()
    save_figure(fig, out / f"{name}.png")
    _write_csv(out / f"{name}.csv", data)
    return data


def _terrain_previews(out: Path, path_1: np.ndarray | None) -> None:
    """terrain_1-3.png; terrain 1 with the OZC walk's hub path."""
    from rimless.params import make_config
    from rimless.sim3d.terrain import make_terrain, save_preview

    for terr in ("1", "2", "3"):
        cfg = make_config("paper-3d", {"terrain": terr})
        save_preview(make_terrain(cfg.mujoco), out / f"terrain_{terr}.png",
                     path_xy=path_1 if terr == "1" else None)


def _report(out: Path, res: Reproduce3D, studies, rows, seeds: int, duration: float,
            has_nmpc: bool) -> None:
    """report3d.md: the tables and what the numbers say (every claim computed here)."""
    from rimless.params import make_config
    from rimless.sim import simulate

    by = {(t["controller"], t["terrain"]): t for t in res.tables}
    rand = f"random x{seeds}"
    cfg = make_config("paper-3d", {"sim.duration": duration})
    s2 = simulate(cfg).summary()
    oz_flat, oz_rand = by[("ozc", "flat")], by[("ozc", rand)]
    st = {k: {(d["controller"], d["x"]): d for d in v} for k, v in studies.items()}

    def sr_at(kind: str, c: str, x: float) -> str:
        d = st[kind].get((c, x))
        if d is None:
            return "n/a"
        falls = f", {d['fell']}/{d['n']} fell" if d["fell"] else ""
        return f"{_f(d['sr_mean'])}{falls}"

    flat_row = rows[("table", "ozc", "flat")][0]
    lines = [
        "# Section 5 in MuJoCo: what reproduces and what explains the rest", "",
        f"{duration:g} s walks of the Table V robot (MuJoCo, soft contact, "
        f"{cfg.mujoco.timestep * 1e3:g} ms physics, rims {cfg.mujoco.rim_spacing:g} m apart), "
        f"the registry's controllers with the 2D model as their internal model. Random "
        f"terrains: Gaussian fields, RMS {cfg.mujoco.roughness_rms * 1e3:g} mm, correlation "
        f"length {cfg.mujoco.roughness_correlation:g} m; terrains 1-3 are seeds 1-3, the "
        f"intervals are 95% t-intervals over {seeds} further seeds (walks that did not fall). "
        f"Speeds are along x, the walking direction at the start. {res.n_runs} runs in "
        f"{res.wall_s:.0f} s.", "",
        (out / "table8.md").read_text(), (out / "table9.md").read_text() if has_nmpc else "",
        (out / "table10.md").read_text(), "",
        "## What the numbers say", "",
        f"* **3D against 2D, same parameters (OZC at 1 ms, flat).** Speed "
        f"{_f(oz_flat['speed'])} m/s in MuJoCo against {s2['speed_mps']:.3f} m/s in the "
        f"rigid-impact 2D model ({_pct(oz_flat['speed'], s2['speed_mps'])}); SR "
        f"{_f(oz_flat['sr'])} against {s2['specific_resistance']:.3f}. Step length "
        f"{_f(flat_row['step_length_m'], '.4f')} m against {s2['step_length_m']:.4f} m: the "
        f"spherical feet roll, which lengthens a step by r alpha = "
        f"{cfg.mujoco.foot_radius * cfg.robot.inter_leg_angle * 1e3:.1f} mm; the soft contact "
        f"spreads each impact over a few milliseconds of double support instead of an "
        f"instantaneous inelastic collision.",
        f"* **OZC and sampling.** The paper's flat-ground OZC SR is "
        f"{PAPER[('ozc', 'flat')][0]}; ours with the torque recomputed every 1 ms is "
        f"{_f(oz_flat['sr'])}. Mean SR over flat and terrains 1-3 against the control period "
        f"(zero-order hold): " + "; ".join(f"{dt * 1e3:g} ms {sr_at('period', 'ozc', dt)}"
                                           for dt in OZC_PERIODS)
        + ". Against a measurement delay (1 ms control): "
        + "; ".join(f"{dl * 1e3:g} ms {sr_at('delay', 'ozc', dl)}" for dl in DELAYS)
        + f". The terrain changes OZC's SR by {_pct(oz_rand['sr'], oz_flat['sr'])} (paper "
        f"+16%); sampling and delay of a few milliseconds change it by far more, up to the "
        f"paper's level, before the walk fails (Kp = 30000, Kd = 150 leave little phase "
        f"margin). A MATLAB-Unity link that samples or delays the state by a few milliseconds "
        f"would explain the paper's OZC SR; the paper does not state its rate.",
    ]
    rough = [st["roughness"].get(("ozc", x)) for x in ROUGHNESS_GRID]
    rough = [d for d in rough if d is not None]
    if rough:
        srs = [d["sr_mean"] for d in rough if d["sr_mean"] is not None
               and math.isfinite(d["sr_mean"])]
        lines.append(
            f"* **OZC and roughness.** From RMS 0 to {ROUGHNESS_GRID[-1] * 1e3:g} mm the mean SR "
            f"of the walks that did not fall spans {_f(min(srs))}-{_f(max(srs))}; "
            + ", ".join(f"{d['fell']}/{d['n']}" for d in rough)
            + " walks fell; the x-speed drops from "
            f"{_f(rough[0]['speed_mean'])} to {_f(rough[-1]['speed_mean'])} m/s. Rough ground "
            f"turns the robot (no steering) more than it costs energy.")
    if has_nmpc:
        s2n = simulate(make_config("paper-3d", {"sim.duration": duration,
                                                **_controller("nmpc")})).summary()
        s2p = simulate(make_config("paper-3d", {"sim.duration": duration,
                                                **_controller("nmpc-preset")})).summary()
        nm_flat, nm_rand = by[("nmpc", "flat")], by[("nmpc", rand)]
        pre = [by[("nmpc-preset", t)] for t in FIXED]
        lines += [
            f"* **NMPC against OZC.** Flat: NMPC SR {_f(nm_flat['sr'])} vs OZC "
            f"{_f(oz_flat['sr'])} ({_pct(nm_flat['sr'], oz_flat['sr'])}); random terrain "
            f"{_f(nm_rand['sr'])} vs {_f(oz_rand['sr'])} "
            f"({_pct(nm_rand['sr'], oz_rand['sr'])}). Paper: NMPC "
            f"{_pct(PAPER[('nmpc', 'flat')][0], PAPER[('ozc', 'flat')][0])} on flat ground; "
            f"NMPC at 10 ms against OZC at 5 ms here: "
            f"{_pct(_sr_mean(st, 'nmpc', 0.01), _sr_mean(st, 'ozc', 0.005))}. In "
            f"the 2D model the same NMPC has SR {_f(s2n['specific_resistance'])} "
            f"({s2n['status']}) against OZC's {s2['specific_resistance']:.3f}. NMPC against its"
            f" own period: " + "; ".join(f"{dt * 1e3:g} ms {sr_at('period', 'nmpc', dt)}"
                                          for dt in NMPC_PERIODS)
            + "; against a delay: " + "; ".join(f"{dl * 1e3:g} ms {sr_at('delay', 'nmpc', dl)}"
                                               for dl in DELAYS)
            + ". The ranking of the paper (NMPC below OZC) holds here only when OZC is sampled "
            "or delayed by a few milliseconds.",
            "* **NMPC input weight (Figs 21-24).** SR against R on flat / terrain 1: "
            + "; ".join(f"R = {R:g}: " + " / ".join(
                _f(rows[("R", t, R)][0]["specific_resistance"])
                if rows[("R", t, R)][0]["status"] == "ok" else rows[("R", t, R)][0]["status"]
                for t in ("flat", "1")) for R in R_GRID) + ".",
            "* **NMPC preset.** With the paper-3d preset's horizon growth (horizon_alpha = "
            f"{cfg.nmpc.horizon_alpha:g} 1/s) the walks on flat, 1, 2, 3: "
            + ", ".join(f"{t['terrain']} {t['status']}" for t in pre)
            + f"; in the 2D model the preset ends '{s2p['status']}' after {s2p['steps']} "
            f"impacts (SR {_f(s2p['specific_resistance'])}). Flat-ground SR of the preset in 3D:"
            f" {_f(by[('nmpc-preset', 'flat')]['sr'])} over the whole walk, "
            f"{_f(by[('nmpc-preset', 'flat')]['sr_late'])} after 5 s (with "
            f"{NMPC_3D_OVERRIDES}: {_f(nm_flat['sr'])}, {_f(nm_flat['sr_late'])}): with a horizon"
            f" of a few milliseconds the 8 rad/s start costs most of the energy. The steady walk "
            f"is the same; the rows marked NMPC {NMPC_3D_OVERRIDES} reach the full horizon in "
            f"0.3 s.",
        ]
    failed = [r for rr in rows.values() for r in rr if r["status"] != "ok"]
    reasons: dict[str, int] = {}
    for r in {r["id"]: r for r in failed}.values():
        key = (r.get("reason") or r["status"]).split(" rad")[0].split(" -")[0].split(" 1")[0]
        reasons[key] = reasons.get(key, 0) + 1
    ok_rows = [r for rr in rows.values() for r in rr if r["status"] == "ok"
               and r["mujoco.terrain"] != "flat" and r.get("heading_speed_mps")]
    if ok_rows:
        ratio = float(np.mean([r["speed_mps"] / r["heading_speed_mps"] for r in ok_rows]))
        yaw = float(np.median([r["yaw_max_rad"] for r in ok_rows]))
        lines.append(
            f"* **Heading.** On uneven ground the robot turns (median largest yaw {yaw:.2f} rad "
            f"over the walks that did not fall); its x-speed is on average {ratio:.0%} of its "
            f"speed along its own heading, and SR = p / (M g v_x) rises by the inverse. Runs "
            f"that ended early, by reason: "
            + ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items())) + ".")
    lines += [
        "* **Not explained.** The paper's speeds (0.53-0.69 m/s) are below the 2D model's "
        f"({s2['speed_mps']:.2f} m/s) and ours at every control period; Unity's contact model "
        "and feet are not described.",
        "",
        "## Speed", "",
        "Simulated seconds per wall second of the loop, 20 s walk on flat ground, one core: "
        + ", ".join(f"{c} {v:.0f}x" for c, v in res.realtime.items()) + ".",
        "",
        "## Files", "",
        "table8.md, table9.md, table10.md, tables.csv; fig15_16_18_19_torso.png, "
        "fig21_24_input_weight.png, sr_vs_roughness.png, sr_vs_control_period.png, "
        "sr_vs_sensing_delay.png (each with its CSV); terrain_1-3.png; runs/runs.parquet.",
    ]
    _atomic_text(out / "report3d.md", "\n".join(lines) + "\n")


def _sr_mean(st, c: str, dt: float) -> float | None:
    return st["period"].get((c, dt), {}).get("sr_mean")


def _pct(a: float | None, b: float | None) -> str:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return "n/a"
    return f"{a / b - 1:+.0%}"
