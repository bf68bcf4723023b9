"""``rimless bench``: the native fast path's speed figures, all measured in one run on this
machine.

* One C/GMRES update (the paper's problem: 5 states, 1 input, N = 5, kmax = 2): median and p99
  over whole 20-step walks, timed inside the native loop (``clock_gettime`` around the fused
  update), and called from Python (the controller as the Python simulator calls it, and the bare
  solver update on the same recorded states).
* Wall time of a 20-step walk (paper-2d preset) for output-zeroing control, C/GMRES NMPC and
  IPOPT NMPC (``nmpc-ipopt``, Python path only), native and Python, median over repeats, the
  programs built and warmed up first.
* Runs per second of a disturbed NMPC Monte Carlo (20 steps per walk, one seed per walk)
  through the sweep engine with 1 and 2 workers (wall time including the workers' start-up).

Every figure comes with its ratio to the others measured in the same run (``ratios``), because
the machine may be shared: absolute times move with the load, ratios much less.
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from rimless.codegen import find_compiler
from rimless.control import make_controller
from rimless.experiments.engine import dask_client, read_runs, run_sweep
from rimless.experiments.spec import expand, parse_spec
from rimless.model import build_model
from rimless.native import native_supported, program, simulate_native, unsupported_reason
from rimless.native.walk import native_flags
from rimless.params import Config, ParameterError, make_config
from rimless.sim import simulate

__all__ = ["BenchSettings", "machine_info", "run_bench"]

#: The C++ reference implementation of C/GMRES (autogenu, Eigen) on the paper's problem, as
#: quoted for comparison [us]; not measured here.
CPP_REFERENCE_US = 1.45


@dataclass(frozen=True, kw_only=True)
class BenchSettings:
    """What ``rimless bench`` runs.

    Parameters
    ----------
    native_repeats : int
        20-step walks timed per native case (median).
    python_repeats : int
        20-step walks timed per Python case (median).
    ipopt_repeats : int
        20-step IPOPT NMPC walks timed (0: skip).
    mc_runs : int
        Walks of each Monte Carlo sweep (0: skip).
    mc_workers : tuple of int
        Worker counts of the Monte Carlo sweeps.
    sigma : float
        Standard deviation of both disturbance torques of the Monte Carlo [N m] (paper notes 13).
    """

    native_repeats: int = 20
    python_repeats: int = 3
    ipopt_repeats: int = 1
    mc_runs: int = 200
    mc_workers: tuple[int, ...] = (1, 2)
    sigma: float = 1.0

    def __post_init__(self) -> None:
        for name in ("native_repeats", "python_repeats", "ipopt_repeats", "mc_runs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if "native" in name
                                                                    else 0):
                raise ParameterError(f"--{name.replace('_', '-')}: expected an integer >= "
                                     f"{1 if 'native' in name else 0}, got {v!r}")
        if not self.mc_workers or any(w < 1 for w in self.mc_workers):
            raise ParameterError(f"--mc-workers: expected worker counts >= 1, got "
                                 f"{self.mc_workers!r}")
        if not (np.isfinite(self.sigma) and self.sigma >= 0):
            raise ParameterError(f"--sigma: expected a number >= 0, got {self.sigma!r}")


def machine_info() -> dict[str, Any]:
    """CPU model (lscpu), core count, load, compiler and the native library's flags."""
    model = platform.processor() or platform.machine()
    if shutil.which("lscpu"):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    compiler, _ = find_compiler()
    cc_version = None
    if compiler is not None:
        cc_version = subprocess.run([*compiler, "--version"], capture_output=True, text=True,
                                    check=False).stdout.splitlines()[:1]
    return {"cpu": model, "cores": os.cpu_count(), "load_avg_1m": os.getloadavg()[0],
            "python": platform.python_version(), "compiler": cc_version[0] if cc_version else None,
            "native_flags": list(native_flags())}


def _stats_us(seconds: np.ndarray) -> dict[str, float]:
    s = np.asarray(seconds, float)
    s = s[np.isfinite(s)] * 1e6
    return {"median": float(np.median(s)), "p99": float(np.percentile(s, 99)), "n": int(s.size)}


