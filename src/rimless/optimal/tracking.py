"""NMPC tracking the energy-optimal torso trajectory, against the paper's constant-angle NMPC.

:func:`fit_reference` fits a polynomial theta2*(s), s = theta1 / (alpha / 2), to an optimal
gait's torso angle (least squares on the collocation polynomial); :func:`tracking_study` walks
the paper's NMPC (constant theta2d) and :class:`~rimless.control.nmpc_track.NMPCTrackController`
with that reference on the same disturbance sequences (paired, one seed each), and measures SR,
speed, and SR / SR_min at each walk's own speed (SR_min interpolated linearly on a small
frontier), since a different torso path changes the walking speed as well as the energy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from rimless.control.nmpc_track import DEGREE, NMPCTrackController
from rimless.model import build_model
from rimless.optimal.collocation import GaitSettings, GaitSolution, optimal_gait
from rimless.optimal.frontier import frontier_curve
from rimless.params import Config, apply_overrides


def fit_reference(sol: GaitSolution, alpha: float, degree: int = DEGREE
                  ) -> tuple[np.ndarray, float]:
    """Coefficients c_0..c_degree of theta2*(s) and the largest fit error [rad]."""
    _, x, _ = sol.dense(20)
    s = x[:, 0] / (0.5 * alpha)
    c = np.polynomial.polynomial.polyfit(s, x[:, 1], degree)
    err = float(np.max(np.abs(np.polynomial.polynomial.polyval(s, c) - x[:, 1])))
    return c, err


@dataclass(frozen=True)
class PairedStat:
    """Mean [95% CI] of a per-seed difference (b - a), and how many seeds have b < a."""

    mean: float
    lo: float
    hi: float
    n: int
    n_lower: int
    p_value: float

    @classmethod
    def of(cls, a: np.ndarray, b: np.ndarray) -> PairedStat:
        from scipy import stats

        d = np.asarray(b, float) - np.asarray(a, float)
        n = d.size
        m = float(np.mean(d))
        if n > 1:
            se = float(np.std(d, ddof=1) / math.sqrt(n))
            h = float(stats.t.ppf(0.975, n - 1) * se)
            p = float(stats.ttest_rel(b, a).pvalue) if se > 0 else float("nan")
        else:
            h, p = float("nan"), float("nan")
        return cls(mean=m, lo=m - h, hi=m + h, n=n, n_lower=int(np.sum(d < 0)), p_value=p)


@dataclass
class TrackingStudy:
    """Per-seed rows and the paired statistics (tracking minus constant)."""

    sigma: float
    seeds: tuple[int, ...]
    reference_speed: float
    coefficients: list[float]
    fit_error: float
    rows: list[dict[str, Any]]
    nominal: dict[str, dict[str, float]]
    paired: dict[str, PairedStat]
    n_ok: dict[str, int]

    def as_dict(self) -> dict[str, Any]:
        return {"sigma_nm": self.sigma, "seeds": list(self.seeds),
                "reference_speed_mps": self.reference_speed, "coefficients": self.coefficients,
                "fit_error_rad": self.fit_error, "nominal": self.nominal,
                "paired": {k: asdict(v) for k, v in self.paired.items()}, "n_ok": self.n_ok,
                "rows": self.rows}


def tracking_study(config: Config, *, sigma: float, seeds: Sequence[int],
                   reference_speed: float, torque_limit: float | None = 10.0,
                   degree: int = DEGREE, rate: bool = False,
                   frontier_speeds: Sequence[float] = tuple(round(0.5 + 0.05 * i, 2)
                                                            for i in range(11))
                   ) -> TrackingStudy:
    """The paired comparison (see the module docstring).  ``rate``: track dtheta2_ref too (the
    default False keeps the paper's dtheta2 -> 0 term, which walks better)."""
    from rimless.sim import simulate

    cfg = apply_overrides(config, {"controller": "nmpc"})
    model = build_model(cfg.model, cfg.robot, cfg.ground)
    s = GaitSettings(speed=reference_speed, torque_limit=torque_limit)
    sol, _ = optimal_gait(cfg, s, model=model)
    if not sol.ok:
        raise ValueError(f"tracking: no optimal gait at {reference_speed} m/s ({sol.status}: "
                         f"{sol.solver_status})")
    coef, err = fit_reference(sol, model.alpha, degree)
    curve, _ = frontier_curve(cfg, frontier_speeds, s, model=model)
    vs = np.array([p.speed for p in curve if p.status == "ok"])
    srs = np.array([p.sr_min for p in curve if p.status == "ok"])

    def sr_min(v: float) -> float:
        if not (math.isfinite(v) and vs.size and vs[0] <= v <= vs[-1]):
            return float("nan")
        return float(np.interp(v, vs, srs))

    def walk(c: Config, track: bool) -> dict[str, Any]:
        ctrl = NMPCTrackController(model, c.nmpc, coef, rate=rate) if track else None
        traj = simulate(c, controller=ctrl)
        sm = traj.summary()
        ok = traj.status == "ok" and sm["specific_resistance"] is not None
        sr = float(sm["specific_resistance"]) if ok else float("nan")
        v = float(sm["speed_mps"]) if ok else float("nan")
        return {"status": str(traj.status), "sr": sr, "speed": v, "sr_min": sr_min(v),
                "ratio": sr / sr_min(v) if ok and sr_min(v) > 0 else float("nan")}

    nominal = {}
    for name, track in (("constant", False), ("tracking", True)):
        nominal[name] = walk(apply_overrides(cfg, {"sim.disturbance_std_contact": 0.0,
                                                   "sim.disturbance_std_hip": 0.0}), track)
    rows = []
    for seed in seeds:
        c = apply_overrides(cfg, {"sim.seed": int(seed), "sim.disturbance_std_contact": sigma,
                                  "sim.disturbance_std_hip": sigma})
        a, b = walk(c, False), walk(c, True)
        rows.append({"seed": int(seed), **{f"constant_{k}": v for k, v in a.items()},
                     **{f"tracking_{k}": v for k, v in b.items()}})
    both = [r for r in rows if r["constant_status"] == "ok" and r["tracking_status"] == "ok"
            and math.isfinite(r["constant_ratio"]) and math.isfinite(r["tracking_ratio"])]
    paired = {q: PairedStat.of(np.array([r[f"constant_{q}"] for r in both]),
                               np.array([r[f"tracking_{q}"] for r in both]))
              for q in ("sr", "speed", "ratio")}
    n_ok = {"constant": sum(r["constant_status"] == "ok" for r in rows),
            "tracking": sum(r["tracking_status"] == "ok" for r in rows), "paired": len(both)}
    return TrackingStudy(sigma=sigma, seeds=tuple(int(x) for x in seeds),
                         reference_speed=reference_speed, coefficients=coef.tolist(),
                         fit_error=err, rows=rows, nominal=nominal, paired=paired, n_ok=n_ok)


__all__ = ["PairedStat", "TrackingStudy", "fit_reference", "tracking_study"]
