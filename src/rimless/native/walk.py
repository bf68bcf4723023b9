"""Whole 2D walks in native code: one ctypes call runs the entire hybrid simulation.

The program of a configuration is one C library: the CasADi-generated C of the integration step over
[x, u, E] (the very function :func:`rimless.sim.integrator.build_stepper` builds), the guard,
the walker's terminal checks (:attr:`rimless.hybrid.WalkerHybridSystem.checks`, the function
the Python path calls), the impact map with relabelling and foot advance (eqs 2-5, paper notes
4) and the controller's own generated sample (:meth:`Controller.native_spec
<rimless.control.NativeSpec>`: output-zeroing law, eqs 27-32; or the whole C/GMRES sample,
eqs 18-26 with the u1 integrator), ``loop.c``, the one C hybrid loop (the twin of
:class:`rimless.sim.hybrid_loop.HybridLoop`: time cut at every control sample and disturbance
redraw, impacts located by a C port of scipy's ``brentq``, paper notes 11), and ``driver.c``,
what :func:`rimless.sim.simulator.run` adds to it (the control samples, the rows recorded as the
Python path records them).  Status codes, the terminal rule table and the loop's tolerances are
written into the C from :mod:`rimless.status`.  The disturbance comes from
:func:`rimless.sim.disturbance_sequence` in Python (paper notes 13), so the two paths see the
same numbers.  Buffers are preallocated here; the C returns the row, impact and sample counts.

The compiled library is cached on disk by :mod:`rimless.codegen` (the hash of its source and
compiler), and the built program per process (:func:`program`), keyed by the settings marked
code-shaping in :mod:`rimless.params`: a sweep over run-time settings (seeds, disturbance, x0,
the NMPC weights...) builds one program.  ``update_s`` is measured in C around the
controller's sample (``clock_gettime``), so it is the cost of the update inside the native loop.
"""

from __future__ import annotations

import ctypes
import math
import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from importlib import resources
from typing import Any

import casadi as ca
import numpy as np

from rimless.codegen import compile_library, cpu_flags, find_compiler
from rimless.control import controller_info, make_controller, require_path
from rimless.hybrid import WalkerHybridSystem
from rimless.metrics import controller_target, specific_resistance, torso_rms_error
from rimless.model import build_model, robot_info
from rimless.model.registry import REGISTRATIONS
from rimless.params import Config, ParameterError, code_key
from rimless.sim.disturbance import disturbance_sequence
from rimless.sim.integrator import Stepper, build_stepper
from rimless.sim.loop import diverged_detail, divergence_limit
from rimless.sim.simulator import disturbance_rows, terrain_offsets
from rimless.sim.trajectory import Impact, Trajectory
from rimless.status import (
    CONVERGED,
    DIVERGED_RESIDUAL,
    DIVERGENCE_REASONS,
    OUT_OF_TIME,
    Status,
    TerminalRule,
)
from rimless.status import c_defines as status_defines

__all__ = ["NativeBatch", "NativeProgram", "NativeUnsupportedError", "native_enabled",
           "native_flags", "native_supported", "program", "simulate_native", "unsupported_reason"]

#: Why a native walk failed (negative return codes of driver.c).
_ERRORS = {-1: "row buffer full", -2: "impact buffer full", -3: "sample buffer full",
           -4: "NaN guard in Brent's method", -5: "Brent's method did not converge",
           -6: "f(a) and f(b) must have different signs", -7: "out of memory",
           -8: "evaluation failed", -9: "disturbance rows exhausted"}
_CACHE_SIZE = 16
#: Disturbance rows drawn first (20 s at the paper's 5 ms redraw period).
_FIRST_DRAW = 4096


def native_flags() -> tuple[str, ...]:
    """Extra compiler flags of the native library (:func:`rimless.codegen.cpu_flags`: AVX2 and
    FMA encoding without contraction where the CPU has them, bit-identical results)."""
    return cpu_flags()


class NativeUnsupportedError(ParameterError):
    """The configuration has no native implementation (use :func:`rimless.sim.simulate`)."""


def unsupported_reason(config: Config) -> str | None:
    """Why ``config`` cannot run natively, or None when it can: the model must be a registered
    robot (every one is: its functions are generated C), the controller must declare the
    ``native`` path (a generated sample, :class:`~rimless.control.ControllerInfo`) and there
    must be a C compiler."""
    robot_info(config.model)
    try:
        require_path(config, "native", "the native walk")
    except ParameterError as e:
        return str(e).removeprefix("controller: ")
    return _compiler_reason()


_COMPILER: dict[tuple[str, ...], str | None] = {}


