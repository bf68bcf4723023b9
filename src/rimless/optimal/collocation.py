"""Energy-optimal periodic gaits by direct collocation (the lower bound on specific resistance).

One step of stance, t in [0, T] with T free, is cut into N intervals of length h = T / N.  On
each interval the state is a Lagrange polynomial of degree d through the interval's start node
and d Legendre collocation points; the hip torque u1 is constant on the interval (a zero-order
hold, which the simulator replays exactly with a control period h).  The NLP:

    minimise   SR = int_0^T (p+ + p-) dt / (M g D)
    subject to collocation:  dX/dt = f(X, u, 0) at every collocation point
               power split:  p+ - p- = u1 (dtheta2 - dtheta1),  p+, p- >= 0  (colloc. points)
               guard:        g(x(T)) = 0,  g(x_k) >= 0 at the other nodes
               periodicity:  x(0) = Delta(x(T))  (impact map and relabelling theta1 -> - alpha)
               speed:        D = v T  (unless the speed is free)
               bounds:       |u1| <= U,  theta2 in [lo, hi],  dtheta1 >= 0,  T in [Tmin, Tmax]

with D = the horizontal advance of the hub over the step, which for a periodic step is the
horizontal offset of the front foot at touchdown (the hub returns to the same place relative to
its stance foot after the relabelling).  The integral of p+ + p- equals int |p| dt at the
optimum (a smaller sum with the same difference would lower the cost), so the cost is eq 33's
SR over the step, written smoothly for IPOPT.

:func:`solve_gait` solves one mesh; :func:`optimal_gait` starts from a simulated limit cycle
(OZC with the config's gains, or NMPC) and doubles N until SR changes by less than the mesh
tolerance, unless the torque peak keeps growing with the mesh (:func:`torque_divergence`: then
the mesh history's status is "unbounded", or "not_converged" under a bound not yet reached).
Neither raises for an infeasible request: the result has status "infeasible" and IPOPT's return
status.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from rimless.model import WalkerModel, build_model
from rimless.params import Config, ParameterError

#: IPOPT return statuses that count as solved
SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: IPOPT return statuses that say the constraints cannot be met
INFEASIBLE = ("Infeasible_Problem_Detected", "Restoration_Failed",
              "Error_In_Step_Computation", "Not_Enough_Degrees_Of_Freedom",
              "Maximum_Iterations_Exceeded", "Search_Direction_Becomes_Too_Small",
              "Invalid_Number_Detected", "Diverging_Iterates")


@dataclass(frozen=True)
class GaitSettings:
    """What is asked of the optimal gait.

    ``speed``: average speed [m/s] (None: free); ``torque_limit``: bound U on |u1| [N m]
    (None: unbounded); ``torso_bounds``: (lo, hi) on theta2 [rad]; ``n_intervals`` and
    ``degree``: the mesh; ``period_bounds``: (Tmin, Tmax) [s]."""

    speed: float | None = None
    torque_limit: float | None = 10.0
    torso_bounds: tuple[float, float] = (-1.4, 1.4)
    n_intervals: int = 20
    degree: int = 3
    period_bounds: tuple[float, float] = (0.05, 5.0)
    tol: float = 1e-9
    max_iter: int = 3000

    def check(self) -> None:
        if self.speed is not None and not (math.isfinite(self.speed) and self.speed > 0):
            raise ParameterError(f"--speed: must be a number > 0, got {self.speed}")
        if self.torque_limit is not None and not (math.isfinite(self.torque_limit)
                                                  and self.torque_limit > 0):
            raise ParameterError(f"--torque-limit: must be a number > 0, got {self.torque_limit}")
        if self.n_intervals < 2:
            raise ParameterError(f"intervals: must be >= 2, got {self.n_intervals}")
        if not 1 <= self.degree <= 9:
            raise ParameterError(f"degree: must be in [1, 9], got {self.degree}")
        lo, hi = self.torso_bounds
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ParameterError(f"torso bounds: must be finite, got {self.torso_bounds}")


@dataclass
class GaitSolution:
    """One solved (or failed) mesh.

    ``t`` (N+1,) node times, ``x`` (N+1, n_x) node states (``x[0]`` the post-impact start,
    ``x[-1]`` the pre-impact end), ``u`` (N,) torque per interval (a robot with n_u > 1 inputs:
    (N, n_u)), ``xc`` (N, d, n_x) states at the collocation points, ``tau`` (d,) collocation
    points in [0, 1], ``pp``/``pm`` (N, d) the power slacks ((N, d n_u), input fastest, for
    several inputs).  ``B``: the input matrix (n_q, n_u) of a robot with several inputs (the
    power of input i is u_i (B^T dq)_i; None: the paper's u1 (dtheta2 - dtheta1)).
    ``status``: "ok", "infeasible" or "failed"; ``solver_status``: IPOPT's."""

    status: str
    solver_status: str
    settings: GaitSettings
    specific_resistance: float
    period: float
    step_length: float
    speed: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    xc: np.ndarray
    tau: np.ndarray
    pp: np.ndarray
    pm: np.ndarray
    max_defect: float
    periodicity_error: float
    guard_end: float
    iterations: int
    wall_s: float
    total_mass: float
    g: float
    info: dict[str, Any] = field(default_factory=dict)
    B: np.ndarray | None = None
    state_names: tuple[str, ...] = ("theta1", "theta2", "dtheta1", "dtheta2")

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def n_intervals(self) -> int:
        return len(self.u)

    def power_at_colloc(self) -> np.ndarray:
        """Signed hip power u1 (dtheta2 - dtheta1) at the collocation points (N, d); several
        inputs: (N, d, n_u), u_i (B^T dq)_i."""
        if self.B is None:
            return self.u[:, None] * (self.xc[:, :, 3] - self.xc[:, :, 2])
        n_q = self.B.shape[0]
        rates = self.xc[:, :, n_q:] @ self.B  # (N, d, n_u)
        return self.u[:, None, :] * rates

    def _per_point(self, p: np.ndarray) -> np.ndarray:
        """(N, d): a power over the collocation points, summed over several inputs."""
        return p if p.ndim == 2 else p.sum(axis=2)

    def quad_weights(self) -> np.ndarray:
        """Quadrature weights (d,) of the collocation points on [0, 1]."""
        return _coefficients(self.degree)[2]

    @property
    def degree(self) -> int:
        return len(self.tau)

    def net_work(self) -> float:
        """Signed actuator work int u1 (dtheta2 - dtheta1) dt over the step [J]."""
        h = self.period / self.n_intervals
        return float(h * np.sum(self._per_point(self.power_at_colloc()) @ self.quad_weights()))

    def absolute_work(self) -> float:
        """int |u1 (dtheta2 - dtheta1)| dt over the step [J] (from the collocation points)."""
        h = self.period / self.n_intervals
        return float(h * np.sum(self._per_point(np.abs(self.power_at_colloc()))
                                @ self.quad_weights()))

    def negative_work(self) -> float:
        """int max(0, -p) dt over the step [J] (>= 0)."""
        h = self.period / self.n_intervals
        p = self.power_at_colloc()
        return float(h * np.sum(self._per_point(np.maximum(-p, 0.0)) @ self.quad_weights()))

    def dense(self, per_interval: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t, x, u) sampled from the collocation polynomials, ``per_interval`` points each."""
        C, D, _ = _coefficients(self.degree)
        h = self.period / self.n_intervals
        nodes = np.concatenate([[0.0], self.tau])
        ts, xs, us = [], [], []
        for k in range(self.n_intervals):
            pts = np.vstack([self.x[k], self.xc[k]])  # (d+1, n_x)
            for s in np.linspace(0.0, 1.0, per_interval, endpoint=False):
                ell = np.array([np.prod([(s - nodes[m]) / (nodes[j] - nodes[m])
                                         for m in range(len(nodes)) if m != j])
                                for j in range(len(nodes))])
                ts.append(self.t[k] + s * h)
                xs.append(ell @ pts)
                us.append(self.u[k])
        ts.append(self.t[-1])
        xs.append(self.x[-1])
        us.append(self.u[-1])
        return np.array(ts), np.array(xs), np.array(us)

    def summary(self) -> dict[str, Any]:
        return {"status": self.status, "solver_status": self.solver_status,
                "speed_mps": _num(self.speed), "specific_resistance":
                    _num(self.specific_resistance), "period_s": _num(self.period),
                "step_length_m": _num(self.step_length),
                "torque_limit_nm": self.settings.torque_limit,
                "intervals": self.n_intervals, "degree": self.degree,
                "max_defect": _num(self.max_defect),
                "periodicity_error": _num(self.periodicity_error),
                "net_work_j": _num(self.net_work()) if self.ok else None,
                "negative_work_j": _num(self.negative_work()) if self.ok else None,
                "max_abs_torque_nm": _num(float(np.max(np.abs(self.u)))) if self.ok else None,
                "iterations": self.iterations, "wall_s": self.wall_s}


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


# ------------------------------------------------------------------------------ collocation
_COEF: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _coefficients(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Legendre collocation: C[j, r] = dl_j/dtau at tau_r (j over [0, tau_1..tau_d]),
    D[j] = l_j(1) (end of interval), B[r] = int_0^1 l_r (quadrature, r over tau_1..tau_d)."""
    hit = _COEF.get(d)
    if hit is not None:
        return hit
    tau = np.append(0.0, ca.collocation_points(d, "legendre"))
    C = np.zeros((d + 1, d + 1))
    D = np.zeros(d + 1)
    B = np.zeros(d + 1)
    for j in range(d + 1):
        p = np.poly1d([1.0])
        for r in range(d + 1):
            if r != j:
                p *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        D[j] = p(1.0)
        dp = np.polyder(p)
        for r in range(d + 1):
            C[j, r] = dp(tau[r])
        B[j] = np.polyint(p)(1.0)
    hit = (C, D, B[1:])
    _COEF[d] = hit
    return hit


def _tau(d: int) -> np.ndarray:
    return np.array(ca.collocation_points(d, "legendre"), float)


def reset_state(model: WalkerModel, x: Any) -> Any:
    """Impact map and relabelling of a pre-impact state (CasADi or numbers): the model's
    ``reset_map``."""
    return model.reset_map(x)[0]


def torso_coordinate(model: Any) -> int | None:
    """The coordinate the torso bounds apply to (the model's ``torso_index``; none: no
    bound)."""
    return getattr(model, "torso_index", None)


class _Problem:
    """The NLP of one mesh as a ``casadi.nlpsol`` (interval functions mapped over N)."""

    def __init__(self, model: WalkerModel, s: GaitSettings) -> None:
        self.model, self.s = model, s
        paper = bool(getattr(model, "has_torso", False))  # the paper's robot: its expressions
        nx, nu = model.n_x, model.n_u
        nq = nx // 2
        N, d = s.n_intervals, s.degree
        C, D, B = _coefficients(d)
        self.N, self.d, self.nu = N, d, nu
        # one interval: (x_k, Xc (n_x x d), u, pp, pm, h) -> defects, x_end, cost, split
        xk = ca.SX.sym("xk", nx)
        Xc = ca.SX.sym("Xc", nx, d)
        u = ca.SX.sym("u", nu)
        pp = ca.SX.sym("pp", d * nu)
        pm = ca.SX.sym("pm", d * nu)
        h = ca.SX.sym("h")
        w0 = ca.SX.zeros(model.n_w)
        Bm = None if paper else ca.DM(model.symbols["B"])
        self.B = None if paper else np.asarray(Bm, float).reshape(nq, nu)
        pts = ca.horzcat(xk, Xc)
        defects, split = [], []
        for r in range(1, d + 1):
            xdot = ca.mtimes(pts, ca.DM(C[:, r]))
            f = model.flow(Xc[:, r - 1], u, w0)
            defects.append(xdot - h * f)
            if paper:
                split.append(pp[r - 1] - pm[r - 1] - u * (Xc[3, r - 1] - Xc[2, r - 1]))
            else:
                rates = ca.mtimes(Bm.T, Xc[nq:, r - 1])
                for i in range(nu):
                    k = (r - 1) * nu + i
                    split.append(pp[k] - pm[k] - u[i] * rates[i])
        x_end = ca.mtimes(pts, ca.DM(D))
        if paper:
            cost = h * ca.dot(ca.DM(B), pp + pm)
        else:
            cost = h * ca.dot(ca.DM(np.repeat(B, nu)), pp + pm)
        fint = ca.Function("interval", [xk, Xc, u, pp, pm, h],
                           [ca.vertcat(*defects), x_end, cost, ca.vertcat(*split)])
        xs = ca.SX.sym("x", nx)
        # the model's guard; the advance is the new stance foot's horizontal offset (the
        # paper's robot: its front foot's)
        self.guard = ca.Function("guard", [xs], [model.guard(xs)])
        self.advance = ca.Function("advance", [xs], [model.reset_map(xs)[2][0]])
        self.reset = ca.Function("reset", [xs], [reset_state(model, xs)])
        # decision variables
        X = ca.MX.sym("X", nx, N + 1)
        XC = ca.MX.sym("XC", nx, N * d)
        U = ca.MX.sym("U", nu, N)
        PP = ca.MX.sym("PP", d * nu, N)
        PM = ca.MX.sym("PM", d * nu, N)
        T = ca.MX.sym("T")
        self.shapes = [("X", (nx, N + 1)), ("XC", (nx, N * d)), ("U", (nu, N)),
                       ("PP", (d * nu, N)), ("PM", (d * nu, N)), ("T", (1, 1))]
        hk = T / N
        Fm = fint.map(N)
        defs, xend, costs, splits = Fm(X[:, :N], XC, U, PP, PM, ca.repmat(hk, 1, N))
        mg = _total_mass(model) * _g(model)
        D_adv = self.advance(X[:, N])
        J = ca.sum2(costs) / (mg * D_adv)
        g_interior = self.guard.map(N)(X[:, :N])
        g = [ca.vec(defs), ca.vec(xend - X[:, 1:]), ca.vec(splits), self.guard(X[:, N]),
             X[:, 0] - self.reset(X[:, N])]
        lbg = [np.zeros(nx * d * N), np.zeros(nx * N), np.zeros(d * N * nu), [0.0],
               np.zeros(nx)]
        ubg = [np.zeros(nx * d * N), np.zeros(nx * N), np.zeros(d * N * nu), [0.0],
               np.zeros(nx)]
        if not paper:
            # the new stance foot on the ground line: a periodic step on the ground, not a
            # guard that ends the step with the swing foot off the ground (the paper's
            # guard is the front foot's height itself)
            n_g = ca.DM(model.ground_normal())
            g.append(ca.dot(n_g, model.reset_map(X[:, N])[2]))
            lbg.append([0.0])
            ubg.append([0.0])
        v_par = ca.MX.sym("v")  # the asked speed, a parameter (one NLP for every speed)
        if s.speed is not None:
            g.append(D_adv - v_par * T)
            lbg.append([0.0])
            ubg.append([0.0])
        g.append(ca.vec(g_interior))  # no touchdown before the end of the step
        lbg.append(np.zeros(N))
        ubg.append(np.full(N, np.inf))
        g.append(D_adv)
        lbg.append([1e-3])
        ubg.append([np.inf])
        self.n_defects = nx * d * N + nx * N + d * N * nu
        w = ca.vertcat(ca.vec(X), ca.vec(XC), ca.vec(U), ca.vec(PP), ca.vec(PM), T)
        self.nlp = {"x": w, "p": v_par, "f": J, "g": ca.vertcat(*g)}
        self.lbg = np.concatenate([np.ravel(a) for a in lbg])
        self.ubg = np.concatenate([np.ravel(a) for a in ubg])
        # bounds
        inf = np.inf
        lo, hi = s.torso_bounds
        Umax = inf if s.torque_limit is None else s.torque_limit
        # the torso's angle within its bounds, the stance leg rotating forward
        xlo, xhi = np.full(nx, -inf), np.full(nx, inf)
        torso = torso_coordinate(model)
        if torso is not None:
            xlo[torso], xhi[torso] = lo, hi
        xlo[nq] = 0.0
        self.lbx = np.concatenate([np.tile(xlo, N + 1), np.tile(xlo, N * d),
                                   np.full(N * nu, -Umax), np.zeros(2 * d * N * nu),
                                   [s.period_bounds[0]]])
        self.ubx = np.concatenate([np.tile(xhi, N + 1), np.tile(xhi, N * d),
                                   np.full(N * nu, Umax), np.full(2 * d * N * nu, inf),
                                   [s.period_bounds[1]]])
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": s.tol, "ipopt.max_iter": s.max_iter,
                "ipopt.mu_strategy": "adaptive"}
        self.solver = ca.nlpsol("gait", "ipopt", self.nlp, opts)
        self.fint = fint

    def unpack(self, w: np.ndarray) -> dict[str, np.ndarray]:
        out, i = {}, 0
        for name, (a, b) in self.shapes:
            out[name] = np.asarray(w[i:i + a * b]).reshape((a, b), order="F")
            i += a * b
        return out

    def pack(self, X: np.ndarray, XC: np.ndarray, U: np.ndarray, PP: np.ndarray,
             PM: np.ndarray, T: float) -> np.ndarray:
        return np.concatenate([np.ravel(X, order="F"), np.ravel(XC, order="F"), np.ravel(U),
                               np.ravel(PP, order="F"), np.ravel(PM, order="F"), [T]])


