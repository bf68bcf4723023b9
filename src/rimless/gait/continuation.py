"""Continuation of period-one gaits in a parameter, their bifurcations and period-two orbits.

:func:`continue_gait` follows the fixed point of the return map (:mod:`rimless.gait.fixedpoint`,
exact Jacobians) as one setting (``ground.slope`` by default) moves from ``start`` to ``stop`` in
equal steps: a secant predictor from the last two points, Newton's method as the corrector, the
branch followed whether it is stable or not.  Between two points where the number of multipliers
outside the unit circle changes, the crossing is located by bisection and classified:

* **flip** (period doubling): a real multiplier crosses -1;
* **fold**: a real multiplier crosses +1 (a corrector that fails between two points is reported
  as a fold too, where the branch turns back and natural continuation cannot follow it);
* **neimark-sacker**: a complex pair crosses the unit circle.

At a flip the period-two orbit that branches off is found by Newton's method on P(P(z)) = z
(:func:`find_period_two`), started on the unstable side from the fixed point displaced along the
eigenvector of the multiplier beyond -1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rimless.gait.fixedpoint import FixedPoint, find_fixed_point
from rimless.gait.returnmap import ReturnMap
from rimless.params import Config, ParameterError
from rimless.status import Status

__all__ = ["Bifurcation", "Branch", "PeriodTwo", "continue_gait", "find_period_two"]

_REAL = 1e-9  # |imag| below this: a real multiplier


def _counts(mult: np.ndarray) -> tuple[int, int, int]:
    """Real multipliers < -1, real multipliers > 1, complex multipliers outside |lambda| = 1."""
    real = np.abs(mult.imag) < _REAL
    return (int(np.sum(real & (mult.real < -1.0))), int(np.sum(real & (mult.real > 1.0))),
            int(np.sum(~real & (np.abs(mult) > 1.0))))


@dataclass(frozen=True)
class Bifurcation:
    """Where the branch changes stability: ``kind`` (flip, fold, neimark-sacker), the parameter
    (the middle of the last bisection bracket, whose width is ``bracket``), and the multiplier
    that crossed, at the bracket's end nearer the start."""

    kind: str
    value: float
    bracket: float
    multiplier: complex


@dataclass(frozen=True)
class PeriodTwo:
    """A period-two orbit: its two post-impact states, the multipliers of P(P(z)), and the
    parameter value."""

    status: str
    value: float
    z: tuple[np.ndarray, np.ndarray]
    multipliers: np.ndarray
    residual: float
    message: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"status": self.status, "value": self.value,
                "states": [[float(v) for v in z] for z in self.z],
                "multipliers": [[float(m.real), float(m.imag)] for m in self.multipliers],
                "spectral_radius": (float(np.max(np.abs(self.multipliers)))
                                    if self.multipliers.size else None),
                "residual": float(self.residual), "message": self.message}


