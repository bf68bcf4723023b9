"""Figures of the gait analysis: basins of attraction and mean first-passage time."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap

from rimless.viz.figures import paper_style, save_figure

#: Colours of the basin classes (converged, other, fell, stalled, solver_diverged, time_limit).
CLASS_COLOURS = ("#4c9a2a", "#bbbbbb", "#c0392b", "#e3a33b", "#6c3483", "#2e86c1")


def plot_basins(panels: Sequence[dict], path: str | Path, classes: Sequence[str]) -> None:
    """One panel per controller: ``{"title", "xs", "ys", "cls", "axes", "fixed_point"}`` with
    ``cls`` the (len(ys), len(xs)) class codes, the fixed point marked."""
    n = len(panels)
    fig, axs = plt.subplots(1, n, figsize=(4.2 * n, 3.8), squeeze=False)
    cmap = ListedColormap(CLASS_COLOURS[:len(classes)])
    for ax, p in zip(axs[0], panels, strict=True):
        xs, ys = np.asarray(p["xs"]), np.asarray(p["ys"])
        dx = (xs[-1] - xs[0]) / max(1, len(xs) - 1) / 2
        dy = (ys[-1] - ys[0]) / max(1, len(ys) - 1) / 2
        ax.imshow(p["cls"], origin="lower", aspect="auto", cmap=cmap, vmin=-0.5,
                  vmax=len(classes) - 0.5, interpolation="nearest",
                  extent=(xs[0] - dx, xs[-1] + dx, ys[0] - dy, ys[-1] + dy))
        fx, fy = p["fixed_point"]
        ax.plot([fx], [fy], marker="*", ms=12, mfc="white", mec="black", ls="none")
        ax.set_xlabel(p["axes"][0])
        ax.set_ylabel(p["axes"][1])
        ax.set_title(p["title"], fontsize=9)
        paper_style(ax)
    handles = [plt.Rectangle((0, 0), 1, 1, color=CLASS_COLOURS[i]) for i in range(len(classes))]
    fig.legend(handles, classes, loc="lower center", ncol=len(classes), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    save_figure(fig, path)


def plot_mfpt(series: Sequence[dict], path: str | Path, *, calibrated: float | None = None
              ) -> None:
    """MFPT [steps] against sigma, log scale: per controller ``{"label", "sigma", "mfpt",
    "lo", "hi", "mc_sigma", "mc", "mc_lo", "mc_hi"}`` (chain line with its mesh interval,
    Monte Carlo points with their confidence intervals)."""
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    for k, s in enumerate(series):
        c = f"C{k}"
        sig, m = np.asarray(s["sigma"], float), np.asarray(s["mfpt"], float)
        ok = np.isfinite(m)
        ax.plot(sig[ok], m[ok], "-o", color=c, ms=4, label=f"{s['label']} (Markov chain)")
        lo, hi = np.asarray(s["lo"], float), np.asarray(s["hi"], float)
        good = ok & np.isfinite(lo) & np.isfinite(hi)
        ax.fill_between(sig[good], lo[good], hi[good], color=c, alpha=0.15, lw=0)
        if len(s.get("mc_sigma", [])):
            mc = np.asarray(s["mc"], float)
            err = np.vstack([mc - np.asarray(s["mc_lo"], float),
                             np.asarray(s["mc_hi"], float) - mc])
            ax.errorbar(s["mc_sigma"], mc, yerr=err, fmt="s", color=c, mfc="white", ms=5,
                        capsize=3, label=f"{s['label']} (Monte Carlo, 95% CI)")
    if calibrated is not None:
        ax.axvline(calibrated, color="k", ls=":", lw=0.8)
        ax.text(calibrated, ax.get_ylim()[1], " calibrated sigma", va="top", fontsize=8)
    ax.set_yscale("log")
    ax.set_xlabel(r"disturbance $\sigma_c = \sigma_h$ [N m]")
    ax.set_ylabel("mean first-passage time [steps]")
    ax.legend(fontsize=7)
    paper_style(ax)
    fig.tight_layout()
    save_figure(fig, path)


def plot_continuation(branch: dict, path: str | Path) -> None:
    """A followed branch (:meth:`rimless.gait.continuation.Branch.to_json`): the moduli of the
    multipliers against the parameter (filled where the gait is stable, open where not), the
    unit circle's radius, each bifurcation marked, and the first state of the fixed point and of
    the period-two orbits in a second panel."""
    pts = [p for p in branch["points"] if p["status"] == "ok"]
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(6.0, 5.6), sharex=True)
    v = np.array([p["value"] for p in pts], float)
    if pts:
        n = max(len(p["multipliers"]) for p in pts)
        for k in range(n):
            mod = np.array([np.hypot(*p["multipliers"][k]) if k < len(p["multipliers"])
                            else np.nan for p in pts])
            ax.plot(v, mod, "-", color=f"C{k}", lw=1)
            stable = np.array([p["stable"] for p in pts])
            ax.plot(v[stable], mod[stable], "o", color=f"C{k}", ms=4)
            ax.plot(v[~stable], mod[~stable], "o", color=f"C{k}", mfc="white", ms=4)
        bx.plot(v, [p["state"][0] for p in pts], "-o", color="k", ms=3, label="period one")
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    for b in branch["bifurcations"]:
        for a in (ax, bx):
            a.axvline(b["value"], color="C3", lw=0.8, ls="--")
        ax.text(b["value"], ax.get_ylim()[1], f" {b['kind']}", va="top", fontsize=8, color="C3")
    for p2 in branch.get("period_two", []):
        if p2["status"] == "ok":
            bx.plot([p2["value"]] * 2, [s[0] for s in p2["states"]], "s", color="C3", mfc="white",
                    ms=5, label="period two")
    ax.set_ylabel("|multiplier|")
    bx.set_xlabel(branch["param"])
    bx.set_ylabel("first state on the section")
    bx.legend(fontsize=7)
    for a in (ax, bx):
        paper_style(a)
    fig.tight_layout()
    save_figure(fig, path)


def plot_sr_mfpt(path: str | Path, res) -> None:
    """The efficiency-robustness frontier, one panel per sigma: MFPT [steps, log] against the
    SR of whole walks for every point (95% intervals; a point without failure at its MFPT's
    lower bound, open marker with an arrow up), each family's Pareto front as a line, the
    paper's controllers starred, SR_min of the optimal gait as a vertical line
    (``res``: :class:`rimless.experiments.robust_frontier.RobustFrontier`)."""
    sig = list(res.sigmas)
    fig, axs = plt.subplots(1, len(sig), figsize=(5.2 * len(sig), 4.2), squeeze=False)
    colours = {"ozc": "C0", "nmpc": "C1"}
    for ax, s in zip(axs[0], sig, strict=True):
        fronts = res.fronts(s)
        for p in res.at(s):
            if p.status != "ok" or p.sr is None:
                continue
            c = colours.get(p.family, "C2")
            y = p.mfpt if p.mfpt is not None else p.mfpt_lo
            xerr = None if p.sr_lo is None else [[p.sr - p.sr_lo], [p.sr_hi - p.sr]]
            yerr = None
            if p.mfpt is not None and p.mfpt_hi is not None:
                yerr = [[p.mfpt - p.mfpt_lo], [p.mfpt_hi - p.mfpt]]
            ax.errorbar([p.sr], [y], xerr=xerr, yerr=yerr, fmt="none", ecolor=c, alpha=0.35,
                        lw=0.8)
            if p.paper:
                ax.plot([p.sr], [y], "*", ms=14, mfc=c, mec="k", zorder=5)
                ax.annotate(p.label, (p.sr, y), fontsize=7, xytext=(4, 4),
                            textcoords="offset points")
            else:
                ax.plot([p.sr], [y], "o", ms=5, mfc=c if p.mfpt is not None else "white",
                        mec=c, zorder=4)
            if p.mfpt is None:
                ax.annotate("", (p.sr, y * 2.5), (p.sr, y),
                            arrowprops={"arrowstyle": "->", "color": c, "lw": 0.8})
        for fam, front in fronts.items():
            if fam == "all" or not front:
                continue
            ys = [p.mfpt if p.mfpt is not None else p.mfpt_lo for p in front]
            ax.plot([p.sr for p in front], ys, "-", color=colours.get(fam, "C2"), lw=1.2,
                    label=f"{fam.upper()} front")
        if res.sr_min is not None:
            ax.axvline(res.sr_min, color="k", ls=":", lw=0.9,
                       label=f"SR_min, optimal gait ({res.sr_min:.3f})")
        ax.set_yscale("log")
        ax.set_xscale("log")  # the stiffest gains cost several times the rest
        ax.set_xlabel("SR of whole walks (disturbed)")
        ax.set_ylabel("mean first-passage time [steps]")
        ax.set_title(f"sigma = {s:g} N m", fontsize=9)
        ax.legend(fontsize=7, frameon=False)
        paper_style(ax)
    fig.tight_layout()
    save_figure(fig, path)
