"""Profile of the simulation core of a 20-step native walk, and SR against the RK4 substep.

    .venv/bin/python benchmarks/bench_walk_core.py [--repeats 30] [--seeds 3] [--json-out F]

Part 1 (profile, paper-2d preset, controllers nmpc and ozc, no disturbance): median over
``--repeats`` of

* ``run``: ``NativeProgram.run`` (what ``rimless bench`` times: the plan, the disturbance
  rows, the native call, the Trajectory),
* ``native call``: ``rl_native_walk`` alone (the plan made once),
* the controller's sample: the sum of the walk's ``update_s`` (``clock_gettime`` around
  ``rl_nw_ctrl``, measured by the production driver itself),
* counts and times from an *instrumented copy of driver.c* built only for this benchmark (the
  same generated functions and flags, counters and ``clock_gettime`` pairs around every call
  of the generated step, guard, checks, impact and controller functions): step calls (of which
  in Brent's method), RK4 steps (step calls x substeps per call), guard evaluations (one per
  step call, the step returns the guard, plus the stand-alone guard calls), checks calls, time
  in the step and the time per RK4 step.  The clock pairs cost about 2 x 20 ns per call; the
  instrumented native call is printed next to the plain one so the overhead shows.

Part 2 (SR against the substep): for ``sim.substep`` in 1e-4 (the reference), 5e-4 (the
default), 1e-3, 1.25e-3, 2.5e-3, 5e-3 (``--set sim.substep=...``, a code-shaping setting: one
program each), NMPC and OZC, undisturbed (seed 0) and at the paper's calibrated disturbance
(sigma = 2.733 N m at contact and hip, README "Paper versus ours"; seeds 1..``--seeds``):
median walk time (``run``) and the relative SR difference against substep 1e-4 and against
5e-4 (the largest over the seeds).  Every figure of one table comes from one run of this
script; the machine may be shared, so compare ratios.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import time
from typing import Any

import numpy as np

from rimless.codegen import compile_library
from rimless.experiments.bench import _timed
from rimless.native.walk import NativeProgram, _c_source, native_flags, program
from rimless.params import make_config
from rimless.sim.integrator import DEFAULT_SUBSTEP

SIGMA = 2.733  # N m, the calibrated sigma (README, "Paper versus ours")
SUBSTEPS = (1e-4, 5e-4, 1e-3, 1.25e-3, 2.5e-3, 5e-3)

# -- the instrumented copy of driver.c --------------------------------------------------------
_PRELUDE = r"""
#include <time.h>
static long long nwb_n[8];   /* step, brent step, guard, checks, impact, ctrl, guard_at, state_at */
static int nwb_in_brent;
static double nwb_s[8];
static double nwb_clock(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}
#define NWB(k, call) do { double nwb_t0 = nwb_clock(); call; nwb_s[k] += nwb_clock() - nwb_t0; \
                          nwb_n[k]++; if ((k) == 0 && nwb_in_brent) nwb_n[1]++; } while (0)
