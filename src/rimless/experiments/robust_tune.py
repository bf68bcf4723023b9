"""``rimless gait tune``: a controller tuned for efficiency and robustness together.

The frontier (:mod:`rimless.experiments.robust_frontier`) shows where a family's grid points
fall; tuning searches the family itself.  CMA-ES (the ``cma`` package) runs over a family's
parameters in log space:

* ``ozc``: the gains (Kp, Kd) (run-time parameters of one compiled law);
* ``ozc-torso``: the gains and the torso angle the law holds, theta2d (it shapes the generated
  code, so each candidate's law is compiled once, then cached on disk);
* ``nmpc``: the input weight R and a scale of the torso weights (Q and Sf on theta2 and its
  rate), at the preset's horizon (Tf shapes the generated code).

The targets come from the references (the paper's three controllers; for another robot's
preset its own OZC, and then only the OZC family), walked first on the same seeds: the lowest
of their SRs (``sr_max``) and the longest of their MFPTs (``mfpt_min``).  The objective
(:func:`score`, lower is better) is one of

* ``mfpt`` (the default): the longest MFPT at an SR of whole walks at most ``sr_max``,
  ``-log(MFPT) + 200 max(0, SR / sr_max - 1)``: one percent over the SR costs as much as a
  factor e^2 (7.4) in MFPT;
* ``sr`` (the reverse): the lowest SR at an MFPT at least ``mfpt_min``,
  ``log(SR) + 10 max(0, log(mfpt_min / MFPT))``: an MFPT 10% short costs as much as a factor
  2.9 in SR.

Every candidate is walked from its own fixed point, ``walks`` walks of at most ``max_steps``
steps on the seeds 1, 2, ... (common random numbers: candidates differ by their controller,
not by their draws), all candidates of a generation in one sweep; MFPT is
exposure / failures (no failure: the exposure, a lower bound), the SR the first-passage value's
ratio (failing walks counted up to their failure).  A candidate without a fixed point scores
worst.

The tuning estimates are noisy and selected (the best of many), so they are not the result:
the best candidate and the paper's three controllers are walked again on ``verify_walks`` fresh
seeds (from :data:`VERIFY_SEED0`), and the report, the JSON and the verdict (does the tuned
controller dominate all three, and do the intervals clear theirs) are those walks'.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rimless.experiments.gait_study import finite_or_none, write_dict_csv
from rimless.experiments.robust_frontier import (
    PAPER_PRESET,
    RobustFrontier,
    RobustPoint,
    _fmt_mfpt,
    _fmt_sr,
    _mfpt_or_bound,
    _nmpc_overrides,
    _ozc_overrides,
    point_config,
    reference_points,
    references_name,
    walk_points,
    write_frontier,
)
from rimless.outputs import atomic_write_text, write_json
from rimless.params import ParameterError

__all__ = ["FAMILIES", "OBJECTIVES", "VERIFY_SEED0", "TuneResult", "check_settings", "feasible",
           "render_tune", "score", "tune", "write_tune"]

#: The searched parameters of each family: name, lower and upper bound (log space between).
FAMILIES: dict[str, tuple[tuple[str, float, float], ...]] = {
    "ozc": (("kp", 10.0, 10000.0), ("kd", 2.0, 200.0)),
    "ozc-torso": (("kp", 10.0, 10000.0), ("kd", 2.0, 200.0), ("theta2d", 0.1, 1.2)),
    "nmpc": (("R", 0.003, 1.0), ("torso", 0.1, 3.0)),
}
#: Where CMA-ES starts: for OZC the retuned gains (the paper controllers' lowest SR, so the
#: constraint's edge) and the paper's torso angle, for NMPC the paper's weights; the first
#: step size is a factor e.
STARTS: dict[str, tuple[float, ...]] = {"ozc": (100.0, 15.0), "ozc-torso": (100.0, 15.0, 0.35),
                                        "nmpc": (0.045, 1.0)}
STEP0 = 1.0
#: The first seed of the verification walks (fresh: the tuning uses 1, 2, ...).
VERIFY_SEED0 = 100_001
#: The SR penalty per unit of relative excess over the target.
PENALTY = 200.0


#: The objectives (``--objective``) and what each optimises.
OBJECTIVES = {"mfpt": "longest MFPT with SR of whole walks <= sr_max",
              "sr": "lowest SR of whole walks with MFPT >= mfpt_min"}
#: The reverse objective's penalty per unit of log(mfpt_min / MFPT).
PENALTY_MFPT = 10.0


def score(sr: float | None, mfpt: float, sr_max: float, *, objective: str = "mfpt",
          mfpt_min: float = math.nan) -> float:
    """A candidate's score (lower is better): ``-log(MFPT)`` plus the SR penalty, or for the
    reverse objective ``log(SR)`` plus the MFPT penalty (module docstring)."""
    if sr is None or not math.isfinite(sr) or not sr > 0 or not mfpt > 0:
        return math.inf
    if objective == "sr":
        return math.log(sr) + PENALTY_MFPT * max(0.0, math.log(mfpt_min / mfpt))
    return -math.log(mfpt) + PENALTY * max(0.0, sr / sr_max - 1.0)


def feasible(sr: float | None, mfpt: float, sr_max: float, *, objective: str = "mfpt",
             mfpt_min: float = math.nan) -> bool:
    """The candidate meets the objective's constraint."""
    if sr is None or not math.isfinite(sr):
        return False
    return mfpt >= mfpt_min if objective == "sr" else sr <= sr_max


