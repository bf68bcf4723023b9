"""A symbolic optimal control problem and its Euler discretisation over the horizon (Section 3.2).

The problem is given by CasADi SX expressions: dynamics dx/dt = f(x, u, p), stage cost L(x, u, p)
and terminal cost phi(x, p).  Every derivative (of the Hamiltonian H = L + lambda^T f and of phi)
comes from CasADi's automatic differentiation; nothing is typed by hand (paper notes 6).

Two discretisations of the horizon [0, T] into N steps of tau = T / N are offered
(``cost_form``):

``"continuous"`` (default; Ohtsuka 2004, paper notes 6)
    x_{i+1} = x_i + tau f(x_i, u_i),  J = phi(x_N) + sum_i tau L(x_i, u_i).  Costates
    lambda_N = phi_x(x_N), lambda_i = lambda_{i+1} + tau H_x(x_i, u_i, lambda_{i+1}), and the
    optimality residual F_i = H_u(x_i, u_i, lambda_{i+1}), the stationarity condition dJ/du_i
    divided by tau, so F = (1 / tau) dJ/dU.
``"literal"`` (eqs 8-18 and 21-26 as printed)
    the same state recursion, J = phi(x_N) + sum_i L(x_i, u_i) *without* tau, and the discrete
    Hamiltonian H = L + lambda^T (x + tau f) of eqs (13)-(16): lambda_i = dH/dx,
    F_i = dH/du = dJ/du_i.  Kept because the paper prints it; with Table III's weights and a
    horizon growing from zero the input's authority vanishes (tau -> 0 while L does not scale) and
    the walker falls within half a second.

Equality constraints C(x, u, p) = 0 (``C``, nc rows; continuous form only) enter as in
Ohtsuka's C/GMRES: a multiplier mu_i per stage joins the unknowns, H = L + lambda^T f + mu^T C,
and the stage's residual is [H_u; C] (the gradient of the discretised Lagrangian
J + sum_i tau mu_i^T C_i, divided by tau).  An inequality becomes such an equality with a dummy
input (its author adds it to u, with a small linear cost that keeps it away from zero), e.g. the
torque bound of :func:`rimless.control.nmpc.walker_ocp`.  Stage i's unknowns are
[u_i (nu); mu_i (nc)], ``nuc = nu + nc`` per stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import casadi as ca

CostForm = Literal["continuous", "literal"]
COST_FORMS: tuple[str, ...] = ("continuous", "literal")

__all__ = ["COST_FORMS", "CostForm", "OptimalControlProblem", "discrete_cost", "residual",
           "rollout", "shooting_residual"]


def _is_column(e: ca.SX) -> bool:
    return e.size2() == 1 or e.numel() == 0


@dataclass(frozen=True, kw_only=True, eq=False)
class OptimalControlProblem:
    """min phi(x(T), p) + int_0^T L(x, u, p) dt subject to dx/dt = f(x, u, p), x(0) = x0.

    Parameters
    ----------
    x : casadi.SX
        State symbol, a column of ``nx`` symbolic primitives.
    u : casadi.SX
        Input symbol, ``(nu, 1)``.
    p : casadi.SX
        Parameter symbol, ``(np, 1)``; ``casadi.SX(0, 1)`` when there is none.
    f : casadi.SX
        Continuous dynamics dx/dt, ``(nx, 1)``, depending on x, u, p only.
    L : casadi.SX
        Stage cost, scalar, depending on x, u, p only.
    phi : casadi.SX
        Terminal cost, scalar, depending on x, p only.
    name : str
        Prefix of the generated CasADi functions (and of the compiled C symbols).
    C : casadi.SX, optional
        Equality constraints ``(nc, 1)`` on x, u, p (default: none).
    """

    x: ca.SX
    u: ca.SX
    p: ca.SX
    f: ca.SX
    L: ca.SX
    phi: ca.SX
    name: str = "ocp"
    C: ca.SX | None = None

    def __post_init__(self) -> None:
        for label in ("x", "u", "p"):
            s = getattr(self, label)
            if not isinstance(s, ca.SX) or not _is_column(s) or not s.is_valid_input():
                raise ValueError(f"{label}: expected a column of SX symbols, got {s!r}")
        if self.nx == 0 or self.nu == 0:
            raise ValueError(f"x, u: need at least one state and one input, got nx={self.nx}, "
                             f"nu={self.nu}")
        if tuple(self.f.shape) != (self.nx, 1):
            raise ValueError(f"f: expected shape ({self.nx}, 1), got {self.f.shape}")
        for label in ("L", "phi"):
            if getattr(self, label).numel() != 1:
                raise ValueError(f"{label}: expected a scalar, got shape "
                                 f"{getattr(self, label).shape}")
        if self.C is not None and (not isinstance(self.C, ca.SX) or self.C.size2() != 1
                                   or self.C.numel() == 0):
            raise ValueError(f"C: expected a column of constraint expressions, got {self.C!r}")
        if not self.name.isidentifier():
            raise ValueError(f"name: must be an identifier, got {self.name!r}")
        try:
            ca.Function("check", [self.x, self.u, self.p], [self.f, self.L])
            ca.Function("check", [self.x, self.p], [self.phi])
            if self.C is not None:
                ca.Function("check", [self.x, self.u, self.p], [self.C])
        except RuntimeError as e:
            raise ValueError("f, L may depend only on x, u, p and phi only on x, p "
                             f"(free symbols found): {str(e).splitlines()[-1]}") from None

    @property
    def nx(self) -> int:
        """Number of states."""
        return int(self.x.numel())

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return int(self.u.numel())

    @property
    def nc(self) -> int:
        """Number of equality constraints per stage (multipliers mu)."""
        return 0 if self.C is None else int(self.C.numel())

    @property
    def nuc(self) -> int:
        """Unknowns per stage of the residual: nu inputs and nc multipliers."""
        return self.nu + self.nc

    @property
    def np(self) -> int:
        """Number of parameters."""
        return int(self.p.numel())

    # -- derived functions (all by AD) -----------------------------------------------------
    @cached_property
    def lam(self) -> ca.SX:
        """Costate symbol lambda, ``(nx, 1)``."""
        return ca.SX.sym("lam", self.nx)

    @cached_property
    def mu(self) -> ca.SX:
        """Multiplier symbol mu, ``(nc, 1)``."""
        return ca.SX.sym("mu", self.nc)

    @cached_property
    def _h_args(self) -> tuple[list[ca.SX], list[str]]:
        # (x, u, lam, p), with mu last when there are constraints
        args, names = [self.x, self.u, self.lam, self.p], ["x", "u", "lam", "p"]
        if self.nc:
            args, names = args + [self.mu], names + ["mu"]
        return args, names

    @cached_property
    def constraints(self) -> ca.Function:
        """``C(x, u, p)`` (only with constraints)."""
        if self.C is None:
            raise ValueError(f"{self.name}: has no constraints")
        return ca.Function(f"{self.name}_C", [self.x, self.u, self.p], [self.C],
                           ["x", "u", "p"], ["C"])

    @cached_property
    def dynamics(self) -> ca.Function:
        """``f(x, u, p) -> dx/dt``."""
        return ca.Function(f"{self.name}_f", [self.x, self.u, self.p], [self.f],
                           ["x", "u", "p"], ["dx"])

    @cached_property
    def stage_cost(self) -> ca.Function:
        """``L(x, u, p)``."""
        return ca.Function(f"{self.name}_L", [self.x, self.u, self.p], [self.L],
                           ["x", "u", "p"], ["L"])

    @cached_property
    def terminal_cost(self) -> ca.Function:
        """``phi(x, p)``."""
        return ca.Function(f"{self.name}_phi", [self.x, self.p], [self.phi], ["x", "p"],
                           ["phi"])

    @cached_property
    def H(self) -> ca.SX:
        """Hamiltonian H = L + lambda^T f (eq 13 in continuous time, eq 24) + mu^T C."""
        H = self.L + ca.dot(self.lam, self.f)
        return H + ca.dot(self.mu, self.C) if self.nc else H

    @cached_property
    def hamiltonian(self) -> ca.Function:
        """``H(x, u, lam, p[, mu])``."""
        args, names = self._h_args
        return ca.Function(f"{self.name}_H", args, [self.H], names, ["H"])

    @cached_property
    def Hx(self) -> ca.Function:
        """``Hx(x, u, lam, p[, mu]) -> (dH/dx)^T``, ``(nx, 1)`` (the costate equation, eq 15)."""
        args, names = self._h_args
        return ca.Function(f"{self.name}_Hx", args, [ca.gradient(self.H, self.x)], names,
                           ["Hx"])

    @cached_property
    def Hu(self) -> ca.Function:
        """``Hu(x, u, lam, p[, mu]) -> (dH/du)^T``, ``(nu, 1)`` (the stationarity condition,
        eq 16)."""
        args, names = self._h_args
        return ca.Function(f"{self.name}_Hu", args, [ca.gradient(self.H, self.u)], names,
                           ["Hu"])

    @cached_property
    def phix(self) -> ca.Function:
        """``phix(x, p) -> (dphi/dx)^T``, ``(nx, 1)`` (the terminal costate, eq 14)."""
        return ca.Function(f"{self.name}_phix", [self.x, self.p],
                           [ca.gradient(self.phi, self.x)], ["x", "p"], ["phix"])

    @cached_property
    def _discrete_hamiltonian(self) -> tuple[ca.Function, ca.Function, ca.SX]:
        # Eqs (13)-(16) with the Euler map x + tau f as the discrete dynamics.
        tau = ca.SX.sym("tau")
        Hd = self.L + ca.dot(self.lam, self.x + tau * self.f)
        args = [self.x, self.u, self.lam, self.p, tau]
        names = ["x", "u", "lam", "p", "tau"]
        return (ca.Function(f"{self.name}_Hdx", args, [ca.gradient(Hd, self.x)], names,
                            ["Hdx"]),
                ca.Function(f"{self.name}_Hdu", args, [ca.gradient(Hd, self.u)], names,
                            ["Hdu"]), tau)


def _check_form(N: int, form: str, ocp: OptimalControlProblem | None = None) -> None:
    if form not in COST_FORMS:
        raise ValueError(f"form: {form!r} is not one of {', '.join(map(repr, COST_FORMS))}")
    if ocp is not None and ocp.nc and form != "continuous":
        raise ValueError(f"form: constraints need the 'continuous' form, got {form!r}")
    if not isinstance(N, int) or isinstance(N, bool) or N < 1:
        raise ValueError(f"N: expected a positive integer, got {N!r}")


def _symbols(ocp: OptimalControlProblem, N: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    U = ca.SX.sym("U", N * ocp.nuc)
    x0 = ca.SX.sym("x0", ocp.nx)
    T = ca.SX.sym("T")
    p = ca.SX.sym("p", ocp.np)
    return U, x0, T, p


def _stage(ocp: OptimalControlProblem, U: ca.SX, i: int) -> tuple[ca.SX, ca.SX]:
    """(u_i, mu_i) of stage i of U = [u_0; mu_0; u_1; mu_1; ...]."""
    k = i * ocp.nuc
    return U[k:k + ocp.nu], U[k + ocp.nu:k + ocp.nuc]


def rollout(ocp: OptimalControlProblem, U: ca.SX, x0: ca.SX, T: ca.SX, p: ca.SX,
            N: int) -> list[ca.SX]:
    """Forward Euler sweep x_{i+1} = x_i + (T/N) f(x_i, u_i, p); returns [x_0, ..., x_N]."""
    tau = T / N
    xs = [x0]
    for i in range(N):
        xs.append(xs[-1] + tau * ocp.dynamics(xs[-1], _stage(ocp, U, i)[0], p))
    return xs


def discrete_cost(ocp: OptimalControlProblem, N: int,
                  form: CostForm = "continuous") -> ca.Function:
    """The discretised cost ``J(U, x0, T, p)`` (eqs 8-12 / 21-23; paper notes 6).

    ``U = [u_0; ...; u_{N-1}]`` has ``N * nu`` entries (with constraints, ``N * nuc``: the
    multipliers do not enter J); ``T`` is the horizon length [s].  In the continuous form
    J = phi(x_N) + sum_i (T/N) L(x_i, u_i); in the literal form the sum has no T/N.
    """
    _check_form(N, form, ocp)
    U, x0, T, p = _symbols(ocp, N)
    xs = rollout(ocp, U, x0, T, p, N)
    weight = T / N if form == "continuous" else 1.0
    J = ocp.terminal_cost(xs[N], p)
    for i in range(N):
        J += weight * ocp.stage_cost(xs[i], _stage(ocp, U, i)[0], p)
    return ca.Function(f"{ocp.name}_J{N}_{form}", [U, x0, T, p], [J], ["U", "x0", "T", "p"],
                       ["J"])


def _stage_residual(ocp: OptimalControlProblem, x: ca.SX, U: ca.SX, i: int, lam: ca.SX,
                    p: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(F_i, H_x) of stage i in the continuous form: F_i = [H_u; C], H at lambda_{i+1}."""
    u_i, mu_i = _stage(ocp, U, i)
    args = (x, u_i, lam, p, mu_i) if ocp.nc else (x, u_i, lam, p)
    F = ocp.Hu(*args)
    if ocp.nc:
        F = ca.vertcat(F, ocp.constraints(x, u_i, p))
    return F, ocp.Hx(*args)


