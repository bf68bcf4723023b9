"""Figures 2-10 of the paper's Section 4, each a PNG with the data behind it as CSV beside it.

Figs 2-5: torso angle theta2 over time (OZC, NMPC; without and with disturbance).
Figs 6-9: SR and walking speed against the NMPC input weight R (without and with disturbance;
disturbed curves are means over seeds with 95% confidence bands).  Fig 10: the comparison at
R = 0.045.  Two more of ours: SR against torso tracking error for the OZC gain sweep and the
NMPC R sweep (the fair baseline), and SR against disturbance sigma (the calibration).
The functions draw what they are given (means, intervals, arrays): they compute no statistics.
All files are written atomically (:func:`rimless.outputs.atomic_path`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from rimless.outputs import write_csv
from rimless.viz.figures import paper_style, save_figure

COLORS = {"ozc": "tab:blue", "nmpc": "tab:red", "paper": "k"}
LABELS = {"ozc": "Output-zeroing control", "nmpc": "NMPC"}


def _finish(fig, ax, path: Path, title: str) -> None:
    """Title, legend, layout and an atomic write: the common end of the figures below."""
    ax.set_title(title, fontsize=10)
    ax.legend(frameon=False, fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def _fig(w: float = 5.0, h: float = 3.6):
    fig, ax = plt.subplots(figsize=(w, h))
    paper_style(ax)
    return fig, ax


def torso_angle(path: str | Path, t: np.ndarray, theta2: np.ndarray, *, theta2d: float,
                title: str) -> None:
    """Figs 2-5: torso angle [rad] against time [s], with the desired angle dashed."""
    path = Path(path)
    fig, ax = _fig()
    ax.plot(t, theta2, "b-", lw=1.0, label=r"$\theta_2$")
    ax.axhline(theta2d, color="r", ls="--", lw=0.8, label=r"$\theta_{2d}$")
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("Torso angle [rad]")
    ax.set_title(title, fontsize=10)
    ax.set_xlim(t[0], t[-1])
    ax.legend(loc="lower right", frameon=False)
    fig.tight_layout()
    save_figure(fig, path)
    write_csv(path.with_suffix(".csv"), ["t_s", "theta2_rad", "theta2d_rad"],
              [(float(a), float(b), float(theta2d)) for a, b in zip(t, theta2, strict=True)])


def versus_r(path: str | Path, series: Sequence[dict[str, Any]], *, ylabel: str, title: str,
             reference: dict[str, Any] | None = None,
             paper_range: tuple[float, float] | None = None,
             paper_span: tuple[float, float] | None = None) -> None:
    """Figs 6-9: a quantity against R (log axis).

    ``series``: dicts with ``R``, ``mean``, ``lo``, ``hi``, ``n``, ``n_ok`` (lo/hi NaN for a
    single deterministic run).  ``reference``: OZC's value (``mean``, ``lo``, ``hi``) drawn as a
    horizontal line with its band.  ``paper_range``: the paper's Table IV range, shaded over
    the R span ``paper_span`` (the whole axis if None).
    """
    path = Path(path)
    fig, ax = _fig()
    s = sorted(series, key=lambda d: d["R"])
    R = np.array([d["R"] for d in s], float)
    m = np.array([d["mean"] for d in s], float)
    lo = np.array([d["lo"] for d in s], float)
    hi = np.array([d["hi"] for d in s], float)
    ax.plot(R, m, "o-", color=COLORS["nmpc"], ms=4, lw=1.2, label="NMPC (ours)")
    if np.any(np.isfinite(lo)):
        ax.fill_between(R, lo, hi, color=COLORS["nmpc"], alpha=0.2, lw=0, label="95% CI")
    if reference is not None:
        ax.axhline(reference["mean"], color=COLORS["ozc"], lw=1.0, label="OZC (ours)")
        if math.isfinite(reference.get("lo", math.nan)):
            ax.axhspan(reference["lo"], reference["hi"], color=COLORS["ozc"], alpha=0.12, lw=0)
    if paper_range is not None:
        if paper_span is None:
            ax.axhspan(*paper_range, color="0.5", alpha=0.15, lw=0, hatch="//",
                       label="paper, Table IV range")
        else:
            ax.fill_between(list(paper_span), *paper_range, color="0.5", alpha=0.15, lw=0,
                            hatch="//", label="paper, Table IV range")
    ax.set_xscale("log")
    ax.set_xlabel("Input weight R")
    ax.set_ylabel(ylabel)
    _finish(fig, ax, path, title)
    rows = [(d["R"], d["mean"], d["lo"], d["hi"], d.get("n"), d.get("n_ok")) for d in s]
    if reference is not None:
        rows.append(("ozc", reference["mean"], reference.get("lo"), reference.get("hi"),
                     reference.get("n"), reference.get("n_ok")))
    write_csv(path.with_suffix(".csv"), ["R", "mean", "ci_lo", "ci_hi", "n", "n_ok"], rows)


def comparison(path: str | Path, bars: Sequence[dict[str, Any]], *, title: str) -> None:
    """Fig 10: SR and speed of OZC and NMPC, without and with disturbance, ours and paper's.

    ``bars``: dicts with ``label``, ``controller``, ``sr`` / ``speed`` (mean), ``sr_lo``,
    ``sr_hi``, ``speed_lo``, ``speed_hi``, ``paper_sr``, ``paper_speed``.
    """
    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.6))
    x = np.arange(len(bars))
    for ax, key, ylabel in ((axes[0], "sr", "SR"), (axes[1], "speed", "Walking speed [m/s]")):
        paper_style(ax)
        means = np.array([b[key] for b in bars], float)
        err = np.array([[b[key] - b[f"{key}_lo"], b[f"{key}_hi"] - b[key]] for b in bars],
                       float).T
        err = np.where(np.isfinite(err), err, 0.0)
        ax.bar(x, means, yerr=err, capsize=3, width=0.6,
               color=[COLORS[b["controller"]] for b in bars], alpha=0.75,
               label="ours (mean, 95% CI)")
        ax.plot(x, [b[f"paper_{key}"] for b in bars], "k_", ms=22, mew=2, label="paper")
        ax.set_xticks(x, [b["label"] for b in bars], rotation=20, ha="right", fontsize=8)
        ax.set_ylabel(ylabel)
    axes[0].legend(frameon=False, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    write_csv(path.with_suffix(".csv"),
              ["label", "controller", "sr", "sr_ci_lo", "sr_ci_hi", "paper_sr", "speed",
               "speed_ci_lo", "speed_ci_hi", "paper_speed"],
              [(b["label"], b["controller"], b["sr"], b["sr_lo"], b["sr_hi"], b["paper_sr"],
                b["speed"], b["speed_lo"], b["speed_hi"], b["paper_speed"]) for b in bars])


def sr_vs_tracking(path: str | Path, points: Sequence[dict[str, Any]], *, title: str) -> None:
    """The fair baseline: mean SR against mean torso RMS error, per gain set / per R.

    ``points``: dicts with ``controller``, ``label``, ``rms``, ``rms_lo``, ``rms_hi``, ``sr``,
    ``sr_lo``, ``sr_hi``, ``n``, ``n_ok``, ``paper`` (True for the paper's setting).
    """
    path = Path(path)
    fig, ax = _fig(6.0, 4.2)
    for ctrl in ("ozc", "nmpc"):
        pts = sorted((p for p in points if p["controller"] == ctrl and
                      math.isfinite(p["sr"]) and math.isfinite(p["rms"])),
                     key=lambda p: p["rms"])
        if not pts:
            continue
        xs = np.array([p["rms"] for p in pts])
        ys = np.array([p["sr"] for p in pts])
        yerr = np.array([[p["sr"] - p["sr_lo"], p["sr_hi"] - p["sr"]] for p in pts]).T
        yerr = np.where(np.isfinite(yerr), yerr, 0.0)
        ax.errorbar(xs, ys, yerr=yerr, fmt="o" if ctrl == "ozc" else "s-", ms=4, capsize=2,
                    color=COLORS[ctrl], lw=0.8, label=LABELS[ctrl] + (
                        " (Kp, Kd grid)" if ctrl == "ozc" else " (R grid)"))
        # 40-odd gain sets crowd the plot: label the paper's setting and the OZC Pareto front
        # (no other gain set has both a lower error and a lower SR); NMPC: its grid's ends
        front, best = [], math.inf
        for p in pts:  # sorted by rms
            if p["sr"] < best:
                front.append(p)
                best = p["sr"]
        labelled = (front if ctrl == "ozc" else [pts[0], pts[-1]]) + [
            p for p in pts if p.get("paper")]
        labelled = list({id(p): p for p in labelled}.values())
        for p in labelled:
            ax.annotate(p["label"], (p["rms"], p["sr"]), fontsize=6, xytext=(3, 3),
                        textcoords="offset points", color=COLORS[ctrl])
        for p in pts:
            if p.get("paper"):
                ax.plot(p["rms"], p["sr"], "o", ms=10, mfc="none", mec="k", mew=1.2)
    ax.set_xscale("log")
    ax.set_yscale("log")  # a few stiff, underdamped gain sets cost several times more
    ax.set_xlabel(r"Torso RMS tracking error $\theta_2-\theta_{2d}$ [rad]")
    ax.set_ylabel("SR (mean over seeds)")
    _finish(fig, ax, path, title)
    write_csv(path.with_suffix(".csv"),
              ["controller", "label", "kp", "kd", "R", "rms", "rms_ci_lo", "rms_ci_hi", "sr",
               "sr_ci_lo", "sr_ci_hi", "speed", "n", "n_ok", "paper_setting"],
              [(p["controller"], p["label"], p.get("kp"), p.get("kd"), p.get("R"), p["rms"],
                p["rms_lo"], p["rms_hi"], p["sr"], p["sr_lo"], p["sr_hi"], p.get("speed"),
                p["n"], p["n_ok"], int(bool(p.get("paper")))) for p in points])


def sr_vs_sigma(path: str | Path, curve: Sequence[dict[str, Any]], *, target: float,
                sigma: float, title: str) -> None:
    """Calibration: mean SR against disturbance sigma for each controller, with CI bands."""
    path = Path(path)
    fig, ax = _fig()
    for ctrl in sorted({c["controller"] for c in curve}):
        pts = sorted((c for c in curve if c["controller"] == ctrl), key=lambda c: c["sigma"])
        s = np.array([c["sigma"] for c in pts])
        m = np.array([c["sr_mean"] for c in pts], float)
        lo = np.array([c["sr_lo"] for c in pts], float)
        hi = np.array([c["sr_hi"] for c in pts], float)
        color = COLORS.get(ctrl, "k")
        ax.plot(s, m, "o-", ms=3, color=color, label=LABELS.get(ctrl, ctrl))
        ax.fill_between(s, lo, hi, color=color, alpha=0.2, lw=0)
    ax.axhline(target, color="k", ls=":", lw=0.8, label=f"paper OZC disturbed SR {target}")
    ax.axvline(sigma, color="0.4", ls="--", lw=0.8, label=rf"calibrated $\sigma$ = {sigma:.3g}")
    ax.set_xlabel(r"Disturbance $\sigma$ (contact and hip) [N m]")
    ax.set_ylabel("SR (mean over seeds)")
    _finish(fig, ax, path, title)
    write_csv(path.with_suffix(".csv"),
              ["controller", "sigma", "sr_mean", "sr_ci_lo", "sr_ci_hi", "speed_mean",
               "speed_ci_lo", "speed_ci_hi", "n", "n_ok"],
              [(c["controller"], c["sigma"], c["sr_mean"], c["sr_lo"], c["sr_hi"],
                c["speed_mean"], c["speed_lo"], c["speed_hi"], c["n"], c["n_ok"])
               for c in sorted(curve, key=lambda c: (c["controller"], c["sigma"]))])


def paired_differences(path: str | Path, seeds: Sequence[int], a: Sequence[Any],
                       b: Sequence[Any], *, label_a: str, label_b: str, title: str) -> None:
    """Per-seed SR of two controllers on the same disturbance, and their difference b - a."""
    path = Path(path)
    fig, ax = _fig()
    av = np.array([np.nan if v is None else v for v in a], float)
    bv = np.array([np.nan if v is None else v for v in b], float)
    for i in range(len(seeds)):
        ax.plot([0, 1], [av[i], bv[i]], "-", color="0.6", lw=0.6)
    ax.plot(np.zeros(len(av)), av, "o", color=COLORS["ozc"], ms=4)
    ax.plot(np.ones(len(bv)), bv, "s", color=COLORS["nmpc"], ms=4)
    ax.set_xticks([0, 1], [label_a, label_b])
    ax.set_xlim(-0.5, 1.5)
    ax.set_ylabel("SR (one line per seed)")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    write_csv(path.with_suffix(".csv"), ["seed", f"sr_{label_a}", f"sr_{label_b}", "diff"],
              [(s, x, y, y - x if np.isfinite(x) and np.isfinite(y) else None)
               for s, x, y in zip(seeds, av.tolist(), bv.tolist(), strict=True)])


__all__ = ["comparison", "paired_differences", "sr_vs_sigma", "sr_vs_tracking", "torso_angle",
           "versus_r"]
