"""Lagrangian mechanics of a rimless wheel (with or without a torso) on a straight slope.

Everything is derived with CasADi from the kinetic and potential energy in the augmented
coordinates q_a = [q, x1, z1], where (x1, z1) is the stance foot (eqs 2-5; paper notes 1-4):

* hub = (x1 + l1 sin theta1, z1 + l1 cos theta1); torso centre of mass = hub + d (sin theta2,
  cos theta2); wheel mass m1 and inertia I1 about the hub; torso mass m2 and inertia I2 about its
  own centre of mass.
* M_a = d^2 T / d dq_a^2.  With the stance foot pinned (dx1 = dz1 = 0) the stance dynamics are
  M(q) ddq + h(q, dq) = B u + W w, with M the q-block of M_a, h = (d/dt dT/d dq - dT/dq) + dV/dq
  without the ddq term, B = S = [-1, 1]^T (the hip torque acts on the torso, its reaction on the
  wheel) and W = [[1, -1], [0, 1]] mapping the disturbance torques [tau_c, tau_h] (paper notes 13).
* The impact map (eqs 3-5) makes the front foot's velocity zero: with J the Jacobian of the front
  foot position with respect to q_a, dq_a+ = (I - M_a^-1 J^T (J M_a^-1 J^T)^-1 J) dq_a- and the
  impulse lambda = -(J M_a^-1 J^T)^-1 J dq_a- (solved in KKT form); then the legs are relabelled
  (theta1 -> theta1 - alpha) and the stance foot jumps to the front foot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from rimless.model.registry import Skeleton
from rimless.params import GroundParams, RobotParams
from rimless.status import WALKER_RULES


def slope_normal(slope: float) -> np.ndarray:
    """Upward unit normal of a ground line of ``slope`` [rad], positive downhill."""
    return np.array([np.sin(slope), np.cos(slope)])


@dataclass(frozen=True)
class PointMassChain:
    """The Lagrangian pieces of point masses on a planar chain standing on one foot.

    ``T``, ``V``: the energies in the augmented coordinates q_a = [q, foot]; ``M``, ``h``: the
    stance dynamics M(q) ddq + h(q, dq) = (generalised forces) with the foot pinned at the
    origin; ``T_s``, ``V_s``: the stance energies; ``Ma``: the augmented mass matrix at the
    foot's origin (what an impact at another contact point needs)."""

    T: ca.SX
    V: ca.SX
    T_s: ca.SX
    V_s: ca.SX
    M: ca.SX
    h: ca.SX
    Ma: ca.SX


def point_mass_chain(q: ca.SX, dq: ca.SX, foot: ca.SX, dfoot: ca.SX,
                     masses: list[tuple[float, ca.SX]], g: float) -> PointMassChain:
    """:class:`PointMassChain` of ``masses`` ((mass, position in terms of q and foot), ...)
    under gravity ``g`` along -z."""
    qa, dqa = ca.vertcat(q, foot), ca.vertcat(dq, dfoot)
    T = sum(0.5 * mass * ca.sumsqr(ca.jtimes(p, qa, dqa)) for mass, p in masses)
    V = sum(mass * g * p[1] for mass, p in masses)
    zero2 = ca.DM.zeros(2)
    Ma = ca.simplify(ca.hessian(T, dqa)[0])
    Ma_q = ca.substitute(Ma, foot, zero2)
    T_s = ca.substitute(ca.substitute(T, dfoot, zero2), foot, zero2)
    V_s = ca.substitute(V, foot, zero2)
    M = ca.simplify(ca.hessian(T_s, dq)[0])
    # Lagrange: d/dt(dT/ddq) = M ddq + (d(M dq)/dq) dq; h collects everything but M ddq.
    h = ca.jtimes(ca.mtimes(M, dq), q, dq) - ca.gradient(T_s, q) + ca.gradient(V_s, q)
    return PointMassChain(T, V, T_s, V_s, M, h, Ma_q)