@dataclass(frozen=True)
class Guess:
    """An initial guess: a state trajectory over one step and the torque, on time t in [0, T]."""

    t: np.ndarray
    x: np.ndarray  # (n, n_x)
    u: np.ndarray  # (n,), or (n, n_u) for several inputs
    source: str = ""

    @property
    def period(self) -> float:
        return float(self.t[-1] - self.t[0])


def guess_from_solution(sol: GaitSolution) -> Guess:
    t, x, u = sol.dense(6)
    return Guess(t=t, x=x, u=u, source=f"mesh N={sol.n_intervals}")


def _interp(t: np.ndarray, tq: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(tq, t, y[:, j]) for j in range(y.shape[1])])


def solve_gait(model: WalkerModel, settings: GaitSettings, guess: Guess) -> GaitSolution:
    """Solve one mesh from ``guess`` (never raises for an infeasible request)."""
    settings.check()
    t_start = time.perf_counter()
    s = settings
    N, d = s.n_intervals, s.degree
    tau = _tau(d)
    lo, hi = s.torso_bounds
    if lo > hi:
        return _failed(model, s, "infeasible",
                       f"not solved: torso bounds lo {lo:g} > hi {hi:g}", t_start, tau)
    prob = _problem(model, s)
    T0 = guess.period
    if s.speed is not None:
        # scale the guess's time to the asked speed (same path, different pace)
        adv = float(prob.advance(guess.x[-1]))
        T0 = float(np.clip(adv / s.speed, *s.period_bounds))
    nx, nu = model.n_x, model.n_u
    nq = nx // 2
    tg = (guess.t - guess.t[0]) / guess.period
    tn = np.linspace(0.0, 1.0, N + 1)
    tc = ((np.arange(N)[:, None] + tau[None, :]) / N).ravel()
    Xn = _interp(tg, tn, guess.x)
    Xc = _interp(tg, tc, guess.x)
    scale = guess.period / T0
    Xn[:, nq:] *= scale
    Xc[:, nq:] *= scale
    ug = np.asarray(guess.u, float).reshape(len(guess.t), -1)
    Ug = np.column_stack([np.interp((np.arange(N) + 0.5) / N, tg, ug[:, i])
                          for i in range(nu)])  # (N, n_u)
    Umax = np.inf if s.torque_limit is None else s.torque_limit
    Ug = np.clip(Ug, -Umax, Umax)
    torso = torso_coordinate(model)
    if torso is not None:
        Xn[:, torso] = np.clip(Xn[:, torso], lo, hi)
        Xc[:, torso] = np.clip(Xc[:, torso], lo, hi)
    if prob.B is None:
        p = np.repeat(Ug[:, 0], d) * (Xc[:, 3] - Xc[:, 2])
        PP = np.maximum(p, 0.0).reshape(N, d).T
        PM = np.maximum(-p, 0.0).reshape(N, d).T
        Ug = Ug[:, 0]
    else:
        p = np.repeat(Ug, d, axis=0) * (Xc[:, nq:] @ prob.B)  # (N d, n_u)
        PP = np.maximum(p, 0.0).reshape(N, d * nu).T
        PM = np.maximum(-p, 0.0).reshape(N, d * nu).T
        Ug = Ug.T  # (n_u, N)
    w0 = prob.pack(Xn.T, Xc.T, Ug, PP, PM, T0)
    w0 = np.clip(w0, prob.lbx, prob.ubx)
    try:
        res = prob.solver(x0=w0, p=s.speed if s.speed is not None else 0.0, lbx=prob.lbx,
                          ubx=prob.ubx, lbg=prob.lbg, ubg=prob.ubg)
        stats = prob.solver.stats()
    except RuntimeError as e:  # an evaluation error inside IPOPT
        return _failed(model, s, "failed", f"error: {str(e).splitlines()[0]}", t_start, tau)
    rs = str(stats.get("return_status", "unknown"))
    w = np.asarray(res["x"]).ravel()
    gval = np.asarray(res["g"]).ravel()
    v = prob.unpack(w)
    viol = float(np.max(np.maximum(prob.lbg - gval, 0.0) + np.maximum(gval - prob.ubg, 0.0)))
    max_defect = float(np.max(np.abs(gval[:prob.n_defects])))
    if rs in SOLVED and viol < 1e-6:
        status = "ok"
    elif rs in INFEASIBLE or viol >= 1e-6:
        status = "infeasible"
    else:
        status = "failed"
    X = v["X"].T
    XC = v["XC"].T.reshape(N, d, nx)
    T = float(v["T"][0, 0])
    adv = float(prob.advance(X[-1]))
    x_reset = np.asarray(prob.reset(X[-1])).ravel()
    sr = float(res["f"])
    return GaitSolution(
        status=status, solver_status=rs, settings=s, specific_resistance=sr, period=T,
        step_length=adv, speed=adv / T, t=np.linspace(0.0, T, N + 1), x=X,
        u=v["U"].ravel() if nu == 1 else v["U"].T.copy(),
        xc=XC, tau=tau, pp=v["PP"].T, pm=v["PM"].T, max_defect=max_defect,
        periodicity_error=float(np.max(np.abs(X[0] - x_reset))),
        guard_end=float(prob.guard(X[-1])), iterations=int(stats.get("iter_count", -1)),
        wall_s=time.perf_counter() - t_start, total_mass=_total_mass(model), g=_g(model),
        info={"constraint_violation": viol, "guess": guess.source}, B=prob.B,
        state_names=tuple(model.state_names))


