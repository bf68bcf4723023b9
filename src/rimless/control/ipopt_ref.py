"""The exact reference for C/GMRES: the same discretised OCP solved to optimality by IPOPT.

min_U J(U; x, T(t), p) with J from :func:`rimless.control.ocp.discrete_cost` (single shooting,
N * nu unconstrained variables, exact Hessian by AD), warm started from the previous solution.
At the optimum the C/GMRES residual F vanishes (F = dJ/dU / tau in the continuous form, dJ/dU in
the literal one), so this is what C/GMRES approximates, and what a user would otherwise run.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from rimless.control.cgmres import Horizon
from rimless.control.ocp import CostForm, OptimalControlProblem, discrete_cost

__all__ = ["IpoptReference"]

_DEFAULT_OPTIONS: dict[str, Any] = {
    "ipopt.tol": 1e-12,
    "ipopt.acceptable_tol": 1e-10,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 200,
    "print_time": False,
}


class IpoptReference:
    """Solve the discretised OCP exactly at a given time and state.

    Parameters
    ----------
    ocp : OptimalControlProblem
        The problem.
    N : int
        Euler steps over the horizon (U has ``N * nu`` entries).
    horizon : Horizon
        T(t) = Tf (1 - exp(-alpha (t - t0))); ``t0`` is set by :meth:`reset` (default 0).
    form : {"continuous", "literal"}
        Cost discretisation (paper notes 6).
    ipopt_options : dict, optional
        CasADi ``nlpsol`` options merged over the defaults (tol 1e-12, silent).
    """

    def __init__(self, ocp: OptimalControlProblem, *, N: int, horizon: Horizon,
                 form: CostForm = "continuous",
                 ipopt_options: dict[str, Any] | None = None) -> None:
        if not isinstance(horizon, Horizon):
            raise TypeError(f"horizon: expected a Horizon, got {type(horizon).__name__}")
        if ocp.nc:
            raise ValueError(f"ocp: {ocp.name} has equality constraints; the reference solves "
                             "unconstrained problems (give the condensed form)")
        self.ocp = ocp
        self.N = N
        self.horizon = horizon
        self.form = form
        self.dim = N * ocp.nu
        self._J = discrete_cost(ocp, N, form)
        U, x0, T, p = self._J.sx_in()
        nlp = {"x": U, "p": ca.vertcat(x0, T, p), "f": self._J(U, x0, T, p)}
        opts = dict(_DEFAULT_OPTIONS)
        opts.update(ipopt_options or {})
        self._solver = ca.nlpsol(f"{ocp.name}_ipopt{N}", "ipopt", nlp, opts)
        self._t0 = 0.0
        self._U = np.zeros(self.dim)

    def reset(self, t0: float, U: np.ndarray | None = None) -> None:
        """Start the horizon clock at ``t0`` and set the warm start (default zeros)."""
        self._t0 = float(t0)
        self._U = np.zeros(self.dim) if U is None else np.asarray(U, dtype=float).ravel().copy()

    def solve(self, t: float, x: np.ndarray, p: np.ndarray | None = None,
              U_guess: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Minimise J(U; x, T(t), p).

        Parameters
        ----------
        t : float
            Time [s]; the horizon is T(t - t0).
        x : numpy.ndarray
            State, shape ``(nx,)``.
        p : numpy.ndarray, optional
            Parameters, shape ``(np,)`` (default zeros).
        U_guess : numpy.ndarray, optional
            Initial guess, shape ``(N * nu,)``; default the previous solution.

        Returns
        -------
        U : numpy.ndarray
            The optimum, shape ``(N * nu,)``.
        info : dict
            ``success``, ``status`` (IPOPT's return status), ``iterations``, ``J``, ``T``,
            ``solve_s`` (wall time [s]).
        """
        x = np.asarray(x, dtype=float).ravel()
        if x.shape != (self.ocp.nx,):
            raise ValueError(f"x: expected {self.ocp.nx} entries, got shape {x.shape}")
        pp = np.zeros(self.ocp.np) if p is None else np.asarray(p, dtype=float).ravel()
        if pp.shape != (self.ocp.np,):
            raise ValueError(f"p: expected {self.ocp.np} entries, got shape {pp.shape}")
        guess = self._U if U_guess is None else np.asarray(U_guess, dtype=float).ravel()
        T = float(self.horizon.length(t - self._t0))
        start = time.perf_counter()
        sol = self._solver(x0=guess, p=np.concatenate([x, [T], pp]))
        elapsed = time.perf_counter() - start
        stats = self._solver.stats()
        U = np.asarray(sol["x"].full()).ravel()
        self._U = U.copy()
        info = {"success": bool(stats["success"]), "status": stats["return_status"],
                "iterations": int(stats.get("iter_count", -1)), "J": float(sol["f"]),
                "T": T, "solve_s": elapsed}
        return U, info
