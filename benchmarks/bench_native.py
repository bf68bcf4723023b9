"""Benchmark of the native fast path: what ``rimless bench`` prints, with the 1000-walk
Monte Carlo of the speed targets.

    .venv/bin/python benchmarks/bench_native.py [--mc-runs 1000] [--json-out FILE]

Prints the human-readable report on stderr and the JSON object on stdout.  Results recorded in
benchmarks/RESULTS.md.  The machine may be shared: the figures are medians, and the ratios
between figures of the same run are the numbers to compare.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rimless.experiments.bench import BenchSettings, format_report, run_bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mc-runs", type=int, default=1000)
    ap.add_argument("--native-repeats", type=int, default=20)
    ap.add_argument("--python-repeats", type=int, default=3)
    ap.add_argument("--ipopt-repeats", type=int, default=1)
    ap.add_argument("--sigma", type=float, default=1.0)
    ap.add_argument("--json-out", type=Path, default=None)
    a = ap.parse_args()
    res = run_bench(BenchSettings(mc_runs=a.mc_runs, native_repeats=a.native_repeats,
                                  python_repeats=a.python_repeats, ipopt_repeats=a.ipopt_repeats,
                                  sigma=a.sigma),
                    log=lambda m: print(f"bench: {m}", file=sys.stderr, flush=True))
    print(format_report(res), file=sys.stderr)
    text = json.dumps(res, indent=1)
    if a.json_out is not None:
        a.json_out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":  # the Monte Carlo starts worker processes (spawn)
    main()
