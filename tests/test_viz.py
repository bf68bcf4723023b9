"""Importing the figure and animation modules leaves the caller's matplotlib backend alone (a
notebook's inline backend, a GUI's): the package draws to files on whatever backend is set."""

from __future__ import annotations

import subprocess
import sys


def test_importing_the_drawing_modules_keeps_the_callers_backend():
    code = ("import matplotlib; matplotlib.use('svg'); "
            "import rimless.viz, rimless.viz.animate, rimless.viz.gait_figs, "
            "rimless.viz.optimal_figs, rimless.viz.paper_figs, rimless.viz.paper3d_figs, "
            "rimless.sim3d.render, rimless.sim3d.terrain; "
            "print(matplotlib.get_backend())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "svg"
