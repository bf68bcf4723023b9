"""The one result object of a run, whatever produced it (2D simulator, 3D simulator, server)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rimless.metrics import gait_metrics
from rimless.status import Status


@dataclass(frozen=True)
class Impact:
    """One touchdown.  ``x_minus``/``x_plus``: state before and after (x_plus relabelled)."""

    t: float
    index: int  # row of the trajectory holding the pre-impact state (row + 1: post-impact)
    x_minus: np.ndarray
    x_plus: np.ndarray
    impulse: np.ndarray
    foot: np.ndarray  # new stance foot position [m]

    def summary(self, rate: str = "dtheta1") -> dict[str, float]:
        """The time and the first coordinate's rate before and after (``rate``: its name,
        ``dtheta1`` for the rimless wheels)."""
        nq = len(self.x_minus) // 2
        return {"t": float(self.t), f"{rate}_pre": float(self.x_minus[nq]),
                f"{rate}_post": float(self.x_plus[nq])}


@dataclass
class Trajectory:
    """Time series of one run.

    Rows are the sample and break times plus two rows per impact (pre and post, same time).
    ``t`` (n,) [s]; ``x`` (n, n_x) state; ``u`` (n, n_u) plant input [N m]; ``w`` (n, n_w)
    disturbance held from that row on [N m]; ``work`` (n,) actuator work integral of the
    absolute power [J]; ``hub`` (n, 2) hub position [m]; ``foot`` (n, 2) stance foot [m].
    Controller diagnostics per control sample: ``sample_t``, ``update_s`` (wall time [s], NaN if
    not measured) and ``residual`` (||F||, NaN for controllers without one).

    ``status`` (a :class:`~rimless.status.Status`) says how the walk ended and ``reason`` why
    (the text of the rule that stopped it, empty for a walk that ended as asked); numbers
    behind the reason, where there are any, are in ``metadata["detail"]``.  The same in 2D, 3D
    and native walks.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    w: np.ndarray
    work: np.ndarray
    hub: np.ndarray
    foot: np.ndarray
    impacts: list[Impact]
    status: Status
    state_names: tuple[str, ...]
    reason: str = ""
    sample_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    update_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual: np.ndarray = field(default_factory=lambda: np.zeros(0))
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.status = Status(self.status)

    @property
    def steps(self) -> int:
        return len(self.impacts)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def summary(self) -> dict[str, Any]:
        """The JSON object of ``rimless walk`` (the command-line contract)."""
        m = gait_metrics(self)
        out: dict[str, Any] = {
            "status": self.status.value,
            "reason": self.reason,
            "steps": self.steps,
            "duration_s": self.duration,
            "speed_mps": m.speed,
            "specific_resistance": m.specific_resistance,
            "mean_power_w": m.mean_power,
            "step_period_s": m.step_period,
            "step_length_m": m.step_length,
            "torso_rms_error_rad": m.torso_rms_error,
            "controller": self.metadata.get("controller"),
            "params": self.metadata.get("params", {}),
            "impacts": [i.summary(*self.state_names[len(self.state_names) // 2:][:1])
                        for i in self.impacts],
        }
        upd = self.update_s[np.isfinite(self.update_s)] if len(self.update_s) else []
        if len(upd):
            out["controller_update_us"] = {"median": float(np.median(upd) * 1e6),
                                           "p99": float(np.percentile(upd, 99) * 1e6)}
        res = self.residual[np.isfinite(self.residual)] if len(self.residual) else []
        if len(res):
            out["optimality_residual"] = {"median": float(np.median(res)),
                                          "max": float(np.max(res))}
        return _jsonable(out)

    # ------------------------------------------------------------------------------- io
    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` (atomically: a temporary file renamed into place)."""
        path = Path(path)
        imp = self.impacts
        nx = self.x.shape[1]
        arrays = {
            "t": self.t, "x": self.x, "u": self.u, "w": self.w, "work": self.work,
            "hub": self.hub, "foot": self.foot, "sample_t": self.sample_t,
            "update_s": self.update_s, "residual": self.residual,
            "impact_t": np.array([i.t for i in imp], float),
            "impact_index": np.array([i.index for i in imp], int),
            "impact_x_minus": np.array([i.x_minus for i in imp], float).reshape(-1, nx),
            "impact_x_plus": np.array([i.x_plus for i in imp], float).reshape(-1, nx),
            "impact_impulse": np.array([i.impulse for i in imp], float).reshape(-1, 2),
            "impact_foot": np.array([i.foot for i in imp], float).reshape(-1, 2),
            "status": np.array(self.status.value),
            "reason": np.array(self.reason),
            "state_names": np.array(self.state_names),
            "metadata": np.array(json.dumps(_jsonable(self.metadata))),
        }
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, **arrays)
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        with np.load(Path(path), allow_pickle=False) as z:
            impacts = [Impact(t=float(t), index=int(i), x_minus=xm, x_plus=xp, impulse=im, foot=f)
                       for t, i, xm, xp, im, f in zip(z["impact_t"], z["impact_index"],
                                                      z["impact_x_minus"], z["impact_x_plus"],
                                                      z["impact_impulse"], z["impact_foot"],
                                                      strict=True)]
            return cls(t=z["t"], x=z["x"], u=z["u"], w=z["w"], work=z["work"], hub=z["hub"],
                       foot=z["foot"], impacts=impacts, status=str(z["status"]),
                       reason=str(z["reason"]) if "reason" in z else "",
                       state_names=tuple(str(s) for s in z["state_names"]),
                       sample_t=z["sample_t"], update_s=z["update_s"], residual=z["residual"],
                       metadata=json.loads(str(z["metadata"])))


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.floating | float):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