void rl_bench_read(long long *n, double *s, int reset) {
  for (int i = 0; i < 8; ++i) { n[i] = nwb_n[i]; s[i] = nwb_s[i];
                                if (reset) { nwb_n[i] = 0; nwb_s[i] = 0.0; } }
}
"""
#: rl_brentq (brentq.c) renamed, and a wrapper that flags the step calls made inside it
_BRENT_WRAP = r"""
static double rl_brentq(rl_brent_fn f, void *ctx, double xa, double xb, double xtol,
                        double rtol, int iter, int *status, double *bad_x) {
  nwb_in_brent = 1;
  double r = rl_brentq_plain(f, ctx, xa, xb, xtol, rtol, iter, status, bad_x);
  nwb_in_brent = 0;
  return r;
}
"""
_EDITS = [
    ("  if (rl_nw_step(m->arg, m->res, m->iw, m->w, 0)) *err = NW_ERR_EVAL;",
     "  int rc_; NWB(0, rc_ = rl_nw_step(m->arg, m->res, m->iw, m->w, 0));\n"
     "  if (rc_) *err = NW_ERR_EVAL;"),
    ("  rl_nw_guard(m->arg, m->res, m->iw, m->w, 0);",
     "  NWB(2, rl_nw_guard(m->arg, m->res, m->iw, m->w, 0));"),
    ("  rl_nw_guard_at(m->arg, m->res, m->iw, m->w, 0);",
     "  NWB(6, rl_nw_guard_at(m->arg, m->res, m->iw, m->w, 0));"),
    ("  rl_nw_state_at(m->arg, m->res, m->iw, m->w, 0);",
     "  NWB(7, rl_nw_state_at(m->arg, m->res, m->iw, m->w, 0));"),
    ("  rl_nw_checks(m->arg, m->res, m->iw, m->w, 0);",
     "  NWB(3, rl_nw_checks(m->arg, m->res, m->iw, m->w, 0));"),
    ("  rl_nw_impact(m->arg, m->res, m->iw, m->w, 0);",
     "  NWB(4, rl_nw_impact(m->arg, m->res, m->iw, m->w, 0));"),
    ("        if (rl_nw_ctrl(m.arg, m.res, m.iw, m.w, 0)) { rc = NW_ERR_EVAL; goto done; }",
     "        int rc_c; NWB(5, rc_c = rl_nw_ctrl(m.arg, m.res, m.iw, m.w, 0));\n"
     "        if (rc_c) { rc = NW_ERR_EVAL; goto done; }"),
]


def with_driver(prog: NativeProgram, driver: str, instrument: bool = False
                ) -> tuple[NativeProgram, Any]:
    """A shallow copy of ``prog`` whose exact-impact library is built from the C source
    ``driver`` (loop.c and driver.c's text), instrumented or not."""
    if not instrument:
        head = "".join(f"#define {k} {v}\n" for k, v in prog._defines[True].items())
        return _with_library(prog, head + _c_source("brentq.c") + driver)
    return instrumented(prog, driver)


def _with_library(prog: NativeProgram, source: str) -> tuple[NativeProgram, Any]:
    """A shallow copy of ``prog`` whose exact-impact library is built from ``source``."""
    lib = compile_library(prog._functions, extra_source="\n" + source,
                          extra_flags=native_flags())
    lib.rl_native_walk.restype = ctypes.c_int
    lib.rl_native_walk.argtypes = None
    copy = object.__new__(NativeProgram)
    copy.__dict__.update(prog.__dict__)
    copy._libs = {True: lib}
    return copy, lib


def instrumented(prog: NativeProgram, src: str | None = None) -> tuple[NativeProgram, Any]:
    """A shallow copy of ``prog`` whose exact-impact library is the instrumented driver."""
    src = _c_source("loop.c") + _c_source("driver.c") if src is None else src
    for old, new in _EDITS:
        if src.count(old) > 1 or (src.count(old) == 0 and "_at(" not in old):
            raise RuntimeError(f"loop.c, driver.c changed: cannot instrument {old.strip()!r}")
        src = src.replace(old, new)
    brent = _c_source("brentq.c")
    if brent.count("static double rl_brentq(") != 1:
        raise RuntimeError("brentq.c changed: cannot instrument rl_brentq")
    brent = brent.replace("static double rl_brentq(", "static double rl_brentq_plain(")
    head = "".join(f"#define {k} {v}\n" for k, v in prog._defines[True].items())
    return _with_library(prog, head + _PRELUDE + brent + _BRENT_WRAP + src)


def _sr(traj: Any) -> float:
    s = traj.summary()
    return float(s["specific_resistance"]) if s["status"] == "ok" else float("nan")


def profile(controller: str, repeats: int, integrator: str = "dop853") -> dict[str, Any]:
    cfg = make_config("paper-2d", {"controller": controller, "sim.integrator": integrator})
    prog = program(cfg)
    prog.library()
    prog.run(cfg)
    run_s, traj = _timed(lambda: prog.run(cfg), repeats)
    plan = prog._plan(cfg)
    dist = prog._disturbance(cfg.sim, min(plan.n_dist, 4096))
    call_s, (_, bufs) = _timed(lambda: prog._walk(plan, dist, cfg.sim.seed), repeats)
    upd = np.asarray(traj.update_s, float)
    ctrl_s = float(np.nansum(upd))
    # the instrumented copy
    iprog, lib = instrumented(prog)
    iplan = iprog._plan(cfg)
    n, s = np.zeros(8, np.int64), np.zeros(8)
    lib.rl_bench_read(n.ctypes.data_as(ctypes.c_void_p), s.ctypes.data_as(ctypes.c_void_p), 1)
    calls, per = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, ib = iprog._walk(iplan, dist, cfg.sim.seed)
        calls.append(time.perf_counter() - t0)
        lib.rl_bench_read(n.ctypes.data_as(ctypes.c_void_p),
                          s.ctypes.data_as(ctypes.c_void_p), 1)
        per.append((n.copy(), s.copy()))
    counts = per[0][0]
    if any(not np.array_equal(p[0], counts) for p in per):
        raise RuntimeError("instrumented walks differ in their counts")
    if not np.array_equal(ib.rows["x"][:ib.counts[0]], bufs.rows["x"][:bufs.counts[0]]):
        raise RuntimeError("the instrumented walk differs from the plain one")
    sec = np.median(np.array([p[1] for p in per]), axis=0)
    substep = cfg.sim.substep or DEFAULT_SUBSTEP[cfg.sim.integrator]
    n_sub = int(np.ceil(min(prog.period, cfg.sim.disturbance_dt) / substep - 1e-9))
    rk4 = int(counts[0]) * n_sub
    return {
        "controller": controller, "integrator": integrator, "sr": _sr(traj),
        "run_ms": run_s * 1e3,
        "native_call_ms": call_s * 1e3, "instrumented_call_ms": float(np.median(calls)) * 1e3,
        "ctrl_ms_update_s": ctrl_s * 1e3, "ctrl_ms_instr": sec[5] * 1e3,
        "samples": int(counts[5]), "impacts": int(counts[4]),
        "step_calls": int(counts[0]), "brent_step_calls": int(counts[1]),
        "substeps_per_call": n_sub, "rk4_steps": rk4,
        "guard_evals": int(counts[0] + counts[2]), "checks_calls": int(counts[3]),
        "guard_at_calls": int(counts[6]), "state_at_calls": int(counts[7]),
        "dense_ms": (sec[6] + sec[7]) * 1e3,
        "step_ms": sec[0] * 1e3, "checks_ms": sec[3] * 1e3, "guard_ms": sec[2] * 1e3,
        "impact_ms": sec[4] * 1e3, "ns_per_rk4_step": sec[0] / rk4 * 1e9,
        "us_per_ctrl_sample": sec[5] / max(counts[5], 1) * 1e6,
    }


def compare_driver(path: str, repeats: int) -> list[dict[str, Any]]:
    """The production driver.c against the one at ``path``, both built here and called
    alternately in this process (same plan, same disturbance): median native call of each and
    the ratio, and whether the walks are identical to the bit."""
    with open(path) as fh:
        other = fh.read()
    out = []
    for controller in ("nmpc", "ozc"):
        cfg = make_config("paper-2d", {"controller": controller})
        prog = program(cfg)
        prog.library()
        progs = {"this driver.c": prog, path: with_driver(prog, other)[0]}
        plan = {k: p._plan(cfg) for k, p in progs.items()}
        dist = prog._disturbance(cfg.sim, min(plan["this driver.c"].n_dist, 4096))
        times: dict[str, list[float]] = {k: [] for k in progs}
        rows = {}
        for _ in range(repeats):
            for k, p in progs.items():
                t0 = time.perf_counter()
                _, b = p._walk(plan[k], dist, cfg.sim.seed)
                times[k].append(time.perf_counter() - t0)
                n = int(b.counts[0])
                rows[k] = [b.rows[f][:n].copy() for f in ("t", "x", "u", "e", "hub")]
        a, b = (rows[k] for k in progs)
        same = all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
        med = {k: float(np.median(v)) * 1e3 for k, v in times.items()}
        out.append({"controller": controller, "native_call_ms": med,
                    "ratio_this_over_other": med["this driver.c"] / med[path],
                    "identical": same})
    return out


def substep_table(repeats: int, seeds: int) -> list[dict[str, Any]]:
    cases = [(c, 0.0, 0) for c in ("nmpc", "ozc")]
    cases += [(c, SIGMA, k) for c in ("nmpc", "ozc") for k in range(1, seeds + 1)]
    sr: dict[tuple, float] = {}
    ms: dict[tuple, float] = {}
    status: dict[tuple, str] = {}
    for h in SUBSTEPS:
        for c, sigma, seed in cases:
            cfg = make_config("paper-2d", {"controller": c, "sim.substep": h,
                                           "sim.disturbance_std_contact": sigma,
                                           "sim.disturbance_std_hip": sigma, "sim.seed": seed})
            prog = program(cfg)
            prog.library()
            prog.run(cfg)
            t, traj = _timed(lambda cfg=cfg, prog=prog: prog.run(cfg),
                                   repeats if sigma == 0 or seed == 1 else max(3, repeats // 5))
            sr[(h, c, sigma, seed)] = _sr(traj)
            ms[(h, c, sigma, seed)] = t * 1e3
            status[(h, c, sigma, seed)] = traj.status.value
    rows = []
    for h in SUBSTEPS:
        for c in ("nmpc", "ozc"):
            for sigma in (0.0, SIGMA):
                keys = [k for k in sr if k[0] == h and k[1] == c and k[2] == sigma]

                def rel(ref_h: float, keys=keys) -> float:
                    d = [abs(sr[k] / sr[(ref_h, *k[1:])] - 1.0) for k in keys]
                    return float(np.max(d))
                rows.append({"substep": h, "controller": c, "sigma": sigma,
                             "seeds": [k[3] for k in keys],
                             "walk_ms": float(np.median([ms[k] for k in keys])),
                             "sr": [sr[k] for k in keys],
                             "status": sorted({status[k] for k in keys}),
                             "rel_vs_1e-4": rel(1e-4), "rel_vs_5e-4": rel(5e-4)})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--skip-table", action="store_true")
    ap.add_argument("--json-out", default=None)
    ap.add_argument("--integrators", default="dop853,rk4",
                    help="the profile's integrators, comma-separated")
    ap.add_argument("--compare-driver", default=None, metavar="DRIVER_C",
                    help="also time this driver.c against the package's, alternately")
    a = ap.parse_args()
    out: dict[str, Any] = {"load_avg_1m_start": os.getloadavg()[0], "flags": native_flags()}
    print(f"load {out['load_avg_1m_start']:.2f}; native flags {' '.join(native_flags())}")
    out["profile"] = [profile(c, a.repeats, m) for m in a.integrators.split(",")
                      for c in ("nmpc", "ozc")]
    print("\n== 20-step walk, paper-2d, no disturbance (medians of", a.repeats, "walks)")
    for p in out["profile"]:
        other = (p["instrumented_call_ms"] - p["step_ms"] - p["ctrl_ms_instr"] - p["checks_ms"]
                 - p["guard_ms"] - p["impact_ms"] - p["dense_ms"])
        print(f"{p['integrator']} {p['controller']:5s} run {p['run_ms']:.3f} ms | native call "
              f"{p['native_call_ms']:.3f} ms (instrumented {p['instrumented_call_ms']:.3f}) | "
              f"controller {p['ctrl_ms_update_s']:.3f} ms ({p['samples']} samples, "
              f"{p['us_per_ctrl_sample']:.3f} us each) | step {p['step_ms']:.3f} ms "
              f"({p['step_calls']} calls, {p['brent_step_calls']} in Brent, "
              f"{p['substeps_per_call']} method steps each = {p['rk4_steps']} steps, "
              f"{p['ns_per_rk4_step']:.1f} ns per step) | dense output "
              f"{p['guard_at_calls']} guard_at + {p['state_at_calls']} state_at calls "
              f"{p['dense_ms']:.3f} ms | guard evaluations "
              f"{p['guard_evals']} | checks {p['checks_calls']} calls {p['checks_ms']:.3f} ms"
              f" | impacts {p['impacts']} ({p['impact_ms']:.3f} ms) | rest of the native "
              f"call (instrumented: loop, rows, Brent, clocks) {other:.3f} ms | Python around it "
              f"{p['run_ms'] - p['native_call_ms']:.3f}"
              f" ms | SR {p['sr']!r}")
    if a.compare_driver:
        out["compare"] = compare_driver(a.compare_driver, a.repeats * 5)
        print(f"\n== native call, this driver.c against {a.compare_driver} (alternating, "
              f"{a.repeats * 5} walks each)")
        for r in out["compare"]:
            med = " | ".join(f"{k}: {v:.3f} ms" for k, v in r["native_call_ms"].items())
            print(f"{r['controller']:5s} {med} | ratio {r['ratio_this_over_other']:.3f} | "
                  f"{'identical walks' if r['identical'] else 'WALKS DIFFER'}")
    if not a.skip_table:
        out["substeps"] = substep_table(a.repeats, a.seeds)
        print(f"\n== substep table (SR rel. diff: largest over the seeds; disturbed sigma = "
              f"{SIGMA} N m, seeds 1..{a.seeds})")
        print("| substep | RK4/interval | controller | sigma | walk [ms] | SR (first seed) | "
              "rel vs 1e-4 | rel vs 5e-4 | status |")
        print("| ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- |")
        for r in out["substeps"]:
            n_sub = int(np.ceil(5e-3 / r["substep"] - 1e-9))
            print(f"| {r['substep']:g} | {n_sub} | {r['controller']} | {r['sigma']:g} | "
                  f"{r['walk_ms']:.3f} | {r['sr'][0]:.8f} | {r['rel_vs_1e-4']:.2e} | "
                  f"{r['rel_vs_5e-4']:.2e} | {','.join(r['status'])} |")
    out["load_avg_1m_end"] = os.getloadavg()[0]
    print(f"\nload at the end {out['load_avg_1m_end']:.2f}")
    if a.json_out:
        with open(a.json_out, "w") as fh:
            json.dump(out, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
