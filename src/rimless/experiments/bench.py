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
  through the sweep engine with 1 and 2 workers (the whole sweep's wall time: with 2 workers
  the start and stop of its LocalCluster, whose worker threads run the native walks, included),
  its time per walk against one 20-step native walk (``monte_carlo_vs_walk``), and the sweep's
  overhead outside the walks: its time against the summed wall time of the walks' native calls
  per worker (:func:`rimless.native.batch.native_walk_time`).
* The controller service (``rimless serve`` in a child process, NMPC): a ``step``'s round trip
  over loopback back to back and paced at the control period (5 ms), from a minimal blocking
  client (TCP_NODELAY), every reply checked against the in-process input.
* The default integrator against the reference (DOP853 at 1e-12, :mod:`rimless.sim.reference`)
  on the Table IV walks: the largest relative SR and speed difference and post-impact state
  difference, with the default's walk times.

Every figure comes with its ratio to the others measured in the same run (``ratios``), because
the machine may be shared: absolute times move with the load, ratios much less.
"""

from __future__ import annotations

import json
import os
import platform
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rimless.codegen import find_compiler
from rimless.control import RecordingController, make_controller
from rimless.experiments.engine import read_runs, run_sweep
from rimless.experiments.gait_study import CALIBRATED_SIGMA
from rimless.experiments.spec import expand, parse_spec
from rimless.model import build_model
from rimless.native import native_supported, program, simulate_native, unsupported_reason
from rimless.native.batch import native_walk_time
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
    server_samples : int
        Control samples replayed through the controller service, back to back and paced at
        5 ms (0: skip).
    reference_seeds : int
        The default integrator against the reference (:mod:`rimless.sim.reference`) on the
        Table IV walks: OZC and NMPC (R = 0.045), undisturbed and disturbed at sigma = 2.733
        N m with seeds 1 .. ``reference_seeds`` (0: skip).
    """

    native_repeats: int = 20
    python_repeats: int = 3
    ipopt_repeats: int = 1
    mc_runs: int = 200
    mc_workers: tuple[int, ...] = (1, 2)
    sigma: float = 1.0
    server_samples: int = 400
    reference_seeds: int = 5

    def __post_init__(self) -> None:
        for name in ("native_repeats", "python_repeats", "ipopt_repeats", "mc_runs",
                     "server_samples", "reference_seeds"):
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
        # the whole sweep as a user runs it: for 2 workers the cluster's start and stop
        # included (native walks release the GIL: one in-process worker with 2 threads)
        native_walk_time(reset=True)
        t0 = time.perf_counter()
        res = run_sweep(todo, tmp, workers=workers, progress=False)
        wall = time.perf_counter() - t0
        walk = native_walk_time()  # this process's walks: all of them, serial or threaded
        rows = read_runs(tmp)
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    # the sweep's time against the walks' own (their native calls), per worker
    walks_per_worker_s = walk["walk_s"] / workers
    return {"workers": workers, "runs": runs, "wall_s": wall, "runs_per_s": runs / wall,
            "engine_runs_per_s": res.runs_per_s, "executor": res.executor, "status": statuses,
            "native_walks": walk["walks"], "native_walk_s": walk["walk_s"],
            "overhead_outside_walks": (wall / walks_per_worker_s - 1.0
                                       if walks_per_worker_s > 0 and walk["walks"] == runs
                                       else None)}