def inelastic_impact(Ma: ca.SX, contact: ca.SX, q: ca.SX, dq: ca.SX,
                     foot: ca.SX) -> tuple[ca.SX, ca.SX]:
    """A perfectly inelastic impact at the point ``contact`` (in terms of q and foot; the
    floating-base projection, the old stance foot free): the augmented velocity after it and
    the impulse at the contact, from the KKT system

        [M_a  -J^T] [dq_a+ ]   [M_a dq_a-]
        [J     0  ] [lambda] = [    0    ],   dq_a- = [dq, 0, 0],

    solvable also where M_a is singular."""
    zero2 = ca.DM.zeros(2)
    J = ca.substitute(ca.jacobian(contact, ca.vertcat(q, foot)), foot, zero2)
    na = q.numel() + 2
    K = ca.blockcat([[Ma, -J.T], [J, ca.SX.zeros(2, 2)]])
    sol = ca.solve(K, ca.vertcat(ca.mtimes(Ma, ca.vertcat(dq, zero2)), ca.SX.zeros(2)))
    return sol[:na], sol[na:]


@dataclass(frozen=True)
class ImpactResult:
    """One touchdown: post-impact state, impulse on the new foot and the foot displacement."""

    x_plus: np.ndarray  # state after relabelling
    dqa_minus: np.ndarray  # augmented velocity before [dq, dx1, dz1]
    dqa_plus: np.ndarray  # augmented velocity after, before relabelling
    impulse: np.ndarray  # [horizontal, vertical] impulse at the new stance foot [N s]
    foot_shift: np.ndarray  # new stance foot minus old stance foot [m]


def numeric_impact(model, x: np.ndarray) -> ImpactResult:
    """A model's touchdown at ``x`` with numbers: its ``reset_map`` and, for the augmented
    velocities, its ``impact_map(q, dq) -> (dq_a+, impulse)`` (a chain standing on one foot:
    :func:`inelastic_impact`)."""
    x = np.asarray(x, float)
    nq = x.size // 2
    x_plus, impulse, shift = (np.asarray(v, float).ravel() for v in model.reset_map(x))
    dqa_plus = np.asarray(model.impact_map(x[:nq], x[nq:])[0], float).ravel()
    return ImpactResult(x_plus=x_plus, dqa_minus=np.concatenate([x[nq:], [0.0, 0.0]]),
                        dqa_plus=dqa_plus, impulse=impulse, foot_shift=shift)


class ChainRobot:
    """What a robot built with :func:`point_mass_chain` shares: its ground normal (from
    ``self.ground``), its symbols (``self._sym``) and its numeric impact
    (:func:`numeric_impact`)."""

    ground: GroundParams
    _sym: dict[str, ca.SX]

    @property
    def symbols(self) -> dict[str, ca.SX]:
        """The symbolic expressions behind the functions (q, dq, M, h, B, ...)."""
        return dict(self._sym)

    def ground_normal(self) -> np.ndarray:
        """Upward unit normal of the ground line (slope positive downhill)."""
        return slope_normal(self.ground.slope)

    def impact(self, x: np.ndarray) -> ImpactResult:
        """Touchdown at ``x``: the reset with numbers (the function the native walk runs)."""
        return numeric_impact(self, x)

    def _leg_swap_reset(self, chain: PointMassChain, contact: ca.SX, q: ca.SX, dq: ca.SX,
                        foot: ca.SX, order: tuple[int, ...]) -> None:
        """``impact_map`` and ``reset_map`` of a perfectly inelastic impact at ``contact`` (a
        point in terms of q and the stance foot), after which the coordinates are relabelled
        (new coordinate k is old ``order[k]``: the legs swap) and the stance foot moves to the
        contact point."""
        dqa_plus, impulse = inelastic_impact(chain.Ma, contact, q, dq, foot)
        x_plus = ca.vertcat(*(q[k] for k in order), *(dqa_plus[k] for k in order))
        shift = ca.substitute(contact, foot, ca.DM.zeros(2))
        self.impact_map = ca.Function("impact", [q, dq], [dqa_plus, impulse], ["q", "dq"],
                                      ["dqa_plus", "impulse"])
        self.reset_map = ca.Function("reset", [ca.vertcat(q, dq)], [x_plus, impulse, shift],
                                     ["x"], ["x_plus", "impulse", "foot_shift"])


