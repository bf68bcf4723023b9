"""C/GMRES (Ohtsuka 2004): continuation of the optimality residual, solved by GMRES (Section 3.2).

The solver tracks the solution U(t) of F(U, x, t) = 0 (eq 18, discretised as in
:func:`rimless.control.ocp.residual`) along the closed loop by imposing dF/dt = -zeta F:

    F_U dU/dt = -zeta F - F_x dx/dt - F_t,

solved at every sample by ``kmax`` GMRES iterations warm started from the previous dU/dt, then
U <- U + sampling_time * dU/dt.  Jacobian-vector products are forward differences with step h
(the paper's delta t; Table III), as in Ohtsuka's method and autogenu's solvers::

    b   = -zeta F(U, x, t) - (F(U, x + h xdot, t + h) - F(U, x, t)) / h
    A v = (F(U + h v, x + h xdot, t + h) - F(U, x + h xdot, t + h)) / h

with xdot = f(x, u_0), or exact directional derivatives by AD (``directional="exact"``).  The
horizon grows as T(t) = Tf (1 - exp(-alpha (t - t0))) (:class:`Horizon`).

Performance.  With a fixed ``kmax`` one update is straight-line code, so it is built as ONE
symbolic CasADi function (dynamics, kmax + 3 residual sweeps, the Arnoldi process with Givens
rotations, the update and ||F|| at the U it started from), generated as C, compiled
(:mod:`rimless.codegen`) and called once per sample with preallocated buffers.  A plain path
(numpy GMRES calling the compiled residual) is kept as the reference (``fused=False``); both use
the same :func:`gmres` so that they agree to rounding.
"""

from __future__ import annotations

import copy
import math
import warnings
from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np

from rimless.codegen import CompiledFunction, compile_functions
from rimless.control.ocp import (
    COST_FORMS,
    CostForm,
    OptimalControlProblem,
    residual,
    shooting_residual,
)

__all__ = ["SHOOTINGS", "CGMRESSolver", "Horizon", "SolverSettings", "gmres"]

SHOOTINGS: tuple[str, ...] = ("single", "multiple")

# Smallest positive normal double: a divisor floor that never changes a meaningful quotient.
_TINY = float(np.finfo(float).tiny)
# A new Krylov direction smaller than this fraction of the product it came from is rounding
# noise: treat it as a breakdown (the Krylov space is invariant) and use a zero vector instead.
_BREAKDOWN = 1e-14


# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Horizon:
    """Horizon length T(t) = Tf (1 - exp(-alpha (t - t0))) [s]; ``alpha == 0``: fixed T = Tf.

    Parameters
    ----------
    Tf : float
        Final horizon length [s], > 0 (Table III: 0.05 s).
    alpha : float
        Growth rate [1/s], >= 0 (Table III: 0.9; the paper's second "alpha", paper notes 8).
    """

    Tf: float
    alpha: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.Tf) and self.Tf > 0):
            raise ValueError(f"Horizon.Tf: must be > 0, got {self.Tf!r}")
        if not (math.isfinite(self.alpha) and self.alpha >= 0):
            raise ValueError(f"Horizon.alpha: must be >= 0, got {self.alpha!r}")

    def length(self, elapsed: Any) -> Any:
        """T at ``elapsed = t - t0`` (float or CasADi expression)."""
        if self.alpha == 0.0:
            return self.Tf + 0.0 * elapsed
        exp = ca.exp if isinstance(elapsed, ca.SX | ca.MX) else math.exp
        return self.Tf * (1.0 - exp(-self.alpha * elapsed))

    def rate(self, elapsed: Any) -> Any:
        """dT/dt at ``elapsed = t - t0`` [s/s]."""
        if self.alpha == 0.0:
            return 0.0 * elapsed
        exp = ca.exp if isinstance(elapsed, ca.SX | ca.MX) else math.exp
        return self.Tf * self.alpha * exp(-self.alpha * elapsed)


