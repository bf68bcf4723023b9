"""One physics step's measurement in C: the state estimate, the fall rules and the link.

:class:`Measurement` is what :class:`rimless.sim3d.loop.MujocoLoop` reads after every
``mj_step1``: the estimate of :mod:`rimless.sim3d.estimator` (an :class:`Estimate`), the first
fall rule of :data:`rimless.sim3d.loop.RULES_3D` that holds, and what the link of
:mod:`rimless.sim3d.link` delivers to the controller.  They are written once, in
``measure.c``, which reads MuJoCo's ``mjData`` directly (compiled on first use against the
headers the ``mujoco`` wheel ships, cached like the generated code).  The norm of the hub axis's
horizontal part is taken here with Python's ``math.hypot`` and passed in, so the estimate is to
the bit the one of the formulas in Python.
"""

from __future__ import annotations

import ctypes
import math
import threading
from importlib import resources
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from rimless.codegen import compile_c
from rimless.params import MujocoParams
from rimless.sim3d.estimator import Estimate

__all__ = ["Measurement", "library"]

#: The margin of the on-terrain rule [m] (the hub within the terrain less this).
TERRAIN_MARGIN = 0.3

_LOCK = threading.Lock()
_LIB: list[Any] = []


def library() -> Any:
    """The compiled ``measure.c`` (once per process)."""
    with _LOCK:
        if not _LIB:
            source = resources.files("rimless.sim3d").joinpath("measure.c").read_text()
            include = Path(mujoco.__file__).parent / "include"
            try:
                lib = compile_c(source, "rimless_measure3d", extra_flags=(f"-I{include}",))
            except RuntimeError as e:
                raise RuntimeError(f"the 3D walk measures in compiled C (measure.c) and needs "
                                   f"a C compiler: {e}") from None
            lib.r3_new.restype = ctypes.c_void_p
            lib.r3_new.argtypes = [ctypes.c_void_p] * 4
            lib.r3_free.restype = None
            lib.r3_free.argtypes = [ctypes.c_void_p]
            lib.r3_measure.restype = None
            lib.r3_measure.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_longlong,
                                       ctypes.c_double, ctypes.c_void_p]
            lib.r3_link_push.restype = None
            lib.r3_link_push.argtypes = [ctypes.c_void_p, ctypes.c_longlong, ctypes.c_void_p,
                                         ctypes.c_int, ctypes.c_int]
            lib.r3_link_x.restype = ctypes.c_int
            lib.r3_link_x.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
            lib.r3_link_take.restype = ctypes.c_int
            lib.r3_link_take.argtypes = [ctypes.c_void_p]
            _LIB.append(lib)
        return _LIB[0]


def link_settings(mj: MujocoParams, h: float) -> tuple[int, int, float, bool, float]:
    """(every, n, f, finite differences, dt) of the link (:class:`rimless.sim3d.link.Link`):
    a measurement every ``every`` physics steps, delivered n + f steps later."""
    every = max(1, int(round(mj.link_period / h))) if mj.link_period > 0 else 1
    steps = mj.sensing_delay / h
    n = int(math.floor(steps + 1e-9))
    f = steps - n
    if every > 1 or f < 1e-9:
        n, f = int(round(steps)), 0.0
    return every, n, f, mj.estimate == "finite_difference", every * h


class _State:
    """An ``r3_state`` of ``measure.c`` (freed with this object)."""

    def __init__(self, ints: list[int], dbls: list[float], foot_spoke: np.ndarray,
                 fall: np.ndarray) -> None:
        self.lib = library()
        self._keep = (np.array(ints, np.int32), np.array(dbls, float),
                      np.ascontiguousarray(foot_spoke, np.int64),
                      np.ascontiguousarray(fall, np.uint8))
        self.ptr = self.lib.r3_new(*(a.ctypes.data for a in self._keep))
        if not self.ptr:
            raise MemoryError("measure.c: r3_new could not allocate a walk's state")

    def __del__(self) -> None:
        ptr, self.ptr = getattr(self, "ptr", None), None
        if ptr:
            self.lib.r3_free(ptr)


def new_state(*, every: int, n: int, f: float, fd: bool, dt: float, alpha: float,
              robot: Any = None, terrain: Any = None, roll_limit: float = math.inf,
              yaw_limit: float = math.inf, stance: int = 0) -> _State:
    """A walk's C state: the link's settings, and the robot's ids when it measures."""
    if robot is None:
        ids, fs, fall = [0, 0, 0, -1, 0, 0], np.zeros(1, np.int64), np.zeros(1, np.uint8)
    else:
        ids = [robot.wheel_body, robot.torso_body, robot.hip_joint_qvel, robot.ground_geom,
               len(robot.foot_spoke), robot.n_legs]
        fs, fall = robot.foot_spoke, robot.fall_geom
    box = ([0.0] * 4 if terrain is None else
           [float(terrain.x0), float(terrain.y0), float(terrain.length), float(terrain.width)])
    ints = [*ids, every, n, int(fd), int(terrain is not None), stance]
    dbls = [alpha, roll_limit, yaw_limit, *box, TERRAIN_MARGIN, f, dt]
    return _State(ints, dbls, fs, fall)


class Measurement:
    """The measurement of one walk, step by step (module docstring).

    :meth:`measure` returns the :class:`Estimate` at physics step ``i`` and sets ``hub`` (x, y,
    z), ``x_seen`` (what the link delivers), ``impact_seen`` (a touchdown arrived with it) and
    ``rule`` (the fall rule that holds: 0 none, else its index in
    :data:`rimless.sim3d.loop.RULES_3D` plus one)."""

    def __init__(self, robot: Any, mj: MujocoParams, h: float, data: mujoco.MjData) -> None:
        self.robot, self.mj, self.h = robot, mj, float(h)
        self.alpha = float(robot.spoke_angle[1]) if robot.n_legs > 1 else 2 * math.pi
        every, n, f, fd, dt = link_settings(mj, h)
        terrain = None if robot.terrain.is_flat else robot.terrain
        self._state = new_state(every=every, n=n, f=f, fd=fd, dt=dt, alpha=self.alpha,
                                robot=robot, terrain=terrain, roll_limit=mj.roll_limit,
                                yaw_limit=mj.yaw_limit)
        self._out = np.zeros(20)
        self._data = data  # kept alive with its address
        xm = data.xmat.reshape(-1)
        wb = robot.wheel_body
        self._xm, self._i1, self._i4 = xm, 9 * wb + 1, 9 * wb + 4
        lib = self._state.lib
        self._call = lib.r3_measure
        self._args = (self._state.ptr, data._address)
        self._out_ptr = self._out.ctypes.data

    def measure(self, i: int) -> Estimate:
        xm = self._xm
        self._call(*self._args, i, math.hypot(float(xm[self._i1]), float(xm[self._i4])),
                   self._out_ptr)
        o = self._out.tolist()
        self.hub = (o[11], o[12], o[13])
        self.x_seen = (o[14], o[15], o[16], o[17])
        self.impact_seen = o[18] != 0.0
        self.rule = int(o[19])
        return Estimate(x=(o[0], o[1], o[2], o[3]), stance=int(o[4]), switched=int(o[5]),
                        theta_prev=o[6], n_contact=int(o[7]), fall_contact=o[8] != 0.0,
                        roll=o[9], yaw=o[10])
