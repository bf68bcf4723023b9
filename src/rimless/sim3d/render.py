"""Offscreen video of a 3D walk (MP4 or GIF) from a camera that follows the robot.

The walk is simulated once; :class:`FrameRecorder` keeps the generalised positions at the frame
times k / fps (k = 0 .. round(duration fps) - 1), and :func:`render_frames` replays them through
``mujoco.Renderer`` with the ``follow`` camera (mode trackcom, in the wheel body).  Rendering is
on the CPU: MUJOCO_GL=egl (Mesa's EGL with the llvmpipe software rasteriser) or osmesa.  When the
backend of this process cannot make a context the frames are rendered in a subprocess with the
other backend (the backend is fixed when mujoco is first imported).

Video files are written to a temporary name and renamed into place; MP4 needs imageio-ffmpeg.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from rimless.params import Config
from rimless.sim3d.builder import build_robot
from rimless.sim3d.terrain import make_terrain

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


def render_frames(config: Config, qpos: np.ndarray, *, width: int = WIDTH,
                  height: int = HEIGHT) -> np.ndarray:
    """(n, height, width, 3) uint8 images of the poses ``qpos`` (n, nq) of ``config``'s world."""
    terrain = make_terrain(config.mujoco)
    if not terrain.is_flat and len(qpos):
        # only the ground in view, at half resolution: llvmpipe's time goes into triangles
        x, y = qpos[:, 0], qpos[:, 1]
        terrain = terrain.crop((x.min() - 2.0, x.max() + 4.0), (y.min() - 3.0, y.max() + 3.0),
                               stride=2)
    robot = build_robot(config, terrain)
    model = robot.model
    model.light_castshadow[:] = False  # shadows double the time per frame
    data = mujoco.MjData(model)
    out = np.zeros((len(qpos), height, width, 3), np.uint8)
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for i, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="follow")
            out[i] = renderer.render()
    return out


def write_video(frames: np.ndarray, path: str | Path, fps: float) -> None:
    """Write frames to ``path`` (.mp4 or .gif), atomically."""
    import imageio.v2 as imageio

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        if path.suffix.lower() == ".gif":
            # duration per frame in ms; loop forever; no frame merging (the count must hold)
            imageio.mimwrite(tmp, list(frames), duration=1000.0 / fps, loop=0,
                             optimize=False, disposal=1)
        else:
            with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7,
                                    macro_block_size=16, ffmpeg_log_level="error") as w:
                for f in frames:
                    w.append_data(f)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _subprocess_render(config: Config, qpos: np.ndarray, backend: str, width: int,
                       height: int) -> np.ndarray:
    with tempfile.TemporaryDirectory() as d:
        src, dst = Path(d) / "in.npz", Path(d) / "out.npy"
        import json

        np.savez(src, qpos=qpos, flat=json.dumps(config.flat()), width=width, height=height)
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
        res = subprocess.run([sys.executable, "-m", "rimless.sim3d.render", str(src), str(dst)],
                             env=env, capture_output=True, text=True, timeout=600)
        if res.returncode != 0:
            raise RuntimeError(res.stderr.strip().splitlines()[-1] if res.stderr else
                               f"exit {res.returncode}")
        return np.load(dst)


def render_walk(config: Config, qpos: np.ndarray, path: str | Path, *, fps: float = 30.0,
                width: int = WIDTH, height: int = HEIGHT) -> int:
    """Render the poses ``qpos`` to a video file; returns the number of frames written.

    Tries this process's backend, then the others in subprocesses; raises RuntimeError naming
    each backend's error when none works (install: scripts/install-system-deps.sh).
    """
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
    write_video(frames, path, fps)
    return len(frames)


def _main(src: str, dst: str) -> None:
    import json

    from rimless.params import from_flat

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
    from rimless.sim3d.loop import run_walk3d

    duration = config.sim.duration if config.sim.duration is not None \
        else config.sim.max_duration
    rec = FrameRecorder(fps, duration)
    traj = run_walk3d(config, controller=controller, on_step=rec)
    traj.metadata["video_frames"] = render_walk(config, rec.frames(), path, fps=fps,
                                                width=width, height=height)
    return traj
