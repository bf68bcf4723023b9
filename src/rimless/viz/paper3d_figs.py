"""Figures of the paper's Section 5 (MuJoCo), each a PNG with the data behind it as CSV beside it.

Figs 15, 16, 18, 19: torso angle over time on flat ground and terrain 1, both controllers, in
one grid (:func:`torso_grid`).  Figs 21-24: NMPC's SR and speed against the input weight
(:func:`input_weight`).  Ours: SR and the fraction of walks that fell against a studied setting
(roughness, control period, sensing delay; :func:`study_curve`).  Figs 17 and 20 (paper against
ours per terrain) are :func:`rimless.viz.paper_figs.comparison`, the figure of Fig 10.

The functions draw what they are given (arrays, means and intervals): they compute no
statistics.  Files are written atomically (:func:`rimless.outputs.atomic_path`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from rimless.outputs import write_csv
from rimless.viz.figures import paper_style, save_figure

TERRAIN_LABELS = {"flat": "flat", "1": "terrain no. 1", "hills": "terrain no. 1 with hills"}


def _label(controller: str) -> str:
    return "OZC" if controller == "ozc" else "NMPC"


def torso_grid(path: str | Path, panels: Sequence[dict[str, Any]], *,
               max_points: int = 2000) -> None:
    """Torso angle against time, one row per controller and one column per terrain.

    ``panels``: dicts with ``controller``, ``terrain``, ``status``, ``t`` and ``theta2`` (arrays)
    and ``theta2d`` (the desired angle, dashed).  The CSV holds at most ``max_points`` samples
    per panel.
    """
    path = Path(path)
    ctrls = list(dict.fromkeys(p["controller"] for p in panels))
    terrains = list(dict.fromkeys(p["terrain"] for p in panels))
    fig, axes = plt.subplots(len(ctrls), len(terrains), figsize=(4.5 * len(terrains),
                                                                 2.8 * len(ctrls)),
                             squeeze=False, sharey=True)
    data = []
    for p in panels:
        i, j = ctrls.index(p["controller"]), terrains.index(p["terrain"])
        ax = axes[i][j]
        t, th = np.asarray(p["t"]), np.asarray(p["theta2"])
        ax.plot(t, th, "b-", lw=0.6)
        ax.axhline(p["theta2d"], color="r", ls="--", lw=0.8)
        ax.set_title(f"{_label(p['controller'])}, "
                     f"{TERRAIN_LABELS.get(p['terrain'], p['terrain'])} ({p['status']})",
                     fontsize=9)
        ax.set_xlabel("Time [s]")
        paper_style(ax)
        k = max(1, len(t) // max_points)
        data += [(p["controller"], p["terrain"], float(a), float(b))
                 for a, b in zip(t[::k], th[::k], strict=True)]
    for i in range(len(ctrls)):
        axes[i][0].set_ylabel(r"Torso angle $\theta_2$ [rad]")
    fig.tight_layout()
    save_figure(fig, path)
    write_csv(path.with_suffix(".csv"), ["controller", "terrain", "t", "theta2"], data)


def input_weight(path: str | Path, points: Sequence[dict[str, Any]], *, title: str) -> None:
    """SR and speed against R (log axis), one line per terrain.

    ``points``: dicts with ``terrain``, ``R``, ``status``, ``sr``, ``speed`` (NaN for a walk
    that did not finish)."""
    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for terrain, mk in zip(dict.fromkeys(p["terrain"] for p in points), ("o-", "s--", "^:"),
                           strict=False):
        pts = sorted((p for p in points if p["terrain"] == terrain), key=lambda p: p["R"])
        R = [p["R"] for p in pts]
        label = TERRAIN_LABELS.get(terrain, terrain)
        axes[0].semilogx(R, [p["sr"] for p in pts], mk, label=label)
        axes[1].semilogx(R, [p["speed"] for p in pts], mk, label=label)
    axes[0].set_ylabel("SR")
    axes[1].set_ylabel("Speed [m/s]")
    for ax in axes:
        ax.set_xlabel("Input weight R")
        ax.legend(frameon=False, fontsize=8)
        paper_style(ax)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    write_csv(path.with_suffix(".csv"), ["terrain", "R", "status", "sr", "speed"],
              [(p["terrain"], p["R"], p["status"], p["sr"], p["speed"]) for p in points])


def study_curve(path: str | Path, points: Sequence[dict[str, Any]], *, xlabel: str,
                scale: float = 1.0) -> None:
    """Mean SR (95% CI band, walks that did not fall) and the fraction of walks that fell
    against a setting, one line per controller.

    ``points``: dicts with ``controller``, ``x``, ``sr_mean``, ``sr_lo``, ``sr_hi``,
    ``speed_mean``, ``n_ok``, ``n``, ``fell``, ``fell_share``, ``sr_flat``; ``x`` is drawn times
    ``scale``.
    """
    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    for c, mk in zip(dict.fromkeys(p["controller"] for p in points), ("o-", "s--"),
                     strict=False):
        pts = [p for p in points if p["controller"] == c]
        xx = np.asarray([p["x"] for p in pts], float) * scale
        f = [np.nan if v is None else v for v in (p["sr_mean"] for p in pts)]
        axes[0].plot(xx, f, mk, label=_label(c))
        axes[0].fill_between(xx, [p["sr_lo"] for p in pts], [p["sr_hi"] for p in pts],
                             alpha=0.2)
        axes[1].plot(xx, [p["fell_share"] for p in pts], mk, label=_label(c))
    axes[0].set_ylabel("SR (mean, 95% CI, walks that did not fall)")
    axes[1].set_ylabel("fraction of walks that fell")
    for ax in axes:
        ax.set_xlabel(xlabel)
        ax.legend(frameon=False, fontsize=8)
        paper_style(ax)
    fig.tight_layout()
    save_figure(fig, path)
    cols = ["controller", "x", "sr_mean", "sr_lo", "sr_hi", "speed_mean", "n_ok", "n", "fell",
            "sr_flat"]
    write_csv(path.with_suffix(".csv"), cols, [[p[c] for c in cols] for p in points])


def link_fit(path: str | Path, points: Sequence[dict[str, Any]], *, fitted: float | None,
             target_sr: float, paper_speed: float) -> None:
    """The identification of the link: output-zeroing control's SR and speed on flat ground
    against the delay, the paper's values as lines, the fitted delay marked.

    ``points``: dicts with ``delay_s``, ``status``, ``sr``, ``speed_mps`` (None for a walk
    that did not finish)."""
    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    d = np.array([p["delay_s"] for p in points], float) * 1e3
    for ax, key, paper, ylabel in ((axes[0], "sr", target_sr, "SR"),
                                   (axes[1], "speed_mps", paper_speed, "Speed [m/s]")):
        v = np.array([np.nan if p[key] is None else p[key] for p in points], float)
        ax.plot(d, v, "o-", label="ours (MuJoCo, OZC, flat)")
        ax.axhline(paper, color="k", lw=0.8, ls="--", label="paper (Table VIII, flat)")
        if fitted is not None:
            ax.axvline(fitted * 1e3, color="C3", lw=0.8,
                       label=f"fitted delay {fitted * 1e3:.2f} ms")
        ax.set_xlabel("link delay [ms]")
        ax.set_ylabel(ylabel)
        ax.legend(frameon=False, fontsize=8)
        paper_style(ax)
    fig.suptitle("The link identified from one row: delay fitted to the SR "
                 "(the speed is not fitted)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    cols = ["delay_s", "status", "sr", "speed_mps"]
    write_csv(path.with_suffix(".csv"), cols, [[p[c] for c in cols] for p in points])


__all__ = ["input_weight", "link_fit", "study_curve", "torso_grid"]