def _overrides(family: str, values: Sequence[float], preset: str,
               sets: Mapping[str, Any] | None = None) -> dict[str, Any]:
    if family in ("ozc", "ozc-torso"):
        return _ozc_overrides(*(float(v) for v in values))
    base = point_config(preset, sets=sets)
    return _nmpc_overrides(base, float(values[0]), float(values[1]), base.nmpc.Tf)


def _label(family: str, values: Sequence[float]) -> str:
    names = [n for n, _, _ in FAMILIES[family]]
    return f"{family.upper()} " + " ".join(f"{n} {v:.4g}" for n, v in zip(names, values,
                                                                         strict=True))


@dataclass
class TuneResult:
    family: str
    sigma: float
    sr_max: float  # the paper's lowest SR (tuning walks)
    mfpt_target: float  # the paper's longest MFPT (tuning walks)
    objective: str
    best: dict[str, Any]  # the best candidate of the search (its tuning estimates)
    history: list[dict[str, Any]]  # every candidate evaluated
    verified: RobustFrontier  # the best and the paper's controllers on fresh seeds
    wall_s: float
    settings: dict[str, Any] = field(default_factory=dict)

    def verdict(self) -> dict[str, Any]:
        """The verification walks' verdict: does the tuned controller dominate all three
        paper controllers (MFPT at least their longest, SR at most their lowest)?"""
        d = self.verified.dominating(self.sigma)
        tuned = next(p for p in self.verified.points if not p.paper)
        return {**d, "tuned": tuned.as_dict(), "dominates": d.get("found") == tuned.label}

    def to_json(self) -> dict[str, Any]:
        return finite_or_none({
            "family": self.family, "sigma": self.sigma, "method": "montecarlo",
            "objective": OBJECTIVES[self.objective],
            "targets": {"sr_max": self.sr_max, "mfpt_of_paper_best": self.mfpt_target},
            "best_in_search": self.best, "evaluations": len(self.history),
            "verified": {"seed0": VERIFY_SEED0, "points": [p.as_dict() for p in
                                                            self.verified.points]},
            "verdict": self.verdict(), "settings": self.settings, "wall_s": self.wall_s})


def check_settings(*, family: str, sigma: float, walks: int, max_steps: int,
                   generations: int, popsize: int, verify_walks: int, workers: int,
                   preset: str = PAPER_PRESET, sets: Mapping[str, Any] | None = None,
                   objective: str = "mfpt") -> None:
    """A one-line :class:`ParameterError` naming the option for a setting :func:`tune`
    cannot use."""
    if objective not in OBJECTIVES:
        raise ParameterError(f"--objective: {objective!r} is not one of "
                             f"{', '.join(map(repr, OBJECTIVES))}")
    if family not in FAMILIES:
        raise ParameterError(f"--family: {family!r} is not one of "
                             f"{', '.join(map(repr, FAMILIES))}")
    if family != "ozc" and preset != PAPER_PRESET:
        raise ParameterError(f"--family: {family!r} is for the paper's robot; another robot's "
                             f"preset ({preset}) tunes the 'ozc' family")
    reference_points(preset, sets)  # the preset's references exist (its controller is OZC)
    if not (math.isfinite(sigma) and sigma > 0):
        raise ParameterError(f"--sigma: must be > 0, got {sigma}")
    for name, v, lo in (("--walks", walks, 2), ("--max-steps", max_steps, 1),
                        ("--generations", generations, 1), ("--popsize", popsize, 2),
                        ("--verify-walks", verify_walks, 2), ("--workers", workers, 1)):
        if v < lo:
            raise ParameterError(f"{name}: must be >= {lo}, got {v}")


