"""Native sweep over six NMPC input weights R: per-run wall time, and how many native programs
were built.

    .venv/bin/python benchmarks/bench_program_cache.py [--json]

R is a run-time parameter of the generated C/GMRES update (it enters the compiled code as an
argument, not as a constant), so a sweep over R needs one native program.  The script runs the
same six 20-step NMPC walks (paper-2d, no disturbance) serially through the sweep engine in a
fresh process (the compiled library is taken from the disk cache when it is there, as in any
sweep after the first) and prints the median per-run wall time and the number of programs built.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time

R_VALUES = (0.01, 0.02, 0.045, 0.1, 0.5, 1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--warm", action="store_true", help="only fill the disk cache")
    args = ap.parse_args()
    import rimless.native.walk as nw
    from rimless.experiments.engine import read_runs, run_sweep
    from rimless.experiments.spec import runs_from_overrides

    built = []
    init = nw.NativeProgram.__init__

    def counting_init(self, *a, **k):
        built.append(1)
        init(self, *a, **k)

    nw.NativeProgram.__init__ = counting_init
    if not args.warm:
        # compile into the disk cache in another process, so that this one starts cold in
        # memory, as a new sweep worker does
        subprocess.run([sys.executable, __file__, "--warm"], check=True)
    runs = runs_from_overrides([{"controller": "nmpc", "nmpc.R": r} for r in R_VALUES])
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run_sweep(runs, d + "/s", progress=False)
        total = time.perf_counter() - t0
        rows = read_runs(d + "/s")
    if args.warm:
        return
    walls = [r["wall_s"] for r in rows]
    out = {"runs": len(rows), "programs_built": len(built),
           "per_run_wall_s_median": statistics.median(walls),
           "per_run_wall_s_mean": statistics.fmean(walls),
           "sweep_wall_s": total,
           "statuses": sorted({r["status"] for r in rows})}
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:24s} {v}")


if __name__ == "__main__":
    main()
