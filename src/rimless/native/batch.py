"""The sweep engine's 2D batch function: each run natively where it applies, else in Python.

:func:`simulate_2d` rebuilds a run's Config from its flattened settings
(:func:`rimless.params.from_flat`) and simulates it in one native call
(:func:`rimless.native.simulate_native`) where :func:`rimless.native.native_supported` holds,
unless the environment sets ``RIMLESS_NATIVE=0``; otherwise with the Python simulator
(:func:`rimless.sim.simulate`).  Both give the same trajectory to rounding.  :func:`run_batch2d`
is the ``"2d"`` simulator's batch function (:mod:`rimless.simulators`).

A batch of native runs does not go through one Config and one Trajectory per run: its runs are
grouped by their settings but the seed (a Monte Carlo is one group), each group's Config is
rebuilt once, and :meth:`rimless.native.NativeProgram.run_batch` walks the group's seeds with
the controller reset once and the buffers allocated once, computing each row's metrics from
the native buffers (the values of :meth:`Trajectory.summary`, to the last bit).  The rows are
those of :func:`run_walk2d_row`; only ``wall_s`` is measured differently (a run's own native
call and metrics, plus its share of its group's set-up).  A patched :func:`simulate_2d` or
``rimless.native.simulate_native`` (tests, instrumentation) or ``RIMLESS_NATIVE=0`` turns the
grouping off.

A native walk holds no Python lock while it runs (ctypes releases the GIL for the call) and
its program is safe to share between threads, so :func:`releases_gil_2d` tells the engine when
a sweep can run on threads of one process (:mod:`rimless.simulators`).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import rimless.native as native
from rimless.params import from_flat
from rimless.rows import error_row, run_one, settings_to_columns
from rimless.sim import Trajectory, simulate


def simulate_2d(settings: dict[str, Any]) -> Trajectory:
    """The trajectory of one flattened settings dict (native path where it applies)."""
    config = from_flat(settings)
    # looked up on the package at call time, so that a patched rimless.native is honoured
    if native.native_enabled() and native.native_supported(config):
        return native.simulate_native(config)
    return simulate(config)


_SIMULATE_2D = simulate_2d
_SIMULATE_NATIVE = native.simulate_native

#: Walks run by :func:`run_batch2d` in this process and the wall time of their native calls
#: [s] (benchmarks compare a sweep's wall time with it: the overhead outside the walks).
_NATIVE_TIME = {"walks": 0, "walk_s": 0.0}
_NATIVE_TIME_LOCK = threading.Lock()  # batches may run on several threads of one process


def native_walk_time(reset: bool = False) -> dict[str, float]:
    """``{"walks": n, "walk_s": seconds}`` of the batched native walks of this process so far
    (``reset``: start counting again)."""
    with _NATIVE_TIME_LOCK:
        out = dict(_NATIVE_TIME)
        if reset:
            _NATIVE_TIME.update(walks=0, walk_s=0.0)
    return out


def run_walk2d_row(settings: dict[str, Any], *, run_id: str, traj_dir: str | None = None
                   ) -> dict[str, Any]:
    """The row of one 2D run (:func:`rimless.rows.run_one`: never raises)."""
    return run_one(settings, run_id=run_id, simulate=simulate_2d, traj_dir=traj_dir)


def _group_key(settings: dict[str, Any]) -> str:
    return json.dumps({k: v for k, v in settings.items() if k != "sim.seed"}, sort_keys=True,
                      default=str)


def releases_gil_2d(settings: list[dict[str, Any]]) -> bool:
    """True when :func:`run_batch2d` runs every one of ``settings`` as a batched native walk
    (so a sweep of them can run on threads): the native path is on and not patched, and each
    group of settings that differ only in the seed has a config the native program supports
    (checked once per group)."""
    if (simulate_2d is not _SIMULATE_2D or native.simulate_native is not _SIMULATE_NATIVE
            or not native.native_enabled()):
        return False
    seen: set[str] = set()
    for s in settings:
        key = _group_key(s)
        if key in seen:
            continue
        seen.add(key)
        try:
            if not native.native_supported(from_flat(s)):
                return False
        except Exception:  # an invalid run: its error row comes from the per-run path
            return False
    return True


def run_batch2d(batch: list[tuple[str, dict[str, Any]]], traj_dir: str | None = None
                ) -> list[dict[str, Any]]:
    """A batch of ``(id, settings)`` in order (one Dask task): the ``"2d"`` batch function."""
    if (simulate_2d is not _SIMULATE_2D or native.simulate_native is not _SIMULATE_NATIVE
            or not native.native_enabled()):  # patched (tests, instrumentation) or turned off
        return [run_walk2d_row(s, run_id=rid, traj_dir=traj_dir) for rid, s in batch]
    groups: dict[str, list[int]] = {}
    for i, (_, s) in enumerate(batch):
        groups.setdefault(_group_key(s), []).append(i)
    rows: list[dict[str, Any] | None] = [None] * len(batch)
    for idx in groups.values():
        for i, row in zip(idx, _run_group([batch[i] for i in idx], traj_dir), strict=True):
            rows[i] = row
    return rows  # type: ignore[return-value]


def _run_group(runs: list[tuple[str, dict[str, Any]]], traj_dir: str | None
               ) -> list[dict[str, Any]]:
    """The rows of runs whose settings differ only in ``sim.seed``."""
    t0 = time.perf_counter()
    try:
        config = from_flat(runs[0][1])
        supported = native.native_supported(config)
    except Exception:  # the per-run path gives each run its error row
        supported = False
    if not supported:
        return [run_walk2d_row(s, run_id=rid, traj_dir=traj_dir) for rid, s in runs]
    try:
        prog = native.program(config)
        res = prog.run_batch(config, [int(s.get("sim.seed", 0)) for _, s in runs],
                             trajectories=traj_dir is not None)
    except Exception as e:
        return [_timed_error(s, rid, e, 0.0) for rid, s in runs]
    setup_s = (time.perf_counter() - t0 - float(res.run_s.sum())) / len(runs)
    done = res.walk_s[res.walk_s == res.walk_s]  # not NaN: the walk's native call returned
    with _NATIVE_TIME_LOCK:
        _NATIVE_TIME["walks"] += int(done.size)
        _NATIVE_TIME["walk_s"] += float(done.sum())
    out = []
    for i, (rid, settings) in enumerate(runs):
        wall = setup_s + res.run_s[i]
        if res.errors[i] is not None:
            out.append(_timed_error(settings, rid, res.errors[i], wall))
            continue
        row = {"id": rid, **settings_to_columns(settings),
               "seed": int(settings.get("sim.seed", 0)), **res.metrics[i]}
        if traj_dir is not None:
            t1 = time.perf_counter()
            try:
                Path(traj_dir).mkdir(parents=True, exist_ok=True)
                res.trajectories[i].save(Path(traj_dir) / f"{rid}.npz")
            except Exception as e:
                out.append(_timed_error(settings, rid, e, wall))
                continue
            wall += time.perf_counter() - t1
        row["wall_s"] = wall
        out.append(row)
    return out


def _timed_error(settings: dict[str, Any], run_id: str, e: Exception, wall: float
                 ) -> dict[str, Any]:
    row = error_row(settings, run_id, f"{type(e).__name__}: {e}")
    row["wall_s"] = wall
    return row


__all__ = ["native_walk_time", "releases_gil_2d", "run_batch2d", "run_walk2d_row", "simulate_2d"]