def tune(*, family: str = "ozc", sigma: float = 8.0, walks: int = 100, max_steps: int = 100,
         generations: int = 6, popsize: int = 6, verify_walks: int = 500, workers: int = 2,
         preset: str = "paper-2d", seed: int = 0, log: Any = None,
         sets: Mapping[str, Any] | None = None, objective: str = "mfpt") -> TuneResult:
    """CMA-ES over ``family`` at ``sigma`` (module docstring), then the verification;
    ``sets``: settings every candidate starts from (``--set``,
    :func:`rimless.experiments.robust_frontier.point_config`)."""
    import cma

    check_settings(family=family, sigma=sigma, walks=walks, max_steps=max_steps,
                   generations=generations, popsize=popsize, verify_walks=verify_walks,
                   workers=workers, preset=preset, sets=sets, objective=objective)

    def say(msg: str) -> None:
        if log is not None:
            log(msg)

    start = time.perf_counter()
    kw = {"walks": walks, "max_steps": max_steps, "workers": workers, "preset": preset,
          "sets": sets}
    refs = reference_points(preset, sets)
    say(f"{references_name(preset)}, {walks} walks each at sigma {sigma:g} N m")
    paper = walk_points(refs, (sigma,), **kw)
    ok = [p for p in paper if p.status == "ok" and p.sr is not None]
    if len(ok) < len(paper):
        raise ParameterError(f"--preset {preset}: not every reference controller has a fixed "
                             f"point")
    sr_max = min(p.sr for p in ok)
    mfpt_target = max(_mfpt_or_bound(p) for p in ok)
    bounds = FAMILIES[family]
    lo = np.log([b[1] for b in bounds])
    hi = np.log([b[2] for b in bounds])
    start_at = STARTS[family]
    if preset != PAPER_PRESET:  # another robot: from its preset's gains
        base = point_config(preset, sets=sets)
        start_at = (base.ozc.kp, base.ozc.kd)
    es = cma.CMAEvolutionStrategy(
        list(np.log(start_at)), STEP0,
        {"bounds": [list(lo), list(hi)], "popsize": popsize, "seed": seed + 1,
         "verbose": -9, "maxiter": generations})
    history: list[dict[str, Any]] = []
    best: dict[str, Any] | None = None
    for gen in range(generations):
        xs = es.ask()
        values = [tuple(float(v) for v in np.exp(x)) for x in xs]
        say(f"generation {gen + 1}/{generations}: {len(xs)} candidates")
        pts = walk_points([(family, _label(family, v), _overrides(family, v, preset, sets))
                           for v in values], (sigma,), **kw)
        scores = []
        for v, p in zip(values, pts, strict=True):
            mf = _mfpt_or_bound(p) if p.status == "ok" else math.nan
            sc = score(p.sr, mf, sr_max, objective=objective, mfpt_min=mfpt_target) \
                if p.status == "ok" else math.inf
            rec = {"generation": gen + 1, "label": p.label,
                   **dict(zip([b[0] for b in bounds], v, strict=True)),
                   "sr": p.sr, "mfpt": mf, "failures": p.failures, "status": p.status,
                   "feasible": p.status == "ok" and feasible(
                       p.sr, mf, sr_max, objective=objective, mfpt_min=mfpt_target),
                   "score": sc}
            history.append(rec)
            scores.append(sc if math.isfinite(sc) else 1e6)
            if math.isfinite(sc) and (best is None or sc < best["score"]):
                best = {**rec, "overrides": _overrides(family, v, preset, sets)}
        es.tell(xs, scores)
    if best is None:
        raise ParameterError(f"--family {family}: no candidate had a fixed point")
    say(f"verification: the best ({best['label']}) and {references_name(preset)} on "
        f"{verify_walks} fresh walks each")
    pts = [*refs, (family, f"tuned {best['label']}", best["overrides"])]
    verified = walk_points(pts, (sigma,), walks=verify_walks, max_steps=max_steps,
                           workers=workers, preset=preset, seed0=VERIFY_SEED0, sets=sets)
    front = RobustFrontier(sigmas=(sigma,), points=verified, sr_min=None, sr_min_speed=None,
                           wall_s=0.0, settings={"walks": verify_walks, "max_steps": max_steps,
                                                 "seed0": VERIFY_SEED0, "preset": preset,
                                                 "set": dict(sets or {})})
    return TuneResult(family=family, sigma=sigma, sr_max=sr_max, mfpt_target=mfpt_target,
                      objective=objective,
                      best=best, history=history, verified=front,
                      wall_s=time.perf_counter() - start,
                      settings={"walks": walks, "max_steps": max_steps,
                                "generations": generations, "popsize": popsize,
                                "verify_walks": verify_walks, "seed": seed, "preset": preset,
                                "objective": objective,
                                "set": dict(sets or {}),
                                "bounds": {b[0]: [b[1], b[2]] for b in bounds},
                                "start": dict(zip([b[0] for b in bounds], start_at,
                                                  strict=True))})


