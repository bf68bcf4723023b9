"""Gait analysis timings: the NMPC fixed point with its multipliers, a 100 x 100 basin slice for
output-zeroing control, and one MFPT of the retuned OZC at sigma = 8 N m two ways: by Monte Carlo
walks until its 95% interval is within 5% of it, and by the Markov chain on three meshes, side
by side with their first-passage values.

    .venv/bin/python benchmarks/bench_gait.py [--json] [--workers 2] [--grid 100] [--sigma 8]
                                              [--integrator rk4|dop853]

Targets (2 cores): fixed point and multipliers of the NMPC closed loop < 2 s; the 100 x 100
basin < 60 s; one MFPT converged to 5% at sigma = 8 N m < 10 s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

from rimless.experiments.gait_study import mfpt_montecarlo
from rimless.gait.basin import basin_slice
from rimless.gait.fixedpoint import find_fixed_point
from rimless.gait.mfpt import mfpt_markov
from rimless.gait.returnmap import ReturnMap
from rimless.params import make_config
from rimless.sim.integrator import METHODS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--grid", type=int, default=100, help="basin cells per axis")
    ap.add_argument("--sigma", type=float, default=8.0, help="MFPT disturbance [N m]")
    ap.add_argument("--integrator", choices=METHODS, default=None,
                    help="sim.integrator of every walk (default: the configuration's)")
    args = ap.parse_args()
    sim = {} if args.integrator is None else {"sim.integrator": args.integrator}
    out: dict = {"loadavg_start": os.getloadavg()[0], "workers": args.workers,
                 "integrator": make_config("paper-2d", sim).sim.integrator}

    nmpc = make_config("paper-2d", {"controller": "nmpc", **sim})
    ReturnMap(nmpc)  # compile (or load from the disk cache) once, as any second run does
    t = time.perf_counter()
    rm = ReturnMap(nmpc)
    t_build = time.perf_counter() - t
    fp = find_fixed_point(rm)
    out["nmpc_fixed_point"] = {"build_s": t_build, "newton_s": fp.wall_s,
                               "total_s": t_build + fp.wall_s, "iterations": fp.iterations,
                               "residual": fp.residual, "spectral_radius": fp.spectral_radius}

    ozc = make_config("paper-2d", {"controller": "ozc", **sim})
    fp_ozc = find_fixed_point(ozc)
    b = basin_slice(ozc, fp_ozc, n=(args.grid, args.grid), workers=args.workers)
    out["ozc_basin"] = {"grid": args.grid, "wall_s": b.wall_s,
                        "converged_fraction": b.converged_fraction,
                        "cells_per_s": args.grid ** 2 / b.wall_s}

    retuned = make_config("paper-2d", {"controller": "ozc", "ozc.kp": 100.0, "ozc.kd": 15.0,
                                       **sim})
    fp_r = find_fixed_point(retuned)
    t = time.perf_counter()
    radii = (1.0, 0.7, 0.5)
    r = mfpt_markov(retuned, fp_r, args.sigma, radii=radii, workers=args.workers)
    t_chain = time.perf_counter() - t
    steps = [m["mfpt_steps"] for m in r.mesh]
    changes = [abs(b - a) / b for a, b in zip(steps, steps[1:], strict=False)
               if a is not None and b]
    mc = mfpt_montecarlo(retuned, fp_r, args.sigma, walks=200, workers=args.workers,
                         rel_tol=0.05)
    inside = mc.interval[0] <= steps[-1] <= mc.interval[1] if steps[-1] else False
    out["mfpt"] = {"controller": "ozc retuned (Kp 100, Kd 15)", "sigma": args.sigma,
                   "radii": list(radii), "mfpt_by_mesh": steps,
                   "states_by_mesh": [m["states"] for m in r.mesh],
                   "wall_by_mesh_s": [m["wall_s"] for m in r.mesh],
                   "relative_change_by_refinement": changes, "chain_wall_s": t_chain,
                   "chain_inside_montecarlo_interval": inside,
                   "chain": r.to_json(), "montecarlo": mc.to_json()}
    out["loadavg_end"] = os.getloadavg()[0]
    out["targets"] = {
        "nmpc_fixed_point_under_2s": out["nmpc_fixed_point"]["total_s"] < 2.0,
        "basin_100_under_60s": args.grid >= 100 and b.wall_s < 60.0,
        "mfpt_converged_5pct_under_10s": bool(mc.detail.get("converged")) and mc.wall_s < 10.0,
        "chain_converged_5pct": bool(changes) and changes[-1] < 0.05}
    if args.json:
        print(json.dumps(out, default=lambda v: None if isinstance(v, float) and
                         not math.isfinite(v) else v))
        return
    f = out["nmpc_fixed_point"]
    print(f"NMPC fixed point: build {f['build_s']:.2f} s + Newton {f['newton_s']:.2f} s "
          f"({f['iterations']} iterations, residual {f['residual']:.1e}), spectral radius "
          f"{f['spectral_radius']:.4f}")
    print(f"OZC basin {args.grid} x {args.grid}: {b.wall_s:.1f} s on {args.workers} workers "
          f"({out['ozc_basin']['cells_per_s']:.0f} cells/s), converged fraction "
          f"{b.converged_fraction:.3f}")
    m = out["mfpt"]
    print(f"MFPT ({m['controller']}, sigma {args.sigma:g} N m): Monte Carlo "
          f"{mc.mfpt_steps:.2f} steps, 95% CI {mc.interval[0]:.2f}-{mc.interval[1]:.2f} "
          f"(half-width {100 * mc.detail['rel_half_width']:.1f}%, {mc.detail['walks']} walks in "
          f"rounds {mc.detail['rounds']}), {mc.wall_s:.1f} s; chain {m['mfpt_by_mesh']} "
          f"steps at radii {list(radii)} ({m['states_by_mesh']} states), last change "
          f"{changes[-1] if changes else float('nan'):.3f}, {t_chain:.0f} s, finest mesh "
          f"{'inside' if inside else 'outside'} the Monte Carlo interval")
    fp_keys = ("specific_resistance_whole_walks", "work_to_failure_J", "distance_to_failure_m")
    print("first-passage values (SR of whole walks, J and m per failure): chain "
          + ", ".join(f"{r.detail[k]:.4g}" for k in fp_keys) + "; Monte Carlo "
          + ", ".join(f"{mc.detail[k]:.4g}" for k in fp_keys))
    print(f"integrator {out['integrator']}; load average {out['loadavg_start']:.2f} -> "
          f"{out['loadavg_end']:.2f}; targets: {out['targets']}")


if __name__ == "__main__":
    main()
