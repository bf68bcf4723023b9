"""Whole 2D walks in native code: one ctypes call runs the entire hybrid simulation.

The program of a configuration is one C library: the CasADi-generated C of the RK4 step over
[x, u, E] (the very function :func:`rimless.sim.integrator.build_stepper` builds), the guard,
the walker's terminal checks (:attr:`rimless.hybrid.WalkerHybridSystem.checks`, the function
the Python path calls), the impact map with relabelling and foot advance (eqs 2-5, paper notes
4) and the controller's own generated sample (:meth:`Controller.native_spec
<rimless.control.NativeSpec>`: output-zeroing law, eqs 27-32; or the whole C/GMRES sample,
eqs 18-26 with the u1 integrator), and ``driver.c``, the loop of
:func:`rimless.sim.simulator.run` in C: time cut at every control sample and disturbance redraw
(the rules of :mod:`rimless.sim.loop`), impacts located by a C port of scipy's ``brentq``
(paper notes 11), rows recorded as the Python path does.  Status codes and the terminal rule
table are written into the C from :mod:`rimless.status`.  The disturbance comes from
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
import platform
import threading
from collections import OrderedDict
from dataclasses import dataclass
from importlib import resources
from typing import Any

import casadi as ca
import numpy as np

from rimless.codegen import compile_library, find_compiler
from rimless.control import make_controller
from rimless.hybrid import WalkerHybridSystem
from rimless.model import build_model
from rimless.params import Config, ParameterError, code_key
from rimless.sim.disturbance import disturbance_sequence
from rimless.sim.integrator import build_stepper
from rimless.sim.loop import diverged_detail, divergence_limit
from rimless.sim.simulator import GUARD_TOL, disturbance_rows
from rimless.sim.trajectory import Impact, Trajectory
from rimless.status import (
    CONVERGED,
    DIVERGED_RESIDUAL,
    DIVERGENCE_REASONS,
    OUT_OF_TIME,
    WALKER_RULES,
    Status,
)
from rimless.status import c_defines as status_defines

__all__ = ["NativeProgram", "NativeUnsupportedError", "native_enabled", "native_flags",
           "native_supported", "program", "simulate_native", "unsupported_reason"]

#: Why a native walk failed (negative return codes of driver.c).
_ERRORS = {-1: "row buffer full", -2: "impact buffer full", -3: "sample buffer full",
           -4: "NaN guard in Brent's method", -5: "Brent's method did not converge",
           -6: "f(a) and f(b) must have different signs", -7: "out of memory",
           -8: "evaluation failed", -9: "disturbance rows exhausted"}
_BRENT_XTOL = 1e-15
_BRENT_RTOL = 4 * float(np.finfo(float).eps)
_BRENT_MAXITER = 200
_CACHE_SIZE = 16
#: Disturbance rows drawn first (20 s at the paper's 5 ms redraw period).
_FIRST_DRAW = 4096


def native_flags() -> tuple[str, ...]:
    """Extra compiler flags of the native library.

    On an x86-64 CPU with AVX2 and FMA the code is compiled for them (VEX encoding avoids the
    SSE/AVX transition stalls around glibc's FMA variants of sin/cos: about 25% off a C/GMRES
    update) with ``-ffp-contract=off``, so that no multiply-add is fused and the results stay
    bit-identical to the portable build the Python path uses.  The flags are part of the cache
    key, so a machine without AVX2 never loads such a library.  ``-fno-semantic-interposition``
    lets the compiler inline CasADi's small helpers (``casadi_sq``...) that ``-fPIC`` would
    otherwise call through the PLT.
    """
    flags = ["-fno-semantic-interposition"]
    if _cpu_has("avx2", "fma"):
        flags += ["-mavx2", "-mfma", "-ffp-contract=off"]
    return tuple(flags)


def _cpu_has(*features: str) -> bool:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return all(f in have for f in features)
    except OSError:
        pass
    return False


class NativeUnsupportedError(ValueError):
    """The configuration has no native implementation (use :func:`rimless.sim.simulate`)."""


def unsupported_reason(config: Config) -> str | None:
    """Why ``config`` cannot run natively, or None when it can: the model must be a built-in
    walker and the controller must have ``native_spec()`` (a generated sample)."""
    if config.model not in ("rimless-torso", "rimless"):
        return f"model {config.model!r} has no native implementation"
    key = (config.model, config.controller)
    if key not in _CONTROLLER_REASON:
        _CONTROLLER_REASON[key] = _controller_reason(config)
    return _CONTROLLER_REASON[key] or _compiler_reason()


_CONTROLLER_REASON: dict[tuple[str, str], str | None] = {}


def _controller_reason(config: Config) -> str | None:
    try:
        ctrl = make_controller(config, build_model(config.model, config.robot, config.ground))
    except ParameterError as e:
        return str(e)
    if not callable(getattr(ctrl, "native_spec", None)):
        return f"controller {config.controller!r} has no native_spec() (no generated sample)"
    return None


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


#: The sections a native 2D walk reads; the program is keyed by their code-shaping fields (of
#: the controller's own section for the built-in controllers).
_SECTIONS = ("robot", "ground", "sim")
_CONTROLLER_SECTIONS = {"none": (), "ozc": ("ozc",), "nmpc": ("nmpc",)}


def _program_key(config: Config) -> tuple:
    """The settings that change the generated code (:func:`rimless.params.code_key`): run-time
    settings (seeds, disturbance, x0, stop rules, the NMPC weights...) share one program."""
    own = _CONTROLLER_SECTIONS.get(config.controller, ("ozc", "nmpc"))
    return code_key(config, _SECTIONS + own)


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
        step = build_stepper(system, h_max, config.sim.substep)[0].fn

        x = ca.SX.sym("x", n_x)
        q, dq = x[:n_q], x[n_q:]
        dqa_plus, impulse = model.impact_map(q, dq)
        q_new = ca.vertcat(q[0] - model.alpha, *(q[i] for i in range(1, n_q)))
        impact = ca.Function("nw_impact", [x], [ca.vertcat(q_new, dqa_plus[:n_q]), impulse,
                                                model.front_foot(q)],
                             ["x"], ["x_plus", "impulse", "foot_shift"])
        sample = spec.sample
        defines: dict[str, Any] = dict(NW_NX=n_x, NW_NU=n_u, NW_NW=system.n_w, NW_NQ=n_q,
                                       NW_NMEM=self.layout.n_mem, NW_NP=self.layout.n_p,
                                       NW_TIMED=int(spec.timed),
                                       NW_GUARD_TOL=repr(GUARD_TOL), **status_defines())
        # One library per impact detection mode (compiled on first use).
        self._defines = {exact: {**defines, "NW_EXACT": int(exact)} for exact in (True, False)}
        self._libs: dict[bool, Any] = {}
        self._controllers: dict[tuple, Any] = {_controller_key(config): controller}
        self._functions = [_renamed(step, "nw_step"), _renamed(system.guard, "nw_guard"),
                           _renamed(system.checks, "nw_checks"), impact,
                           _renamed(sample, "nw_ctrl")]
        self._lock = threading.Lock()

    # -- construction ------------------------------------------------------------------
    def library(self, exact: bool = True) -> Any:
        """The loaded library (compiled or from the disk cache on first use)."""
        with self._lock:
            lib = self._libs.get(exact)
            if lib is None:
                head = "".join(f"#define {k} {v}\n" for k, v in self._defines[exact].items())
                lib = compile_library(self._functions,
                                      extra_source="\n" + head + _c_source("driver.c"),
                                      extra_flags=native_flags())
                fn = lib.rl_native_walk
                fn.restype = ctypes.c_int
                fn.argtypes = None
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

    def _disturbance(self, sim: Any, n: int) -> np.ndarray:
        d = disturbance_sequence(sim.seed, n, sim.disturbance_std_contact,
                                 sim.disturbance_std_hip)
        return np.ascontiguousarray(d[:, :self.layout.n_w])

    def run(self, config: Config, *, disturbance: np.ndarray | None = None,
            memory: np.ndarray | None = None, converge: tuple[np.ndarray, float] | None = None,
            x0: np.ndarray | None = None, _key: tuple | None = None) -> Trajectory:
        """Simulate ``config`` (same code-shaping settings as the build; run-time settings such
        as the seed, the disturbance, x0, the stop rule or the NMPC weights may differ).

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
        if (_key or _program_key(config)) != self.key:
            raise ValueError("config: differs from the program's in settings that change the "
                             "generated code; build its own program")
        sim = config.sim
        lay = self.layout
        n_x, n_u, n_w = lay.n_x, lay.n_u, lay.n_w
        x0 = config.initial_state() if x0 is None else np.array(x0, float).reshape(n_x)
        t0 = 0.0
        dt_c, dt_d = self.period, float(sim.disturbance_dt)
        t_stop = t0 + (sim.duration if sim.duration is not None else sim.max_duration)
        n_dist = disturbance_rows(t_stop - t0, dt_d, sim.sample_clock == "impact")
        if disturbance is not None:
            dist = np.ascontiguousarray(np.asarray(disturbance, float)[:, :n_w])
            n_dist = len(dist)
        else:
            # The first rows of a seeded sequence do not depend on its length: draw what a walk
            # usually needs and all n_dist rows only if the run asks for more.
            dist = self._disturbance(sim, min(n_dist, _FIRST_DRAW))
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
        mem0 = np.ascontiguousarray(spec.memory if memory is None else memory,
                                    float).reshape(-1)
        p = np.ascontiguousarray(spec.params, float).reshape(-1)
        if (mem0.size, p.size) != (lay.n_mem, lay.n_p):
            raise ValueError(f"controller: native_spec() memory/parameters of sizes "
                             f"{mem0.size}/{p.size}, the program has {lay.n_mem}/{lay.n_p}")
        limit = divergence_limit(controller)
        target, tol = (np.zeros(n_x), 0.0) if converge is None else converge
        cfg_d = np.array([t0, t_stop, dt_c, dt_d, _BRENT_XTOL, _BRENT_RTOL,
                          t0 if memory is not None else spec.t0, limit, float(tol),
                          *np.asarray(target, float).reshape(n_x)])
        cfg_i = np.array([int(sim.duration is not None), steps_limit, n_dist,
                          _BRENT_MAXITER, len(dist), int(resync == 2)],
                         np.int64)
        p_buf = p if p.size else np.zeros(1)
        while True:
            cap = n_samples + n_redraws + 2 * imp_cap + 8
            bufs = {"t": np.empty(cap), "x": np.empty((cap, n_x)), "u": np.empty((cap, n_u)),
                    "w": np.empty((cap, n_w)), "e": np.empty(cap), "foot": np.empty((cap, 2)),
                    "hub": np.empty((cap, 2))}
            imp = np.empty((imp_cap, 2 * n_x + 5))
            imp_index = np.empty(imp_cap, np.int64)
            samp = np.empty((n_samples + 2, 3))
            counts = np.zeros(5, np.int64)
            err_x = np.zeros(1)
            mem = np.concatenate([mem0, [0.0]])  # one spare entry: never a zero-size buffer
            rc = lib.rl_native_walk(
                _ptr(cfg_d), _ptr(cfg_i), _ptr(x0), _ptr(dist), _ptr(mem), _ptr(p_buf),
                *(_ptr(bufs[k]) for k in ("t", "x", "u", "w", "e", "foot", "hub")),
                ctypes.c_longlong(cap), _ptr(imp), _ptr(imp_index), ctypes.c_longlong(imp_cap),
                _ptr(samp), ctypes.c_longlong(len(samp)), _ptr(counts), _ptr(err_x))
            if rc in (-1, -2):  # more impacts than foreseen: room for twice as many
                imp_cap *= 2
                continue
            if rc == -9:  # a longer run than foreseen: all the rows of the sequence
                dist = self._disturbance(sim, n_dist)
                cfg_i[4] = len(dist)
                continue
            break
        if rc == -4:
            raise ValueError(f"The function value at x={float(err_x[0])} is NaN; solver cannot "
                             f"continue.")
        if rc < 0:
            raise RuntimeError(f"native walk: {_ERRORS.get(rc, f'error {rc}')}")
        n, k, ns, kind, index = (int(c) for c in counts)
        status = Status.from_code(rc)
        reason, detail = "", ""
        if kind == 1:
            reason = WALKER_RULES[index].reason
        elif kind == 2:
            reason = DIVERGENCE_REASONS[index]
            if reason == DIVERGED_RESIDUAL:
                detail = diverged_detail(float(samp[ns - 1, 2]), limit)
        elif kind == 3:
            reason = CONVERGED.reason
        elif status == Status.TIME_LIMIT:
            reason = OUT_OF_TIME.reason
        impacts = [Impact(t=float(row[0]), index=int(i), x_minus=row[1:1 + n_x].copy(),
                          x_plus=row[1 + n_x:1 + 2 * n_x].copy(),
                          impulse=row[1 + 2 * n_x:3 + 2 * n_x].copy(),
                          foot=row[3 + 2 * n_x:5 + 2 * n_x].copy())
                   for row, i in zip(imp[:k], imp_index[:k], strict=True)]
        traj = Trajectory(
            t=bufs["t"][:n].copy(), x=bufs["x"][:n].copy(), u=bufs["u"][:n].copy(),
            w=bufs["w"][:n].copy(), work=bufs["e"][:n].copy(), hub=bufs["hub"][:n].copy(),
            foot=bufs["foot"][:n].copy(), impacts=impacts, status=status, reason=reason,
            state_names=tuple(self.system.state_names), sample_t=samp[:ns, 0].copy(),
            update_s=samp[:ns, 1].copy(), residual=samp[:ns, 2].copy())
        if detail:
            traj.metadata["detail"] = detail
        traj.metadata.update({"controller": self.name, "model": config.model,
                              "params": config.to_dict(), "simulator": "native",
                              "memory": mem[:lay.n_mem].tolist()})
        return traj


def _controller_key(config: Config) -> tuple:
    """What a built-in controller is built from, beyond the program's own key."""
    return (config.controller, config.ozc if config.controller == "ozc" else None,
            config.nmpc if config.controller == "nmpc" else None)


def _renamed(fn: ca.Function, name: str) -> ca.Function:
    """``fn`` under another name (the generated C symbol rl_<name>), same expression graph."""
    args = fn.sx_in()
    return ca.Function(name, args, fn.call(args), list(fn.name_in()), list(fn.name_out()))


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
