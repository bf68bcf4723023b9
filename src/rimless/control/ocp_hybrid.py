"""The walker's OCP with the touchdown inside the prediction, on C/GMRES's fixed Euler grid.

The smooth problem (:func:`rimless.control.nmpc.walker_ocp`, :mod:`rimless.control.ocp`) predicts
x_{i+1} = x_i + tau f(x_i, u_i) over N steps of tau = T / N.  Here the prediction is the hybrid
stance flow: when the predicted stance reaches the guard within the horizon the impact map and
the leg relabelling are applied and the prediction goes on from the post-impact state.

Exact event on the fixed grid.  The guard (front-foot height along the ground normal,
:class:`rimless.hybrid.WalkerHybridSystem`) is g = l1 (cos(theta1 - gamma) -
cos(theta1 - alpha - gamma)), zero at theta1 = theta1_s = alpha / 2 + gamma, so on the Euler
polygon (linear in time within a step) the switching instant has a closed form: in the step j
where theta1 first reaches theta1_s,

    s = (theta1_s - theta1_j) / (theta1_{j+1}^- - theta1_j)   (t_s = (j + s) tau),
    x_s = x_j + s tau f(x_j, u_j),  x^+ = Delta(x_s),  x_{j+1} = x^+ + (1 - s) tau f(x^+, u_j),

with Delta the impact map (eqs 3-5) on the velocities, theta1 -> theta1 - alpha and u1 unchanged.
This is the switching instant as an extra unknown with g(x(t_s)) = 0 as its equation, solved
exactly and eliminated (the guard is linear in the state on the polygon), so U keeps its N
entries and C/GMRES its fixed grid; the costate jump at the event (the impact map's Jacobian and
the saltation term of ds/dx) comes out of the reverse sweep.  The cost is the paper's, with the
step j's stage cost split at the event:

    J = phi(x_N) + tau sum_{i != j} L(x_i, u_i) + tau (s L(x_j, u_j) + (1 - s) L(x^+, u_j)).

Step 0 also takes an event already passed (theta1_0 >= theta1_s, s <= 0: the smooth extension,
so that a forward difference taken just before a touchdown sees the same branch).  One event at
most per horizon (0.05 s against a step of about 0.4 s).  The residual is
F = (N / T) dJ/dU by reverse-mode AD of this J (the same scaling as the smooth continuous
form, where F_i = H_u); without an event in the horizon it equals the smooth residual.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import casadi as ca

from rimless.control.ocp import OptimalControlProblem

__all__ = ["T_FLOOR", "HybridWalkerProblem"]

#: Horizon length below which F is evaluated at T_FLOOR (F = dJ/dU / tau is 0/0 at T = 0; the
#: growing horizon starts there).  The relative change of F is of that order.
T_FLOOR = 1e-12


class HybridWalkerProblem:
    """The impact-aware discretised OCP of the walker.

    Parameters
    ----------
    ocp : OptimalControlProblem
        :func:`rimless.control.nmpc.walker_ocp` (xa = [theta1, theta2, dtheta1, dtheta2, u1],
        input du1; its f, L and phi are used unchanged).
    model : WalkerModel
        The controller's model (impact map, inter-leg angle, ground slope).
    N : int
        Euler steps over the horizon.
    """

    def __init__(self, ocp: OptimalControlProblem, model: Any, N: int) -> None:
        if ocp.nx != 5 or ocp.nu != 1:
            raise ValueError("HybridWalkerProblem: needs the walker OCP (nx = 5, nu = 1)")
        self.ocp = dataclasses.replace(ocp, name=f"{ocp.name}_hyb")
        self.model = model
        self.N = N
        self.theta1_s = 0.5 * float(model.alpha) + float(model.ground.slope)
        xa = ca.SX.sym("xa", 5)
        q, dq = xa[0:2], xa[2:4]
        # The impact map of eqs (3)-(5) reduced to the two stance velocities: after the impact
        # dq_a+ = Z dq+ with Z = [I; -J_q] spans the velocities that keep the new foot still
        # (J = [J_q, I]), and Z^T J^T = 0 removes the impulse from the KKT system, so
        # (Z^T M_a Z) dq+ = Z^T M_a [dq-; 0]: a 2 x 2 solve, equal to model.impact_map (tested).
        Ma, Jq = model.mass_matrix_aug(q), model.foot_jacobian(q)[:, 0:2]
        Z = ca.vertcat(ca.SX.eye(2), -Jq)
        dq_plus = ca.solve(ca.mtimes([Z.T, Ma, Z]), ca.mtimes([Z.T, Ma[:, 0:2], dq]))
        self.reset = ca.Function("walker_hyb_reset", [xa],
                                 [ca.vertcat(xa[0] - model.alpha, xa[1], dq_plus, xa[4])],
                                 ["xa"], ["xa_plus"])
        U, x0 = ca.SX.sym("U", N), ca.SX.sym("x0", 5)
        T, p = ca.SX.sym("T"), ca.SX.sym("p", ocp.np)
        self._sym = (U, x0, T, p)
        J, info = self.rollout(U, x0, T, p)
        self.cost = ca.Function("walker_hyb_J", [U, x0, T, p], [J], ["U", "x0", "T", "p"],
                                ["J"])
        self.event = ca.Function("walker_hyb_event", [U, x0, T, p],
                                 [info["step"], info["s"], info["x_minus"], info["x_plus"]],
                                 ["U", "x0", "T", "p"], ["step", "s", "x_minus", "x_plus"])
        Ts = ca.fmax(T, T_FLOOR)
        Jf = ca.substitute(J, T, Ts)
        F = ca.gradient(Jf, U) / (Ts / N)
        self.residual = ca.Function("walker_hyb_F", [U, x0, T, p], [F], ["U", "x0", "T", "p"],
                                    ["F"], {"cse": True})

    def step_function(self, i: int) -> ca.Function:
        """Step i of the same prediction in multiple-shooting form, ``(x, m, u, T, p) ->
        (x_next, m_next, l)``: ``m`` is 1 once the event has happened, ``l`` the step's share of
        J (tau times its stage cost, split at an event).  Chained from (x0, 0) with
        phi(x_N) added it gives :attr:`cost` (tested); for stage-structured solvers (FATROP)."""
        ocp, ths = self.ocp, self.theta1_s
        f, L = ocp.dynamics, ocp.stage_cost
        x, m, u = ca.SX.sym("x", 5), ca.SX.sym("m"), ca.SX.sym("u")
        T, p = ca.SX.sym("T"), ca.SX.sym("p", ocp.np)
        tau = T / self.N
        fx = f(x, u, p)
        xe = x + tau * fx
        a, b = x[0], xe[0]
        reach = (b >= ths) * (b > a) if i == 0 else (a < ths) * (b >= ths)
        c = (1 - m) * reach
        s = (ths - a) / ca.if_else(c, b - a, 1.0)
        xp = self.reset(x + s * tau * fx)
        x_next = ca.if_else(c, xp + (1 - s) * tau * f(xp, u, p), xe)
        ell = tau * (L(x, u, p) + c * (1 - s) * (L(xp, 0.0, p) - L(x, 0.0, p)))
        return ca.Function(f"walker_hyb_step{i}", [x, m, u, T, p], [x_next, m + c, ell],
                           ["x", "m", "u", "T", "p"], ["x_next", "m_next", "l"])

    def rollout(self, U: Any, x0: Any, T: Any, p: Any) -> tuple[Any, dict[str, Any]]:
        """J(U; x0, T, p) and the event: ``step`` (j, or -1 without an event), ``s``, the
        states before and after the impact (x0 and Delta(x0) without an event)."""
        ocp, N, ths = self.ocp, self.N, self.theta1_s
        f, L = ocp.dynamics, ocp.stage_cost
        tau = T / N
        # the stance prediction without the impact
        z, fz = [x0], []
        for i in range(N):
            fz.append(f(z[i], U[i], p))
            z.append(z[i] + tau * fz[i])
        # the first step where theta1 reaches theta1_s (step 0 also if it already has)
        crossed = ca.SX(0.0)
        c, s_i = [], []
        for i in range(N):
            a, b = z[i][0], z[i + 1][0]
            reach = (b >= ths) * (b > a) if i == 0 else (a < ths) * (b >= ths)
            ci = (1 - crossed) * reach
            c.append(ci)
            s_i.append((ths - a) / ca.if_else(ci, b - a, 1.0))
            crossed = crossed + ci
        xs = (1 - crossed) * x0
        zj = (1 - crossed) * x0
        s = ca.SX(0.0)
        step = ca.SX(-1.0) * (1 - crossed)
        zero5 = ca.SX.zeros(5)
        for i in range(N):
            xs = xs + ca.if_else(c[i], z[i] + s_i[i] * tau * fz[i], zero5)
            zj = zj + ca.if_else(c[i], z[i], zero5)
            s = s + ca.if_else(c[i], s_i[i], 0.0)
            step = step + c[i] * i
        xp = self.reset(xs)
        fp0 = f(xp, 0.0, p)  # f is affine in du1: f(x+, u) = f(x+, 0) + e5 u
        e5 = ca.DM([0, 0, 0, 0, 1])
        # The post-impact prediction (used from the event on) and the cost on the actual
        # states.  L is separable in du1 (L(x, u) = L(x, 0) + R u^2 / 2), so the split stage j,
        # s L(x_j, u_j) + (1 - s) L(x+, u_j), is L(x_j, u_j) + (1 - s) (L(x+, 0) - L(x_j, 0)).
        w = x0
        before = ca.SX(1.0)  # 1 while no event has happened before step i
        J = ca.SX(0.0)
        for i in range(N):
            J = J + L(ca.if_else(before, z[i], w), U[i], p)
            w_cross = xp + (1 - s) * tau * (fp0 + e5 * U[i])
            # w_1 is used only after an event in step 0: no flow from w_0 is needed
            w_next = w_cross if i == 0 else ca.if_else(c[i], w_cross, w + tau * f(w, U[i], p))
            before = before * (1 - c[i])
            w = w_next
        J = tau * (J + (crossed - s) * (L(xp, 0.0, p) - L(zj, 0.0, p)))  # s = 0 without
        xN = ca.if_else(crossed, w, z[N])
        J = J + ocp.terminal_cost(xN, p)
        return J, {"step": step, "s": s, "x_minus": xs, "x_plus": xp, "x_N": xN}
