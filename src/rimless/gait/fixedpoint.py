"""Fixed points of the return map and their Floquet multipliers.

Newton's method on P(z) - z = 0 with the exact Jacobian of :class:`~rimless.gait.ReturnMap`
(or central finite differences, ``method="fd"``), started by default from the post-impact state
of a settled walk.  The multipliers are the eigenvalues of dP/dz at the fixed point; the state
coordinate that the section fixes (theta1 just after the impact) gives one multiplier of zero.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from rimless.gait.returnmap import FixedPointError, MapResult, ReturnMap
from rimless.params import Config
from rimless.status import Status

__all__ = ["FixedPoint", "FixedPointError", "find_fixed_point"]


@dataclass(frozen=True)
class FixedPoint:
    """A period-one gait of the closed loop (``status == "ok"``) or why none was found."""

    status: Literal["ok", "not_found"]
    z: np.ndarray  # [x+, mem] on the section
    n_x: int
    multipliers: np.ndarray  # complex, sorted by decreasing modulus
    period: float  # [s]
    speed: float  # [m/s]
    specific_resistance: float
    step_length: float  # [m]
    residual: float  # max |P(z) - z|
    iterations: int
    method: Literal["ad", "fd"]
    state_names: tuple[str, ...]
    message: str = ""
    wall_s: float = math.nan
    jacobian: np.ndarray | None = field(default=None, repr=False)

    @property
    def x(self) -> np.ndarray:
        """The plant state on the section (the model's state order)."""
        return self.z[:self.n_x]

    @property
    def memory(self) -> np.ndarray:
        return self.z[self.n_x:]

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.multipliers))) if self.multipliers.size else math.nan

    @property
    def stable(self) -> bool:
        return self.status == "ok" and self.spectral_radius < 1.0

    def to_json(self) -> dict[str, Any]:
        """The ``rimless gait fixed-point --json`` object."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"status": self.status, "state": [float(v) for v in self.x],
                "state_names": list(self.state_names[:self.n_x]),
                "memory": [float(v) for v in self.memory],
                "multipliers": [[float(m.real), float(m.imag)] for m in self.multipliers],
                "spectral_radius": num(self.spectral_radius), "speed_mps": num(self.speed),
                "specific_resistance": num(self.specific_resistance),
                "period_s": num(self.period), "step_length_m": num(self.step_length),
                "residual": num(self.residual), "iterations": self.iterations,
                "method": self.method, "message": self.message, "wall_s": num(self.wall_s)}


def _jacobian(rm: ReturnMap, z: np.ndarray, method: str) -> tuple[MapResult, np.ndarray | None]:
    r = rm.evaluate(z, jacobian=method == "ad")
    if r.status != Status.OK:
        return r, None
    return r, (r.jacobian if method == "ad" else rm.fd_jacobian(z))


def find_fixed_point(config: Config | ReturnMap, *, z0: np.ndarray | None = None,
                     method: Literal["ad", "fd"] = "ad", tol: float = 1e-10,
                     max_iter: int = 30, settle_steps: int = 30) -> FixedPoint:
    """Newton's method on the return map of ``config``'s closed loop.

    ``z0``: the start (default: the post-impact state and controller memory after
    ``settle_steps`` steps of an undisturbed walk).  Converged when max |P(z) - z| < ``tol``
    (relative to max(1, |z|)), or when a Newton step no longer reduces it below 1e3 ``tol``
    (the rounding floor of the map: the C/GMRES update differences its residual).
    """
    if method not in ("ad", "fd"):
        raise ValueError(f"method: {method!r} is not one of 'ad', 'fd'")
    start = time.perf_counter()
    rm = config if isinstance(config, ReturnMap) else ReturnMap(config)
    names = rm.state_names

    def failed(msg: str, z: np.ndarray, k: int, res: float) -> FixedPoint:
        return FixedPoint("not_found", np.asarray(z, float), rm.n_x, np.zeros(0, complex),
                          math.nan, math.nan, math.nan, math.nan, res, k, method, names, msg,
                          time.perf_counter() - start)

    try:
        z = rm.settled_state(settle_steps) if z0 is None else np.asarray(z0, float).copy()
    except FixedPointError as e:
        return failed(str(e), rm.config.initial_state(), 0, math.nan)
    if z.shape != (rm.n_z,):
        raise ValueError(f"z0: expected {rm.n_z} values {list(names)}, got shape {z.shape}")
    best = math.inf
    res = math.nan
    for k in range(max_iter + 1):
        r, J = _jacobian(rm, z, method)
        if r.status != Status.OK or J is None:
            return failed(f"the step from the iterate ended {r.status} ({r.reason})", z, k, res)
        F = r.z - z
        res = float(np.max(np.abs(F) / np.maximum(1.0, np.abs(z))))
        if res < tol or (res < 1e3 * tol and res >= 0.5 * best):
            mult = np.linalg.eigvals(J)
            mult = mult[np.argsort(-np.abs(mult), kind="stable")]
            return FixedPoint("ok", z, rm.n_x, mult, r.period, r.step_length / r.period,
                              rm.specific_resistance(r), r.step_length, res, k, method, names,
                              "", time.perf_counter() - start, J)
        best = min(best, res)
        try:
            dz = np.linalg.solve(J - np.eye(rm.n_z), -F)
        except np.linalg.LinAlgError:
            return failed("singular Newton matrix (a multiplier at 1)", z, k, res)
        z = z + dz
        if not np.all(np.isfinite(z)):
            return failed("Newton's method diverged", z, k, res)
    return failed(f"no convergence in {max_iter} Newton steps (residual {res:.3g})", z,
                  max_iter, res)
