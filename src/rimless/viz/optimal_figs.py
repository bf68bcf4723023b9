"""Figures of the energy-optimal gaits (:mod:`rimless.optimal`): the efficiency frontier and one
optimal step.  The functions draw what they are given; every PNG is written atomically."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from rimless.viz.figures import paper_style, save_figure

MARKERS = {"ozc": ("tab:blue", "o"), "nmpc": ("tab:red", "s")}


def frontier(path: str | Path, curve: Sequence[dict[str, Any]],
             controllers: Sequence[dict[str, Any]], *, title: str,
             extra_curves: Sequence[tuple[str, Sequence[dict[str, Any]]]] = ()) -> None:
    """SR_min against speed (line) with the controllers' (speed, SR) points: filled markers
    undisturbed cycles, open markers disturbed means.  ``curve`` rows need ``speed`` and
    ``sr_min``; controller rows ``speed``, ``sr``, ``controller``, ``disturbed``, ``label``."""
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    paper_style(ax)
    v = np.array([p["speed"] for p in curve], float)
    sr = np.array([p["sr_min"] for p in curve], float)
    ax.plot(v, sr, "k-", lw=1.6, label="SR$_{min}$ (optimal periodic gait)")
    for name, rows in extra_curves:
        ax.plot([p["speed"] for p in rows], [p["sr_min"] for p in rows], "k--", lw=0.9,
                label=name)
    seen = set()
    for c in controllers:
        if not (math.isfinite(c["speed"]) and math.isfinite(c["sr"])):
            continue
        color, marker = MARKERS.get(c["controller"], ("tab:gray", "^"))
        key = (c["controller"], bool(c["disturbed"]))
        label = None
        if key not in seen:
            seen.add(key)
            label = (c["controller"].upper() + (" disturbed (mean of seeds)" if c["disturbed"]
                                                 else " limit cycle"))
        ax.plot(c["speed"], c["sr"], marker, color=color, ms=6,
                mfc="none" if c["disturbed"] else color, label=label)
    ax.set_xlabel("Walking speed [m/s]")
    ax.set_ylabel("Specific resistance SR")
    ax.set_ylim(bottom=0.0)
    ax.set_title(title, fontsize=10)
    ax.legend(frameon=False, fontsize=8, loc="upper left")
    fig.tight_layout()
    save_figure(fig, Path(path))


def gait(path: str | Path, t: np.ndarray, x: np.ndarray, u: np.ndarray, *, title: str,
         replay: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
         torque_limit: float | None = None,
         names: tuple[str, ...] = ("theta1", "theta2", "dtheta1", "dtheta2")) -> None:
    """One optimal step: the coordinates and their rates (the paper's robot: theta1, theta2),
    and the input(s) against time; the simulator's replay (t, x, u) dashed on top when
    given."""
    fig, axes = plt.subplots(3, 1, figsize=(6.0, 6.4), sharex=True)
    for ax in axes:
        paper_style(ax)
    a0, a1, a2 = axes
    n_q = x.shape[1] // 2
    u = np.asarray(u, float).reshape(len(t), -1)
    tex = {"theta1": r"$\theta_1$", "theta2": r"$\theta_2$", "dtheta1": r"$\dot\theta_1$",
           "dtheta2": r"$\dot\theta_2$"}
    colours = ["b", "r", "g", "m", "c"]
    for j in range(n_q):
        a0.plot(t, x[:, j], f"{colours[j % 5]}-", lw=1.2, label=tex.get(names[j], names[j]))
        a1.plot(t, x[:, n_q + j], f"{colours[j % 5]}-", lw=1.2,
                label=tex.get(names[n_q + j], names[n_q + j]))
    for i in range(u.shape[1]):
        a2.step(t, u[:, i], where="post", color="k" if i == 0 else "0.45", lw=1.2,
                label=f"$u_{i + 1}$ (optimal)")
    if replay is not None:
        tr, xr, ur = replay
        tr = tr - tr[0]
        keep = tr <= t[-1] + 1e-9
        ur = np.asarray(ur, float).reshape(len(tr), -1)
        for j in range(min(n_q, 2)):
            a0.plot(tr[keep], xr[keep, j], "c--" if j == 0 else "m--", lw=0.9,
                    label="replay" if j == 0 else None)
            a1.plot(tr[keep], xr[keep, n_q + j], "c--" if j == 0 else "m--", lw=0.9,
                    label="replay" if j == 0 else None)
        for i in range(ur.shape[1]):
            a2.plot(tr[keep], ur[keep, i], "g--", lw=0.9, label="replay" if i == 0 else None)
    if torque_limit is not None:
        for s in (-1, 1):
            a2.axhline(s * torque_limit, color="0.6", ls=":", lw=0.8)
    a0.set_ylabel("Angle [rad]")
    a1.set_ylabel("Rate [rad/s]")
    a2.set_ylabel("Hip torque [N m]" if u.shape[1] == 1 else "Hip torques [N m]")
    a2.set_xlabel("Time since touchdown [s]")
    for ax in axes:
        ax.legend(frameon=False, fontsize=8, loc="best")
    a0.set_title(title, fontsize=10)
    fig.tight_layout()
    save_figure(fig, Path(path))


__all__ = ["frontier", "gait"]
