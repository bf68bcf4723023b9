"""One run of a sweep as one table row: flattened settings in, a row of metrics out.

This is the part of a sweep every simulator shares, below the simulators' batch functions
(:mod:`rimless.native.batch` for 2D, :mod:`rimless.sim3d.batch` for 3D) and below the sweep
engine (:mod:`rimless.experiments.engine`), which stores the rows:

* :data:`METRIC_COLUMNS`, the metric columns of every row, with their kind;
* :func:`settings_to_columns` / :func:`columns_to_settings`, settings <-> row columns;
* :func:`summary_to_metrics`, a :meth:`Trajectory.summary` object -> the metric columns;
* :func:`run_one`, which calls a simulator on one settings dict and returns its row.  It never
  raises: a run that fails with an exception is a row with ``status = "error"`` and the message
  in ``error``; a walk that ended early has its status, its ``reason`` (the rule that stopped
  it, :mod:`rimless.status`) and the detail behind it in ``error``;
* :func:`error_row`, the row of a run that never produced a trajectory.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

#: Metric columns of a row, in order, with their kind (``float``, ``int``, ``str``).
METRIC_COLUMNS: dict[str, str] = {
    "status": "str",
    "reason": "str",
    "steps": "int",
    "duration_s": "float",
    "speed_mps": "float",
    "specific_resistance": "float",
    "mean_power_w": "float",
    "step_period_s": "float",
    "step_length_m": "float",
    "torso_rms_error_rad": "float",
    "controller_update_us_median": "float",
    "controller_update_us_p99": "float",
    "residual_median": "float",
    "residual_max": "float",
    "wall_s": "float",
    "error": "str",
}

#: The kinds a column may have.
COLUMN_KINDS = ("str", "int", "float")

#: Columns whose values depend on the machine and load, not on the settings (excluded when two
#: executions of the same sweep are compared).
TIMING_COLUMNS = ("wall_s", "controller_update_us_median", "controller_update_us_p99")


def settings_to_columns(settings: dict[str, Any]) -> dict[str, Any]:
    """List-valued settings (``sim.x0``, ``nmpc.Q``...) become JSON strings (one column each)."""
    return {k: json.dumps(v) if isinstance(v, list | tuple) else v for k, v in settings.items()}


def columns_to_settings(row: dict[str, Any], keys: list[str]) -> dict[str, Any]:
    """Inverse of :func:`settings_to_columns` for the given setting keys."""
    out: dict[str, Any] = {}
    for k in keys:
        v = row[k]
        if isinstance(v, str) and v.startswith("["):
            v = json.loads(v)
        out[k] = v
    return out


def _num(v: Any) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def summary_to_metrics(summary: dict[str, Any]) -> dict[str, Any]:
    """The metric columns of a row from a :meth:`Trajectory.summary` object."""
    upd = summary.get("controller_update_us") or {}
    res = summary.get("optimality_residual") or {}
    return {
        "status": str(summary.get("status")),
        "reason": str(summary.get("reason") or ""),
        "steps": int(summary.get("steps") or 0),
        "duration_s": _num(summary.get("duration_s")),
        "speed_mps": _num(summary.get("speed_mps")),
        "specific_resistance": _num(summary.get("specific_resistance")),
        "mean_power_w": _num(summary.get("mean_power_w")),
        "step_period_s": _num(summary.get("step_period_s")),
        "step_length_m": _num(summary.get("step_length_m")),
        "torso_rms_error_rad": _num(summary.get("torso_rms_error_rad")),
        "controller_update_us_median": _num(upd.get("median")),
        "controller_update_us_p99": _num(upd.get("p99")),
        "residual_median": _num(res.get("median")),
        "residual_max": _num(res.get("max")),
    }


def _head(settings: dict[str, Any], run_id: str) -> dict[str, Any]:
    return {"id": run_id, **settings_to_columns(settings), "seed": int(settings.get("sim.seed", 0))}


def error_row(settings: dict[str, Any], run_id: str, message: str,
              extra_columns: Iterable[str] = ()) -> dict[str, Any]:
    """The row of a run that gave no trajectory: every metric (and extra column) None, status
    "error", ``message`` (first line, at most 500 characters) in ``error``, ``wall_s`` 0."""
    row = _head(settings, run_id)
    row.update({k: None for k in (*METRIC_COLUMNS, *extra_columns)})
    lines = message.strip().splitlines()
    row.update(status="error", steps=0, error=(lines[0] if lines else "error")[:500], wall_s=0.0)
    return row


def run_one(settings: dict[str, Any], *, run_id: str,
            simulate: Callable[[dict[str, Any]], Any],
            traj_dir: str | None = None,
            extra: Callable[[Any], dict[str, Any]] | None = None,
            extra_columns: Iterable[str] = ()) -> dict[str, Any]:
    """Simulate one flattened settings dict and return its row.

    Parameters
    ----------
    settings : dict
        ``section.field`` keys, as :meth:`rimless.params.Config.flat` gives them.
    run_id : str
        The run's id (:func:`rimless.experiments.spec.run_id`).
    simulate : callable
        ``settings -> Trajectory``: the simulator.
    traj_dir : str, optional
        Save the trajectory to ``traj_dir/ID.npz``.
    extra, extra_columns : optional
        ``Trajectory -> dict`` of further columns (named in ``extra_columns``, set to None when
        the run fails), for simulators with more to report (the 3D one).

    Returns
    -------
    dict
        ``id``, every setting (lists as JSON strings), ``seed``, the metrics of
        :data:`METRIC_COLUMNS` (and the extra columns).  Never raises.
    """
    extra_columns = tuple(extra_columns)
    row = _head(settings, run_id)
    t0 = time.perf_counter()
    try:
        traj = simulate(settings)
        row.update(summary_to_metrics(traj.summary()))
        # the numbers behind the walk's reason (a controller's exception, the residual...)
        row["error"] = traj.metadata.get("detail")
        if extra is not None:
            row.update(extra(traj))
        if traj_dir is not None:
            Path(traj_dir).mkdir(parents=True, exist_ok=True)
            traj.save(Path(traj_dir) / f"{run_id}.npz")
    except Exception as e:  # a failing run is a row, never the end of the sweep
        row = error_row(settings, run_id, f"{type(e).__name__}: {e}", extra_columns)
    row["wall_s"] = time.perf_counter() - t0
    return row


__all__ = ["COLUMN_KINDS", "METRIC_COLUMNS", "TIMING_COLUMNS", "columns_to_settings",
           "error_row", "run_one", "settings_to_columns", "summary_to_metrics"]
