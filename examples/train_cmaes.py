"""Train the learned baseline of docs/environments.md and compare it with OZC and NMPC.

A linear policy over the state (5 parameters; ``--kind mlp`` for a one-hidden-layer MLP) is
trained by CMA-ES on Walk2D 20-step walks under the calibrated disturbance (sigma = 2.733 N m)
on the training seeds 5000-5015, with a fixed CMA-ES seed, and saved as JSON.  It is then
walked on the held-out seeds 1-20 (the evaluation seeds of the paper's reproduction) beside
OZC with the paper's gains, OZC retuned (Kp = 100, Kd = 15), OZC bounded at 10 N m (the
learned policy's bound) and the C/GMRES NMPC, all driven through the environment: SR, speed
and survival, mean [95% CI].

    .venv/bin/python examples/train_cmaes.py                    # train, save, evaluate
    .venv/bin/python examples/train_cmaes.py --load examples/policy_cmaes.json   # evaluate
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

from rimless.envs.baseline import SIGMA, evaluate, train_cmaes
from rimless.envs.policies import controller_policy, load_policy
from rimless.envs.walk2d import Walk2DEnv

HERE = Path(__file__).resolve().parent


def mean_ci(values: list[float]) -> tuple[float, float, float]:
    v = np.asarray([x for x in values if math.isfinite(x)], float)
    if len(v) == 0:
        return math.nan, math.nan, math.nan
    m = float(v.mean())
    if len(v) < 2:
        return m, math.nan, math.nan
    h = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return m, m - h, m + h


def row(name: str, walks: list[dict]) -> dict:
    ok = [w for w in walks if w["status"] == "ok"]
    sr = mean_ci([w["specific_resistance"] for w in ok])
    v = mean_ci([w["speed_mps"] for w in ok])
    return {"policy": name, "walked": len(ok), "seeds": len(walks), "sr": sr, "speed": v,
            "sr_per_seed": [w["specific_resistance"] for w in walks],
            "status_per_seed": [w["status"] for w in walks]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kind", choices=("linear", "mlp"), default="linear")
    ap.add_argument("--generations", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1, help="CMA-ES seed")
    ap.add_argument("--out", type=Path, default=HERE / "policy_cmaes.json")
    ap.add_argument("--load", type=Path, default=None, help="evaluate a saved policy")
    ap.add_argument("--eval-seeds", type=int, default=20)
    ap.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = ap.parse_args()

    def log(text: str) -> None:
        print(text, file=sys.stderr)

    if args.load is None:
        res = train_cmaes(kind=args.kind, generations=args.generations, sigma0=0.5,
                          seed=args.seed, log=log)
        policy = res.policy
        policy.save(args.out, trained={
            "method": "CMA-ES (cma)", "cma_seed": args.seed, "generations": res.generations,
            "walks": res.evaluations, "train_seeds": [5000, 5015], "sigma_nm": SIGMA,
            "best_train_cost": res.best_cost, "wall_s": round(res.wall_s, 1)})
        log(f"saved {args.out} ({res.generations} generations, {res.evaluations} walks, "
            f"{res.wall_s:.1f} s)")
    else:
        policy = load_policy(args.load)
    seeds = range(1, args.eval_seeds + 1)
    start = time.perf_counter()
    rows = [row(f"learned ({policy.kind}, CMA-ES)", evaluate(policy, seeds))]
    refs = [("OZC, paper gains", "ozc", {}, "hold", None),
            ("OZC, paper gains, |u| <= 10 N m", "ozc", {}, "hold", 10.0),
            ("OZC retuned (Kp 100, Kd 15)", "ozc", {"kp": 100.0, "kd": 15.0}, "hold", None),
            ("NMPC (C/GMRES, R = 0.045)", "nmpc", {}, "ramp", None)]
    for name, ctrl, over, mode, limit in refs:
        def make(ctrl=ctrl, over=over, mode=mode, limit=limit):
            return Walk2DEnv(sigma=SIGMA, overrides={"controller": ctrl, "steps": 20, **over},
                             action_mode=mode, torque_limit=limit)
        pol = controller_policy(make())
        rows.append(row(name, evaluate(pol, seeds, make_env=make)))
    learned = np.array(rows[0]["sr_per_seed"])
    paired = []
    for r in rows[1:]:  # per-seed SR difference learned - controller (same disturbances)
        d = learned - np.array(r["sr_per_seed"])
        d = d[np.isfinite(d)]
        m, lo, hi = mean_ci(d.tolist())
        paired.append({"against": r["policy"], "mean": m, "ci": [lo, hi],
                       "lower": int((d < 0).sum()), "n": len(d),
                       "p": float(stats.ttest_1samp(d, 0.0).pvalue) if len(d) > 1 else math.nan})
    out = {"seeds": [1, args.eval_seeds], "sigma_nm": SIGMA, "rows": rows, "paired": paired,
           "policy": policy.to_dict(), "eval_s": time.perf_counter() - start}
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")
        return
    print("| policy | walked | SR, mean [95% CI] | speed [m/s], mean [95% CI] |")
    print("|---|---|---|---|")
    for r in rows:
        sr, v = r["sr"], r["speed"]
        print(f"| {r['policy']} | {r['walked']}/{r['seeds']} | {sr[0]:.4f} [{sr[1]:.4f}, "
              f"{sr[2]:.4f}] | {v[0]:.3f} [{v[1]:.3f}, {v[2]:.3f}] |")
    print("\n| learned minus | SR difference, mean [95% CI] | seeds lower | p (paired t) |")
    print("|---|---|---|---|")
    for p in paired:
        print(f"| {p['against']} | {p['mean']:+.4f} [{p['ci'][0]:+.4f}, {p['ci'][1]:+.4f}] | "
              f"{p['lower']}/{p['n']} | {p['p']:.2g} |")


if __name__ == "__main__":
    main()
