"""Calibration of the disturbance magnitude (paper notes 13).

The paper gives no magnitude for its "normally distributed random torques".  We take the same
sigma for the contact and the hip torque (``ratio`` = sigma_h / sigma_c = 1 by default) and find
the sigma at which output-zeroing control's mean disturbed specific resistance over a fixed set
of seeds equals a target: the paper's 0.158 (Section 4.3) in the 2D reproduction, which passes
it from :data:`rimless.experiments.paper2d.PAPER_2D`.  With common random numbers the mean over a
fixed seed set is a deterministic, smooth function of sigma (the disturbance is
sigma * z_k with z_k fixed by the seed), so a bracket from a coarse grid followed by the Illinois
variant of regula falsi converges in a few evaluations; the coarse grid also shows whether the
function is monotone.  The curve SR(sigma) is recorded for every controller given (OZC and
NMPC), with the per-seed paired difference, to tell whether NMPC's advantage holds across sigma
or only at the calibrated value.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rimless.experiments.engine import sweep_rows
from rimless.experiments.spec import runs_from_overrides
from rimless.experiments.stats import mean_ci, paired
from rimless.outputs import write_json
from rimless.params import ParameterError

#: Coarse sigma grid [N m] for the bracket and the SR(sigma) curve.
SIGMA_GRID = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
#: Seeds used for calibration start here, apart from the evaluation seeds (1..K), so that the
#: reproduced OZC disturbed row is an out-of-sample check of the calibration.
CALIBRATION_SEED0 = 1000


def sigma_overrides(sigma: float, ratio: float = 1.0) -> dict[str, float]:
    """Overrides for contact sigma ``sigma`` and hip sigma ``ratio * sigma`` [N m]."""
    return {"sim.disturbance_std_contact": float(sigma),
            "sim.disturbance_std_hip": float(ratio * sigma)}


def ok_values(rows: Sequence[dict[str, Any]], key: str) -> list[float | None]:
    """``row[key]`` of rows that walked (status ok), None for the others (kept for pairing)."""
    return [r[key] if r["status"] == "ok" else None for r in rows]


@dataclass(frozen=True)
class Calibration:
    """Result of :func:`calibrate` (JSON-serialisable through :meth:`to_dict`)."""

    sigma: float
    ratio: float
    target_sr: float
    achieved_sr: float
    achieved_ci: tuple[float, float]
    n_ok: int
    seeds: list[int]
    monotone: bool
    evaluations: list[dict[str, float]]
    curve: list[dict[str, Any]]
    advantage: list[dict[str, Any]]
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Calibration:
        d = dict(d)
        d["achieved_ci"] = tuple(d["achieved_ci"])
        return cls(**d)


def _mean_sr(rows: Sequence[dict[str, Any]]) -> tuple[float, int]:
    ci = mean_ci(ok_values(rows, "specific_resistance"))
    return ci.mean, ci.n


def calibrate(*, out: str | Path, seeds: Sequence[int], target_sr: float,
              ratio: float = 1.0, base: dict[str, Any] | None = None,
              sigma_grid: Sequence[float] = SIGMA_GRID,
              controllers: Sequence[str] = ("ozc", "nmpc"), tol: float = 5e-4,
              max_iter: int = 8, **sweep_kwargs: Any) -> Calibration:
    """Find sigma with mean OZC SR = ``target_sr`` over ``seeds``; record SR(sigma) curves.

    Parameters
    ----------
    out : path
        Working directory (sweep results are kept in ``out/curve`` and ``out/refine`` and reused
        by a re-run).
    seeds : sequence of int
        The fixed seed set the mean is taken over.
    target_sr : float
        The mean SR to reach.
    ratio : float
        sigma_h / sigma_c (1: the same sigma at contact and hip, paper notes 13).
    base : dict
        Overrides for every run (e.g. ``{"sim.steps": 20}``).
    controllers : sequence of str
        Controllers whose SR(sigma) curve is recorded; must include "ozc".
    tol : float
        Stop when |mean SR - target| < tol.
    sweep_kwargs
        Passed to the sweep engine (``workers``, ``scheduler``, ``client``, ``progress``).
    """
    if "ozc" not in controllers:
        raise ParameterError("calibration: controllers must include 'ozc'")
    if ratio < 0 or not math.isfinite(ratio):
        raise ParameterError(f"--sigma-ratio: must be >= 0, got {ratio}")
    out = Path(out)
    base = dict(base or {})
    seeds = list(seeds)
    grid = sorted(float(s) for s in sigma_grid)

    def curve_rows(sigmas: Sequence[float], ctrls: Sequence[str], where: str, label: str):
        # without disturbance every seed gives the same walk: run it once (n = 1, no CI)
        keys = [(c, s) for c in ctrls for s in sigmas]
        per = {k: runs_from_overrides([{**base, "controller": k[0],
                                        **sigma_overrides(k[1], ratio)}],
                                      seeds[:1] if k[1] == 0 else seeds) for k in keys}
        runs = [r for k in keys for r in per[k]]
        rows = {r["id"]: r for r in sweep_rows(runs, out / where, label=label, **sweep_kwargs)}
        return {k: [rows[r.id] for r in per[k]] for k in keys}

    table = curve_rows(grid, list(controllers), "curve", "calibration curve")
    ozc_mean = [_mean_sr(table[("ozc", s)])[0] for s in grid]
    # extend the grid if the target is beyond it (a stronger disturbance is needed)
    while not any(m >= target_sr for m in ozc_mean if math.isfinite(m)) and grid[-1] < 64:
        extra = [grid[-1] * 1.5]
        table.update(curve_rows(extra, list(controllers), "curve", "calibration curve"))
        grid += extra
        ozc_mean.append(_mean_sr(table[("ozc", extra[0])])[0])
    finite = [m for m in ozc_mean if math.isfinite(m)]
    monotone = all(b >= a for a, b in zip(finite, finite[1:], strict=False))
    evals: list[dict[str, float]] = [{"sigma": s, "mean_sr": m} for s, m in zip(grid, ozc_mean,
                                                                               strict=True)]
    hi_idx = next((i for i, m in enumerate(ozc_mean) if math.isfinite(m) and m >= target_sr),
                  None)
    if hi_idx is None:
        raise ParameterError(f"calibration: output-zeroing control's mean SR stays below "
                             f"{target_sr} up to sigma = {grid[-1]:g} N m; pass --sigma")

    def f(sigma: float) -> float:
        rows = curve_rows([sigma], ["ozc"], "refine", "calibration")[("ozc", sigma)]
        m = _mean_sr(rows)[0]
        evals.append({"sigma": sigma, "mean_sr": m})
        return m - target_sr

    if hi_idx == 0:
        sigma = grid[0]
    else:
        a, b = grid[hi_idx - 1], grid[hi_idx]
        fa, fb = ozc_mean[hi_idx - 1] - target_sr, ozc_mean[hi_idx] - target_sr
        side = 0
        for _ in range(max_iter):
            if abs(fb) < tol or abs(fa) < tol:
                break
            c = round((a * fb - b * fa) / (fb - fa), 6)
            fc = f(c)
            if not math.isfinite(fc):
                break
            if fc * fb > 0:
                b, fb = c, fc
                if side == -1:
                    fa /= 2.0
                side = -1
            elif fc * fa > 0:
                a, fa = c, fc
                if side == 1:
                    fb /= 2.0
                side = 1
            else:
                a = b = c
                break
        best = min((e for e in evals if math.isfinite(e["mean_sr"])),
                   key=lambda e: abs(e["mean_sr"] - target_sr))
        sigma = best["sigma"]
    # the calibrated point itself, for every controller (on the calibration seeds)
    table.update(curve_rows([sigma], list(controllers), "curve", "calibration curve"))
    sigmas = sorted({*grid, sigma})
    curve: list[dict[str, Any]] = []
    advantage: list[dict[str, Any]] = []
    for c in controllers:
        for s in sigmas:
            rows = table[(c, s)]
            sr = mean_ci(ok_values(rows, "specific_resistance"))
            sp = mean_ci(ok_values(rows, "speed_mps"))
            curve.append({"controller": c, "sigma": s, "sr_mean": sr.mean, "sr_lo": sr.lo,
                          "sr_hi": sr.hi, "speed_mean": sp.mean, "speed_lo": sp.lo,
                          "speed_hi": sp.hi, "n": len(rows), "n_ok": sr.n})
            if c != "ozc":
                pc = paired(ok_values(table[("ozc", s)], "specific_resistance"),
                            ok_values(rows, "specific_resistance"))
                advantage.append({"controller": c, "sigma": s, **pc.as_dict()})
    achieved = mean_ci(ok_values(table[("ozc", sigma)], "specific_resistance"))
    return Calibration(sigma=sigma, ratio=ratio, target_sr=target_sr, achieved_sr=achieved.mean,
                       achieved_ci=(achieved.lo, achieved.hi), n_ok=achieved.n, seeds=seeds,
                       monotone=monotone, evaluations=evals, curve=curve, advantage=advantage,
                       settings={"base": base, "sigma_grid": list(sigma_grid),
                                 "controllers": list(controllers), "tol": tol})


def save_calibration(cal: Calibration, path: str | Path) -> None:
    """Write the calibration as JSON (atomically)."""
    write_json(path, cal.to_dict(), allow_nan=True)


def load_calibration(path: str | Path) -> Calibration | None:
    """Read a calibration JSON; None if missing or unreadable."""
    try:
        return Calibration.from_dict(json.loads(Path(path).read_text()))
    except (OSError, ValueError, TypeError, KeyError):
        return None


__all__ = ["CALIBRATION_SEED0", "SIGMA_GRID", "Calibration", "calibrate",
           "load_calibration", "ok_values", "save_calibration", "sigma_overrides"]