def _timed(fn: Any, repeats: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def _solver_from_python(cfg: Config, states: np.ndarray) -> np.ndarray:
    """Wall time of the bare ``CGMRESSolver.update`` on recorded samples [s]."""
    ctrl = make_controller(cfg, build_model(cfg.model, cfg.robot, cfg.ground))
    ctrl.reset(states[0, 0], states[0, 1:5].copy())
    solver = ctrl.solver
    out = np.empty(len(states))
    clock = time.perf_counter
    for i, row in enumerate(states):
        xa = row[1:6]
        t0 = clock()
        solver.update(row[0], xa)
        out[i] = clock() - t0
    return out


def _ratio_matrix(values: dict[str, float]) -> dict[str, dict[str, float]]:
    return {a: {b: va / vb for b, vb in values.items() if b != a and vb > 0}
            for a, va in values.items()}


def _monte_carlo(runs: int, workers: int, sigma: float) -> dict[str, Any]:
    spec = parse_spec({"base": {"preset": "paper-2d", "controller": "nmpc",
                                "disturbance_std": sigma},
                       "seeds": {"count": runs, "start": 0}}, "bench")
    todo = expand(spec)
    with tempfile.TemporaryDirectory(prefix="rimless-bench-") as tmp:
        t0 = time.perf_counter()
        res = run_sweep(todo, tmp, workers=workers, progress=False)
        wall = time.perf_counter() - t0
        rows = read_runs(tmp)
    start_s = None
    if workers > 1:  # what the sweep's wall time spends before the first walk
        t0 = time.perf_counter()
        with dask_client(workers, None) as client:
            client.run(lambda: None)
        start_s = time.perf_counter() - t0
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    return {"workers": workers, "runs": runs, "wall_s": wall, "runs_per_s": runs / wall,
            "engine_runs_per_s": res.runs_per_s, "executor": res.executor, "status": statuses,
            "cluster_start_stop_s": start_s}


def run_bench(settings: BenchSettings | None = None, *, log: Any = None) -> dict[str, Any]:
    """Measure everything; return the JSON object of ``rimless bench --json``."""
    s = settings or BenchSettings()

    def say(msg: str) -> None:
        if log is not None:
            log(msg)

    base = make_config("paper-2d", {})
    cfgs = {c: base.replace(controller=c) for c in ("ozc", "nmpc", "nmpc-ipopt")}
    for c in ("ozc", "nmpc"):
        if not native_supported(cfgs[c]):
            raise RuntimeError(f"native path unavailable: {unsupported_reason(cfgs[c])}")
    out: dict[str, Any] = {"machine": machine_info(), "settings": {
        "preset": "paper-2d", "steps": base.sim.steps, "native_repeats": s.native_repeats,
        "python_repeats": s.python_repeats, "ipopt_repeats": s.ipopt_repeats,
        "mc_runs": s.mc_runs, "mc_workers": list(s.mc_workers), "mc_sigma": s.sigma}}

    say("building the native programs (cached after the first time)")
    for c in ("ozc", "nmpc"):
        program(cfgs[c]).library()
        simulate_native(cfgs[c])
        simulate(cfgs[c])  # warm the Python path's compiled functions too

    walks: dict[str, float] = {}
    native_updates, python_updates = [], []
    for c in ("ozc", "nmpc"):
        say(f"20-step walk, {c}, native x{s.native_repeats}")
        times = []
        for _ in range(s.native_repeats):
            t0 = time.perf_counter()
            tr = simulate_native(cfgs[c])
            times.append(time.perf_counter() - t0)
            if c == "nmpc":
                native_updates.append(tr.update_s)
        walks[f"{c}/native"] = float(np.median(times))
        say(f"20-step walk, {c}, python x{s.python_repeats}")
        walks[f"{c}/python"], tr_py = _timed(lambda c=c: simulate(cfgs[c]), s.python_repeats)
        if c == "nmpc":
            python_updates.append(tr_py.update_s)
            states = np.column_stack([tr_py.sample_t, _sample_states(tr_py)])
    if s.ipopt_repeats:
        say(f"20-step walk, nmpc-ipopt, python x{s.ipopt_repeats}")
        walks["nmpc-ipopt/python"], tr_ip = _timed(lambda: simulate(cfgs["nmpc-ipopt"]),
                                                   s.ipopt_repeats)
        out["nmpc_ipopt_update_us"] = _stats_us(tr_ip.update_s)
    out["walk_20_steps_ms"] = {k: v * 1e3 for k, v in walks.items()}
    out["walk_ratios"] = _ratio_matrix(walks)

    say("C/GMRES update from Python (bare solver)")
    solver_s = np.concatenate([_solver_from_python(cfgs["nmpc"], states) for _ in range(3)])
    upd = {"native_loop": _stats_us(np.concatenate(native_updates)),
           "python_controller": _stats_us(np.concatenate(python_updates)),
           "python_solver": _stats_us(solver_s)}
    out["cgmres_update_us"] = upd
    medians = {k: v["median"] for k, v in upd.items()}
    out["cgmres_update_ratios"] = _ratio_matrix({**medians, "cpp_reference_quoted":
                                                 CPP_REFERENCE_US})
    out["cgmres_update_us"]["cpp_reference_quoted"] = CPP_REFERENCE_US

    if s.mc_runs:
        mc = {}
        for w in s.mc_workers:
            say(f"Monte Carlo: {s.mc_runs} disturbed NMPC walks, {w} worker(s)")
            mc[str(w)] = _monte_carlo(s.mc_runs, w, s.sigma)
        out["monte_carlo"] = mc
        out["monte_carlo_ratios"] = _ratio_matrix({f"{w}_workers": m["runs_per_s"]
                                                   for w, m in mc.items()})
        # how far the sweep is from back-to-back native walks (per-run overhead of the engine)
        out["monte_carlo_vs_walk"] = {
            f"{w}_workers": (1.0 / m["runs_per_s"]) / walks["nmpc/native"]
            for w, m in mc.items()}
    return out


def _sample_states(traj: Any) -> np.ndarray:
    """The augmented states [x, u1] the NMPC controller saw at its samples (the row of each
    sample time holds x and the plant's u1 there)."""
    idx = np.searchsorted(traj.t, traj.sample_t, side="left")
    return np.column_stack([traj.x[idx], traj.u[idx, 0]])


def format_report(res: dict[str, Any]) -> str:
    """Human-readable lines of a :func:`run_bench` result."""
    m = res["machine"]
    lines = [f"machine: {m['cpu']}, {m['cores']} cores, load {m['load_avg_1m']:.2f}, "
             f"{m['compiler']}, flags {' '.join(m['native_flags'])}"]
    u = res["cgmres_update_us"]
    lines.append("C/GMRES update [us]   median      p99")
    for k in ("native_loop", "python_controller", "python_solver"):
        lines.append(f"  {k:<20}{u[k]['median']:8.3f} {u[k]['p99']:8.3f}")
    lines.append(f"  {'cpp_reference':<20}{u['cpp_reference_quoted']:8.3f}  (quoted)")
    r = res["cgmres_update_ratios"]["native_loop"]
    lines.append("  native vs: " + ", ".join(f"{k} {v:.3g}x" for k, v in r.items()))
    lines.append("20-step walk [ms]")
    for k, v in res["walk_20_steps_ms"].items():
        lines.append(f"  {k:<20}{v:10.2f}")
    wr = res["walk_ratios"]
    for c in ("ozc", "nmpc"):
        lines.append(f"  {c}: python/native = {wr[f'{c}/python'][f'{c}/native']:.1f}x")
    if "nmpc-ipopt/python" in wr:
        lines.append(f"  nmpc-ipopt python / nmpc native = "
                     f"{wr['nmpc-ipopt/python']['nmpc/native']:.0f}x")
    for w, mc in res.get("monte_carlo", {}).items():
        start = mc.get("cluster_start_stop_s")
        lines.append(f"Monte Carlo, {mc['runs']} walks, {w} worker(s): {mc['wall_s']:.2f} s, "
                     f"{mc['runs_per_s']:.1f} runs/s ({mc['status']})"
                     + (f"; an empty cluster starts and stops in {start:.2f} s" if start else ""))
    for k, v in res.get("monte_carlo_ratios", {}).items():
        lines.append(f"  {k}: " + ", ".join(f"{b} {x:.2f}x" for b, x in v.items()))
    return "\n".join(lines)