_PROBLEMS: dict[tuple, _Problem] = {}


def _problem(model: WalkerModel, s: GaitSettings) -> _Problem:
    key = (id(model), s.n_intervals, s.degree, s.speed is None, s.torque_limit,
           s.torso_bounds, s.period_bounds, s.tol, s.max_iter)
    hit = _PROBLEMS.get(key)
    if hit is None or hit.model is not model:
        if len(_PROBLEMS) > 16:
            _PROBLEMS.clear()
        hit = _Problem(model, s)
        _PROBLEMS[key] = hit
    return hit


def _failed(model: WalkerModel, s: GaitSettings, status: str, why: str, t_start: float,
            tau: np.ndarray) -> GaitSolution:
    N, d = s.n_intervals, s.degree
    nx, nu = model.n_x, model.n_u
    nan = float("nan")
    return GaitSolution(
        status=status, solver_status=why, settings=s, specific_resistance=nan, period=nan,
        step_length=nan, speed=nan, t=np.full(N + 1, nan), x=np.full((N + 1, nx), nan),
        u=np.full(N if nu == 1 else (N, nu), nan), xc=np.full((N, d, nx), nan), tau=tau,
        pp=np.full((N, d * nu), nan), pm=np.full((N, d * nu), nan), max_defect=nan,
        periodicity_error=nan, guard_end=nan, iterations=0,
        wall_s=time.perf_counter() - t_start, total_mass=_total_mass(model), g=_g(model))


