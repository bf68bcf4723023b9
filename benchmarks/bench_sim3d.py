"""Speed of the 3D walk (the real-time factors of the README's speed table).

For each controller (``ozc``, ``nmpc`` with the 3D start fix of
:data:`rimless.experiments.paper3d.NMPC_3D_OVERRIDES`) and terrain (flat, 1): a 20 s walk,
``repeats`` times after one warm-up (which builds the controller's compiled code); reported:
the loop's simulated seconds per wall second (median), the set-up time (world and controller),
and the same walk in the 2D hybrid simulator for the 3D/2D wall-time ratio.  Also the bare cost
of ``mj_step`` on flat ground and on the heightfield.  One process, one core.

    .venv/bin/python benchmarks/bench_sim3d.py [--repeats 3] [--json]

Target: at least 20x real time.

Recorded (2 shared cores, load average 4.5 from other jobs, ``--repeats 3``)::

    ozc   flat  ok   45.2x real time (loop),  44.0x with set-up 13 ms; 3D 0.45 s vs 2D 1.84 s
    ozc   1     ok   42.5x real time (loop),  38.5x with set-up 56 ms; 3D 0.52 s vs 2D 1.33 s
    nmpc  flat  ok   62.0x real time (loop),  59.8x with set-up 13 ms; 3D 0.33 s vs 2D 0.29 s
    nmpc  1     ok   52.8x real time (loop),  47.3x with set-up 47 ms; 3D 0.42 s vs 2D 0.31 s
    mj_step: flat 7.1 us, heightfield 32.7 us

OZC is updated every 1 ms (every physics step), NMPC every 10 ms: the loop's Python per step
(estimator, bookkeeping) and the controller call cost more than ``mj_step`` on flat ground; on
the heightfield each foot sphere makes several contacts and ``mj_step`` is 4-5 times dearer.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np

import rimless.sim3d  # noqa: F401  (MUJOCO_GL before mujoco)
from rimless.experiments.paper3d import NMPC_3D_OVERRIDES
from rimless.params import make_config
from rimless.sim import simulate
from rimless.sim3d.builder import build_robot
from rimless.sim3d.loop import initial_state, run_walk3d


def mj_step_us(terrain: str, n: int = 3000) -> float:
    import mujoco

    cfg = make_config("paper-3d", {"terrain": terrain})
    rb = build_robot(cfg)
    d = mujoco.MjData(rb.model)
    initial_state(rb, d, np.asarray(cfg.sim.x0))
    t = time.perf_counter()
    for _ in range(n):
        mujoco.mj_step(rb.model, d)
    return (time.perf_counter() - t) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out: dict = {"mj_step_us": {t: mj_step_us(t) for t in ("flat", "1")}, "walks": []}
    for ctrl in ("ozc", "nmpc"):
        extra = NMPC_3D_OVERRIDES if ctrl == "nmpc" else {}
        for terrain in ("flat", "1"):
            cfg = make_config("paper-3d", {"controller": ctrl, "terrain": terrain, **extra})
            run_walk3d(cfg)  # warm-up
            rt, setup, wall3, status = [], [], [], ""
            for _ in range(args.repeats):
                tr = run_walk3d(cfg)
                rt.append(tr.metadata["realtime_factor"])
                setup.append(tr.metadata["setup_s"])
                wall3.append(tr.metadata["wall_s"])
                status = tr.status
            simulate(cfg)  # warm-up
            wall2 = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                s2 = simulate(cfg)
                wall2.append(time.perf_counter() - t)
            row = {"controller": ctrl, "terrain": terrain, "status": status,
                   "realtime_factor": statistics.median(rt),
                   "realtime_factor_with_setup": 20.0 / statistics.median(wall3),
                   "setup_s": statistics.median(setup), "wall_3d_s": statistics.median(wall3),
                   "wall_2d_s": statistics.median(wall2),
                   "wall_ratio_3d_over_2d": statistics.median(wall3) / statistics.median(wall2),
                   "status_2d": s2.status}
            out["walks"].append(row)
            if not args.json:
                print(f"{ctrl:5s} {terrain:5s} {status:5s} {row['realtime_factor']:6.1f}x real "
                      f"time (loop), {row['realtime_factor_with_setup']:6.1f}x with set-up "
                      f"{row['setup_s'] * 1e3:.0f} ms; 3D {row['wall_3d_s']:.2f} s vs 2D "
                      f"{row['wall_2d_s']:.2f} s ({row['wall_ratio_3d_over_2d']:.2f}x)",
                      file=sys.stderr)
    if not args.json:
        print(f"mj_step: flat {out['mj_step_us']['flat']:.1f} us, heightfield "
              f"{out['mj_step_us']['1']:.1f} us", file=sys.stderr)
    else:
        sys.stdout.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
