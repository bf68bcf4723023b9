"""Fixtures of the contract suite: the registry's cases, the reference walks, one controller
service and one Dask cluster for the whole suite.

A case is a registered controller with the walk it is checked on (``paper-2d``, three steps,
a seeded disturbance) and one probe: a setting that controller reads (the first section it
declares; for a controller without a section, a simulation field) with a second value that
changes the walk.  The cases come from the registry, so a newly registered controller is
checked by every path it declares, with no edit here.
"""

from __future__ import annotations

import functools
import hashlib

import numpy as np
import pytest

from processes import Server
from rimless.control import CONTROLLER_SECTIONS, CONTROLLERS, PATHS
from rimless.params import Config, make_config
from rimless.sim import Trajectory, simulate

#: One probe per controller section: a field of it and a second value that changes the walk
#: (``ozc`` has only code-shaping fields; ``nmpc.R`` is run-time: one compiled program).
PROBES = {"ozc": ("ozc.kp", 3000.0), "nmpc": ("nmpc.R", 0.2)}
#: The probe of a controller that reads no section of its own: the initial torso rate (the
#: torso of the uncontrolled walker falls, and this moves the fall by six samples).
SECTIONLESS_PROBE = ("sim.x0", (-0.2, 0.35, 1.5, 0.5))
#: The walk of every case: short, disturbed, seeded.
BASE = {"sim.steps": 3, "sim.seed": 3, "disturbance_std_contact": 1.0,
        "disturbance_std_hip": 1.0}
#: The 3D walk of every case (MuJoCo, flat ground).
BASE_3D = {"sim.duration": 0.4, "horizon_alpha": 10.0}

assert set(PROBES) == set(CONTROLLER_SECTIONS), "every controller section needs a probe"


def probe_of(name: str) -> tuple[str, float]:
    info = CONTROLLERS[name]
    return PROBES[info.sections[0]] if info.sections else SECTIONLESS_PROBE


def config_of(name: str, probed: bool = False, seed: int | None = None, **extra) -> Config:
    over = {**BASE, "controller": name, **extra}
    if probed:
        field, value = probe_of(name)
        over[field] = value
    if seed is not None:
        over["sim.seed"] = seed
    return make_config("paper-2d", over)


def config_3d(name: str, probed: bool = False) -> Config:
    over = {**BASE_3D, "controller": name}
    if probed:
        field, value = probe_of(name)
        over[field] = value
    return make_config("paper-3d", over)


@functools.cache
def reference(name: str, probed: bool = False, seed: int | None = None) -> Trajectory:
    """The Python walk of a case (:func:`rimless.sim.simulate`): every path is held to it."""
    return simulate(config_of(name, probed, seed))


@functools.cache
def reference_3d(name: str, probed: bool = False) -> dict:
    """The summary of a case's MuJoCo walk (:func:`rimless.sim3d.run_walk3d`)."""
    from rimless.sim3d import run_walk3d

    return run_walk3d(config_3d(name, probed)).summary()


_ARRAYS = ("t", "x", "u", "w", "work", "hub", "foot", "sample_t", "residual")


def walk_hash(traj: Trajectory) -> str:
    """SHA-256 of a walk's arrays, its impacts and its status (the wall times left out)."""
    h = hashlib.sha256()
    for name in _ARRAYS:
        a = np.ascontiguousarray(getattr(traj, name), float)
        h.update(name.encode() + str(a.shape).encode() + a.tobytes())
    for i in traj.impacts:
        h.update(np.array([i.index, i.t, *i.x_minus, *i.x_plus, *i.impulse, *i.foot],
                          float).tobytes())
    h.update(f"{traj.status.value}|{traj.reason}".encode())
    return h.hexdigest()


def summary_of(traj: Trajectory) -> dict:
    """The walk's JSON summary without its wall times."""
    s = traj.summary()
    s.pop("controller_update_us", None)
    return s


def cases(path: str) -> list:
    """``pytest.param(name)`` of every registered controller that declares ``path``."""
    return [pytest.param(n, id=n) for n in sorted(CONTROLLERS) if path in CONTROLLERS[n].paths]


def refusals() -> list:
    """``pytest.param(name, path)`` of every registered controller x path it does not declare."""
    return [pytest.param(n, p, id=f"{n}-{p}") for n in sorted(CONTROLLERS) for p in PATHS
            if p not in CONTROLLERS[n].paths]


@pytest.fixture(scope="session")
def service(tmp_path_factory) -> Server:
    """One ``rimless serve`` process for the suite."""
    srv = Server(tmp_path_factory.mktemp("service"), "--idle-timeout", "120")
    yield srv
    assert srv.stop() == 0
    assert "Traceback" not in srv.stderr


@pytest.fixture(scope="session")
def cluster():
    """A Dask LocalCluster of two worker processes for the suite; its scheduler address."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as lc:
        yield lc.scheduler_address
