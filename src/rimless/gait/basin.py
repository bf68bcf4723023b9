"""Basins of attraction on a 2D slice of the post-impact section.

Each cell of a grid over two state coordinates (the others at the fixed point, the controller's
memory at the fixed point's) is the start of an undisturbed native walk with the clocks restarted
at every touchdown (paper notes 28).  The walk ends early at the first touchdown within ``tol``
of the fixed point (every plant coordinate); otherwise after ``max_steps`` steps or when it
falls, stalls or its solver diverges.  Cells are classified as:

* ``converged``: reached the fixed point;
* ``fell``, ``stalled``, ``solver_diverged``, ``time_limit``: the walk's status;
* ``other``: still walking after ``max_steps`` without reaching the fixed point (another
  attractor or a slow approach).

Walks run in batches on worker processes (``workers``), each with its own native program.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from rimless.gait.fixedpoint import FixedPoint
from rimless.gait.returnmap import analysis_config
from rimless.model import robot_info
from rimless.native.walk import program
from rimless.params import Config, ParameterError, model_states
from rimless.status import CONVERGED, Status

__all__ = ["CLASSES", "BasinResult", "default_axes", "default_range", "basin_slice",
           "check_axes"]

#: Cell classes in the order of their integer codes.
CLASSES = ("converged", "other", "fell", "stalled", "solver_diverged", "time_limit")

def default_axes(model: str) -> tuple[str, str]:
    """The robot's registered basin axes (:class:`rimless.model.RobotInfo`): dtheta1 and
    theta2 for the wheel with a torso (the wheel's speed and the torso's lean), theta1 and
    dtheta1 for the passive wheel."""
    return robot_info(model).basin_axes

def check_axes(model: str, axes: tuple[str, str]) -> tuple[int, int]:
    """The state indices of ``axes``; ParameterError naming the allowed names otherwise."""
    names = model_states(model)
    if len(axes) != 2 or axes[0] == axes[1]:
        raise ParameterError(f"axes: two different state names of model {model!r} "
                             f"({', '.join(names)}), got {list(axes)}")
    for a in axes:
        if a not in names:
            raise ParameterError(f"axes: {a!r} is not a state of model {model!r} "
                                 f"(one of {', '.join(names)})")
    return names.index(axes[0]), names.index(axes[1])


def default_range(name: str, centre: float) -> tuple[float, float]:
    """+-0.8 rad about the fixed point for an angle, +-max(1.5, 0.9 |v*|) rad/s for a rate."""
    span = max(1.5, 0.9 * abs(centre)) if name.startswith("d") else 0.8
    return centre - span, centre + span


@dataclass(frozen=True)
class BasinResult:
    axes: tuple[str, str]
    xs: np.ndarray  # grid values of the first axis (n0,)
    ys: np.ndarray  # grid values of the second axis (n1,)
    cls: np.ndarray  # (n1, n0) integer codes into CLASSES
    steps: np.ndarray  # (n1, n0) steps walked
    fixed_point: FixedPoint
    wall_s: float
    workers: int

    @property
    def converged_fraction(self) -> float:
        return float(np.mean(self.cls == 0))

    def cell_area(self) -> float:
        dx = (self.xs[-1] - self.xs[0]) / max(1, len(self.xs) - 1)
        dy = (self.ys[-1] - self.ys[0]) / max(1, len(self.ys) - 1)
        return float(dx * dy)

    def basin_area(self) -> float:
        """Area of the converged cells in the slice [axis units^2]."""
        return float(np.sum(self.cls == 0)) * self.cell_area()

    def rows(self) -> list[dict[str, Any]]:
        out = []
        for j, y in enumerate(self.ys):
            for i, x in enumerate(self.xs):
                out.append({self.axes[0]: float(x), self.axes[1]: float(y),
                            "class": CLASSES[int(self.cls[j, i])],
                            "steps": int(self.steps[j, i])})
        return out


def _classify(traj) -> int:
    if traj.status == Status.OK:
        return 0 if traj.reason == CONVERGED.reason else 1
    return CLASSES.index(str(traj.status))


def _run_cells(cfg: Config, memory: np.ndarray, target: np.ndarray, tol: float,
               starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    prog = program(cfg)
    cls = np.empty(len(starts), np.int64)
    steps = np.empty(len(starts), np.int64)
    for k, x0 in enumerate(starts):
        c = cfg.replace(**{"sim.x0": tuple(float(v) for v in x0)})
        traj = prog.run(c, memory=memory, converge=(target, tol))
        cls[k], steps[k] = _classify(traj), len(traj.impacts)
    return cls, steps


def basin_slice(config: Config, fp: FixedPoint, *, axes: tuple[str, str] | None = None,
                ranges: tuple[tuple[float, float], tuple[float, float]] | None = None,
                n: tuple[int, int] = (100, 100), max_steps: int = 60, tol: float = 1e-6,
                workers: int = 1) -> BasinResult:
    """Classify the starts of an n[0] x n[1] grid over ``axes`` (see the module docstring)."""
    if fp.status != "ok":
        raise ParameterError("fixed point: none found, so there is no basin to map")
    axes = tuple(axes or default_axes(config.model))  # type: ignore[assignment]
    i0, i1 = check_axes(config.model, axes)
    if len(n) != 2 or min(n) < 1:
        raise ParameterError(f"grid: at least one cell per axis, got {list(n)}")
    if max_steps < 1:
        raise ParameterError(f"max_steps: must be >= 1, got {max_steps}")
    if ranges is None:
        ranges = (default_range(axes[0], fp.x[i0]), default_range(axes[1], fp.x[i1]))
    for name, (lo, hi) in zip(axes, ranges, strict=True):
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise ParameterError(f"range of {name}: expected LO < HI, got {lo}, {hi}")
    start = time.perf_counter()
    cfg = analysis_config(config).replace(**{
        "sim.steps": max_steps, "sim.duration": None, "sim.disturbance_std_contact": 0.0,
        "sim.disturbance_std_hip": 0.0})
    xs = np.linspace(*ranges[0], n[0])
    ys = np.linspace(*ranges[1], n[1])
    starts = np.tile(fp.x, (n[0] * n[1], 1))
    gx, gy = np.meshgrid(xs, ys)
    starts[:, i0], starts[:, i1] = gx.ravel(), gy.ravel()
    workers = max(1, min(int(workers), os.cpu_count() or 1))
    mem, target = np.asarray(fp.memory, float), np.asarray(fp.x, float)
    if workers == 1:
        cls, steps = _run_cells(cfg, mem, target, tol, starts)
    else:
        chunks = np.array_split(np.arange(len(starts)), 8 * workers)
        with ProcessPoolExecutor(workers) as pool:
            futs = [pool.submit(_run_cells, cfg, mem, target, tol, starts[c]) for c in chunks]
            parts = [f.result() for f in futs]
        cls = np.concatenate([p[0] for p in parts])
        steps = np.concatenate([p[1] for p in parts])
    return BasinResult(axes=axes, xs=xs, ys=ys, cls=cls.reshape(n[1], n[0]),  # type: ignore
                       steps=steps.reshape(n[1], n[0]), fixed_point=fp,
                       wall_s=time.perf_counter() - start, workers=workers)
