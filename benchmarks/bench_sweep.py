"""Sweep engine throughput: runs per second of 20-step walks, serial and on 2 Dask workers.

    .venv/bin/python benchmarks/bench_sweep.py [--controllers ozc nmpc] [--json]

For each simulator path ("python": the event-driven Python simulator, ``RIMLESS_NATIVE=0``;
"native": the one-call C walk of the native fast path where it applies) and each controller, the
same disturbed runs (sigma = 2.7 N m, distinct seeds) are swept serially in this process and on a
2-process LocalCluster.  Each executor first runs a short warm-up sweep (model building and
compiled libraries loaded, native programs compiled into the disk cache), so the rates are the
steady state a long sweep sees; the LocalCluster start-up is reported apart.  Batch sizes are
the engine's automatic ones (about 1 s of work per task).  The machine's load average is
printed too: on 2 cores the rates are only comparable on an otherwise idle machine.

Recorded 2026-12-13 19:03 (2 vCPUs shared with other sessions, load 0.3-1.1), runs/s,
two runs (``--runs-python 40``, 400 native runs):

    path    controller  serial       2 workers    speed-up
    python  ozc         4.43, 5.81   6.81, 10.91  1.54, 1.88
    python  nmpc        5.19, 5.86   10.21, 10.31 1.97, 1.76
    native  ozc         171, 224     308, 314     1.80, 1.40
    native  nmpc        139, 154     225, 243     1.61, 1.58

LocalCluster(2) start-up 0.4-0.6 s.  Earlier runs at load 3-4 (other sessions' jobs) showed
no speed-up at all (x0.8-1.3): two workers need two idle cores.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def _measure(ctrl: str, n: int, steps: int, tmp: Path, client, tag: str) -> dict[str, float]:
    from rimless.experiments.engine import run_sweep
    from rimless.experiments.spec import runs_from_overrides

    def runs(seeds):
        return runs_from_overrides([{"controller": ctrl, "sim.steps": steps,
                                     "disturbance_std": 2.7}], list(seeds))

    warm = runs(range(100_000, 100_004))
    run_sweep(warm, tmp / f"{tag}-{ctrl}-warm-serial", progress=False)
    run_sweep(warm, tmp / f"{tag}-{ctrl}-warm-dask", client=client, progress=False)
    todo = runs(range(1, n + 1))
    serial = run_sweep(todo, tmp / f"{tag}-{ctrl}-serial", progress=False)
    dask = run_sweep(todo, tmp / f"{tag}-{ctrl}-dask", client=client, progress=False)
    return {"runs": n, "serial_runs_per_s": serial.runs_per_s,
            "dask2_runs_per_s": dask.runs_per_s, "speedup": dask.runs_per_s / serial.runs_per_s,
            "serial_wall_s": serial.wall_s, "dask2_wall_s": dask.wall_s,
            "dask2_max_batch": dask.batch_size, "dask2_batches": dask.n_batches,
            "failed": serial.n_failed + dask.n_failed}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-python", type=int, default=24)
    ap.add_argument("--runs-native", type=int, default=400)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--controllers", nargs="+", default=["ozc", "nmpc"])
    ap.add_argument("--modes", nargs="+", default=["python", "native"])
    ap.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    args = ap.parse_args()

    from distributed import Client, LocalCluster

    from rimless.control import available_controllers

    known = available_controllers()
    results: dict[str, dict[str, dict[str, float]]] = {}
    starts: dict[str, float] = {}
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        for mode in args.modes:
            # the workers inherit the environment when the cluster starts
            os.environ["RIMLESS_NATIVE"] = "0" if mode == "python" else "1"
            t0 = time.perf_counter()
            cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
            starts[mode] = time.perf_counter() - t0
            try:
                for ctrl in args.controllers:
                    if ctrl not in known:
                        print(f"skip {ctrl}: not registered", file=sys.stderr)
                        continue
                    n = args.runs_python if mode == "python" else args.runs_native
                    results.setdefault(mode, {})[ctrl] = _measure(ctrl, n, args.steps,
                                                                  Path(tmp), client, mode)
            finally:
                client.close()
                cluster.close()
    out = {"steps": args.steps, "cluster_start_s": starts, "cpus": os.cpu_count(),
           "loadavg_before": load0, "loadavg_after": os.getloadavg()[0], "results": results}
    if args.json:
        print(json.dumps(out))
        return
    print(f"load average {load0:.2f} -> {out['loadavg_after']:.2f} on {os.cpu_count()} cpus; "
          f"LocalCluster(2) start " + ", ".join(f"{k} {v:.1f} s" for k, v in starts.items()))
    for mode, per in results.items():
        for ctrl, r in per.items():
            print(f"{mode:6s} {ctrl:5s} {args.steps}-step walks, {r['runs']} runs: serial "
                  f"{r['serial_runs_per_s']:.2f} runs/s, 2 workers {r['dask2_runs_per_s']:.2f} "
                  f"runs/s (x{r['speedup']:.2f}; batches up to {r['dask2_max_batch']})")


if __name__ == "__main__":
    main()
