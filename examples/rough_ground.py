"""SR and survival of the 2D walker on rough ground against the roughness (docs/rough-ground.md).

Runs the sweep of ``examples/sweeps/rough_ground.toml`` (roughness 0-30 mm, 50 terrains, OZC
with the paper's gains, OZC retuned to Kp = 100, Kd = 15, C/GMRES NMPC at R = 0.045; 20 steps,
no disturbance) through :func:`rimless.experiments.engine.run_sweep` on the native path, and
writes the figure and its numbers:

    .venv/bin/python examples/rough_ground.py --out docs/img/fig_rough_ground.png --workers 2

Survival is the fraction of walks that end "ok" (20 steps) with its Wilson 95% interval; SR
is the mean over the walks that survived with its t 95% interval (a walk that stalls or falls
has no steady SR).  The sweep directory (``--sweep``, resumable) keeps every run's row.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from rimless.experiments.engine import read_runs, run_sweep
from rimless.experiments.spec import expand, load_spec
from rimless.experiments.stats import mean_ci
from rimless.native import native_enabled, native_supported
from rimless.params import make_config

SPEC = Path(__file__).parent / "sweeps" / "rough_ground.toml"


def label(row: dict) -> str:
    if row["controller"] == "nmpc":
        return f"NMPC (R = {row['nmpc.R']:g})"
    if row["ozc.kp"] == 5000.0:
        return "OZC (paper gains)"
    return f"OZC retuned (Kp = {row['ozc.kp']:g}, Kd = {row['ozc.kd']:g})"


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a proportion k / n."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def table(rows: list[dict]) -> list[dict]:
    groups: dict[tuple[str, float], list[dict]] = {}
    for r in rows:
        groups.setdefault((label(r), float(r["ground.roughness"])), []).append(r)
    out = []
    for (name, rough), rs in sorted(groups.items()):
        ok = [r for r in rs if r["status"] == "ok"]
        lo, hi = wilson(len(ok), len(rs))
        sr = mean_ci(r["specific_resistance"] for r in ok)
        out.append({"controller": name, "roughness_mm": 1e3 * rough, "terrains": len(rs),
                    "ok": len(ok), "survival": len(ok) / len(rs), "survival_lo": lo,
                    "survival_hi": hi, "sr_mean": sr.mean, "sr_lo": sr.lo, "sr_hi": sr.hi,
                    "stalled": sum(r["status"] == "stalled" for r in rs),
                    "fell": sum(r["status"] == "fell" for r in rs)})
    return out


def draw(tab: list[dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_sr, ax_ok) = plt.subplots(1, 2, figsize=(10, 4))
    names = list(dict.fromkeys(t["controller"] for t in tab))
    for i, name in enumerate(names):
        ts = [t for t in tab if t["controller"] == name]
        x = np.array([t["roughness_mm"] for t in ts]) + (i - 1) * 0.25  # side by side
        sr = np.array([t["sr_mean"] for t in ts])
        err = np.array([[t["sr_mean"] - t["sr_lo"], t["sr_hi"] - t["sr_mean"]] for t in ts]).T
        ax_sr.errorbar(x, sr, yerr=np.nan_to_num(err), marker="o", capsize=3, label=name)
        s = np.array([t["survival"] for t in ts])
        serr = np.array([[t["survival"] - t["survival_lo"], t["survival_hi"] - t["survival"]]
                         for t in ts]).T
        ax_ok.errorbar(x, s, yerr=serr, marker="o", capsize=3, label=name)
    n = tab[0]["terrains"]
    ax_sr.set(xlabel="roughness, std of the per-step height change [mm]",
              ylabel="specific resistance (walks that survived)",
              title=f"SR, mean and 95% CI ({n} terrains)")
    ax_ok.set(xlabel="roughness, std of the per-step height change [mm]",
              ylabel="fraction of walks ok (20 steps)", ylim=(-0.05, 1.05),
              title="survival, Wilson 95% CI")
    for ax in (ax_sr, ax_ok):
        ax.grid(alpha=0.3)
    ax_ok.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("fig_rough_ground.png"))
    ap.add_argument("--sweep", type=Path, default=Path("sweeps/rough_ground"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    if not (native_enabled() and native_supported(make_config("paper-2d"))):
        print("rough_ground: the native walk is not available (RIMLESS_NATIVE or no compiler)",
              file=sys.stderr)
        return 1
    runs = expand(load_spec(SPEC))
    start = time.perf_counter()
    res = run_sweep(runs, args.sweep, workers=args.workers, resume=True, progress=False,
                    label="rough ground")
    wall = time.perf_counter() - start
    ids = {r.id for r in runs}
    rows = [r for r in read_runs(args.sweep) if r["id"] in ids]
    tab = table(rows)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    draw(tab, args.out)
    csv_path = args.out.with_suffix(".csv")
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(tab[0]))
        w.writeheader()
        w.writerows(tab)
    print(f"rough_ground: {len(rows)} walks ({res.n_done} run now) in {wall:.1f} s -> "
          f"{args.out}, {csv_path}")
    for t in tab:
        print(f"  {t['controller']:<36} {t['roughness_mm']:5.1f} mm  ok {t['ok']:2d}/"
              f"{t['terrains']}  SR {t['sr_mean']:.4f} [{t['sr_lo']:.4f}, {t['sr_hi']:.4f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
