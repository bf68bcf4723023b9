"""Run one sweep point: flattened settings in, one result row out.

:func:`run_one` is the only function the sweep engine ships to workers (through
:func:`run_batch`), so a faster simulator (the native fast path) plugs in at one place:
:func:`_simulate`.
It never raises: a run that fails with an exception is a row with ``status = "error"`` and the
message in ``error``.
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


def _simulate(settings: dict[str, Any]):
    """Rebuild the Config and simulate it: natively (one C call, :mod:`rimless.native`) where
    that applies, unless ``RIMLESS_NATIVE=0``; else with the Python simulator."""
    from rimless.params import from_flat
    from rimless.sim import simulate

    config = from_flat(settings)
    import rimless.native as native

    if native.native_enabled() and native.native_supported(config):
        return native.simulate_native(config)
    return simulate(config)


def summary_to_metrics(summary: dict[str, Any]) -> dict[str, Any]:
    """The metric columns of a row from a :meth:`Trajectory.summary` object."""
    upd = summary.get("controller_update_us") or {}
    res = summary.get("optimality_residual") or {}
    return {
        "status": str(summary.get("status")),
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


def run_one(settings: dict[str, Any], *, run_id: str | None = None,
            traj_dir: str | None = None,
            simulate: Callable[[dict[str, Any]], Any] | None = None,
            extra: Callable[[Any], dict[str, Any]] | None = None,
            extra_columns: Iterable[str] = ()) -> dict[str, Any]:
    """Simulate one flattened settings dict (``Config.flat()``) and return its row.

    Parameters
    ----------
    settings : dict
        Every field, ``section.field`` keys, as :meth:`Config.flat` gives them.
    run_id : str, optional
        The run's id (computed from ``settings`` when omitted).
    traj_dir : str, optional
        Save the trajectory to ``traj_dir/ID.npz``.
    simulate : callable, optional
        ``settings -> Trajectory``; default the 2D simulator (native path where it applies).
    extra, extra_columns : optional
        ``Trajectory -> dict`` of further columns (named in ``extra_columns``, set to None when
        the run fails), for simulators with more to report (the 3D one).

    Returns
    -------
    dict
        ``id``, every setting (lists as JSON strings), ``seed``, the metrics of
        :data:`METRIC_COLUMNS`.  Never raises.
    """
    from rimless.experiments.spec import run_id as make_id

    rid = run_id or make_id(settings)
    row: dict[str, Any] = {"id": rid, **settings_to_columns(settings),
                           "seed": int(settings.get("sim.seed", 0))}
    t0 = time.perf_counter()
    try:
        traj = (simulate or _simulate)(settings)
        row.update(summary_to_metrics(traj.summary()))
        row["error"] = traj.metadata.get("error")
        if extra is not None:
            row.update(extra(traj))
        if traj_dir is not None:
            Path(traj_dir).mkdir(parents=True, exist_ok=True)
            traj.save(Path(traj_dir) / f"{rid}.npz")
    except Exception as e:  # a failing run is a row, never the end of the sweep
        row.update({k: None for k in (*METRIC_COLUMNS, *extra_columns)})
        msg = f"{type(e).__name__}: {e}".strip().splitlines()
        row.update(status="error", steps=0, error=(msg[0] if msg else "error")[:500])
    row["wall_s"] = time.perf_counter() - t0
    return row


def run_batch(batch: list[tuple[str, dict[str, Any]]], traj_dir: str | None = None
              ) -> list[dict[str, Any]]:
    """Run a batch of ``(id, settings)`` in order (one Dask task)."""
    return [run_one(s, run_id=rid, traj_dir=traj_dir) for rid, s in batch]


__all__ = ["METRIC_COLUMNS", "TIMING_COLUMNS", "columns_to_settings", "run_batch", "run_one",
           "settings_to_columns", "summary_to_metrics"]
