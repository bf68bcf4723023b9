"""Whole 2D walks in native code: one ctypes call runs the entire hybrid simulation.

The program of a configuration is one C library: the CasADi-generated C of the RK4 step over
[x, u, E] (the very function :func:`rimless.sim.integrator.build_stepper` builds), the guard, the
terminal checks, the impact map with relabelling and foot advance (eqs 2-5, paper notes 4) and the
controller's update (output-zeroing law, eqs 27-32; or the fused C/GMRES update, eqs 18-26), and
``driver.c``, a C transcription of the loop of :func:`rimless.sim.simulator.run`: time cut at
every control sample and disturbance redraw, impacts located by a C port of scipy's ``brentq``
(paper notes 11), rows recorded as the Python path does.  The disturbance comes from
:func:`rimless.sim.disturbance_sequence` in Python (paper notes 13), so the two paths see the same
numbers.  Buffers are preallocated here; the C returns the row, impact and sample counts.

The compiled library is cached on disk by :mod:`rimless.codegen` (the hash of its source and
compiler), and the built program per process (:func:`program`), keyed by the settings that
change the generated code.  ``update_s`` is measured in C around the controller's update
(``clock_gettime``), so it is the cost of the update inside the native loop.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from importlib import resources
from typing import Any

import casadi as ca
import numpy as np

from rimless.params import Config

__all__ = ["NativeProgram", "NativeUnsupportedError", "cgmres_update_function", "native_enabled",
           "native_flags", "native_supported", "program", "simulate_native",
           "unsupported_reason"]

#: Controllers with a native implementation, with what they need.
NATIVE_CONTROLLERS = ("none", "ozc", "nmpc")
#: Settings that only change the inputs of a run, not its generated code.
_RUNTIME_SIM_FIELDS = ("steps", "duration", "max_duration", "x0", "disturbance_std_contact",
                       "disturbance_std_hip", "seed", "impact_detection")
_STATUS = {0: "ok", 1: "fell", 2: "stalled", 3: "solver_diverged", 4: "time_limit"}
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
    import platform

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
    """Why ``config`` cannot run natively, or None when it can."""
    if config.model not in ("rimless-torso", "rimless"):
        return f"model {config.model!r} has no native implementation"
    if config.controller not in NATIVE_CONTROLLERS:
        return (f"controller {config.controller!r} has no native implementation (native: "
                f"{', '.join(NATIVE_CONTROLLERS)})")
    if config.controller in ("ozc", "nmpc") and config.model != "rimless-torso":
        return f"controller {config.controller!r} needs the model 'rimless-torso'"
    if config.controller == "nmpc":
        try:
            import rimless.control.nmpc  # noqa: F401
        except ImportError:
            return "controller 'nmpc' is not available"
    return _compiler_reason()


_COMPILER: dict[tuple[str, ...], str | None] = {}


def _compiler_reason() -> str | None:
    """Why there is no compiler (None: there is one), looked up once per environment."""
    from rimless.codegen import find_compiler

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


def _program_key(config: Config) -> tuple:
    """The settings that change the generated code (hashable; the run-time settings of
    ``_RUNTIME_SIM_FIELDS`` are left out)."""
    sim = tuple((f.name, getattr(config.sim, f.name)) for f in dataclasses.fields(config.sim)
                if f.name not in _RUNTIME_SIM_FIELDS)
    return (config.model, config.controller, config.robot, config.ground, sim,
            config.ozc if config.controller == "ozc" else None,
            config.nmpc if config.controller == "nmpc" else None)


@dataclass(frozen=True)
class _Layout:
    n_x: int
    n_u: int
    n_w: int
    n_q: int


class NativeProgram:
    """The compiled native walk of one configuration's model and controller.

    Build with :func:`program` (cached per process).  :meth:`run` simulates a configuration that
    differs from the one it was built for only in run-time settings (initial state, stop rule,
    disturbance and its seed, impact detection).
    """

    def __init__(self, config: Config) -> None:
        from rimless.control import make_controller
        from rimless.hybrid import WalkerHybridSystem
        from rimless.model import build_model
        from rimless.sim.integrator import build_stepper
        from rimless.sim.simulator import GUARD_TOL

        reason = unsupported_reason(config)
        if reason is not None:
            raise NativeUnsupportedError(f"controller: {reason}")
        self.key = _program_key(config)
        model = build_model(config.model, config.robot, config.ground)
        system = WalkerHybridSystem(model)
        self.model, self.system = model, system
        # The Python controller: its period, name and reset (C/GMRES initialisation) are the
        # ones the Python path uses.
        self.controller = make_controller(config, model)
        self.kind = config.controller
        self.layout = _Layout(system.n_x, system.n_u, system.n_w, model.n_q)
        n_x, n_u, n_q = system.n_x, system.n_u, model.n_q
        self.period = float(self.controller.period)
        # The integrator of the Python path: same interval bound, same substeps, same code.
        h_max = min(self.period, float(config.sim.disturbance_dt))
        step = build_stepper(system, h_max, config.sim.substep)[0].fn

        x = ca.SX.sym("x", n_x)
        q, dq = x[:n_q], x[n_q:]
        # Terminal checks of WalkerHybridSystem.terminal_status and its base position.
        aux = ca.Function("nw_aux", [x], system.checks(x), ["x"],
                          ["hub_height", "back_height", "hub"])
        dqa_plus, impulse = model.impact_map(q, dq)
        q_new = ca.vertcat(q[0] - model.alpha, *(q[i] for i in range(1, n_q)))
        impact = ca.Function("nw_impact", [x], [ca.vertcat(q_new, dqa_plus[:n_q]), impulse,
                                                model.front_foot(q)],
                             ["x"], ["x_plus", "impulse", "foot_shift"])
        guard = ca.Function("nw_guard", [x], [system.guard(x)], ["x"], ["g"])
        ctrl, defines = self._controller_function(config, x)
        defines.update(NW_NX=n_x, NW_NU=n_u, NW_NW=system.n_w, NW_NQ=n_q,
                       NW_HAS_TORSO=int(model.has_torso), NW_GUARD_TOL=repr(GUARD_TOL))
        # One library per impact detection mode (compiled on first use).
        self._defines = {exact: {**defines, "NW_EXACT": int(exact)} for exact in (True, False)}
        self._libs: dict[bool, Any] = {}
        self._functions = [ca.Function("nw_step", step.sx_in(), step.call(step.sx_in()),
                                       ["xs", "du", "w", "h"], ["xs_next", "g"]),
                           guard, aux, impact, ctrl]
        self._lock = threading.Lock()

    # -- construction ------------------------------------------------------------------
    def _controller_function(self, config: Config, x: ca.SX) -> tuple[ca.Function, dict]:
        n_u = self.layout.n_u
        if self.kind == "ozc":
            from rimless.control.ozc import ozc_law

            law = ozc_law(self.model, config.ozc)
            return ca.Function("nw_ctrl", [x], [law(x)], ["x"], ["u"]), {"NW_CTRL": 1}
        if self.kind == "nmpc":
            return self._cgmres_function(config)
        # "none": u = 0 (a function is still generated so that the driver links)
        return ca.Function("nw_ctrl", [x], [ca.SX.zeros(max(n_u, 1))], ["x"], ["u"]), \
            {"NW_CTRL": 0}

    def _cgmres_function(self, config: Config) -> tuple[ca.Function, dict]:
        fn, info = cgmres_update_function(self.controller)
        self.dim, self.n_p = info["dim"], info["n_p"]
        return fn, {"NW_CTRL": 2, "NW_DIM": self.dim, "NW_NP": self.n_p,
                    "NW_RAMP": int(config.nmpc.input_mode == "ramp"),
                    "NW_APPLY_CURRENT": int(info["apply"] == "current")}

    def library(self, exact: bool = True) -> Any:
        """The loaded library (compiled or from the disk cache on first use)."""
        lib = self._libs.get(exact)
        if lib is None:
            from rimless.codegen import compile_library

            head = "".join(f"#define {k} {v}\n" for k, v in self._defines[exact].items())
            driver = _c_source("driver.c").replace("/* CGMRES_SAMPLE_H */",
                                                   _c_source("cgmres_sample.h"))
            lib = compile_library(self._functions, extra_source="\n" + head + driver,
                                  extra_flags=native_flags())
            fn = lib.rl_native_walk
            fn.restype = ctypes.c_int
            fn.argtypes = None
            self._libs[exact] = lib
        return lib

    # -- running -----------------------------------------------------------------------
    def _controller_memory(self, t0: float, x0: np.ndarray) -> np.ndarray:
        ctrl = self.controller
        ctrl.reset(t0, x0.copy())
        if self.kind != "nmpc":
            return np.zeros(1)
        solver = ctrl.solver
        return np.concatenate([solver.U, solver.dU, [ctrl.u1, t0], np.asarray(ctrl.p, float)])

    def _disturbance(self, sim: Any, n: int) -> np.ndarray:
        from rimless.sim.disturbance import disturbance_sequence

        d = disturbance_sequence(sim.seed, n, sim.disturbance_std_contact,
                                 sim.disturbance_std_hip)
        return np.ascontiguousarray(d[:, :self.layout.n_w])

    def run(self, config: Config, *, disturbance: np.ndarray | None = None,
            _key: tuple | None = None):
        """Simulate ``config`` (same model/controller/integrator settings as the build).

        Returns the :class:`~rimless.sim.Trajectory` that :func:`rimless.sim.simulate` gives,
        with ``metadata["simulator"] = "native"``.
        """
        from rimless.sim.trajectory import Impact, Trajectory

        if (_key or _program_key(config)) != self.key:
            raise ValueError("config: differs from the program's in settings that change the "
                             "generated code; build its own program")
        sim = config.sim
        lay = self.layout
        n_x, n_u, n_w = lay.n_x, lay.n_u, lay.n_w
        x0 = (np.asarray(sim.x0[: lay.n_q] + sim.x0[2: 2 + lay.n_q], float) if lay.n_q == 1
              else np.asarray(sim.x0, float))
        t0 = 0.0
        dt_c, dt_d = self.period, float(sim.disturbance_dt)
        t_stop = t0 + (sim.duration if sim.duration is not None else sim.max_duration)
        n_dist = int(math.ceil((t_stop - t0) / dt_d)) + 2
        if disturbance is not None:
            dist = np.ascontiguousarray(np.asarray(disturbance, float)[:, :n_w])
            n_dist = len(dist)
        else:
            # The first rows of a seeded sequence do not depend on its length: draw what a walk
            # usually needs and all n_dist rows only if the run asks for more.
            dist = self._disturbance(sim, min(n_dist, _FIRST_DRAW))
        steps_limit = sim.steps if (sim.steps is not None and sim.duration is None) else -1
        n_samples = int(math.floor((t_stop - t0) / dt_c)) + 3
        n_redraws = int(math.floor((t_stop - t0) / dt_d)) + 3
        imp_cap = steps_limit if steps_limit >= 0 else max(64, n_samples // 8)
        lib = self.library(sim.impact_detection == "exact")
        cfg_d = np.array([t0, t_stop, dt_c, dt_d, _BRENT_XTOL, _BRENT_RTOL])
        cfg_i = np.array([int(sim.duration is not None), steps_limit, n_dist,
                          _BRENT_MAXITER, len(dist)], np.int64)
        with self._lock:
            mem = self._controller_memory(t0, x0)
        while True:
            cap = n_samples + n_redraws + 2 * imp_cap + 8
            bufs = {"t": np.empty(cap), "x": np.empty((cap, n_x)), "u": np.empty((cap, n_u)),
                    "w": np.empty((cap, n_w)), "e": np.empty(cap), "foot": np.empty((cap, 2)),
                    "hub": np.empty((cap, 2))}
            imp = np.empty((imp_cap, 2 * n_x + 5))
            imp_index = np.empty(imp_cap, np.int64)
            samp = np.empty((n_samples + 2, 3))
            counts = np.zeros(3, np.int64)
            err_x = np.zeros(1)
            m = mem.copy()
            rc = lib.rl_native_walk(
                _ptr(cfg_d), _ptr(cfg_i), _ptr(x0), _ptr(dist), _ptr(m),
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
        n, k, ns = (int(c) for c in counts)
        impacts = [Impact(t=float(row[0]), index=int(i), x_minus=row[1:1 + n_x].copy(),
                          x_plus=row[1 + n_x:1 + 2 * n_x].copy(),
                          impulse=row[1 + 2 * n_x:3 + 2 * n_x].copy(),
                          foot=row[3 + 2 * n_x:5 + 2 * n_x].copy())
                   for row, i in zip(imp[:k], imp_index[:k], strict=True)]
        traj = Trajectory(
            t=bufs["t"][:n].copy(), x=bufs["x"][:n].copy(), u=bufs["u"][:n].copy(),
            w=bufs["w"][:n].copy(), work=bufs["e"][:n].copy(), hub=bufs["hub"][:n].copy(),
            foot=bufs["foot"][:n].copy(), impacts=impacts, status=_STATUS[rc],
            state_names=tuple(self.system.state_names), sample_t=samp[:ns, 0].copy(),
            update_s=samp[:ns, 1].copy(), residual=samp[:ns, 2].copy())
        traj.metadata.update({"controller": self.controller.name, "model": config.model,
                              "params": config.to_dict(), "simulator": "native"})
        return traj


def _c_source(name: str) -> str:
    """A C file of this package (kept as .c/.h files, read with importlib.resources)."""
    return resources.files("rimless.native").joinpath(name).read_text()


def _ptr(a: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(a.ctypes.data)


def cgmres_update_function(controller: Any) -> tuple[ca.Function, dict[str, Any]]:
    """The C/GMRES controller's whole update as one CasADi function (eqs 18-26).

    ``nw_ctrl(t, x, U, dU_prev, p) -> (U_new, dU, F_norm)`` with t the time since the
    controller's reset, x the augmented state [theta1, theta2, dtheta1, dtheta2, u1].  It is
    the solver's own fused update (:class:`rimless.control.cgmres.CGMRESSolver`), so the
    arithmetic is the Python path's; ``F_norm`` is the residual the controller reports: at the
    U held before the update when it applies that one (Ohtsuka's ordering,
    ``apply="current"``), else at the updated U (the residual function of eq 18).

    Returns the function and ``{"dim", "n_p", "apply"}``.
    """
    from rimless.control.ocp import residual

    solver = controller.solver
    fused = getattr(solver, "update_function", None)
    if fused is None:
        raise NativeUnsupportedError("controller: the C/GMRES solver exposes no fused update")
    apply = getattr(controller, "apply", "current")
    args = [ca.SX.sym(fused.name_in(i), *fused.size_in(i)) for i in range(fused.n_in())]
    t, xa, _, _, p = args
    out = dict(zip(fused.name_out(), fused.call(args), strict=True))
    if apply == "current":
        norm = out["F_norm_prior"]
    else:
        F = residual(controller.ocp, solver.N, solver.settings.cost_form)
        norm = ca.norm_2(F(out["U_new"], xa, solver.horizon.length(t), p))
    fn = ca.Function("nw_ctrl", args, [out["U_new"], out["dU"], norm],
                     ["t", "x", "U", "dU_prev", "p"], ["U_new", "dU", "F_norm"], {"cse": True})
    return fn, {"dim": int(solver.dim), "n_p": int(fused.numel_in(4)), "apply": apply}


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