def residual(ocp: OptimalControlProblem, N: int, form: CostForm = "continuous") -> ca.Function:
    """The optimality residual ``F(U, x0, T, p)`` of eq (18), ``(N * nuc, 1)``.

    Forward state sweep, backward costate sweep (eqs 14-15), then F_i = H_u (eq 16), and
    [H_u; C] with constraints.  In the continuous form F = (N / T) dJ/dU (the stationarity
    condition divided by tau; well defined at T = 0, where F_i = H_u(x0, u_i, phi_x(x0))); in
    the literal form F = dJ/dU.
    """
    _check_form(N, form, ocp)
    U, x0, T, p = _symbols(ocp, N)
    xs = rollout(ocp, U, x0, T, p, N)
    tau = T / N
    lam = ocp.phix(xs[N], p)
    F: list[ca.SX] = [None] * N  # type: ignore[list-item]
    if form == "continuous":
        for i in reversed(range(N)):
            F[i], Hx = _stage_residual(ocp, xs[i], U, i, lam, p)
            lam = lam + tau * Hx
    else:
        Hdx, Hdu, _ = ocp._discrete_hamiltonian
        for i in reversed(range(N)):
            u_i = _stage(ocp, U, i)[0]
            F[i] = Hdu(xs[i], u_i, lam, p, tau)
            lam = Hdx(xs[i], u_i, lam, p, tau)
    return ca.Function(f"{ocp.name}_F{N}_{form}", [U, x0, T, p], [ca.vertcat(*F)],
                       ["U", "x0", "T", "p"], ["F"])


