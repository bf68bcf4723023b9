"""The sweep engine's 3D batch function: each run in MuJoCo (:func:`rimless.sim3d.loop.run_walk3d`).

:func:`run_batch3d` is the ``"3d"`` simulator's batch function (:mod:`rimless.simulators`); its
rows have :data:`EXTRA_COLUMNS` beyond the engine's metric columns.
"""

from __future__ import annotations

from typing import Any

from rimless.params import from_flat
from rimless.rows import run_one
from rimless.sim3d.loop import run_walk3d

#: Columns of a 3D row beyond the engine's metric columns.
EXTRA_COLUMNS = {"roll_max_rad": "float", "yaw_max_rad": "float", "lateral_drift_m": "float",
                 "heading_speed_mps": "float", "specific_resistance_late": "float",
                 "realtime_factor": "float"}


def _extra(traj: Any) -> dict[str, Any]:
    return {k: float(traj.metadata[k]) for k in EXTRA_COLUMNS}


def run_walk3d_row(settings: dict[str, Any], *, run_id: str, traj_dir: str | None = None
                   ) -> dict[str, Any]:
    """Simulate one flattened settings dict (``Config.flat()``) in 3D; return its row.

    The row has the engine's columns (:func:`rimless.rows.run_one`) plus :data:`EXTRA_COLUMNS`;
    with ``traj_dir`` the trajectory is saved to ``traj_dir/ID.npz``.  Never raises: a run that
    fails is a row with status "error".
    """
    return run_one(settings, run_id=run_id, traj_dir=traj_dir,
                   simulate=lambda s: run_walk3d(from_flat(s)), extra=_extra,
                   extra_columns=EXTRA_COLUMNS)


def run_batch3d(batch: list[tuple[str, dict[str, Any]]], traj_dir: str | None = None
                ) -> list[dict[str, Any]]:
    """A batch of ``(id, settings)`` in order (one Dask task): the ``"3d"`` batch function."""
    return [run_walk3d_row(s, run_id=rid, traj_dir=traj_dir) for rid, s in batch]


__all__ = ["EXTRA_COLUMNS", "run_batch3d", "run_walk3d_row"]
