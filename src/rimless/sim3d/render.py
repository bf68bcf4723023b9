"""Offscreen video of a 3D walk (MP4 or GIF) from a camera that follows the robot.

The walk is simulated once; :class:`FrameRecorder` keeps the generalised positions at the frame
times k / fps (k = 0 .. round(duration fps) - 1), and :func:`render_frames` replays them through
``mujoco.Renderer`` with the ``follow`` camera (mode trackcom, in the wheel body).  Rendering is
on the CPU: MUJOCO_GL=egl (Mesa's EGL with the llvmpipe software rasteriser) or osmesa.  When the
backend of this process cannot make a context the frames are rendered in a subprocess with the
other backend (the backend is fixed when mujoco is first imported).

:func:`render_stills` draws a few frames of a saved walk (poses kept every 1 / fps s) or of a
fresh one side by side in one PNG (the paper's Figs 13-14).

Files are written to a temporary name and renamed into place (:func:`rimless.outputs.atomic_path`);
MP4 needs imageio-ffmpeg.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import imageio.v2 as imageio
import mujoco
import numpy as np

from rimless.outputs import atomic_path
from rimless.params import Config, from_flat
from rimless.sim3d.builder import build_robot
from rimless.sim3d.loop import run_walk3d
from rimless.sim3d.terrain import make_terrain, relief_texture

WIDTH, HEIGHT = 640, 368  # multiples of 16 for H.264
BACKENDS = ("egl", "osmesa")


class FrameRecorder:
    """``on_step`` callback of :func:`~rimless.sim3d.loop.run_walk3d` that keeps ``qpos`` at the
    frame times k / fps for k < round(duration * fps)."""

    def __init__(self, fps: float, duration: float) -> None:
        self.fps = float(fps)
        self.n_frames = int(round(duration * fps))
        self.qpos: list[np.ndarray] = []

    def __call__(self, data: mujoco.MjData, step: int) -> None:
        k = len(self.qpos)
        if k < self.n_frames and data.time >= k / self.fps - 1e-9:
            self.qpos.append(data.qpos.copy())

    def frames(self) -> np.ndarray:
        """(n, nq) positions; a run that stopped early is padded with its last pose."""
        q = list(self.qpos)
        while q and len(q) < self.n_frames:
            q.append(q[-1])
        return np.array(q)


def camera_of(config: Config) -> str:
    """The camera of a config's videos and stills: ``follow``, or on hills (``mujoco.relief``
    > 0) ``wide``, farther and higher, so that the relief shows."""
    return "wide" if config.mujoco.relief > 0 else "follow"


def render_frames(config: Config, qpos: np.ndarray, *, width: int = WIDTH,
                  height: int = HEIGHT) -> np.ndarray:
    """(n, height, width, 3) uint8 images of the poses ``qpos`` (n, nq) of ``config``'s world."""
    terrain = make_terrain(config.mujoco)
    camera = camera_of(config)
    texture = None
    if not terrain.is_flat and len(qpos):
        # only the ground in view, at half resolution: llvmpipe's time goes into triangles
        x, y = qpos[:, 0], qpos[:, 1]
        xr, yr = (x.min() - 2.0, x.max() + 4.0), (y.min() - 3.0, y.max() + 3.0)
        full, terrain = terrain, terrain.crop(xr, yr, stride=2)
        if terrain.relief > 0:  # hills: coloured, shaded, contoured at full resolution
            n, m = terrain.heights.shape
            texture = relief_texture(full.crop(xr, yr).crop_rows(2 * n - 1, 2 * m - 1),
                                     upsample=2)
    robot = build_robot(config, terrain, texture=texture)
    model = robot.model
    model.light_castshadow[:] = False  # shadows double the time per frame
    data = mujoco.MjData(model)
    out = np.zeros((len(qpos), height, width, 3), np.uint8)
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for i, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            out[i] = renderer.render()
    return out