def _server_latency(samples: int, pace_s: float = 0.005) -> dict[str, Any]:
    """``step`` round trips through ``rimless serve`` (a child process) for the first
    ``samples`` samples of a recorded NMPC walk, back to back and paced at ``pace_s``."""
    cfg = make_config("paper-2d", {"controller": "nmpc"})
    rec = RecordingController(make_controller(cfg, build_model(cfg.model, cfg.robot,
                                                               cfg.ground)))
    simulate(cfg, controller=rec)
    recorded = rec.samples[:samples]
    settings = cfg.flat()
    settings.pop("controller")
    with tempfile.TemporaryDirectory(prefix="rimless-bench-serve-") as tmp:
        log = Path(tmp) / "server.log"
        with log.open("w") as err:
            proc = subprocess.Popen([sys.executable, "-m", "rimless.cli", "serve", "--port", "0"],
                                    stdout=subprocess.DEVNULL, stderr=err)
        try:
            port = _server_port(proc, log)
            with socket.create_connection(("127.0.0.1", port), timeout=120) as sock:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                reader = sock.makefile("rb")

                def ask(msg: dict[str, Any]) -> dict[str, Any]:
                    sock.sendall(json.dumps(msg, separators=(",", ":")).encode() + b"\n")
                    reply = json.loads(reader.readline())
                    if not reply.get("ok"):
                        raise RuntimeError(f"server: {reply.get('code')}: {reply.get('message')}")
                    return reply

                out: dict[str, Any] = {"samples": len(recorded), "pace_ms": pace_s * 1e3}
                for mode, pace in (("back_to_back", 0.0), ("paced", pace_s)):
                    ask({"op": "reset", "controller": "nmpc", "set": settings,
                         "t0": rec.t0, "state": list(map(float, rec.x0))})
                    rtt, upd = np.empty(len(recorded)), np.empty(len(recorded))
                    due = time.perf_counter()
                    for i, (t, x, impact, u, du) in enumerate(recorded):
                        if pace:
                            due += pace
                            wait = due - time.perf_counter()
                            if wait > 0:
                                time.sleep(wait)
                        t0 = time.perf_counter()
                        reply = ask({"op": "step", "t": float(t), "state": list(map(float, x)),
                                     "impact": bool(impact)})
                        rtt[i] = time.perf_counter() - t0
                        upd[i] = reply["update_us"]
                        if reply["u"] != list(u) or reply["du"] != list(du):
                            raise RuntimeError(f"server: the reply at t={t} differs from the "
                                               f"in-process input")
                    out[mode] = {"round_trip_us": _stats_us(rtt),
                                 "server_update_us_median": float(np.median(upd)),
                                 "load_avg_1m": os.getloadavg()[0]}
                ask({"op": "close"})
        finally:
            proc.terminate()
            proc.wait(15)
    out["paced_over_back_to_back"] = (out["paced"]["round_trip_us"]["median"]
                                      / out["back_to_back"]["round_trip_us"]["median"])
    return out


def _server_port(proc: subprocess.Popen, log: Path) -> int:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        m = re.search(r"listening on tcp://127\.0\.0\.1:(\d+)", log.read_text())
        if m:
            return int(m.group(1))
        if proc.poll() is not None:
            raise RuntimeError(f"rimless serve exited: {log.read_text().strip()[:300]}")
        time.sleep(0.05)
    raise RuntimeError("rimless serve did not start in 120 s")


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
    # what the Python simulator's call adds to the update it calls (argument binding, buffers)
    out["cgmres_python_minus_native_us"] = medians["python_controller"] - medians["native_loop"]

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
    if s.server_samples:
        say(f"controller service: {s.server_samples} NMPC steps back to back and paced at 5 ms")
        out["server"] = _server_latency(s.server_samples)
    if s.reference_seeds:
        say(f"the integrators against the reference: {2 * s.reference_seeds + 2} Table IV walks")
        out["integrator"] = _against_reference(s.reference_seeds, cfgs, s.native_repeats)
    out["machine"]["load_avg_1m_end"] = os.getloadavg()[0]
    return out


