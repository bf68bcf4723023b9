"""Sweep engine throughput: runs per second of 20-step walks, serial and on 2 Dask workers.

    .venv/bin/python benchmarks/bench_sweep.py [--runs 24] [--controllers ozc nmpc] [--json]

For each controller the same disturbed runs (sigma = 2.7 N m, distinct seeds) are swept
serially in this process and on a 2-process LocalCluster.  "dask" is measured on a cluster that
is already up (the rate a long sweep sees); "dask incl. start" adds the LocalCluster start-up,
which a short sweep pays once.  The 1-2 s first-run cost of building the model in each process
(CasADi, compiled libraries from the disk cache) is included in every rate.  The machine's load
average is printed too: the rates are only comparable on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=24, help="runs per controller and executor")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--controllers", nargs="+", default=["ozc", "nmpc"])
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = ap.parse_args()

    from distributed import Client, LocalCluster

    from rimless.experiments.engine import run_sweep
    from rimless.experiments.spec import _known_controllers, runs_from_overrides

    known = _known_controllers()
    results: dict[str, dict[str, float]] = {}
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
        startup = time.perf_counter() - t0
        try:
            for ctrl in args.controllers:
                if ctrl not in known:
                    print(f"skip {ctrl}: not registered", file=sys.stderr)
                    continue
                runs = runs_from_overrides(
                    [{"controller": ctrl, "sim.steps": args.steps, "disturbance_std": 2.7}],
                    list(range(1, args.runs + 1)))
                serial = run_sweep(runs, Path(tmp) / f"{ctrl}-serial", progress=False)
                dask = run_sweep(runs, Path(tmp) / f"{ctrl}-dask", client=client,
                                 progress=False)
                results[ctrl] = {
                    "runs": len(runs), "serial_runs_per_s": serial.runs_per_s,
                    "dask2_runs_per_s": dask.runs_per_s,
                    "dask2_incl_start_runs_per_s": len(runs) / (dask.wall_s + startup),
                    "speedup": dask.runs_per_s / serial.runs_per_s,
                    "serial_wall_s": serial.wall_s, "dask2_wall_s": dask.wall_s,
                }
        finally:
            client.close()
            cluster.close()
    out = {"steps": args.steps, "cluster_start_s": startup, "cpus": os.cpu_count(),
           "loadavg_before": load0, "loadavg_after": os.getloadavg()[0], "results": results}
    if args.json:
        print(json.dumps(out))
        return
    print(f"LocalCluster(2) start {startup:.1f} s; load average {load0:.2f} -> "
          f"{out['loadavg_after']:.2f} on {os.cpu_count()} cpus")
    for ctrl, r in results.items():
        print(f"{ctrl:5s} {args.steps}-step walks, {r['runs']} runs: serial "
              f"{r['serial_runs_per_s']:.2f} runs/s, 2 workers {r['dask2_runs_per_s']:.2f} "
              f"runs/s (x{r['speedup']:.2f}; {r['dask2_incl_start_runs_per_s']:.2f} incl. "
              f"cluster start)")


if __name__ == "__main__":
    main()