def _compiler_reason() -> str | None:
    """Why there is no compiler (None: there is one), looked up once per environment."""
    env = tuple(os.environ.get(k, "") for k in ("RIMLESS_NO_COMPILE", "CC", "PATH"))
    if env not in _COMPILER:
        compiler, reason = find_compiler()
        _COMPILER[env] = reason if compiler is None else None
    return _COMPILER[env]


def native_enabled() -> bool:
    """False when the environment variable ``RIMLESS_NATIVE`` is ``0`` (or ``false``/``no``)."""
    return os.environ.get("RIMLESS_NATIVE", "1").strip().lower() not in ("0", "false", "no")


def native_supported(config: Config) -> bool:
    """True when :func:`simulate_native` can run ``config`` (built-in model and controller,
    a C compiler)."""
    return unsupported_reason(config) is None


#: The sections a native 2D walk reads beside its controller's own (the program is keyed by
#: their code-shaping fields).
_SECTIONS = ("robot", "ground", "sim")


def _program_key(config: Config) -> tuple:
    """The settings that change the generated code (:func:`rimless.params.code_key`): run-time
    settings (seeds, disturbance, x0, stop rules, the NMPC weights...) share one program; and
    the robot's registration count (a robot registered again is another model)."""
    return (code_key(config, _SECTIONS + controller_info(config.controller).sections),
            REGISTRATIONS.get(config.model, 0))


@dataclass(frozen=True)
class _Layout:
    n_x: int
    n_u: int
    n_w: int
    n_q: int
    n_mem: int
    n_p: int