@dataclass(frozen=True)
class Branch:
    """A followed branch: the parameter values, the fixed point at each (``status`` "ok" or
    "not_found"), the bifurcations between them, and the period-two orbits at the flips."""

    param: str
    values: np.ndarray
    points: list[FixedPoint]
    bifurcations: list[Bifurcation]
    period_two: list[PeriodTwo] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """The ``rimless gait continuation --json`` object."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"param": self.param,
                "points": [{"value": float(v), "status": p.status,
                            "state": [float(s) for s in p.x],
                            "multipliers": [[float(m.real), float(m.imag)]
                                            for m in p.multipliers],
                            "spectral_radius": num(p.spectral_radius), "stable": p.stable,
                            "speed": num(p.speed), "period": num(p.period),
                            "message": p.message}
                           for v, p in zip(self.values, self.points, strict=True)],
                "bifurcations": [{"kind": b.kind, "value": b.value, "bracket": b.bracket,
                                  "multiplier": [b.multiplier.real, b.multiplier.imag]}
                                 for b in self.bifurcations],
                "period_two": [p.to_json() for p in self.period_two]}


def _solve(config: Config, param: str, value: float, z0: np.ndarray | None,
           tol: float) -> tuple[ReturnMap, FixedPoint]:
    rm = ReturnMap(config.replace(**{param: value}))
    return rm, find_fixed_point(rm, z0=z0, tol=tol)


def continue_gait(config: Config, *, param: str = "ground.slope", start: float,
                  stop: float, steps: int = 10, bisections: int = 8, tol: float = 1e-10,
                  period_two: bool = True) -> Branch:
    """Follow the period-one gait of ``config``'s closed loop from ``param = start`` to
    ``stop`` in ``steps`` equal steps (module docstring); ``bisections`` halvings locate each
    bifurcation."""
    if not (isinstance(steps, int) and steps >= 1):
        raise ParameterError(f"steps: must be a positive integer, got {steps!r}")
    if not (math.isfinite(start) and math.isfinite(stop)) or start == stop:
        raise ParameterError(f"from/to: two different finite values, got {start}, {stop}")
    if not (isinstance(bisections, int) and bisections >= 0):
        raise ParameterError(f"bisections: must be a non-negative integer, got {bisections!r}")
    config.replace(**{param: start})  # a bad name or value fails here, with its one line
    values = np.linspace(start, stop, steps + 1)
    points: list[FixedPoint] = []
    maps: list[ReturnMap] = []
    for i, v in enumerate(values):
        ok = [p for p in points if p.status == "ok"]
        z0 = None
        if len(ok) >= 2 and points[-1].status == "ok" and points[-2].status == "ok":
            z0 = 2 * ok[-1].z - ok[-2].z  # secant predictor (equal steps)
        elif ok:
            z0 = ok[-1].z
        rm, fp = _solve(config, param, float(v), z0, tol)
        if fp.status != "ok" and z0 is not None and ok:
            rm, fp = _solve(config, param, float(v), ok[-1].z, tol)  # the last point itself
        points.append(fp)
        maps.append(rm)
        if fp.status != "ok" and i > 0:
            break  # the branch is lost (a fold, or the gait fell): stop here
    values = values[:len(points)]
    bifs: list[Bifurcation] = []
    for i in range(len(points) - 1):
        a, b = points[i], points[i + 1]
        if a.status != "ok":
            continue
        if b.status != "ok":
            bifs.append(Bifurcation("fold", float(0.5 * (values[i] + values[i + 1])),
                                    float(abs(values[i + 1] - values[i])),
                                    complex(a.multipliers[0])))
            continue
        ca_, cb = _counts(a.multipliers), _counts(b.multipliers)
        for k, kind in enumerate(("flip", "fold", "neimark-sacker")):
            if ca_[k] != cb[k]:
                bifs.append(_locate(config, param, kind, k, float(values[i]), a,
                                    float(values[i + 1]), b, bisections, tol))
    p2 = []
    if period_two:
        for bif in bifs:
            if bif.kind == "flip":
                p2.append(_period_two_beyond(config, param, bif, values, points, tol))
    return Branch(param, values, points, bifs, p2)


def _locate(config: Config, param: str, kind: str, k: int, va: float, a: FixedPoint,
            vb: float, b: FixedPoint, bisections: int, tol: float) -> Bifurcation:
    """Bisection on the parameter for the change of the k-th count of :func:`_counts`."""
    n_a = _counts(a.multipliers)[k]
    for _ in range(bisections):
        vm = 0.5 * (va + vb)
        _, m = _solve(config, param, vm, 0.5 * (a.z + b.z), tol)
        if m.status != "ok":
            break
        if _counts(m.multipliers)[k] == n_a:
            va, a = vm, m
        else:
            vb, b = vm, m
    lam = a.multipliers
    if kind == "flip":
        real = lam[np.abs(lam.imag) < _REAL]
        mu = complex(real[np.argmin(real.real)]) if real.size else complex(lam[0])
    elif kind == "fold":
        real = lam[np.abs(lam.imag) < _REAL]
        mu = complex(real[np.argmax(real.real)]) if real.size else complex(lam[0])
    else:
        mu = complex(lam[np.argmax(np.abs(lam))])
    return Bifurcation(kind, 0.5 * (va + vb), abs(vb - va), mu)


def _period_two_beyond(config: Config, param: str, bif: Bifurcation, values: np.ndarray,
                       points: list[FixedPoint], tol: float) -> PeriodTwo:
    """The period-two orbit on the unstable side of a flip: at the first followed point past
    it, from the fixed point displaced along the eigenvector of the multiplier below -1."""
    for v, p in zip(values, points, strict=True):
        if p.status == "ok" and _counts(p.multipliers)[0] > 0 and \
                (v - bif.value) * (values[-1] - values[0]) > 0:
            rm = ReturnMap(config.replace(**{param: float(v)}))
            return find_period_two(rm, p, value=float(v), tol=tol)
    return PeriodTwo("not_found", bif.value, (np.zeros(0), np.zeros(0)), np.zeros(0, complex),
                     math.nan, "no followed point beyond the flip")


def find_period_two(rm: ReturnMap, fixed: FixedPoint, *, value: float = math.nan,
                    tol: float = 1e-10, max_iter: int = 30) -> PeriodTwo:
    """Newton's method on P(P(z)) - z = 0 (exact Jacobians, chained), from ``fixed`` (an
    unstable fixed point with a multiplier below -1) displaced along its eigenvector."""
    J = fixed.jacobian if fixed.jacobian is not None else rm.evaluate(fixed.z).jacobian
    lam, vec = np.linalg.eig(J)
    i = int(np.argmin(np.where(np.abs(lam.imag) < _REAL, lam.real, np.inf)))
    v = np.real(vec[:, i])
    v = v / np.max(np.abs(v))
    scale = max(1.0, float(np.max(np.abs(fixed.z[:rm.n_x]))))
    res, z = math.nan, fixed.z
    for amp in (1e-2, 3e-3, 3e-2, 1e-3):  # the orbit's size is not known in advance
        z = fixed.z + amp * scale * v
        out = _newton_p2(rm, z, tol, max_iter)
        if out is None:
            continue
        z, z1, mult, res = out
        if np.max(np.abs(z - z1)) > 1e3 * tol * scale:  # not the period-one gait again
            return PeriodTwo("ok", value, (z, z1), mult, res)
    return PeriodTwo("not_found", value, (z, z), np.zeros(0, complex), res,
                     "no period-two orbit found from the fixed point displaced along the "
                     "flip's eigenvector")


def _newton_p2(rm: ReturnMap, z: np.ndarray, tol: float, max_iter: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
    """Newton on P(P(z)) = z from z: (z, P(z), multipliers of P^2, residual) or None."""
    for _ in range(max_iter + 1):
        r1 = rm.evaluate(z)
        if r1.status != Status.OK:
            return None
        r2 = rm.evaluate(r1.z)
        if r2.status != Status.OK:
            return None
        F = r2.z - z
        res = float(np.max(np.abs(F) / np.maximum(1.0, np.abs(z))))
        J2 = r2.jacobian @ r1.jacobian
        if res < tol:
            mult = np.linalg.eigvals(J2)
            return z, r1.z, mult[np.argsort(-np.abs(mult), kind="stable")], res
        try:
            z = z + np.linalg.solve(J2 - np.eye(rm.n_z), -F)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(z)):
            return None
    return None
