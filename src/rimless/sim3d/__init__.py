"""The 3D robot of Section 5 in MuJoCo: world builder, terrains, state estimator, simulation loop,
the sweep engine's 3D batch function and offscreen rendering (the study of Tables VIII-X that
uses them is :mod:`rimless.experiments.reproduce3d`).

Offscreen rendering on the CPU needs MUJOCO_GL to be chosen before :mod:`mujoco` is first
imported; it defaults here to ``egl`` (:mod:`rimless.sim3d.render` falls back to ``osmesa`` in a
subprocess when EGL cannot make a context).
"""

import os
import sys

if "mujoco" not in sys.modules:  # too late to choose once mujoco is imported
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

from rimless.sim3d.loop import run_walk3d  # noqa: E402

__all__ = ["run_walk3d"]
