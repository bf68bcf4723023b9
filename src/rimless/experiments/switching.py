"""``rimless gait switch``: a controller chosen at every touchdown against each controller alone.

The controllers are output-zeroing laws of one robot with different gains (memoryless; the
gains are run-time parameters of one program), and optionally other angles held (``theta2d``,
each angle its own compiled law).  :func:`rimless.gait.switching.switching_chain` meshes the
post-impact states under all of them, :func:`~rimless.gait.switching.best_policy` finds by
policy iteration the choice per
mesh state with the longest expected time to failure, and
:func:`~rimless.gait.switching.policy_walks` walks the policy and every controller alone on the
same disturbance draws.  The verdict compares the walks' MFPTs (with their intervals) and SRs.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rimless.experiments.robust_frontier import _ozc_label, _ozc_overrides
from rimless.gait.switching import best_policy, policy_walks, switching_chain
from rimless.params import Config, ParameterError, make_config

#: The default controllers: the paper's OZC, its retuned gains, and the gains of the
#: efficiency-robustness section that beat both at sigma = 8 N m.
DEFAULT_GAINS = ((5000.0, 90.0), (100.0, 15.0), (100.0, 45.0))


def switching_study(gains=DEFAULT_GAINS, sigma: float = 8.0, *, preset: str = "paper-2d",
                    base: Config | None = None, radius: float = 1.5, samples: int = 30,
                    max_states: int = 3000, walks: int = 300, max_steps: int = 600,
                    seed: int = 1, workers: int = 2) -> dict[str, Any]:
    """The policy and the controllers alone (module docstring), as one JSON-able dict;
    every controller is ``base`` (default: the preset's configuration) with its gains, each
    (Kp, Kd) or (Kp, Kd, theta2d)."""
    gains = [tuple(float(v) for v in g) for g in gains]
    if len(gains) < 2:
        raise ParameterError("gains: switching needs at least two Kp/Kd pairs")
    if any(len(g) not in (2, 3) for g in gains):
        raise ParameterError("gains: each controller is Kp/Kd or Kp/Kd/theta2d")
    if len(set(gains)) != len(gains):
        raise ParameterError("gains: every controller once")
    base = make_config(preset) if base is None else base
    cfgs = [base.replace(**_ozc_overrides(*g)) for g in gains]
    chain = switching_chain(cfgs, sigma, radius=radius, samples=samples,
                            max_states=max_states, seed=seed, workers=workers)
    pol = best_policy(chain)

    def walked(name: str, choice: np.ndarray) -> dict[str, Any]:
        r = policy_walks(chain, choice, walks=walks, max_steps=max_steps, seed=seed,
                         workers=workers)
        return {"name": name, "mfpt_steps": _num(r.mfpt.mfpt_steps),
                "interval": [_num(v) for v in r.mfpt.interval],
                "failures": int(r.failed.sum()), "walks": walks,
                "sr_whole_walks": _num(r.sr), "share": [float(v) for v in r.share],
                "wall_s": r.mfpt.wall_s}

    single = [walked(_ozc_label(*g), np.full(chain.n_states, k)) for k, g in enumerate(gains)]
    switching = walked("switching policy", pol.choice)
    def steps(r: dict[str, Any]) -> float:  # None: no walk fell, an infinite estimate
        return math.inf if r["mfpt_steps"] is None else r["mfpt_steps"]

    best = max(single, key=steps)
    with np.errstate(invalid="ignore"):
        gain = float(np.divide(steps(switching), steps(best)))
    lo_sw, hi_best = switching["interval"][0], best["interval"][1]
    apart = lo_sw is not None and (hi_best is not None and lo_sw > hi_best)
    return {
        "settings": {"gains": [list(g) for g in gains], "sigma": sigma, "preset": preset,
                     "integrator": base.sim.integrator,
                     "radius": radius, "samples": samples, "max_states": max_states,
                     "walks": walks, "max_steps": max_steps, "seed": seed},
        "mesh": {"states": chain.n_states, "capped": chain.capped, "wall_s": chain.wall_s},
        "chain": {"rounds": pol.rounds,
                  "policy_steps_from_start": _num(pol.steps[0]),
                  "single_steps_from_start": [_num(v[0]) for v in pol.single_steps],
                  "policy_share_of_states": (np.bincount(pol.choice, minlength=len(gains))
                                             / chain.n_states).tolist()},
        "walked": [*single, switching],
        "best_single": best["name"],
        "mfpt_ratio_to_best_single": _num(gain),
        "longer_than_best_single": bool(apart),
        "ten_fold": bool(gain >= 10.0) if math.isfinite(gain) else False,
    }


def _num(v: float) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _g(v: float | None, spec: str = ".4g") -> str:
    return "inf" if v is None else format(v, spec)


def format_switching(res: dict[str, Any]) -> str:
    """Human-readable lines of :func:`switching_study`'s result (None: infinite or unknown)."""
    s, m, c = res["settings"], res["mesh"], res["chain"]
    lines = [f"sigma {s['sigma']:g} N m; mesh of {m['states']} states at radius "
             f"{s['radius']:g} ({'capped' if m['capped'] else 'closed'}, {m['wall_s']:.0f} s); "
             f"policy iteration: {c['rounds']} rounds, expected steps from the start "
             f"{_g(c['policy_steps_from_start'])} against "
             + ", ".join(_g(v) for v in c["single_steps_from_start"]) + " alone",
             f"walks ({s['walks']} each, at most {s['max_steps']} steps, the same draws):"]
    for r in res["walked"]:
        lo, hi = r["interval"]
        lines.append(f"  {r['name']:<24} MFPT {_g(r['mfpt_steps'])} [{_g(lo)}, {_g(hi)}], SR "
                     f"{_g(r['sr_whole_walks'], '.4f')}, {r['failures']} of {r['walks']} fell, "
                     f"steps by controller {', '.join(f'{v:.2f}' for v in r['share'])}")
    lines.append(f"switching / best alone ({res['best_single']}): "
                 f"{_g(res['mfpt_ratio_to_best_single'], '.2f')}x; intervals apart: "
                 f"{res['longer_than_best_single']}; ten-fold: {res['ten_fold']}")
    return "\n".join(lines)


__all__ = ["DEFAULT_GAINS", "format_switching", "switching_study"]
