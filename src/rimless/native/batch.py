"""The sweep engine's 2D batch function: each run natively where it applies, else in Python.

:func:`simulate_2d` rebuilds a run's Config from its flattened settings
(:func:`rimless.params.from_flat`) and simulates it in one native call
(:func:`rimless.native.simulate_native`) where :func:`rimless.native.native_supported` holds,
unless the environment sets ``RIMLESS_NATIVE=0``; otherwise with the Python simulator
(:func:`rimless.sim.simulate`).  Both give the same trajectory to rounding.  :func:`run_batch2d`
is the ``"2d"`` simulator's batch function (:mod:`rimless.simulators`).
"""

from __future__ import annotations

from typing import Any

import rimless.native as native
from rimless.params import from_flat
from rimless.rows import run_one
from rimless.sim import Trajectory, simulate


def simulate_2d(settings: dict[str, Any]) -> Trajectory:
    """The trajectory of one flattened settings dict (native path where it applies)."""
    config = from_flat(settings)
    # looked up on the package at call time, so that a patched rimless.native is honoured
    if native.native_enabled() and native.native_supported(config):
        return native.simulate_native(config)
    return simulate(config)


def run_walk2d_row(settings: dict[str, Any], *, run_id: str, traj_dir: str | None = None
                   ) -> dict[str, Any]:
    """The row of one 2D run (:func:`rimless.rows.run_one`: never raises)."""
    return run_one(settings, run_id=run_id, simulate=simulate_2d, traj_dir=traj_dir)


def run_batch2d(batch: list[tuple[str, dict[str, Any]]], traj_dir: str | None = None
                ) -> list[dict[str, Any]]:
    """A batch of ``(id, settings)`` in order (one Dask task): the ``"2d"`` batch function."""
    return [run_walk2d_row(s, run_id=rid, traj_dir=traj_dir) for rid, s in batch]


__all__ = ["run_batch2d", "run_walk2d_row", "simulate_2d"]