def _row(p: RobustPoint) -> str:
    return f"| {p.label} | {_fmt_sr(p)} | {_fmt_mfpt(p)} | {p.failures} / {p.walks} |"


def render_tune(res: TuneResult) -> str:
    s = res.settings
    refs = references_name(s["preset"])
    v = res.verdict()
    tuned = v["tuned"]
    L = [f"# Tuned for both: {res.family.upper()} at sigma = {res.sigma:g} N m", "",
         f"CMA-ES over {', '.join(s['bounds'])} (log space, bounds {s['bounds']}, start "
         f"{s['start']}, first step a factor e), {s['generations']} generations of {s['popsize']}: "
         f"{len(res.history)} candidates, each {s['walks']} walks of at most "
         f"{s['max_steps']} steps on the same seeds. " + (
             f"Objective: the lowest SR of whole walks with an MFPT at least "
             f"{res.mfpt_target:.3g} steps, the longest of {refs} on those seeds (their "
             f"lowest SR: {res.sr_max:.4f})." if res.objective == "sr" else
             f"Objective: the longest MFPT with an SR of whole walks at most "
             f"{res.sr_max:.4f}, the lowest of {refs} on those seeds (their longest MFPT: "
             f"{res.mfpt_target:.3g} steps)."), "",
         f"Best in the search: {res.best['label']}, SR {res.best['sr']:.4f}, MFPT "
         f"{res.best['mfpt']:.3g} steps (tuning walks: selected, so optimistic).", "",
         f"## Verification: {s['verify_walks']} fresh walks each (seeds from {VERIFY_SEED0})",
         "", "| controller | SR (whole walks) [95% CI] | MFPT [steps, 95% CI] | falls / walks |",
         "|---|---|---|---|"]
    L += [_row(p) for p in sorted(res.verified.points,
                                  key=lambda p: p.sr if p.sr is not None else math.inf)]
    L.append("")
    if v["dominates"]:
        L.append(f"**{tuned['label']} dominates {refs}** (MFPT at least "
                 f"{v['target']['mfpt_at_least']:.3g} steps of {v['target']['of']}, SR at "
                 f"most {v['target']['sr_at_most']:.4f} of {v['target']['of_sr']}); the "
                 f"intervals {'clear' if v['intervals_clear'] else 'do not clear'} theirs.")
    else:
        t = v.get("target", {})
        L.append(f"**The tuned controller does not dominate {refs}** on "
                 f"the fresh walks: it has SR {tuned['sr']:.4f} against their lowest "
                 f"{t.get('sr_at_most', math.nan):.4f} and MFPT "
                 f"{_mfpt_or_bound(res.verified.points[-1]):.3g} against their longest "
                 f"{t.get('mfpt_at_least', math.nan):.3g} steps.")
    L += ["", f"Every candidate: `history.csv`; the verification's points and figure: "
              f"`verified/`. Wall time {res.wall_s:.0f} s."]
    return "\n".join(L) + "\n"


def write_tune(res: TuneResult, out: Path) -> None:
    """``tune.json``, ``tune.md``, ``history.csv`` and ``verified/`` (the frontier files of
    the verification walks)."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "tune.json", res.to_json())
    write_dict_csv(out / "history.csv", res.history)
    write_frontier(res.verified, out / "verified")
    atomic_write_text(out / "tune.md", render_tune(res))
