"""2D animation of the walker: wheel, spokes, torso and ground, written as GIF or MP4.

The ground is drawn through the walk's footholds (the first stance foot and every touchdown's):
one terrace of the slope line per foothold, reaching halfway to its neighbours.  On flat
ground they all lie on one line; on rough ground (``ground.roughness``) each step lands on its
own height, as the simulator models it."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import imageio.v2 as imageio  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rimless.outputs import atomic_path  # noqa: E402


def animate_walk(traj, path: str | Path, *, l1: float, d: float, n_legs: int,
                 slope: float = 0.0, fps: int = 25, max_frames: int = 400) -> int:
    """Render ``traj`` to ``path`` (.gif or .mp4); returns the number of frames."""
    path = Path(path)
    t_end = traj.t[-1]
    times = np.arange(traj.t[0], t_end, 1.0 / fps)[:max_frames]
    # the last row at or before each frame time (rows are monotone in t)
    rows = np.searchsorted(traj.t, times, side="right") - 1
    has_torso = traj.x.shape[1] >= 4
    xs = traj.hub[:, 0]
    span = (xs.min() - 2 * l1, xs.max() + 2 * l1)
    fig, ax = plt.subplots(figsize=(6.4, 2.8), dpi=80)
    kwargs = {"duration": 1.0 / fps, "loop": 0} if path.suffix == ".gif" else {"fps": fps}
    gx, gy = ground_profile(traj, slope, span)
    n = 0
    with atomic_path(path) as tmp, imageio.get_writer(tmp, **kwargs) as writer:
        for i in rows:
            ax.clear()
            hub = traj.hub[i]
            th1 = traj.x[i, 0]
            ax.plot(gx, gy, color="0.3", lw=1.5)
            for k in range(n_legs):
                a = th1 + 2 * np.pi * k / n_legs
                foot = hub - l1 * np.array([np.sin(a), np.cos(a)])
                ax.plot([hub[0], foot[0]], [hub[1], foot[1]], "k-", lw=1.5)
            if has_torso:
                th2 = traj.x[i, 1]
                com = hub + d * np.array([np.sin(th2), np.cos(th2)])
                ax.plot([hub[0], com[0]], [hub[1], com[1]], "b-", lw=3)
                ax.plot(*com, "bo", ms=8)
            ax.plot(*hub, "ko", ms=5)
            ax.set_xlim(hub[0] - 3 * l1, hub[0] + 3 * l1)
            y0 = float(np.interp(hub[0], gx, gy))
            ax.set_ylim(y0 - 0.2 * l1, y0 + 2.6 * l1)
            ax.set_aspect("equal")
            ax.set_title(f"t = {traj.t[i]:.2f} s   steps = "
                         f"{sum(1 for m in traj.impacts if m.t <= traj.t[i])}", fontsize=9)
            fig.canvas.draw()
            frame = np.asarray(fig.canvas.buffer_rgba())[..., :3]
            writer.append_data(frame)
            n += 1
    plt.close(fig)
    return n


def ground_profile(traj, slope: float, span: tuple[float, float]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the ground line over ``span``: terraces of slope ``slope`` through the
    footholds of ``traj`` (sorted by x), each from the midpoint to the previous foothold to the
    midpoint to the next, joined by vertical steps."""
    feet = [np.asarray(traj.foot[0], float)] + [np.asarray(m.foot, float) for m in traj.impacts]
    feet = sorted((f for f in feet if np.all(np.isfinite(f))), key=lambda f: f[0])
    if not feet:
        feet = [np.zeros(2)]
    mids = [0.5 * (a[0] + b[0]) for a, b in zip(feet, feet[1:], strict=False)]
    edges = [min(span[0], feet[0][0])] + mids + [max(span[1], feet[-1][0])]
    xs, ys = [], []
    for f, x0, x1 in zip(feet, edges[:-1], edges[1:], strict=True):
        for x in (x0, x1):
            xs.append(x)
            ys.append(f[1] - np.tan(slope) * (x - f[0]))
    return np.asarray(xs), np.asarray(ys)