class NativeProgram:
    """The compiled native walk of one configuration's model and controller.

    Build with :func:`program` (cached per process).  :meth:`run` simulates a configuration that
    differs from the one it was built for only in run-time settings (initial state, stop rule,
    disturbance and its seed, impact detection).
    """

    def __init__(self, config: Config) -> None:
        reason = unsupported_reason(config)
        if reason is not None:
            raise NativeUnsupportedError(f"controller: {reason}")
        self.key = _program_key(config)
        model = build_model(config.model, config.robot, config.ground)
        system = WalkerHybridSystem(model)
        self.model, self.system = model, system
        controller = make_controller(config, model)
        self.name = controller.name
        self.period = float(controller.period)
        spec = controller.native_spec()
        self.layout = _Layout(system.n_x, system.n_u, system.n_w, model.n_q,
                              int(spec.memory.size), int(spec.params.size))
        n_x, n_u, n_q = system.n_x, system.n_u, model.n_q
        # The integrator of the Python path: same interval bound, same substeps, same code.
        h_max = min(self.period, float(config.sim.disturbance_dt))
        stepper = build_stepper(system, h_max, config.sim.substep, config.sim.integrator)[0]

        impact = renamed(model.reset_map, "nw_impact")  # impact, relabelling, foot shift
        sample = spec.sample
        defines: dict[str, Any] = dict(NW_NX=n_x, NW_NU=n_u, NW_NW=system.n_w, NW_NQ=n_q,
                                       NW_NMEM=self.layout.n_mem, NW_NP=self.layout.n_p,
                                       NW_TIMED=int(spec.timed),
                                       **dense_defines(stepper),
                                       **status_defines(system.rules))
        # One library per impact detection mode (compiled on first use).
        self._defines = {exact: {**defines, "NW_EXACT": int(exact)} for exact in (True, False)}
        self._libs: dict[bool, Any] = {}
        self._controllers: dict[tuple, Any] = {_controller_key(config): controller}
        self._functions = [renamed(stepper.fn, "nw_step"), renamed(system.guard, "nw_guard"),
                           renamed(system.checks, "nw_checks"), impact,
                           renamed(sample, "nw_ctrl"), *dense_functions(stepper)]
        self._lock = threading.Lock()

    # -- construction ------------------------------------------------------------------
    def library(self, exact: bool = True) -> Any:
        """The loaded library (compiled or from the disk cache on first use)."""
        with self._lock:
            lib = self._libs.get(exact)
            if lib is None:
                head = "".join(f"#define {k} {v}\n" for k, v in self._defines[exact].items())
                lib = compile_library(self._functions,
                                      extra_source="\n" + head + _c_source("brentq.c")
                                      + _c_source("loop.c") + _c_source("driver.c"),
                                      extra_flags=native_flags())
                fn = lib.rl_native_walk
                fn.restype = ctypes.c_int
                fn.argtypes = None
                lib.rl_native_walks.restype = None
                self._libs[exact] = lib
        return lib

    # -- running -----------------------------------------------------------------------
    def _controller(self, config: Config) -> Any:
        """The controller of ``config`` (built once per controller settings: building one costs
        about a millisecond, a native walk a few)."""
        key = _controller_key(config)
        ctrl = self._controllers.get(key)
        if ctrl is None:
            if len(self._controllers) >= 64:
                self._controllers.pop(next(iter(self._controllers)))
            ctrl = self._controllers[key] = make_controller(config, self.model)
        return ctrl

    def _disturbance(self, sim: Any, n: int, seed: int | None = None) -> np.ndarray:
        d = disturbance_sequence(sim.seed if seed is None else seed, n,
                                 sim.disturbance_std_contact, sim.disturbance_std_hip)
        return np.ascontiguousarray(d[:, :self.layout.n_w])

    def _check_key(self, config: Config, key: tuple | None = None) -> None:
        """Refuse a config that needs other generated code than this program's."""
        if (key or _program_key(config)) != self.key:
            raise ValueError("config: differs from the program's in settings that change the "
                             "generated code; build its own program")

    def run(self, config: Config, *, disturbance: np.ndarray | None = None,
            memory: np.ndarray | None = None, converge: tuple[np.ndarray, float] | None = None,
            x0: np.ndarray | None = None, _key: tuple | None = None) -> Trajectory:
        """Simulate ``config`` (same code-shaping settings as the build; run-time settings such
        as the seed, the disturbance, x0, the stop rule, the terrain (``ground.roughness``...,
        docs/rough-ground.md) or the NMPC weights may differ).

        Returns the :class:`~rimless.sim.Trajectory` that :func:`rimless.sim.simulate` gives,
        with ``metadata["simulator"] = "native"``.

        ``memory``: start the controller from this memory (its ``native_spec().memory`` layout)
        instead of resetting it (gait analysis: a walk from a state of the closed loop).
        ``x0``: the initial state instead of ``sim.x0``.  The controller's memory at the end
        is ``metadata["memory"]``.
        ``converge = (x_target, tol)``: end "ok" (reason :data:`~rimless.status.CONVERGED`) at
        the first touchdown whose post-impact state is within ``tol`` of ``x_target`` in every
        component.
        """
        self._check_key(config, _key)
        plan = self._plan(config, memory=memory, converge=converge, x0=x0)
        if disturbance is not None:
            dist = np.ascontiguousarray(np.asarray(disturbance, float)[:, :self.layout.n_w])
            plan.cfg_i[2] = plan.n_dist = len(dist)
        else:
            # The first rows of a seeded sequence do not depend on its length: draw what a walk
            # usually needs and all n_dist rows only if the run asks for more.
            dist = self._disturbance(config.sim, min(plan.n_dist, _FIRST_DRAW))
        rc, bufs = self._walk(plan, dist, config.sim.seed)
        return self._trajectory(plan, rc, bufs, config.to_dict())

    def last_impacts(self, config: Config, starts: np.ndarray, disturbances: np.ndarray, *,
                     memory: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Walks of ``config`` from every row of ``starts``, walk k under the disturbance rows
        ``disturbances[k]`` and from the controller memory ``memory``: the post-impact state of
        each walk's last impact (a NaN row for a walk that did not end "ok" or had no impact),
        each walk's status code (:meth:`rimless.status.Status.from_code`), and each walk's
        actuator work (the integral of the absolute power [J]) and the hub's advance along x
        [m], up to its end however it ended.

        The numbers of :meth:`run` with ``x0=starts[k]``, ``memory=memory`` and
        ``disturbance=disturbances[k]``, without a Trajectory per walk: one plan and one set
        of buffers serve every walk, and the walks run in one native call (the Markov chain's
        one-step transitions); a walk that needs more room than foreseen is walked again
        alone.  The call releases the GIL: threads may run several batches at once."""
        self._check_key(config)
        starts = np.ascontiguousarray(np.asarray(starts, float))
        n_x, n_w = self.layout.n_x, self.layout.n_w
        if starts.ndim != 2 or starts.shape[1] != n_x:
            raise ValueError(f"starts: an (n, {n_x}) array, got shape {starts.shape}")
        dists = np.asarray(disturbances, float)
        if dists.ndim != 3 or len(dists) != len(starts) or dists.shape[2] < n_w:
            raise ValueError(f"disturbances: an (n, rows, {n_w}) array, one sequence per "
                             f"start, got shape {dists.shape} for {len(starts)} starts")
        n = len(starts)
        out = np.full(starts.shape, np.nan)
        codes = np.zeros(n, np.int64)
        work, advance = np.zeros(n), np.zeros(n)
        if not n:
            return out, codes, work, advance
        dists = np.ascontiguousarray(dists[:, :, :n_w])
        plan = self._plan(config, memory=memory, x0=starts[0])
        plan.cfg_i[2] = plan.cfg_i[3] = plan.n_dist = dists.shape[1]
        bufs = plan.buffers(self.layout)
        cap = bufs.cap
        mem0 = plan.mem0 if plan.mem0.size else np.zeros(1)
        plan.lib.rl_native_walks(
            ctypes.c_longlong(n), _ptr(plan.cfg_d), _ptr(plan.cfg_i), _ptr(starts), _ptr(dists),
            _ptr(mem0), bufs.p_mem, _ptr(plan.p_buf), *bufs.p_rows, ctypes.c_longlong(cap),
            bufs.p_imp, bufs.p_imp_index, ctypes.c_longlong(plan.imp_cap), bufs.p_samp,
            ctypes.c_longlong(len(bufs.samp)), bufs.p_counts, bufs.p_err_x, _ptr(codes),
            _ptr(out), _ptr(work), _ptr(advance))
        for k in np.flatnonzero(codes < 0):  # more room, or an error to raise: one by one
            plan.x0[:] = starts[k]
            rc, one = self._walk(plan, dists[k], config.sim.seed)
            codes[k] = rc
            n_rows, n_imp = int(one.counts[0]), int(one.counts[1])
            work[k] = one.rows["e"][n_rows - 1] - one.rows["e"][0]
            advance[k] = one.rows["hub"][n_rows - 1, 0] - one.rows["hub"][0, 0]
            if Status.from_code(rc) == Status.OK and n_imp:
                out[k] = one.imp[n_imp - 1, 1 + n_x:1 + 2 * n_x]
        return out, codes, work, advance

    def run_batch(self, config: Config, seeds: Any, *, trajectories: bool = False,
                  _key: tuple | None = None) -> NativeBatch:
        """Many walks of ``config`` that differ only in their seed (a Monte Carlo), without a
        Config per walk: the controller is reset once (every walk starts from the same x0),
        buffers are allocated once, and each walk's summary metrics are computed from the
        native buffers (the values :meth:`Trajectory.summary` gives, to the last bit).

        Returns a :class:`NativeBatch`: per walk its metric columns
        (:data:`rimless.rows.METRIC_COLUMNS` but ``wall_s``; ``error`` holds the walk's detail),
        the wall time of its native call, an exception where the walk raised (its metrics
        None), and with ``trajectories`` its :class:`~rimless.sim.Trajectory` (equal to
        :meth:`run` of the config with that seed).
        """
        self._check_key(config, _key)
        seeds = [int(s) for s in seeds]
        plan = self._plan(config)
        params = config.to_dict() if trajectories else None
        ctx = self._metric_context(config)
        n = len(seeds)
        n_first = min(plan.n_dist, _FIRST_DRAW)
        dt_d = float(config.sim.disturbance_dt)
        resync = config.sim.sample_clock == "impact"
        n_read_max = 0  # a walk that needs more rows than drawn is repeated with all of them
        out = NativeBatch(seeds=seeds, metrics=[None] * n, walk_s=np.full(n, np.nan),
                          run_s=np.zeros(n), errors=[None] * n,
                          trajectories=[None] * n if trajectories else None)
        clock = time.perf_counter

        def draw(seed: int, rows: int) -> np.ndarray | Exception:
            try:
                return self._disturbance(config.sim, rows, seed)
            except Exception as e:
                return e

        def finish(done: tuple[int, int, _Buffers] | None) -> None:
            """The metrics (and trajectory) of a finished walk, from its buffers."""
            if done is None:
                return
            i, rc, b = done
            try:
                out.metrics[i] = _walk_metrics(plan, rc, b, ctx)
                if trajectories:
                    p = {**params, "sim": {**params["sim"], "seed": seeds[i]}}
                    out.trajectories[i] = self._trajectory(plan, rc, b, p)
            except Exception as e:
                out.errors[i], out.metrics[i] = e, None

        def helper(done, seed_next, rows):
            finish(done)
            return None if seed_next is None else draw(seed_next, rows)

        # Two sets of buffers: while walk i runs in C (the GIL released), a helper thread
        # computes the metrics of walk i - 1 from the other set and draws walk i + 1's
        # disturbance, so that this Python work is not between the walks.
        pool = _helper_pool() if n > 1 else None
        bufsets: list[_Buffers | None] = [None, None]
        dist = draw(seeds[0], n_first) if n else None
        prev = None
        for i, seed in enumerate(seeds):
            start = clock()
            seed_next = seeds[i + 1] if i + 1 < n else None
            job = pool.submit(helper, prev, seed_next, n_first) if pool is not None else None
            cur = None
            try:
                if isinstance(dist, Exception):
                    raise dist
                t0 = clock()
                rc, b = self._walk(plan, dist, seed, bufsets[i % 2])
                out.walk_s[i] = clock() - t0
                bufsets[i % 2] = b
                cur = (i, rc, b)
                # the rows a walk reads: one per redraw, one more per step with resync; later
                # walks draw what the longest so far read and a margin (drawing costs about
                # 20 ns a row, a repeated walk a few ms)
                n_read = int(b.rows["t"][b.counts[0] - 1] / dt_d) + 3
                n_read += int(b.counts[1]) if resync else 0
                if n_read > n_read_max:
                    n_read_max = n_read
                    n_first = min(plan.n_dist, int(1.15 * n_read_max) + 64)
            except Exception as e:  # one walk's failure is its own, not the batch's
                out.errors[i] = e
            if job is not None:
                dist = job.result()
            else:
                finish(prev)
                dist = None if seed_next is None else draw(seed_next, n_first)
            prev = cur
            out.run_s[i] = clock() - start
        t0 = clock()
        finish(prev)
        if n:
            out.run_s[n - 1] += clock() - t0
        return out

    # -- the parts of a walk -------------------------------------------------------------
    def _metric_context(self, config: Config) -> tuple[float, float, Any, int | None,
                                                       tuple[TerminalRule, ...]]:
        """Total mass, g, theta2d and the torso's coordinate as
        :func:`rimless.metrics.gait_metrics` reads them from a trajectory's metadata, and the
        model's terminal rules."""
        return (self.model.total_mass, self.model.g, controller_target(config.to_dict()),
                getattr(self.model, "torso_index", None), self.system.rules)

    def _plan(self, config: Config, *, memory: np.ndarray | None = None,
              converge: tuple[np.ndarray, float] | None = None,
              x0: np.ndarray | None = None) -> _Plan:
        """Everything a walk of ``config`` passes to the C but the disturbance rows (the
        controller reset as the Python path resets it)."""
        sim = config.sim
        lay = self.layout
        n_x = lay.n_x
        x0 = config.initial_state() if x0 is None else np.array(x0, float).reshape(n_x)
        t0 = 0.0
        dt_c, dt_d = self.period, float(sim.disturbance_dt)
        t_stop = t0 + (sim.duration if sim.duration is not None else sim.max_duration)
        n_dist = disturbance_rows(t_stop - t0, dt_d, sim.sample_clock == "impact")
        steps_limit = sim.steps if (sim.steps is not None and sim.duration is None) else -1
        resync = 2 if sim.sample_clock == "impact" else 1  # a sample and a redraw per step more
        n_samples = resync * (int(math.floor((t_stop - t0) / dt_c)) + 3)
        n_redraws = resync * (int(math.floor((t_stop - t0) / dt_d)) + 3)
        imp_cap = steps_limit if steps_limit >= 0 else max(64, n_samples // 8)
        lib = self.library(sim.impact_detection == "exact")
        # This run's controller (its run-time parameters on the shared generated code), reset
        # as the Python path resets it: its memory and parameters go to the C.
        with self._lock:
            controller = self._controller(config)
            if memory is None:
                controller.reset(t0, x0.copy())
            spec = controller.native_spec()
            # copies, made under the lock: another thread's walk may reset this controller
            mem0 = np.array(spec.memory if memory is None else memory, float).reshape(-1)
            p = np.array(spec.params, float).reshape(-1)
        if (mem0.size, p.size) != (lay.n_mem, lay.n_p):
            raise ValueError(f"controller: native_spec() memory/parameters of sizes "
                             f"{mem0.size}/{p.size}, the program has {lay.n_mem}/{lay.n_p}")
        limit = divergence_limit(controller)
        target, tol = (np.zeros(n_x), 0.0) if converge is None else converge
        offs = terrain_offsets(config.ground, sim.steps)  # rough ground (empty: flat)
        cfg_d = np.concatenate([[t0, t_stop, dt_c, dt_d,
                                 t0 if memory is not None else spec.t0, limit, float(tol)],
                                np.asarray(target, float).reshape(n_x), offs])
        cfg_i = np.array([int(sim.duration is not None), steps_limit, n_dist, 0,
                          int(resync == 2), len(offs)], np.int64)
        return _Plan(sim=sim, x0=x0, cfg_d=cfg_d, cfg_i=cfg_i, n_dist=n_dist,
                     n_samples=n_samples, n_redraws=n_redraws, imp_cap=imp_cap, lib=lib,
                     mem0=mem0, p_buf=p if p.size else np.zeros(1), limit=limit)

    def _walk(self, plan: _Plan, dist: np.ndarray, seed: int,
              bufs: _Buffers | None = None) -> tuple[int, _Buffers]:
        """One native call (repeated with more room or all disturbance rows if the walk
        needs them); ``bufs`` are reused when they are large enough."""
        lay = self.layout
        while True:
            cap = plan.cap
            if bufs is None or bufs.cap != cap or bufs.imp_cap != plan.imp_cap:
                bufs = plan.buffers(lay)
            plan.cfg_i[3] = len(dist)
            bufs.mem[:lay.n_mem] = plan.mem0  # one spare entry: never a zero-size buffer
            bufs.mem[lay.n_mem:] = 0.0
            rc = plan.lib.rl_native_walk(
                _ptr(plan.cfg_d), _ptr(plan.cfg_i), _ptr(plan.x0), _ptr(dist), bufs.p_mem,
                _ptr(plan.p_buf), *bufs.p_rows, ctypes.c_longlong(cap), bufs.p_imp,
                bufs.p_imp_index, ctypes.c_longlong(plan.imp_cap), bufs.p_samp,
                ctypes.c_longlong(len(bufs.samp)), bufs.p_counts, bufs.p_err_x)
            if rc in (-1, -2):  # more impacts than foreseen: room for twice as many
                plan.imp_cap *= 2
                continue
            if rc == -9:  # a longer run than foreseen: all the rows of the sequence
                dist = self._disturbance(plan.sim, plan.n_dist, seed)
                continue
            break
        if rc == -4:
            raise ValueError(f"The function value at x={float(bufs.err_x[0])} is NaN; solver "
                             f"cannot continue.")
        if rc < 0:
            raise RuntimeError(f"native walk: {_ERRORS.get(rc, f'error {rc}')}")
        return rc, bufs

    def _trajectory(self, plan: _Plan, rc: int, bufs: _Buffers,
                    params: dict[str, Any]) -> Trajectory:
        """The Trajectory of a finished native call (copies of the buffers)."""
        lay = self.layout
        n_x = lay.n_x
        n, k, ns = (int(c) for c in bufs.counts[:3])
        status, reason, detail = _outcome(rc, bufs, plan.limit, self.system.rules)
        imp, samp = bufs.imp, bufs.samp
        impacts = [Impact(t=float(row[0]), index=int(i), x_minus=row[1:1 + n_x].copy(),
                          x_plus=row[1 + n_x:1 + 2 * n_x].copy(),
                          impulse=row[1 + 2 * n_x:3 + 2 * n_x].copy(),
                          foot=row[3 + 2 * n_x:5 + 2 * n_x].copy())
                   for row, i in zip(imp[:k], bufs.imp_index[:k], strict=True)]
        rows = bufs.rows
        traj = Trajectory(
            t=rows["t"][:n].copy(), x=rows["x"][:n].copy(), u=rows["u"][:n].copy(),
            w=rows["w"][:n].copy(), work=rows["e"][:n].copy(), hub=rows["hub"][:n].copy(),
            foot=rows["foot"][:n].copy(), impacts=impacts, status=status, reason=reason,
            state_names=tuple(self.system.state_names), sample_t=samp[:ns, 0].copy(),
            update_s=samp[:ns, 1].copy(), residual=samp[:ns, 2].copy())
        if detail:
            traj.metadata["detail"] = detail
        traj.metadata.update({"controller": self.name, "model": params["model"],
                              "params": params, "simulator": "native",
                              "total_mass": self.model.total_mass, "g": self.model.g,
                              "torso_index": getattr(self.model, "torso_index", None),
                              "memory": bufs.mem[:lay.n_mem].tolist()})
        return traj


@dataclass
class _Plan:
    """The inputs of the native call of one configuration (see :meth:`NativeProgram._plan`)."""

    sim: Any
    x0: np.ndarray
    cfg_d: np.ndarray
    cfg_i: np.ndarray
    n_dist: int
    n_samples: int
    n_redraws: int
    imp_cap: int
    lib: Any
    mem0: np.ndarray
    p_buf: np.ndarray
    limit: float

    @property
    def cap(self) -> int:
        """Rows the walk may record: every sample and redraw, two per impact, and a margin."""
        return self.n_samples + self.n_redraws + 2 * self.imp_cap + 8

    def buffers(self, lay: _Layout) -> _Buffers:
        """Output buffers with the room this plan foresees."""
        return _Buffers(lay, self.cap, self.imp_cap, self.n_samples + 2)


class _Buffers:
    """The output buffers of one native call (and their ctypes pointers, made once)."""

    _ROWS = ("t", "x", "u", "w", "e", "foot", "hub")

    def __init__(self, lay: _Layout, cap: int, imp_cap: int, samp_cap: int) -> None:
        n_x, n_u, n_w = lay.n_x, lay.n_u, lay.n_w
        self.cap, self.imp_cap = cap, imp_cap
        self.rows = {"t": np.empty(cap), "x": np.empty((cap, n_x)), "u": np.empty((cap, n_u)),
                     "w": np.empty((cap, n_w)), "e": np.empty(cap), "foot": np.empty((cap, 2)),
                     "hub": np.empty((cap, 2))}
        self.imp = np.empty((imp_cap, 2 * n_x + 5))
        self.imp_index = np.empty(imp_cap, np.int64)
        self.samp = np.empty((samp_cap, 3))
        self.counts = np.zeros(5, np.int64)
        self.err_x = np.zeros(1)
        self.mem = np.zeros(lay.n_mem + 1)
        self.p_rows = tuple(_ptr(self.rows[k]) for k in self._ROWS)
        self.p_imp, self.p_imp_index = _ptr(self.imp), _ptr(self.imp_index)
        self.p_samp, self.p_counts = _ptr(self.samp), _ptr(self.counts)
        self.p_err_x, self.p_mem = _ptr(self.err_x), _ptr(self.mem)


@dataclass
class NativeBatch:
    """The result of :meth:`NativeProgram.run_batch`, one entry per seed (in order)."""

    seeds: list[int]
    metrics: list[dict[str, Any] | None]
    walk_s: np.ndarray  # the native call's wall time [s]
    run_s: np.ndarray  # the walk's whole time here: disturbance, native call, metrics [s]
    errors: list[Exception | None]
    trajectories: list[Trajectory | None] | None = None


def _outcome(rc: int, bufs: _Buffers, limit: float,
             rules: tuple[TerminalRule, ...]) -> tuple[Status, str, str]:
    """Status, reason and detail of a finished native call (``rules``: the model's)."""
    ns, kind, index = (int(c) for c in bufs.counts[2:5])
    status = Status.from_code(rc)
    reason, detail = "", ""
    if kind == 1:
        reason = rules[index].reason
    elif kind == 2:
        reason = DIVERGENCE_REASONS[index]
        if reason == DIVERGED_RESIDUAL:
            detail = diverged_detail(float(bufs.samp[ns - 1, 2]), limit)
    elif kind == 3:
        reason = CONVERGED.reason
    elif status == Status.TIME_LIMIT:
        reason = OUT_OF_TIME.reason
    return status, reason, detail




def _num(v: Any) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _median_sorted(s: np.ndarray) -> np.floating:
    """``np.median`` of a sorted, finite, non-empty array (the same arithmetic: the middle
    value, or the mean of the middle two), without its partition and checks."""
    m = len(s) // 2
    return s[m] if len(s) % 2 else (s[m - 1] + s[m]) / 2


def _percentile_sorted(s: np.ndarray, q: float) -> np.floating:
    """``np.percentile(s, q)`` (its default "linear" method and its interpolation formula) of a
    sorted, finite, non-empty array."""
    virtual = (len(s) - 1) * np.true_divide(q, 100)
    below = int(np.floor(virtual))
    above = min(below + 1, len(s) - 1)
    gamma = virtual - below
    a, b = s[below], s[above]
    diff = b - a
    return b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma


def _walk_metrics(plan: _Plan, rc: int, bufs: _Buffers,
                  ctx: tuple[float, float, Any, int | None, tuple[TerminalRule, ...]]
                  ) -> dict[str, Any]:
    """The metric columns of a row (:func:`rimless.rows.summary_to_metrics` of
    :meth:`Trajectory.summary`) from the buffers of a finished native call, by the same
    operations on the same numbers as :func:`rimless.metrics.gait_metrics`."""
    total_mass, g, theta2d, torso, rules = ctx
    n, k, ns = (int(c) for c in bufs.counts[:3])
    status, reason, detail = _outcome(rc, bufs, plan.limit, rules)
    rows = bufs.rows
    t = rows["t"][:n]
    T = float(t[-1] - t[0]) if n else 0.0
    hub, work = rows["hub"][:n], rows["e"][:n]
    speed = float((hub[-1, 0] - hub[0, 0]) / T) if T > 0 else float("nan")
    power = float((work[-1] - work[0]) / T) if T > 0 else float("nan")
    n_x = rows["x"].shape[1]
    times = bufs.imp[:k, 0].copy()
    feet = bufs.imp[:k, 3 + 2 * n_x].copy()
    period = float(np.mean(np.diff(times))) if k > 1 else float("nan")
    length = float(np.mean(np.diff(feet))) if k > 1 else float("nan")
    rms = torso_rms_error(t, rows["x"][:n], theta2d, torso)
    out = {"status": status.value, "reason": reason, "steps": k, "duration_s": _num(T),
           "speed_mps": _num(speed),
           "specific_resistance": _num(specific_resistance(power, total_mass, g, speed)),
           "mean_power_w": _num(power), "step_period_s": _num(period),
           "step_length_m": _num(length), "torso_rms_error_rad": _num(rms),
           "controller_update_us_median": None, "controller_update_us_p99": None,
           "residual_median": None, "residual_max": None}
    samp = bufs.samp[:ns]
    upd = np.sort(samp[:, 1][np.isfinite(samp[:, 1])])
    if len(upd):
        out["controller_update_us_median"] = _num(_median_sorted(upd) * 1e6)
        out["controller_update_us_p99"] = _num(_percentile_sorted(upd, 99) * 1e6)
    res = np.sort(samp[:, 2][np.isfinite(samp[:, 2])])
    if len(res):
        out["residual_median"] = _num(_median_sorted(res))
        out["residual_max"] = _num(res[-1])
    out["error"] = detail or None
    return out


_HELPER: list[Any] = []
_HELPER_LOCK = threading.Lock()


def _helper_pool() -> Any:
    """The thread that prepares and finishes the walks of :meth:`NativeProgram.run_batch`
    (one per process, made on first use)."""
    with _HELPER_LOCK:
        if not _HELPER:
            from concurrent.futures import ThreadPoolExecutor

            _HELPER.append(ThreadPoolExecutor(1, thread_name_prefix="rimless-batch"))
        return _HELPER[0]


def _controller_key(config: Config) -> tuple:
    """What a controller is built from, beyond the program's own key: every value of the
    sections it declares (so a sweep over a run-time field builds one controller per value)."""
    return controller_info(config.controller).settings_key(config)


def renamed(fn: ca.Function, name: str) -> ca.Function:
    """``fn`` under another name (the generated C symbol rl_<name>), same expression graph."""
    args = fn.sx_in()
    return ca.Function(name, args, fn.call(args), list(fn.name_in()), list(fn.name_out()))


def dense_functions(stepper: Stepper) -> list[ca.Function]:
    """The interval's dense output for loop.c (rl_nw_guard_at, rl_nw_state_at), if any."""
    if stepper.guard_at is None:
        return []
    return [renamed(stepper.guard_at.fn, "nw_guard_at"),
            renamed(stepper.state_at.fn, "nw_state_at")]


def dense_defines(stepper: Stepper) -> dict[str, int]:
    """loop.c's NW_DENSE and NW_NEXT for ``stepper`` (none: no continuous extension)."""
    return {} if stepper.guard_at is None else {"NW_DENSE": 1, "NW_NEXT": stepper.n_ext}


def _c_source(name: str) -> str:
    """A C file of this package (kept as .c/.h files, read with importlib.resources)."""
    return resources.files("rimless.native").joinpath(name).read_text()


def _ptr(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


_PROGRAMS: OrderedDict[tuple, NativeProgram] = OrderedDict()
_PROGRAMS_LOCK = threading.Lock()


def program(config: Config, *, _key: tuple | None = None) -> NativeProgram:
    """The :class:`NativeProgram` of ``config`` (built once per process and settings)."""
    key = _key or _program_key(config)
    with _PROGRAMS_LOCK:
        prog = _PROGRAMS.get(key)
        if prog is not None:
            _PROGRAMS.move_to_end(key)
            return prog
    prog = NativeProgram(config)
    with _PROGRAMS_LOCK:
        _PROGRAMS[key] = prog
        while len(_PROGRAMS) > _CACHE_SIZE:
            _PROGRAMS.popitem(last=False)
    return prog


def simulate_native(config: Config):
    """:func:`rimless.sim.simulate` in one native call (same Trajectory to rounding).

    Raises
    ------
    NativeUnsupportedError
        When the model or controller has no native implementation or no C compiler exists
        (:func:`native_supported` is False).
    """
    reason = unsupported_reason(config)
    if reason is not None:
        raise NativeUnsupportedError(f"controller: {reason}")
    key = _program_key(config)
    return program(config, _key=key).run(config, _key=key)
