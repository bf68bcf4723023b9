"""Wall time of the energy-optimal gait: one gait from a cold start, and the frontier.

    .venv/bin/python benchmarks/bench_optimal_gait.py [--json] [--repeats N] [--no-frontier]

*Cold start*: a fresh process (CasADi's NLP built from scratch, nothing cached in memory)
solving the paper-2d gait at the paper's walking speed with |u1| <= 10 N m: the simulated
20-step OZC walk for the initial guess, every mesh of the refinement, and nothing else (no
replay), timed inside that process; the median of ``--repeats`` processes.  *Warm*: the same
solve again in the same process (the NLPs of each mesh already built).  *Frontier*: SR_min at
the 15 speeds 0.40-1.10 m/s by continuation, in one process, without the controllers.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

SPEED = 0.7324  # the paper-2d OZC walk's speed [m/s]

_CHILD = """
import json, time
t0 = time.perf_counter()
from rimless.params import make_config
from rimless.optimal import GaitSettings, optimal_gait
t_import = time.perf_counter() - t0
cfg = make_config("paper-2d")
t0 = time.perf_counter()
sol, hist = optimal_gait(cfg, GaitSettings(speed={speed}))
cold = time.perf_counter() - t0
t0 = time.perf_counter()
sol2, _ = optimal_gait(cfg, GaitSettings(speed={speed}))
warm = time.perf_counter() - t0
out = {{"import_s": t_import, "cold_s": cold, "warm_s": warm, "status": sol.status,
       "sr_min": sol.specific_resistance, "intervals": hist.intervals}}
if {frontier}:
    from rimless.experiments.optimal_report import FRONTIER_SPEEDS
    from rimless.optimal.frontier import frontier_curve
    t0 = time.perf_counter()
    pts, _ = frontier_curve(cfg, FRONTIER_SPEEDS, GaitSettings())
    out["frontier_s"] = time.perf_counter() - t0
    out["frontier_points"] = len(pts)
    out["frontier_ok"] = sum(p.status == "ok" for p in pts)
print(json.dumps(out))
"""


def _child(frontier: bool) -> dict:
    code = _CHILD.format(speed=SPEED, frontier=frontier)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=3, help="cold-start processes")
    ap.add_argument("--no-frontier", action="store_true", help="skip the frontier")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error("--repeats: must be >= 1")
    runs = [_child(frontier=(i == 0 and not args.no_frontier)) for i in range(args.repeats)]
    res = {"speed_mps": SPEED, "torque_limit_nm": 10.0, "repeats": args.repeats,
           "cold_s_median": statistics.median(r["cold_s"] for r in runs),
           "cold_s": [r["cold_s"] for r in runs],
           "warm_s_median": statistics.median(r["warm_s"] for r in runs),
           "import_s_median": statistics.median(r["import_s"] for r in runs),
           "sr_min": runs[0]["sr_min"], "status": runs[0]["status"],
           "intervals": runs[0]["intervals"]}
    if "frontier_s" in runs[0]:
        res.update({k: runs[0][k] for k in ("frontier_s", "frontier_points", "frontier_ok")})
    if args.json:
        print(json.dumps(res))
        return
    print(f"optimal gait at {SPEED} m/s, |u1| <= 10 N m: {res['status']}, SR_min "
          f"{res['sr_min']:.5f}, meshes {res['intervals']}")
    print(f"  cold start (fresh process, OZC walk + every mesh): median "
          f"{res['cold_s_median']:.2f} s over {args.repeats} "
          f"({', '.join(f'{t:.2f}' for t in res['cold_s'])})")
    print(f"  warm (same process again): median {res['warm_s_median']:.2f} s; import "
          f"{res['import_s_median']:.2f} s")
    if "frontier_s" in res:
        print(f"  frontier: {res['frontier_ok']}/{res['frontier_points']} speeds in "
              f"{res['frontier_s']:.1f} s")


if __name__ == "__main__":
    main()