def _against_reference(seeds: int, cfgs: dict[str, Any], repeats: int) -> dict[str, Any]:
    """Every integrator (:data:`rimless.sim.integrator.METHODS` at its default substep; the
    native walk, equal to the Python walk to the bit) against the reference on the Table IV
    walks: per walk the distance (:func:`rimless.sim.reference.distance`), per method the
    largest, and the 20-step native walks of ``cfgs`` timed in this run, the methods
    alternating (``repeats`` each)."""
    from rimless.sim.integrator import DEFAULT_SUBSTEP, METHODS
    from rimless.sim.reference import ATOL, RTOL, distance, reference_walk

    rows, ref_s = [], []
    for c in ("ozc", "nmpc"):
        for seed, sigma in [(0, 0.0)] + [(k, CALIBRATED_SIGMA) for k in range(1, seeds + 1)]:
            ov = {"controller": c, "seed": seed, "disturbance_std_contact": sigma,
                  "disturbance_std_hip": sigma, **({"R": 0.045} if c == "nmpc" else {})}
            cfg = make_config("paper-2d", ov)
            t0 = time.perf_counter()
            ref = reference_walk(cfg)
            ref_s.append(time.perf_counter() - t0)
            for m in METHODS:
                d = distance(simulate_native(cfg.replace(**{"sim.integrator": m})), ref)
                rows.append({"controller": c, "seed": seed, "sigma": sigma, "integrator": m,
                             **d.as_dict()})
    timed = {(c, m): cfgs[c].replace(**{"sim.integrator": m})
             for c in ("ozc", "nmpc") for m in METHODS}
    for cfg in timed.values():
        simulate_native(cfg)  # compiled before the clock runs
    times: dict[tuple[str, str], list[float]] = {k: [] for k in timed}
    for _ in range(repeats):
        for k, cfg in timed.items():
            t0 = time.perf_counter()
            simulate_native(cfg)
            times[k].append(time.perf_counter() - t0)

    def summary(m: str) -> dict[str, Any]:
        mine = [r for r in rows if r["integrator"] == m]

        def worst(k: str) -> float:
            return float(np.nanmax([r[k] for r in mine]))
        return {"substep_s": DEFAULT_SUBSTEP[m], "sr_rel_max": worst("sr_rel"),
                "speed_rel_max": worst("speed_rel"), "x_plus_max": worst("x_plus_max"),
                "sr_rel_median": float(np.nanmedian([r["sr_rel"] for r in mine])),
                "same_steps": all(r["same_steps"] for r in mine),
                "walk_20_steps_ms": {c: float(np.median(times[(c, m)])) * 1e3
                                     for c in ("ozc", "nmpc")}}

    out = {"reference": f"DOP853, rtol {RTOL:g}, atol {ATOL:g}, touchdowns by Brent's method",
           "default": cfgs["ozc"].sim.integrator, "walks": rows,
           **{m: summary(m) for m in METHODS},
           "reference_walk_s_median": float(np.median(ref_s))}
    out["dop853_over_rk4_walk_time"] = {
        c: out["dop853"]["walk_20_steps_ms"][c] / out["rk4"]["walk_20_steps_ms"][c]
        for c in ("ozc", "nmpc")}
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
    lines.append(f"  python controller - native loop = "
                 f"{res['cgmres_python_minus_native_us']:.3f} us")
    for w, mc in res.get("monte_carlo", {}).items():
        over = mc.get("overhead_outside_walks")
        vs = res.get("monte_carlo_vs_walk", {}).get(f"{w}_workers")
        lines.append(f"Monte Carlo, {mc['runs']} walks, {w} worker(s), {mc['executor']}: "
                     f"{mc['wall_s']:.2f} s, {mc['runs_per_s']:.1f} runs/s ({mc['status']})"
                     + (f"; {vs:.2f}x the time of as many single native walks"
                        if vs is not None else ""))
        if over is not None:
            lines.append(f"  outside the walks: {100 * over:.1f}% of the walks' own time "
                         f"({mc['native_walks']} native walks, {mc['native_walk_s']:.2f} s)")
    for k, v in res.get("monte_carlo_ratios", {}).items():
        lines.append(f"  {k}: " + ", ".join(f"{b} {x:.2f}x" for b, x in v.items()))
    srv = res.get("server")
    if srv:
        for mode in ("back_to_back", "paced"):
            r = srv[mode]
            lines.append(f"controller service, NMPC step {mode.replace('_', ' ')}"
                         + (f" at {srv['pace_ms']:g} ms" if mode == "paced" else "")
                         + f": round trip median {r['round_trip_us']['median']:.1f} us, p99 "
                         f"{r['round_trip_us']['p99']:.1f} us ({srv['samples']} steps, load "
                         f"{r['load_avg_1m']:.2f})")
        lines.append(f"  paced / back to back = {srv['paced_over_back_to_back']:.2f}x")
    ig = res.get("integrator")
    if ig:
        n_walks = len(ig["walks"]) // len([k for k in ("rk4", "dop853") if k in ig])
        lines.append(f"integrators against the reference ({ig['reference']}), {n_walks} Table "
                     f"IV walks (default {ig['default']}); a reference walk "
                     f"{ig['reference_walk_s_median']:.1f} s")
        for meth in ("rk4", "dop853"):
            r = ig[meth]
            w = r["walk_20_steps_ms"]
            lines.append(f"  {meth} ({1e3 * r['substep_s']:g} ms steps): SR within "
                         f"{r['sr_rel_max']:.1e} (median {r['sr_rel_median']:.1e}), speed "
                         f"within {r['speed_rel_max']:.1e}, post-impact states within "
                         f"{r['x_plus_max']:.1e}; same steps: {r['same_steps']}; 20-step "
                         f"native walk ozc {w['ozc']:.2f} ms, nmpc {w['nmpc']:.2f} ms")
        q = ig["dop853_over_rk4_walk_time"]
        lines.append(f"  dop853 / rk4 walk time: ozc {q['ozc']:.2f}x, nmpc {q['nmpc']:.2f}x")
    lines.append(f"load at the end: {m.get('load_avg_1m_end', float('nan')):.2f}")
    return "\n".join(lines)