@dataclass(frozen=True, kw_only=True)
class SolverSettings:
    """C/GMRES settings, named as in autogenu's ``SolverSettings`` (Table III for the walker).

    Parameters
    ----------
    sampling_time : float
        Period Delta t between updates [s].
    zeta : float
        Continuation gain [1/s] (the paper: 1 / Delta t).
    finite_difference_epsilon : float
        Forward-difference step h [s] (the paper's delta t).
    kmax : int
        GMRES iterations per update (<= N * nu).
    tolerance : float
        ||F|| to reach in :meth:`CGMRESSolver.init` (the paper's er).
    max_init_iterations : int
        Newton iterations allowed in :meth:`CGMRESSolver.init`.
    directional : {"forward_difference", "exact"}
        Jacobian-vector products by forward differences (the paper) or by AD.
    cost_form : {"continuous", "literal"}
        Discretisation of the cost (see :mod:`rimless.control.ocp`; paper notes 6).
    shooting : {"single", "multiple"}
        Single shooting (the paper: the states and costates are eliminated by a sweep at
        every evaluation) or condensed multiple shooting (Shimizu, Ohtsuka and Diehl 2009):
        the shooting nodes of states and costates are unknowns of the continuation, their
        defects decay as dD/dt = -zeta D, and GMRES still solves for U only
        (:func:`rimless.control.ocp.shooting_residual`).  Multiple shooting needs the
        continuous form and forward differences.
    """

    sampling_time: float
    zeta: float
    finite_difference_epsilon: float
    kmax: int
    tolerance: float = 1e-8
    max_init_iterations: int = 50
    directional: Literal["forward_difference", "exact"] = "forward_difference"
    cost_form: CostForm = "continuous"
    shooting: Literal["single", "multiple"] = "single"

    def __post_init__(self) -> None:
        for name in ("sampling_time", "zeta", "finite_difference_epsilon", "tolerance"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"SolverSettings.{name}: must be a number > 0, got {v!r}")
        for name in ("kmax", "max_init_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"SolverSettings.{name}: must be an integer >= 1, got {v!r}")
        if self.directional not in ("forward_difference", "exact"):
            raise ValueError(f"SolverSettings.directional: {self.directional!r} is not one of "
                             f"'forward_difference', 'exact'")
        if self.cost_form not in COST_FORMS:
            raise ValueError(f"SolverSettings.cost_form: {self.cost_form!r} is not one of "
                             f"{', '.join(map(repr, COST_FORMS))}")
        if self.shooting not in SHOOTINGS:
            raise ValueError(f"SolverSettings.shooting: {self.shooting!r} is not one of "
                             f"{', '.join(map(repr, SHOOTINGS))}")
        if self.shooting == "multiple" and (self.cost_form != "continuous"
                                            or self.directional != "forward_difference"):
            raise ValueError("SolverSettings.shooting: 'multiple' needs cost_form "
                             "'continuous' and directional 'forward_difference'")


# ---------------------------------------------------------------------------------------------
class _NumpyOps:
    sqrt = staticmethod(math.sqrt)
    fabs = staticmethod(abs)
    fmax = staticmethod(max)
    dot = staticmethod(np.dot)

    @staticmethod
    def select(cond: Any, a: Any, b: Any) -> Any:
        return a if cond else b


class _SXOps:
    sqrt = staticmethod(ca.sqrt)
    fabs = staticmethod(ca.fabs)
    fmax = staticmethod(ca.fmax)
    dot = staticmethod(ca.dot)
    select = staticmethod(ca.if_else)


def _gmres(matvec: Any, b: Any, x0: Any, kmax: int, ops: Any, zero: Any) -> Any:
    """GMRES(kmax) with modified Gram-Schmidt and Givens rotations, no early exit.

    Written once for numbers (numpy) and for symbols (CasADi SX) so that the fused compiled
    update and the reference path run the same arithmetic.  Every division is guarded: r0 = 0
    (||b|| = 0 at rest with a zero warm start) or an invariant Krylov space give zero directions
    and zero coefficients, so the result is x0 plus the meaningful part, never NaN.
    """
    r = b - matvec(x0)
    beta = ops.sqrt(ops.dot(r, r))
    V = [r / ops.fmax(beta, _TINY)]
    g: list[Any] = [beta] + [0.0] * kmax
    cols: list[list[Any]] = []
    cs: list[Any] = []
    sn: list[Any] = []
    for k in range(kmax):
        w = matvec(V[k])
        w_norm = ops.sqrt(ops.dot(w, w))
        h: list[Any] = []
        for j in range(k + 1):
            hj = ops.dot(w, V[j])
            w = w - hj * V[j]
            h.append(hj)
        hk1 = ops.sqrt(ops.dot(w, w))
        V.append(ops.select(hk1 > _BREAKDOWN * w_norm, w / ops.fmax(hk1, _TINY), zero))
        h.append(hk1)
        for j in range(k):
            hj, hj1 = h[j], h[j + 1]
            h[j] = cs[j] * hj + sn[j] * hj1
            h[j + 1] = -sn[j] * hj + cs[j] * hj1
        rho = ops.sqrt(h[k] * h[k] + h[k + 1] * h[k + 1])
        c = ops.select(rho > _TINY, h[k] / ops.fmax(rho, _TINY), 1.0)
        s = ops.select(rho > _TINY, h[k + 1] / ops.fmax(rho, _TINY), 0.0)
        h[k] = c * h[k] + s * h[k + 1]
        h[k + 1] = 0.0
        g[k + 1] = -s * g[k]
        g[k] = c * g[k]
        cs.append(c)
        sn.append(s)
        cols.append(h)
    y: list[Any] = [0.0] * kmax
    for i in reversed(range(kmax)):
        num = g[i]
        for j in range(i + 1, kmax):
            num = num - cols[j][i] * y[j]
        d = cols[i][i]
        ok = ops.fabs(d) > _TINY
        y[i] = ops.select(ok, num / ops.select(ok, d, 1.0), 0.0)
    x = x0
    for i in range(kmax):
        x = x + y[i] * V[i]
    return x


def gmres(matvec: Any, b: np.ndarray, x0: np.ndarray, kmax: int) -> np.ndarray:
    """Solve A x = b approximately by ``kmax`` GMRES iterations from ``x0``.

    Parameters
    ----------
    matvec : callable
        ``v -> A v`` for float64 vectors of the length of ``b``.
    b, x0 : numpy.ndarray
        Right-hand side and initial guess, shape ``(n,)``.
    kmax : int
        Number of iterations (the Krylov dimension), >= 1.  With ``kmax = n`` the result is
        exact up to rounding for a nonsingular A.

    Returns
    -------
    numpy.ndarray
        The iterate minimising ||b - A x|| over x0 + K_kmax(A, r0).  If r0 = 0 (e.g. b = 0 and
        x0 = 0) it is x0, without NaN.
    """
    b = np.asarray(b, dtype=float).ravel()
    x0 = np.asarray(x0, dtype=float).ravel()
    if b.shape != x0.shape:
        raise ValueError(f"x0: expected shape {b.shape} like b, got {x0.shape}")
    if isinstance(kmax, bool) or not isinstance(kmax, int) or kmax < 1:
        raise ValueError(f"kmax: expected an integer >= 1, got {kmax!r}")
    return np.asarray(_gmres(lambda v: np.asarray(matvec(v), dtype=float).ravel(), b, x0,
                             kmax, _NumpyOps, np.zeros_like(b)))


# ---------------------------------------------------------------------------------------------
class CGMRESSolver:
    """C/GMRES for an :class:`~rimless.control.ocp.OptimalControlProblem`.

    Parameters
    ----------
    ocp : OptimalControlProblem
        The problem (any nx, nu, np; nc equality constraints, whose multipliers join U).
    N : int
        Euler steps over the horizon; U has ``N * nuc`` entries ``[u_0; mu_0; ...]``
        (``N * nu`` without constraints).
    horizon : Horizon
        T(t); the clock starts at the ``t0`` given to :meth:`init`.
    settings : SolverSettings
        Sampling time, zeta, forward-difference step, kmax, ...
    compile : bool
        Compile the update to C (:mod:`rimless.codegen`); False uses CasADi's VM.
    fused : bool
        True: one fused compiled function per update.  False: the reference path (numpy GMRES
        calling the compiled residual), slower, used to check the fused one.
    residual_function : casadi.Function, optional
        An SX residual ``F(U, x0, T, p) -> F`` of shape ``(N * nu, 1)`` to track instead of
        :func:`rimless.control.ocp.residual` of ``ocp`` (e.g. the impact-aware residual of
        :mod:`rimless.control.ocp_hybrid`); ``settings.cost_form`` is then not used, and
        ``settings.shooting`` must be "single".
    """

    def __init__(self, ocp: OptimalControlProblem, *, N: int, horizon: Horizon,
                 settings: SolverSettings, compile: bool = True, fused: bool = True,
                 residual_function: ca.Function | None = None) -> None:
        if not isinstance(ocp, OptimalControlProblem):
            raise TypeError(f"ocp: expected an OptimalControlProblem, got {type(ocp).__name__}")
        if not isinstance(horizon, Horizon):
            raise TypeError(f"horizon: expected a Horizon, got {type(horizon).__name__}")
        if not isinstance(settings, SolverSettings):
            raise TypeError(f"settings: expected SolverSettings, got {type(settings).__name__}")
        if isinstance(N, bool) or not isinstance(N, int) or N < 1:
            raise ValueError(f"N: expected an integer >= 1, got {N!r}")
        dim = N * ocp.nuc
        if settings.kmax > dim:
            raise ValueError(f"settings.kmax: {settings.kmax} exceeds the dimension N * nu = "
                             f"{N} * {ocp.nuc} = {dim} of U (GMRES cannot take more "
                             f"iterations than U has unknowns); lower kmax or raise N")
        multiple = settings.shooting == "multiple"
        if multiple and (residual_function is not None or not fused):
            raise ValueError("settings.shooting: 'multiple' needs the solver's own residual "
                             "and the fused update")
        self.ocp = ocp
        self.N = N
        self.horizon = horizon
        self.settings = settings
        self.fused = fused
        self.dim = dim
        #: size of the multiple-shooting nodes S = [x_1..x_N, lambda_1..lambda_N] (0: single)
        self.n_s = 2 * N * ocp.nx if multiple else 0
        self._shooting = shooting_residual(ocp, N) if multiple else None
        self._F_sx = (residual(ocp, N, settings.cost_form) if residual_function is None
                      else residual_function)
        Usym, xsym, Tsym, psym = self._F_sx.sx_in()
        F = self._F_sx(Usym, xsym, Tsym, psym)
        vU, vx, vT = ca.SX.sym("vU", dim), ca.SX.sym("vx", ocp.nx), ca.SX.sym("vT")
        self._dF_sx = ca.Function(
            f"{ocp.name}_dF{N}", [Usym, xsym, Tsym, psym, vU, vx, vT],
            [ca.jtimes(F, ca.vertcat(Usym, xsym, Tsym), ca.vertcat(vU, vx, vT))],
            ["U", "x", "T", "p", "vU", "vx", "vT"], ["dF"])
        compiled = compile_functions([self._F_sx, self._dF_sx, ocp.dynamics], compile=compile)
        self._F, self._dF, self._f = compiled
        self.compiled = all(c.compiled for c in compiled)
        self._compile = compile
        # The fused update is compiled on the first update() (a controller that embeds
        # update_function in generated code of its own never needs it); clones share it.
        self._update_sx = self._build_update() if fused else None
        self._shared: dict[str, CompiledFunction] = {}
        self._setup_state()

    def _setup_state(self) -> None:
        ocp, dim = self.ocp, self.dim
        self._t0 = 0.0
        # State of the continuation, in buffers the compiled update reads and writes in place.
        self._t = np.zeros(1)  # time since init of the last update or init [s]
        self._x = np.zeros(ocp.nx)  # state of the last update or init
        self._p = np.zeros(ocp.np)
        self._prior = np.full(1, math.nan)
        self._pairs = [(np.zeros(dim), np.zeros(dim), np.zeros(self.n_s)) for _ in range(2)]
        self._k = 0  # index of the triple (U, dU, S) holding the current solution
        self._U, self._dU, self._S = self._pairs[0]
        self._residual_norm: float | None = math.nan
        self.init_iterations = 0
        self._runs: list[Any] | None = None

    def _bind_update(self) -> list[Any]:
        """Two bindings of the compiled fused update that swap the (U, dU) pairs: the outputs
        of one update are the inputs of the next without a copy."""
        fn = self._shared.get("update")
        if fn is None:
            fn = self._shared["update"] = CompiledFunction(self._update_sx,
                                                           compile=self._compile)
        n = 3 if self.n_s else 2  # (U, dU[, S])
        self._runs = [fn.bind([self._t, self._x, *self._pairs[k][:n], self._p],
                              [*self._pairs[1 - k][:n], self._prior]) for k in (0, 1)]
        return self._runs

    @property
    def update_function(self) -> ca.Function | None:
        """The fused symbolic update ``(t, x, U, dU_prev, p) -> (U_new, dU, F_norm_prior)``
        (t is the time since init; None for ``fused=False``), e.g. for embedding in other
        generated code.  With multiple shooting ``(t, x, U, dU_prev, S, p) -> (U_new, dU,
        S_new, F_norm_prior)``."""
        return self._update_sx

    def clone(self) -> CGMRESSolver:
        """A fresh solver (not initialised) for the same problem and settings, sharing the
        generated and compiled code: construction without code generation or compilation."""
        new = copy.copy(self)
        new._F, new._dF, new._f = self._F.clone(), self._dF.clone(), self._f.clone()
        new._setup_state()
        return new

    # -- symbolic construction ------------------------------------------------------------
    def _build_update(self) -> ca.Function:
        """The fused update ``(t, x, U, dU_prev, p) -> (U_new, dU, ||F(U, x, t)||)``."""
        ocp, s, hz = self.ocp, self.settings, self.horizon
        t = ca.SX.sym("t")  # time since init [s]
        x = ca.SX.sym("x", ocp.nx)
        U = ca.SX.sym("U", self.dim)
        dU0 = ca.SX.sym("dU_prev", self.dim)
        p = ca.SX.sym("p", ocp.np)
        if self.n_s:
            S = ca.SX.sym("S", self.n_s)
            dU, U_new, S_new, F0 = self._update_multiple(t, x, U, dU0, S, p)
            return ca.Function(f"{ocp.name}_cgmres{self.N}_ms_update", [t, x, U, dU0, S, p],
                               [U_new, dU, S_new, ca.norm_2(F0)],
                               ["t", "x", "U", "dU_prev", "S", "p"],
                               ["U_new", "dU", "S_new", "F_norm_prior"], {"cse": True})
        dU, U_new, F0 = self._update_core(t, x, U, dU0, p, hz, s, _SXOps,
                                          ca.SX.zeros(self.dim))
        return ca.Function(f"{ocp.name}_cgmres{self.N}_update", [t, x, U, dU0, p],
                           [U_new, dU, ca.norm_2(F0)], ["t", "x", "U", "dU_prev", "p"],
                           ["U_new", "dU", "F_norm_prior"],
                           {"cse": True})

    def _update_multiple(self, t: Any, x: Any, U: Any, dU0: Any, S: Any, p: Any
                         ) -> tuple[Any, Any, Any, Any]:
        """One condensed multiple-shooting C/GMRES step (symbols): GMRES on U with the nodes
        rebuilt from defects that decay at rate zeta, then U and the nodes S advanced.

        Returns dU/dt, the new U, the new S and F at the stored nodes."""
        ocp, s, hz = self.ocp, self.settings, self.horizon
        G, defects = self._shooting
        h, dt = s.finite_difference_epsilon, s.sampling_time
        T = hz.length(t)
        D = defects(U, x, T, p, S)
        F0 = G(U, x, T, p, D)[0]
        xh = x + h * ocp.dynamics(x, U[:ocp.nu], p)
        Th = hz.length(t + h)
        Dh = (1.0 - h * s.zeta) * D
        Fxh = G(U, xh, Th, p, Dh)[0]
        b = -s.zeta * F0 - (Fxh - F0) / h

        def matvec(v: Any) -> Any:
            return (G(U + h * v, xh, Th, p, Dh)[0] - Fxh) / h

        dU = _gmres(matvec, b, dU0, s.kmax, _SXOps, ca.SX.zeros(self.dim))
        S_h = G(U + h * dU, xh, Th, p, Dh)[1]
        return dU, U + dt * dU, S + (dt / h) * (S_h - S), F0

    def nodes(self, U: np.ndarray, x: np.ndarray, t: float) -> np.ndarray:
        """Multiple shooting: the consistent nodes S (zero defects) of U from x at t."""
        if not self.n_s:
            raise ValueError("nodes: the solver uses single shooting")
        G = self._shooting[0]
        return np.asarray(G(U, x, self.horizon_length(t), self._p,
                            np.zeros(self.n_s))[1]).ravel()

    def _update_core(self, t: Any, x: Any, U: Any, dU0: Any, p: Any, hz: Horizon,
                     s: SolverSettings, ops: Any, zero: Any,
                     F: Any = None, dF: Any = None,
                     f: Any = None) -> tuple[Any, Any, Any]:
        """One C/GMRES step, for symbols (SX Functions) or numbers (compiled functions).

        Returns dU/dt, the new U and F(U, x, t)."""
        F = self._F_sx if F is None else F
        dF = self._dF_sx if dF is None else dF
        f = self.ocp.dynamics if f is None else f
        nu, h = self.ocp.nu, s.finite_difference_epsilon
        T = hz.length(t)
        xdot = f(x, U[:nu], p)
        F0 = F(U, x, T, p)
        if s.directional == "forward_difference":
            xh = x + h * xdot
            Th = hz.length(t + h)
            Fxh = F(U, xh, Th, p)
            b = -s.zeta * F0 - (Fxh - F0) / h

            def matvec(v: Any) -> Any:
                return (F(U + h * v, xh, Th, p) - Fxh) / h
        else:
            b = -s.zeta * F0 - dF(U, x, T, p, zero, xdot, hz.rate(t))

            def matvec(v: Any) -> Any:
                return dF(U, x, T, p, v, 0.0 * xdot, 0.0)
        dU = _gmres(matvec, b, dU0, s.kmax, ops, zero)
        U_new = U + s.sampling_time * dU
        return dU, U_new, F0

    # -- public interface -----------------------------------------------------------------
    def horizon_length(self, t: float) -> float:
        """T(t) [s] for the clock started at :meth:`init`."""
        return float(self.horizon.length(t - self._t0))

    def residual(self, U: np.ndarray, x: np.ndarray, t: float,
                 p: np.ndarray | None = None) -> np.ndarray:
        """F(U, x, t) of eq (18), shape ``(N * nu,)``."""
        pp = self._p if p is None else p
        return self._F(U, x, self.horizon_length(t), pp)[0]

    def init(self, t0: float, x0: np.ndarray, p: np.ndarray | None = None,
             U0: np.ndarray | None = None) -> np.ndarray:
        """Start the clock at ``t0`` and solve F(U, x0, t0) = 0 by Newton-GMRES.

        Each Newton step solves F_U dU = -F exactly (GMRES with kmax = N nu and AD products),
        with backtracking on ||F||, until ||F|| < ``settings.tolerance``.  At T(t0) = 0 (a
        growing horizon) the system is F_i = H_u(x0, u_i, phi_x(x0)) = 0, still well posed.

        Parameters
        ----------
        t0 : float
            Time [s] of the first sample.
        x0 : numpy.ndarray
            State, shape ``(nx,)``.
        p : numpy.ndarray, optional
            Parameters, shape ``(np,)`` (default zeros).
        U0 : numpy.ndarray, optional
            Initial guess, shape ``(N * nu,)`` (default zeros).

        Returns
        -------
        numpy.ndarray
            U, shape ``(N * nu,)``.  A RuntimeWarning is issued if the tolerance is not reached.
        """
        self._t0 = float(t0)
        x0 = self._vector("x0", x0, self.ocp.nx)
        if p is not None:
            self._p[:] = self._vector("p", p, self.ocp.np)
        U = np.zeros(self.dim) if U0 is None else self._vector("U0", U0, self.dim)
        T = self.horizon_length(t0)
        zeros_x = np.zeros(self.ocp.nx)
        Fv = self._F(U, x0, T, self._p)[0]
        norm = float(np.linalg.norm(Fv))
        it = 0
        while norm >= self.settings.tolerance and it < self.settings.max_init_iterations:
            it += 1

            def jvp(v: np.ndarray, U: np.ndarray = U) -> np.ndarray:
                return self._dF(U, x0, T, self._p, v, zeros_x, 0.0)[0]

            step = gmres(jvp, -Fv, np.zeros(self.dim), self.dim)
            lam = 1.0
            for _ in range(30):
                trial = U + lam * step
                F_trial = self._F(trial, x0, T, self._p)[0]
                n_trial = float(np.linalg.norm(F_trial))
                if np.isfinite(n_trial) and n_trial < norm:
                    break
                lam *= 0.5
            else:
                break
            U, Fv, norm = trial, F_trial, n_trial
        if norm >= self.settings.tolerance:
            warnings.warn(f"CGMRESSolver.init: ||F|| = {norm:.3g} after {it} Newton "
                          f"iterations, above tolerance {self.settings.tolerance:g}",
                          RuntimeWarning, stacklevel=2)
        self.init_iterations = it
        self._U[:] = U
        self._dU[:] = 0.0
        if self.n_s:
            self._S[:] = self.nodes(U, x0, t0)
        self._t[0] = 0.0
        self._x[:] = x0
        self._residual_norm = norm
        self._prior[0] = norm
        return U.copy()

    def update(self, t: float, x: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
        """One C/GMRES step at time ``t`` [s] in state ``x`` (shape ``(nx,)``).

        Solves F_U dU = -zeta F - F_x xdot - F_t by GMRES(kmax) warm started from the previous
        dU, with xdot = f(x, u_0) for the u_0 of the U held before the call, then
        U <- U + sampling_time * dU.  ``p`` (shape ``(np,)``) replaces the parameters when
        given.

        Returns the new U (a copy), the continuation's estimate of the solution at
        t + sampling_time.  Which U to apply at the sample is the caller's choice: Ohtsuka's
        ordering (and autogenu's) applies the U held *before* the update, which is the estimate
        for t and the input the prediction xdot assumed; ``U[:nu]`` of the returned U is the
        other choice (see :class:`rimless.control.nmpc.NMPCController`).
        """
        self._t[0] = t - self._t0
        try:
            self._x[:] = x
            if p is not None:
                self._p[:] = p
        except ValueError:
            raise ValueError(f"x, p: expected shapes ({self.ocp.nx},), ({self.ocp.np},), got "
                             f"{np.shape(x)}, {np.shape(p)}") from None
        self._residual_norm = None  # computed on request
        if self._update_sx is None:
            self._reference_update()
        else:
            runs = self._runs or self._bind_update()
            if runs[self._k]():
                raise RuntimeError("CGMRESSolver.update: the compiled update failed")
            self._k ^= 1
            self._U, self._dU, self._S = self._pairs[self._k]
        return self._U.copy()

    def _reference_update(self) -> None:
        zero = np.zeros(self.dim)

        def F(*a: Any) -> np.ndarray:
            return self._F(*a)[0]

        def dF(*a: Any) -> np.ndarray:
            return self._dF(*a)[0]

        def f(*a: Any) -> np.ndarray:
            return self._f(*a)[0]

        dU, U_new, F0 = self._update_core(float(self._t[0]), self._x, self._U, self._dU,
                                          self._p, self.horizon, self.settings, _NumpyOps,
                                          zero, F, dF, f)
        self._U[:] = U_new
        self._dU[:] = dU
        self._prior[0] = float(np.linalg.norm(F0))

    @staticmethod
    def _vector(name: str, v: Any, n: int) -> np.ndarray:
        a = np.asarray(v, dtype=float).ravel()
        if a.shape != (n,):
            raise ValueError(f"{name}: expected {n} entries, got shape {np.shape(v)}")
        return a

    @property
    def U(self) -> np.ndarray:
        """Current solution [u_0; ...; u_{N-1}], shape ``(N * nu,)`` (a copy)."""
        return self._U.copy()

    @property
    def S(self) -> np.ndarray:
        """Multiple shooting: the nodes [x_1..x_N, lambda_1..lambda_N] (a copy; empty for
        single shooting)."""
        return self._S.copy()

    @property
    def dU(self) -> np.ndarray:
        """dU/dt of the last update, shape ``(N * nu,)`` (a copy)."""
        return self._dU.copy()

    @property
    def residual_norm(self) -> float:
        """||F(U, x, t)|| at the U returned by the last update (or init), its state and time.

        Evaluated on the first request after an update (one residual sweep)."""
        if self._residual_norm is None:
            T = self.horizon.length(float(self._t[0]))
            self._residual_norm = float(np.linalg.norm(
                self._F(self._U, self._x, T, self._p)[0]))
        return self._residual_norm

    @property
    def prior_residual_norm(self) -> float:
        """||F(U, x, t)|| at the U held *before* the last update and the state and time given.

        In Ohtsuka's ordering that U (the continuation's estimate for this sample, predicted at
        the previous one) is the one applied at the sample; this is its optimality residual.
        After :meth:`init` it is the residual of the initial solution."""
        return float(self._prior[0])