def _total_mass(model: Any) -> float:
    """M of the specific resistance (the paper's robot: its section's m1 + m2)."""
    return model.robot.total_mass if getattr(model, "has_torso", False) else model.total_mass


def _g(model: Any) -> float:
    return model.robot.g if getattr(model, "has_torso", False) else model.g


# ------------------------------------------------------------------------------ start
def guess_from_walk(config: Config, controller: str = "ozc", steps: int = 20) -> Guess:
    """The last step of a simulated ``steps``-step walk of ``controller`` (undisturbed)."""
    from rimless.sim import simulate

    cfg = config.replace(controller=controller) if controller != config.controller else config
    cfg = _undisturbed(cfg, steps)
    traj = simulate(cfg)
    if len(traj.impacts) < 2:
        raise ParameterError(f"initial guess: the {controller} walk took "
                             f"{len(traj.impacts)} steps ({traj.status}: {traj.reason})")
    a, b = traj.impacts[-2].index + 1, traj.impacts[-1].index
    t = traj.t[a:b + 1]
    keep = np.concatenate([[True], np.diff(t) > 1e-12])
    u = traj.u[a:b + 1, 0] if traj.u.shape[1] == 1 else traj.u[a:b + 1]
    return Guess(t=t[keep], x=traj.x[a:b + 1][keep], u=u[keep],
                 source=f"{controller} walk, step {len(traj.impacts)}")


