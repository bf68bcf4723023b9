"""Paper-style figures (Figs 2-5: torso angle over time)."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from rimless.outputs import atomic_path


def paper_style(ax) -> None:
    """Thin black axes, inward ticks, grid off: the look of the paper's MATLAB figures."""
    ax.tick_params(direction="in", top=True, right=True)
    for s in ax.spines.values():
        s.set_linewidth(0.8)


def save_figure(fig, path: str | Path) -> None:
    """Write a figure atomically (temporary file renamed into place)."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=130)
    finally:
        plt.close(fig)


def plot_walk(traj, path: str | Path, *, theta2d: float | None = None, title: str | None = None
              ) -> None:
    """The torso angle over time (the paper's Fig. 2; a robot without a torso: its first
    coordinate), with the first coordinate and the inputs in panels below."""
    from rimless.metrics import torso_index

    fig, axes = plt.subplots(3, 1, figsize=(6.4, 6.4), sharex=True,
                             gridspec_kw={"height_ratios": [2, 1, 1]})
    t = traj.t
    names = list(traj.state_names) or [f"x{i}" for i in range(traj.x.shape[1])]
    k = torso_index(traj.metadata, traj.x.shape[1])
    ax = axes[0]
    ax.plot(t, traj.x[:, 0 if k is None else k], "b-", lw=1.0)
    if theta2d is not None and k is not None:
        ax.axhline(theta2d, color="r", ls="--", lw=0.8, label="target")
        ax.legend(loc="lower right", frameon=False)
    ax.set_ylabel(f"{names[0 if k is None else k]} [rad]" if k != 1 or names[1] != "theta2"
                  else r"Torso angle $\theta_2$ [rad]")
    if title:
        ax.set_title(title)
    axes[1].plot(t, traj.x[:, 0], "k-", lw=0.8)
    axes[1].set_ylabel(r"$\theta_1$ [rad]" if names[0] == "theta1" else f"{names[0]} [rad]")
    for j in range(traj.u.shape[1]):
        axes[2].plot(t, traj.u[:, j], lw=0.8, label=f"u{j + 1}")
    if traj.u.shape[1] > 1:
        axes[2].legend(loc="upper right", frameon=False, fontsize=8)
    axes[2].set_ylabel(r"$u_1$ [N m]" if traj.u.shape[1] == 1 else "inputs [N m]")
    axes[2].set_xlabel("Time [s]")
    for a in axes:
        paper_style(a)
    for imp in traj.impacts:
        axes[1].axvline(imp.t, color="0.8", lw=0.5, zorder=0)
    fig.tight_layout()
    save_figure(fig, path)


__all__ = ["paper_style", "plot_walk", "save_figure"]