def write_video(frames: np.ndarray, path: str | Path, fps: float) -> None:
    """Write frames to ``path`` (.mp4 or .gif), atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".gif":
            # duration per frame in ms; loop forever; no frame merging (the count must hold)
            imageio.mimwrite(tmp, list(frames), duration=1000.0 / fps, loop=0,
                             optimize=False, disposal=1)
        else:
            with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7,
                                    macro_block_size=16, ffmpeg_log_level="error") as w:
                for f in frames:
                    w.append_data(f)


def _subprocess_render(config: Config, qpos: np.ndarray, backend: str, width: int,
                       height: int) -> np.ndarray:
    with tempfile.TemporaryDirectory() as d:
        src, dst = Path(d) / "in.npz", Path(d) / "out.npy"
        np.savez(src, qpos=qpos, flat=json.dumps(config.flat()), width=width, height=height)
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        res = subprocess.run([sys.executable, "-m", "rimless.sim3d.render", str(src), str(dst)],
                             env=env, capture_output=True, text=True, timeout=600)
        if res.returncode != 0:
            raise RuntimeError(res.stderr.strip().splitlines()[-1] if res.stderr else
                               f"exit {res.returncode}")
        return np.load(dst)


def render_any_backend(config: Config, qpos: np.ndarray, *, width: int = WIDTH,
                       height: int = HEIGHT) -> np.ndarray:
    """:func:`render_frames` with this process's backend, else the others in subprocesses;
    raises RuntimeError naming each backend's error when none works (install:
    scripts/install-system-deps.sh)."""
    errors = []
    try:
        frames = render_frames(config, qpos, width=width, height=height)
    except Exception as e:  # no GL context in this process
        errors.append(f"{os.environ.get('MUJOCO_GL', '')}: {e}")
        frames = None
        for backend in BACKENDS:
            if backend == os.environ.get("MUJOCO_GL"):
                continue
            try:
                frames = _subprocess_render(config, qpos, backend, width, height)
                break
            except Exception as e2:
                errors.append(f"{backend}: {e2}")
        if frames is None:
            raise RuntimeError("offscreen rendering failed (" + "; ".join(errors) + ")") from None
    return frames


def render_walk(config: Config, qpos: np.ndarray, path: str | Path, *, fps: float = 30.0,
                width: int = WIDTH, height: int = HEIGHT) -> int:
    """Render the poses ``qpos`` to a video file; returns the number of frames written
    (backends as :func:`render_any_backend`)."""
    frames = render_any_backend(config, qpos, width=width, height=height)
    write_video(frames, path, fps)
    return len(frames)


def _poses_at(config: Config, times: Sequence[float]) -> tuple[np.ndarray, list[float]]:
    """A fresh walk of ``config`` up to the last of ``times``: the poses at (just after) each
    time, and those times (a walk that stopped early repeats its last pose)."""
    t_end = max(times)
    cfg = dataclasses.replace(config, sim=dataclasses.replace(config.sim, duration=t_end))
    want = sorted(times)
    poses: list[np.ndarray] = []
    at: list[float] = []

    def keep(data: mujoco.MjData, step: int) -> None:
        while len(poses) < len(want) and data.time >= want[len(poses)] - 1e-9:
            poses.append(data.qpos.copy())
            at.append(float(data.time))

    run_walk3d(cfg, on_step=keep)
    while poses and len(poses) < len(want):
        poses.append(poses[-1])
        at.append(at[-1])
    return np.array(poses), at


def render_stills(config: Config, path: str | Path, *, times: Sequence[float],
                  qpos: np.ndarray | None = None, pose_fps: float | None = None,
                  width: int = 320, height: int = 240, title: str | None = None) -> list[float]:
    """A few frames of a walk side by side in one PNG (the paper's Figs 13-14).

    The poses are a saved walk's, ``qpos`` (n, nq) at t = k / ``pose_fps`` (the nearest saved
    pose to each of ``times`` is drawn), or, without ``qpos``, those of a fresh walk of
    ``config`` simulated up to the last time.  Returns the times drawn [s].
    """
    import matplotlib.pyplot as plt

    if qpos is None:
        poses, at = _poses_at(config, times)
    else:
        if pose_fps is None:
            raise ValueError("render_stills: pose_fps is needed with qpos")
        q = np.asarray(qpos, float)
        idx = [min(len(q) - 1, max(0, round(t * pose_fps))) for t in times]
        poses, at = q[idx], [i / pose_fps for i in idx]
    frames = render_any_backend(config, poses, width=width, height=height)
    fig, axes = plt.subplots(1, len(frames), figsize=(2.6 * len(frames), 2.6 * height / width
                                                      + 0.5), squeeze=False)
    for ax, img, t in zip(axes[0], frames, at, strict=True):
        ax.imshow(img)
        ax.set_title(f"t = {t:.2f} s", fontsize=9)
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return at


def _main(src: str, dst: str) -> None:
    with np.load(src) as z:
        config = from_flat(json.loads(str(z["flat"])))
        frames = render_frames(config, z["qpos"], width=int(z["width"]), height=int(z["height"]))
    np.save(dst, frames)


if __name__ == "__main__":
    _main(sys.argv[1], sys.argv[2])


def walk_and_render(config: Config, path: str | Path, *, controller=None, fps: float = 30.0,
                    width: int = WIDTH, height: int = HEIGHT):
    """Simulate ``config``'s 3D walk and write its video to ``path``; returns the Trajectory
    (its metadata holds ``video_frames``)."""
    duration = config.sim.duration if config.sim.duration is not None \
        else config.sim.max_duration
    rec = FrameRecorder(fps, duration)
    traj = run_walk3d(config, controller=controller, on_step=rec)
    traj.metadata["video_frames"] = render_walk(config, rec.frames(), path, fps=fps,
                                                width=width, height=height)
    return traj