def _undisturbed(cfg: Config, steps: int) -> Config:
    from rimless.params import apply_overrides

    return apply_overrides(cfg, {"sim.steps": steps, "sim.duration": None,
                                 "sim.disturbance_std_contact": 0.0,
                                 "sim.disturbance_std_hip": 0.0})


#: growth exponent p of the torque peak, max|u1| ~ h^-p under refinement, above which the peak
#: diverges (0: a resolved torque profile; 1: an impulse of fixed area in one interval)
PEAK_GROWTH_EXPONENT = 0.5
#: peaks below this [N m] are not judged: an almost passive gait's torque is numerical noise
PEAK_FLOOR_NM = 1.0
#: a peak within this relative distance of the torque bound has the bound active
BOUND_ACTIVE_RTOL = 1e-3


def torque_divergence(interval_s: list[float], peaks: list[float],
                      torque_limit: float | None) -> str:
    """Why the torque peak diverges under mesh refinement, "" if it does not.

    ``interval_s``: the interval length h [s] of each mesh, coarse to fine; ``peaks``: max|u1|
    [N m] on each mesh.  On a mesh that resolves the optimal torque profile the peak converges
    to a finite value: it grows like h^-p with p -> 0.  Without a torque bound the optimum is an
    impulse after touchdown (at the paper speed about 0.30 N m s whatever the mesh) put into one
    or two intervals, so the peak is ~ impulse / h, p = 1.  The peak diverges when p, measured
    from the mesh two refinements back to the finest (h quartered; one refinement if only two
    meshes were solved), exceeds 1/2: the peak more than doubles while h is quartered, halfway
    between the two cases on a log scale.  Two refinements, not one, because the impulse can
    move from one interval to two on a refinement, and the peak then grows by only 1.4 (40 -> 80
    intervals at the paper speed).  SR's change alone cannot see this: SR depends on the impulse,
    not on its width, and creeps down by less than the mesh tolerance.

    With the bound active on the finest mesh (the peak at the bound) the peak cannot run away
    and the SR test stands: a problem whose bound is active is never judged here.  A bound
    that the peak has not reached yet while it still grows like this means the mesh cannot
    resolve the bang-off profile (a bang narrower than an interval)."""
    if len(peaks) < 2:
        return ""
    k = max(0, len(peaks) - 3)
    h0, h1, u0, u1 = interval_s[k], interval_s[-1], peaks[k], peaks[-1]
    if not all(math.isfinite(v) and v > 0 for v in (h0, h1, u0, u1)) or h1 >= h0:
        return ""
    if torque_limit is not None and u1 >= (1 - BOUND_ACTIVE_RTOL) * torque_limit:
        return ""
    p = math.log(u1 / u0) / math.log(h0 / h1)
    if u1 < PEAK_FLOOR_NM or p <= PEAK_GROWTH_EXPONENT:
        return ""
    grew = (f"the torque peak max|u1| grew {' -> '.join(f'{u:.1f}' for u in peaks[k:])} N m "
            f"as the interval shrank {' -> '.join(f'{h * 1e3:.1f}' for h in interval_s[k:])} ms "
            f"(like h^-{p:.2f}): an impulse the mesh cannot resolve")
    if torque_limit is None:
        return (f"{grew}; without a torque bound the problem has no minimiser, set a torque "
                f"limit (--torque-limit)")
    return (f"{grew}, below the {torque_limit:g} N m bound; the mesh is too coarse for the bang, "
            f"start from more intervals (--intervals)")