def shooting_residual(ocp: OptimalControlProblem, N: int) -> ca.Function:
    """Multiple shooting: ``G(U, x0, T, p, D) -> (F, S)`` and ``defects(U, x0, T, p, S) -> D``.

    Returns the pair of functions (continuous form).  ``S = [x_1..x_N, lambda_1..lambda_N]``
    (``2 N nx``) holds the shooting nodes of states and costates; ``D`` (same layout) their
    defects,

        d^x_{i+1} = x_{i+1} - (x_i + tau f(x_i, u_i)),      x_0 = x0,
        d^l_N = lambda_N - phi_x(x_N),   d^l_i = lambda_i - (lambda_{i+1} + tau H_x(i)).

    ``G`` rebuilds the nodes from x0, U and given defects (forward for the states, backward for
    the costates) and evaluates F_i = [H_u; C] at them: with D = defects(S) it is the residual
    at the stored nodes, with D = 0 the single-shooting :func:`residual`.  The condensed
    multiple-shooting C/GMRES (Shimizu, Ohtsuka and Diehl 2009; autogenu) lets the defects decay
    as dD/dt = -zeta D instead of eliminating them at every sample.
    """
    _check_form(N, "continuous", ocp)
    U, x0, T, p = _symbols(ocp, N)
    nx = ocp.nx
    D = ca.SX.sym("D", 2 * N * nx)
    S = ca.SX.sym("S", 2 * N * nx)
    tau = T / N

    def node(V: ca.SX, part: int, i: int) -> ca.SX:  # node i (1..N) of states (0) / costates (1)
        k = (part * N + i - 1) * nx
        return V[k:k + nx]

    xs = [x0]
    for i in range(N):
        xs.append(xs[-1] + tau * ocp.dynamics(xs[-1], _stage(ocp, U, i)[0], p) + node(D, 0, i + 1))
    lams: list[ca.SX] = [None] * (N + 1)  # type: ignore[list-item]
    lams[N] = ocp.phix(xs[N], p) + node(D, 1, N)
    F: list[ca.SX] = [None] * N  # type: ignore[list-item]
    for i in reversed(range(N)):
        F[i], Hx = _stage_residual(ocp, xs[i], U, i, lams[i + 1], p)
        if i > 0:
            lams[i] = lams[i + 1] + tau * Hx + node(D, 1, i)
    G = ca.Function(f"{ocp.name}_G{N}", [U, x0, T, p, D],
                    [ca.vertcat(*F), ca.vertcat(*xs[1:], *lams[1:])],
                    ["U", "x0", "T", "p", "D"], ["F", "S"])
    # defects of stored nodes S
    sx = [x0] + [node(S, 0, i) for i in range(1, N + 1)]
    sl = [None] + [node(S, 1, i) for i in range(1, N + 1)]
    dx = [sx[i + 1] - (sx[i] + tau * ocp.dynamics(sx[i], _stage(ocp, U, i)[0], p))
          for i in range(N)]
    dl: list[ca.SX] = [None] * (N + 1)  # type: ignore[list-item]
    dl[N] = sl[N] - ocp.phix(sx[N], p)
    for i in range(1, N):
        u_i, mu_i = _stage(ocp, U, i)
        args = (sx[i], u_i, sl[i + 1], p, mu_i) if ocp.nc else (sx[i], u_i, sl[i + 1], p)
        dl[i] = sl[i] - (sl[i + 1] + tau * ocp.Hx(*args))
    defects = ca.Function(f"{ocp.name}_D{N}", [U, x0, T, p, S], [ca.vertcat(*dx, *dl[1:])],
                          ["U", "x0", "T", "p", "S"], ["D"])
    return G, defects