class WalkerModel(ChainRobot):
    """Symbolic model of a rimless wheel; every numerical function is a ``casadi.Function``.

    Attributes (all ``casadi.Function``, callable with numbers or with CasADi symbols):
    ``mass_matrix(q) -> M``, ``bias(q, dq) -> h``, ``input_matrix(q) -> B``,
    ``ddq(q, dq, u, w)``, ``flow(x, u, w) -> dx`` with x = [q; dq],
    ``energy(x) -> [T, V]``, ``mass_matrix_aug(q) -> M_a``, ``front_foot(q)`` and
    ``back_foot(q)`` (offsets from the stance foot), ``hub(q)`` (offset of the hub from the stance
    foot), ``torso_com(q)``, ``foot_jacobian(q) -> J`` (front foot, 2 x (n_q + 2)),
    ``impact_map(q, dq) -> (dqa_plus, impulse)``.
    """

    def __init__(self, name: Literal["rimless-torso", "rimless"], robot: RobotParams,
                 ground: GroundParams) -> None:
        self.name = name
        self.robot = robot
        self.ground = ground
        self.alpha = robot.inter_leg_angle
        has_torso = name == "rimless-torso"
        self.has_torso = has_torso
        self.n_q = 2 if has_torso else 1
        self.n_u = 1 if has_torso else 0
        self.n_w = 2
        self.n_x = 2 * self.n_q
        self.state_names = (("theta1", "theta2", "dtheta1", "dtheta2") if has_torso
                            else ("theta1", "dtheta1"))
        self._build()

    # ----------------------------------------------------------------------------------------
    def _build(self) -> None:
        r, nq = self.robot, self.n_q
        q = ca.SX.sym("q", nq)
        dq = ca.SX.sym("dq", nq)
        foot = ca.SX.sym("foot", 2)  # stance foot (x1, z1)
        dfoot = ca.SX.sym("dfoot", 2)
        u = ca.SX.sym("u", self.n_u)
        w = ca.SX.sym("w", self.n_w)
        qa = ca.vertcat(q, foot)
        dqa = ca.vertcat(dq, dfoot)
        th1 = q[0]

        def vel(p: ca.SX) -> ca.SX:
            return ca.jtimes(p, qa, dqa)

        hub = foot + r.l1 * ca.vertcat(ca.sin(th1), ca.cos(th1))
        T = 0.5 * r.m1 * ca.sumsqr(vel(hub)) + 0.5 * r.I1 * dq[0] ** 2
        V = r.m1 * r.g * hub[1]
        if self.has_torso:
            th2 = q[1]
            torso = hub + r.d * ca.vertcat(ca.sin(th2), ca.cos(th2))
            T += 0.5 * r.m2 * ca.sumsqr(vel(torso)) + 0.5 * r.I2 * dq[1] ** 2
            V += r.m2 * r.g * torso[1]
        else:
            torso = hub
        Ma = ca.simplify(ca.hessian(T, dqa)[0])
        # Stance: the foot is pinned.  The same energies, written for the planar chain
        # foot -> hub -> torso: a point at sum_k a_k (sin phi_k, cos phi_k) has speed^2
        # sum_jk a_j a_k dphi_j dphi_k cos(phi_j - phi_k), with cos(0) = 1 and
        # cos(phi_j - phi_k) = c_j c_k + s_j s_k.  CasADi does not apply sin^2 + cos^2 = 1,
        # so this form halves the operations of the flow (the hot path of every walk and of
        # every C/GMRES update) against the q-block of M_a; a test checks they are equal.
        sc = [(ca.sin(q[i]), ca.cos(q[i])) for i in range(nq)]
        hub_links = [(r.l1, 0)]
        bodies = [(r.m1, hub_links)]
        if self.has_torso:
            bodies.append((r.m2, hub_links + [(r.d, 1)]))
        # numeric coefficients first, so each cos(phi_j - phi_k) is one node of the graph
        inertia = {0: r.I1, 1: r.I2} if self.has_torso else {0: r.I1}
        kin: dict[tuple[int, int], float] = {(i, i): 0.5 * inertia[i] for i in inertia}
        pot: dict[int, float] = {}
        for mass, links in bodies:
            for aj, ij in links:
                pot[ij] = pot.get(ij, 0.0) + mass * r.g * aj
                for ak, ik in links:
                    key = (min(ij, ik), max(ij, ik))
                    kin[key] = kin.get(key, 0.0) + 0.5 * mass * aj * ak
        T_s, V_s = 0, 0
        for (i, k), coef in kin.items():
            cos_ik = 1.0 if i == k else sc[i][1] * sc[k][1] + sc[i][0] * sc[k][0]
            T_s += coef * dq[i] * dq[k] * cos_ik
        for i, coef in pot.items():
            V_s += coef * sc[i][1]
        M = ca.simplify(ca.hessian(T_s, dq)[0])
        # Lagrange: d/dt(dT/ddq) = M ddq + (d(M dq)/dq) dq; h collects everything but M ddq.
        p_mom = ca.mtimes(M, dq)
        h = ca.jtimes(p_mom, q, dq) - ca.gradient(T_s, q) + ca.gradient(V_s, q)
        if self.has_torso:
            B = ca.DM([[-1.0], [1.0]])
            W = ca.DM([[1.0, -1.0], [0.0, 1.0]])
        else:
            B = ca.DM.zeros(1, 0)
            W = ca.DM([[1.0, 0.0]])
        ddq = ca.solve(M, ca.mtimes(B, u) + ca.mtimes(W, w) - h)
        x = ca.vertcat(q, dq)

        a = self.alpha
        front = r.l1 * ca.vertcat(ca.sin(th1) - ca.sin(th1 - a), ca.cos(th1) - ca.cos(th1 - a))
        back = r.l1 * ca.vertcat(ca.sin(th1) - ca.sin(th1 + a), ca.cos(th1) - ca.cos(th1 + a))
        J = ca.jacobian(foot + front, qa)  # eq (2)
        Ma_q = ca.substitute(Ma, foot, ca.DM.zeros(2))
        J_q = ca.substitute(J, foot, ca.DM.zeros(2))
        dqa_minus = ca.vertcat(dq, ca.DM.zeros(2))
        # Eqs (3)-(5) eliminate dq_a+ through M_a^-1; solving the equivalent KKT system
        #   [M_a  -J^T] [dq_a+ ]   [M_a dq_a-]
        #   [J     0  ] [lambda] = [    0    ]
        # gives the same result and also holds when M_a is singular (a point-mass wheel with
        # I1 = 0 has three augmented coordinates but only two degrees of freedom).
        na = nq + 2
        K = ca.blockcat([[Ma_q, -J_q.T], [J_q, ca.SX.zeros(2, 2)]])
        sol = ca.solve(K, ca.vertcat(ca.mtimes(Ma_q, dqa_minus), ca.SX.zeros(2)))
        dqa_plus, impulse = sol[:na], sol[na:]

        zero2 = ca.DM.zeros(2)
        self._sym = {"q": q, "dq": dq, "u": u, "w": w, "x": x, "M": M, "h": h, "B": B, "W": W,
                     "T": T_s, "V": V_s}
        self.mass_matrix = ca.Function("M", [q], [M], ["q"], ["M"])
        self.bias = ca.Function("h", [q, dq], [h], ["q", "dq"], ["h"])
        self.input_matrix = ca.Function("B", [q], [ca.SX(B)], ["q"], ["B"])
        self.disturbance_matrix = ca.Function("W", [q], [ca.SX(W)], ["q"], ["W"])
        self.ddq = ca.Function("ddq", [q, dq, u, w], [ddq], ["q", "dq", "u", "w"], ["ddq"])
        self.flow = ca.Function("flow", [x, u, w], [ca.vertcat(dq, ddq)], ["x", "u", "w"], ["dx"])
        self.energy = ca.Function("energy", [x], [ca.vertcat(T_s, V_s)], ["x"], ["TV"])
        self.mass_matrix_aug = ca.Function("Ma", [q], [Ma_q], ["q"], ["Ma"])
        self.foot_jacobian = ca.Function("J", [q], [J_q], ["q"], ["J"])
        self.front_foot = ca.Function("front_foot", [q], [front], ["q"], ["r"])
        self.back_foot = ca.Function("back_foot", [q], [back], ["q"], ["r"])
        self.hub = ca.Function("hub", [q], [ca.substitute(hub, foot, zero2)], ["q"], ["r"])
        self.torso_com = ca.Function("torso_com", [q], [ca.substitute(torso, foot, zero2)],
                                     ["q"], ["r"])
        self.impact_map = ca.Function("impact", [q, dq], [dqa_plus, impulse], ["q", "dq"],
                                      ["dqa_plus", "impulse"])
        # Hip power |u^T B^T dq| (for the torso model |u1 (dtheta2 - dtheta1)|, eq 33).
        self.actuator_power = ca.Function(
            "power", [x, u], [ca.sum1(ca.fabs(u * ca.mtimes(B.T, dq)))] if self.n_u else
            [ca.SX(0)], ["x", "u"], ["p"])

        # What the hybrid system needs (rimless.model.registry.RobotModel): the guard, the
        # terminal checks and the reset, each one function that every loop calls.
        # guard: height of the front foot above the ground line through the stance foot, along
        # the ground normal; positive before touchdown.
        n = ca.DM(self.ground_normal())
        self.guard = ca.Function("guard", [x], [ca.dot(n, self.front_foot(q))], ["x"], ["g"])
        # checks: the index into rules of the first geometric terminal rule that holds (-1:
        # none) and the hub offset from the stance foot
        hub_h, back_h = ca.dot(n, self.hub(q)), ca.dot(n, self.back_foot(q))
        rule = ca.if_else(hub_h <= 0.0, 2, ca.if_else((x[nq] < 0.0) * (back_h <= 0.0), 3, -1))
        if self.has_torso:
            rule = ca.if_else(ca.fabs(x[1]) >= 0.5 * np.pi, 1, rule)
        self.checks = ca.Function("checks", [x], [rule, self.hub(q)], ["x"], ["rule", "hub"])
        #: the terminal rules checks indexes (rimless.status.WALKER_RULES)
        self.rules = WALKER_RULES
        # reset: the impact map, the relabelling theta1 -> theta1 - alpha and the foot advance
        dqa_p, imp = self.impact_map(q, dq)
        q_new = ca.vertcat(q[0] - a, *(q[i] for i in range(1, nq)))
        self.reset_map = ca.Function("reset", [x], [ca.vertcat(q_new, dqa_p[:nq]), imp,
                                                    self.front_foot(q)],
                                     ["x"], ["x_plus", "impulse", "foot_shift"])
        if self.has_torso:
            #: the output of output-zeroing control y(q, theta2d) = theta2 - theta2d (eq 27)
            ref = ca.SX.sym("ref")
            self.ozc_outputs = ca.Function("outputs", [q, ref], [q[1] - ref], ["q", "ref"],
                                           ["y"])
            #: the coordinate the torso target and the torso metrics refer to
            self.torso_index = 1
        #: its drawing: the hub, the spokes' feet (the stance foot first), the torso
        hub0 = self.hub(q)
        pts = [hub0] + [hub0 - r.l1 * ca.vertcat(ca.sin(th1 + 2 * np.pi * k / r.n_legs),
                                                 ca.cos(th1 + 2 * np.pi * k / r.n_legs))
                        for k in range(r.n_legs)]
        links = tuple((0, 1 + k) for k in range(r.n_legs))
        accent: tuple[tuple[int, int], ...] = ()
        if self.has_torso:
            pts.append(self.torso_com(q))
            accent = ((0, r.n_legs + 1),)
        self.skeleton = Skeleton(ca.Function("skeleton", [q], [ca.horzcat(*pts)], ["q"], ["p"]),
                                 links=links + accent,
                                 masses=(0,) + ((r.n_legs + 1,) if self.has_torso else ()),
                                 size=r.l1, accent=accent)
        #: the total mass M [kg] (eq 33) and gravity [m/s^2]
        self.total_mass = r.m1 + (r.m2 if self.has_torso else 0.0)
        self.g = r.g
        #: the foot's advance per step, 2 l1 sin(alpha / 2) [m] (the environments' reward scale)
        self.nominal_step_length = 2.0 * r.l1 * math.sin(0.5 * a)

    # ----------------------------------------------------------------------------------------
    def impact(self, x: np.ndarray) -> ImpactResult:
        """Touchdown of the front foot at state ``x`` (eqs 2-5 and leg relabelling)."""
        nq = self.n_q
        q, dq = x[:nq], x[nq:]
        dqa_plus, impulse = self.impact_map(q, dq)
        dqa_plus = np.asarray(dqa_plus).ravel()
        shift = np.asarray(self.front_foot(q)).ravel()
        q_new = np.array(q, dtype=float)
        q_new[0] -= self.alpha
        x_plus = np.concatenate([q_new, dqa_plus[:nq]])
        return ImpactResult(
            x_plus=x_plus,
            dqa_minus=np.concatenate([dq, [0.0, 0.0]]),
            dqa_plus=dqa_plus,
            impulse=np.asarray(impulse).ravel(),
            foot_shift=shift,
        )
