"""2D animation of a walker, drawn by its model's :class:`~rimless.model.registry.Skeleton`
(the rimless wheel: spokes and torso; a biped: legs and torso), and the ground, written as GIF
or MP4.

The ground is drawn through the walk's footholds (the first stance foot and every touchdown's):
one terrace of the slope line per foothold, reaching halfway to its neighbours.  On flat
ground they all lie on one line; on rough ground (``ground.roughness``) each step lands on its
own height, as the simulator models it."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import matplotlib.pyplot as plt
import numpy as np

from rimless.model.registry import Skeleton
from rimless.outputs import atomic_path


def animate_walk(traj, path: str | Path, *, skeleton: Skeleton, slope: float = 0.0,
                 fps: int = 25, max_frames: int = 400) -> int:
    """Render ``traj`` to ``path`` (.gif or .mp4), each frame the ``skeleton`` at the row's
    coordinates from the row's stance foot; returns the number of frames."""
    path = Path(path)
    t_end = traj.t[-1]
    times = np.arange(traj.t[0], t_end, 1.0 / fps)[:max_frames]
    # the last row at or before each frame time (rows are monotone in t)
    rows = np.searchsorted(traj.t, times, side="right") - 1
    size = skeleton.size
    n_q = traj.x.shape[1] // 2
    xs = traj.hub[:, 0]
    span = (xs.min() - 2 * size, xs.max() + 2 * size)
    fig, ax = plt.subplots(figsize=(6.4, 2.8), dpi=80)
    kwargs = {"duration": 1.0 / fps, "loop": 0} if path.suffix == ".gif" else {"fps": fps}
    gx, gy = ground_profile(traj, slope, span)
    accent = set(skeleton.accent)
    # the artists are made once and moved frame by frame (no axes: a frame is only redrawn)
    ax.plot(gx, gy, color="0.3", lw=1.5)
    bars = [ax.plot([], [], "b-" if link in accent else "k-", lw=3 if link in accent else 1.5)[0]
            for link in skeleton.links]
    tips = {k for link in accent for k in link[1:]}
    dots = [ax.plot([], [], "bo" if k in tips else "ko", ms=6)[0] for k in skeleton.masses]
    ax.set_aspect("equal")
    ax.set_axis_off()
    title = ax.set_title("", fontsize=9)
    n = 0
    with atomic_path(path) as tmp, imageio.get_writer(tmp, **kwargs) as writer:
        for i in rows:
            pts = skeleton.at(traj.x[i, :n_q]) + np.asarray(traj.foot[i], float)[:, None]
            for bar, (a, b) in zip(bars, skeleton.links, strict=True):
                bar.set_data(pts[0, [a, b]], pts[1, [a, b]])
            for dot, k in zip(dots, skeleton.masses, strict=True):
                dot.set_data(pts[0, [k]], pts[1, [k]])
            hub = traj.hub[i]
            ax.set_xlim(hub[0] - 3 * size, hub[0] + 3 * size)
            y0 = float(np.interp(hub[0], gx, gy))
            ax.set_ylim(y0 - 0.2 * size, y0 + 2.6 * size)
            title.set_text(f"t = {traj.t[i]:.2f}   x = {hub[0]:.2f}   steps = "
                           f"{sum(1 for m in traj.impacts if m.t <= traj.t[i])}")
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