@dataclass
class MeshHistory:
    """The meshes solved by :func:`optimal_gait` (N, SR, torque peak and interval length of
    each) and the final change.

    ``status``: the refinement's verdict, "ok" (the last mesh solved and the torque peak does
    not diverge; ``converged`` says whether SR settled before ``max_intervals``), "unbounded"
    (the peak diverges and there is no torque bound: no minimiser), "not_converged" (the peak
    diverges below the bound), or the last solve's status ("infeasible", "failed");
    ``reason``: one line on what was observed, "" when ok."""

    intervals: list[int] = field(default_factory=list)
    sr: list[float] = field(default_factory=list)
    max_torque: list[float] = field(default_factory=list)
    interval_s: list[float] = field(default_factory=list)
    rel_change: float = float("nan")
    converged: bool = False
    start: str = ""  # where the first mesh's initial guess came from
    status: str = ""
    reason: str = ""

    def add(self, sol: GaitSolution) -> None:
        ok = sol.ok
        self.intervals.append(sol.n_intervals)
        self.sr.append(sol.specific_resistance if ok else float("nan"))
        self.max_torque.append(float(np.max(np.abs(sol.u))) if ok else float("nan"))
        self.interval_s.append(sol.period / sol.n_intervals if ok else float("nan"))

    def as_dict(self) -> dict[str, Any]:
        return {"intervals": self.intervals[-1] if self.intervals else None,
                "history": [{"intervals": n, "specific_resistance": _num(v),
                             "max_abs_torque_nm": _num(u), "interval_s": _num(h)}
                            for n, v, u, h in zip(self.intervals, self.sr, self.max_torque,
                                                  self.interval_s, strict=True)],
                "rel_change": _num(self.rel_change), "converged": self.converged,
                "status": self.status, "reason": self.reason,
                "initial_guess": self.start}


def optimal_gait(config: Config, settings: GaitSettings | None = None, *,
                 guess: Guess | None = None, start: str = "ozc", mesh_tol: float = 5e-3,
                 max_intervals: int = 320, min_intervals: int = 80,
                 model: WalkerModel | None = None
                 ) -> tuple[GaitSolution, MeshHistory]:
    """The energy-optimal periodic gait of ``config``'s robot and ground.

    Starts from ``guess`` or from the last step of a simulated 20-step walk of ``start``
    ("ozc" or "nmpc"), solves on ``settings.n_intervals`` intervals, then doubles the
    intervals (each mesh started from the previous solution) until the relative change of SR
    is below ``mesh_tol`` (on a mesh of at least ``min_intervals``: a change between two coarse
    meshes can be small by chance) or ``max_intervals`` is reached.  A small SR change does not
    count as convergence while the torque peak diverges (:func:`torque_divergence`): then
    ``converged`` is False and the history's status is "unbounded" (no torque bound) or
    "not_converged", with the reason; ``sol`` is the finest mesh's solution, not an optimum."""
    s = settings or GaitSettings()
    s.check()
    model = model or build_model(config.model, config.robot, config.ground)
    if model.n_u < 1:
        raise ParameterError(f"model: the optimal gait needs an actuated robot; "
                             f"{config.model!r} has no input")
    if guess is None:
        lo, hi = s.torso_bounds
        if torso_coordinate(model) is not None and lo <= hi \
                and not lo <= config.ozc.theta2d <= hi:
            # start from a walk that holds the torso inside the bounds
            from rimless.params import apply_overrides

            config = apply_overrides(config, {"theta2d": 0.5 * (lo + hi)})
        guess = guess_from_walk(config, start)
    hist = MeshHistory(start=guess.source)
    sol = solve_gait(model, s, guess)
    hist.add(sol)
    n = s.n_intervals
    while sol.ok and 2 * n <= max_intervals:
        n *= 2
        s2 = _with(s, n_intervals=n)
        nxt = solve_gait(model, s2, guess_from_solution(sol))
        hist.add(nxt)
        if not nxt.ok:
            sol = nxt
            break
        hist.rel_change = abs(nxt.specific_resistance - sol.specific_resistance) / abs(
            nxt.specific_resistance)
        sol = nxt
        if hist.rel_change < mesh_tol and n >= min_intervals:
            hist.converged = True
            break
    if sol.ok:
        hist.reason = torque_divergence(hist.interval_s, hist.max_torque, s.torque_limit)
        if hist.reason:
            hist.converged = False
    hist.status = (sol.status if not sol.ok else "ok" if not hist.reason
                   else "unbounded" if s.torque_limit is None else "not_converged")
    return sol, hist


def _with(s: GaitSettings, **kw: Any) -> GaitSettings:
    from dataclasses import replace

    return replace(s, **kw)


__all__ = ["GaitSettings", "GaitSolution", "Guess", "MeshHistory", "guess_from_solution",
           "guess_from_walk", "optimal_gait", "reset_state", "solve_gait", "torque_divergence"]
