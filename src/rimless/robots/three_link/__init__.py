"""A three-link biped with a torso and two hip torques (Grizzle, Abba and Plestan 2001), as a
plug-in robot: two identical legs of length r with their mass m at r / 2 from the hip, a hip mass
M_H, a torso mass M_T at l above the hip; the torques act between the torso and each leg.

Coordinates q = [st, sw, torso]: the stance leg's, the swing leg's and the torso's angles from
the vertical, positive forward (a leg from its foot to the hip points along (sin q, cos q), the
torso from the hip to its mass along (sin q3, cos q3)); walking is in +x.  Everything is
derived with CasADi from the energies of the four point masses in the augmented coordinates
[q, x1, z1] (:func:`rimless.model.mechanics.point_mass_chain`):

* stance: M(q) ddq + h(q, dq) = B u + W w with B = [[-1, 0], [0, -1], [1, 1]] (u1 between the
  torso and the stance leg, u2 between the torso and the swing leg) and W = [[1, -1], [0, 0],
  [0, 1]] for the disturbance torques at the stance foot and at the hip (on the torso against
  the stance leg), as for the rimless wheel; the tests check M against Grizzle's closed form;
* outputs for output-zeroing control (the virtual constraints of the published example, with
  one-dimensional hybrid zero dynamics): y1 = torso - theta_d (``ozc.theta2d``), the torso held
  at its set point, and y2 = st + sw (from the slope normal), the swing leg mirroring the stance
  leg;
* guard: the published example's impact surface.  With the swing leg mirrored the swing foot
  stays on the ground all along the step (the scuffing of a leg without a knee, ignored as in
  the model's definition), so the step ends where the stance leg reaches ``robot.step_angle``
  from the slope normal, g = step_angle - (st - slope); there the mirrored swing foot touches
  down.  A swing leg that does not mirror the stance leg at that moment touches down where it
  is, r (cos st - cos sw) off the ground line (the miss): the new stance foot is there, so the
  walk steps up or down by the miss, with its potential energy (under the preset's
  output-zeroing control about 3e-5 m per step, which a test bounds; the optimal gait asks
  for no miss);
* reset: a perfectly inelastic impact at the swing foot (the floating-base projection in KKT
  form; the old stance foot leaves the ground), then the legs swap, the torso continues and the
  stance foot moves to the swing foot;
* terminal rules: "fell" when the hip reaches the ground or the torso falls below the hip;
  "stalled" when the stance leg rotates back behind the slope normal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca

from rimless.model import register_robot
from rimless.model.mechanics import (
    ChainRobot,
    point_mass_chain,
)
from rimless.model.registry import leg_skeleton
from rimless.params import (
    CODE,
    Config,
    GroundParams,
    NMPCParams,
    OZCParams,
    Section,
    SimParams,
    parameter,
)
from rimless.status import NOT_FINITE, Status, TerminalRule

HIP_DOWN = TerminalRule(Status.FELL, "hip reached the ground")
TORSO_DOWN = TerminalRule(Status.FELL, "torso fell below the hip")
ROLLED_BACK = TerminalRule(Status.STALLED, "stance leg rotated back behind the slope normal")
RULES = (NOT_FINITE, HIP_DOWN, TORSO_DOWN, ROLLED_BACK)
STATES = ("st", "sw", "torso", "dst", "dsw", "dtorso")


@dataclass(frozen=True, kw_only=True)
class ThreeLinkParams(Section):
    """The three-link biped's ``robot`` section (Grizzle, Abba and Plestan's parameters)."""

    _section = "robot"
    r: float = parameter(1.0, "leg length [m]", 0.0, None, lo_open=True, role=CODE)
    m: float = parameter(5.0, "leg mass, at r / 2 from the hip [kg]", 0.0, None, lo_open=True,
                         role=CODE)
    m_h: float = parameter(15.0, "hip mass [kg]", 0.0, None, lo_open=True, role=CODE)
    m_t: float = parameter(10.0, "torso mass [kg]", 0.0, None, lo_open=True, role=CODE)
    l: float = parameter(0.5, "hip to the torso's mass [m]", 0.0, None,  # noqa: E741
                         lo_open=True, role=CODE)
    g: float = parameter(9.81, "gravitational acceleration [m/s^2]", 0.0, None, lo_open=True,
                         role=CODE)
    step_angle: float = parameter(math.pi / 8, "stance leg's angle from the slope normal at "
                                  "touchdown [rad]", 0.0, 1.5, lo_open=True, role=CODE)


class ThreeLinkBiped(ChainRobot):
    """The symbolic model of the three-link biped with ``robot`` on ``ground`` (module
    docstring)."""

    name = "three-link-biped"
    n_q, n_u, n_w, n_x = 3, 2, 2, 6
    state_names = STATES
    rules = RULES
    has_torso = False  # the paper's torso tools (coordinate 1 the torso) do not apply
    #: the coordinate the torso target and the torso metrics refer to
    torso_index = 2

    def __init__(self, robot: ThreeLinkParams, ground: GroundParams) -> None:
        self.robot, self.ground = robot, ground
        rp = robot
        r, m, m_h, m_t, l, g = rp.r, rp.m, rp.m_h, rp.m_t, rp.l, rp.g
        self.total_mass, self.g = 2 * m + m_h + m_t, g
        #: the foot's advance per mirrored step, 2 r sin(step_angle) [m]
        self.nominal_step_length = 2.0 * r * math.sin(rp.step_angle)
        q, dq = ca.SX.sym("q", 3), ca.SX.sym("dq", 3)
        foot, dfoot = ca.SX.sym("foot", 2), ca.SX.sym("dfoot", 2)
        u, w = ca.SX.sym("u", 2), ca.SX.sym("w", 2)
        ref = ca.SX.sym("ref")
        st, sw, th = q[0], q[1], q[2]

        def along(angle: ca.SX) -> ca.SX:
            return ca.vertcat(ca.sin(angle), ca.cos(angle))

        hip = foot + r * along(st)
        com_st = foot + 0.5 * r * along(st)
        com_sw = hip - 0.5 * r * along(sw)
        torso = hip + l * along(th)
        swing_foot = hip - r * along(sw)
        chain = point_mass_chain(q, dq, foot, dfoot,
                                 [(m_h, hip), (m, com_st), (m, com_sw), (m_t, torso)], g)
        T_s, V_s, M, h = chain.T_s, chain.V_s, chain.M, chain.h
        B = ca.DM([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]])
        W = ca.DM([[1.0, -1.0], [0.0, 0.0], [0.0, 1.0]])
        ddq = ca.solve(M, ca.mtimes(B, u) + ca.mtimes(W, w) - h)
        x = ca.vertcat(q, dq)
        self._sym = {"q": q, "dq": dq, "u": u, "w": w, "x": x, "M": M, "h": h, "B": B, "W": W,
                     "T": T_s, "V": V_s}
        self.mass_matrix = ca.Function("M", [q], [M], ["q"], ["M"])
        self.bias = ca.Function("h", [q, dq], [h], ["q", "dq"], ["h"])
        self.flow = ca.Function("flow", [x, u, w], [ca.vertcat(dq, ddq)], ["x", "u", "w"], ["dx"])
        self.actuator_power = ca.Function("power", [x, u],
                                          [ca.sum1(ca.fabs(u * ca.mtimes(B.T, dq)))],
                                          ["x", "u"], ["p"])
        self.energy = ca.Function("energy", [x], [ca.vertcat(T_s, V_s)], ["x"], ["TV"])
        gam = ground.slope
        #: the virtual constraints y(q, theta_d) of output-zeroing control (module docstring)
        self.ozc_outputs = ca.Function("outputs", [q, ref],
                                       [ca.vertcat(th - ref, (st - gam) + (sw - gam))],
                                       ["q", "ref"], ["y"])

        zero2 = ca.DM.zeros(2)
        n = ca.DM(self.ground_normal())
        rel_swing = ca.substitute(swing_foot, foot, zero2)
        rel_hip = ca.substitute(hip, foot, zero2)
        self.guard = ca.Function("guard", [x], [rp.step_angle - (st - gam)], ["x"], ["g"])
        self.hub = ca.Function("hub", [q], [rel_hip], ["q"], ["r"])
        self.swing_foot = ca.Function("swing_foot", [q], [rel_swing], ["q"], ["r"])
        self.skeleton = leg_skeleton(q, rel_hip, -r * along(sw), size=r, extra=(l * along(th),))
        rule = ca.if_else(
            ca.dot(n, rel_hip) <= 0.0, 1,
            ca.if_else(ca.cos(th - gam) <= 0.0, 2,
                       ca.if_else((dq[0] < 0.0) * (st < gam), 3, -1)))
        self.checks = ca.Function("checks", [x], [rule, rel_hip], ["x"], ["rule", "hub"])
        # impact at the swing foot; the legs swap, the torso continues
        self._leg_swap_reset(chain, swing_foot, q, dq, foot, order=(1, 0, 2))


def _build(robot: ThreeLinkParams, ground: GroundParams) -> ThreeLinkBiped:
    return ThreeLinkBiped(robot, ground)


def _preset() -> Config:
    # level ground, the torso held 30 degrees forward (the published set point pi / 6), the
    # outputs zeroed at 1 kHz (or tracked by C/GMRES NMPC at 1 kHz over the paper's 0.05 s
    # horizon, the weights on the outputs in the paper's slots); started near the limit cycle.
    # RK4: with a cut every 1 ms, DOP853's 16 stages per cut cost 2.5 times RK4's 8
    return Config(model="three-link-biped", controller="ozc", robot=ThreeLinkParams(),
                  ground=GroundParams(slope=0.0),
                  ozc=OZCParams(kp=400.0, kd=40.0, theta2d=math.pi / 6, dt=0.001),
                  nmpc=NMPCParams(Q=(0, 13000, 0, 150, 0), Sf=(0, 15000, 0, 200, 0), R=3e-5,
                                  Tf=0.05, horizon_alpha=0.9, N=5, dt=0.001, zeta=1000.0,
                                  kmax=2, fd_step=0.001, tolerance=1e-8, theta2d=math.pi / 6),
                  sim=SimParams(x0=(-math.pi / 8, math.pi / 8, math.pi / 6, 1.2, -1.2, 0.0),
                                steps=20, integrator="rk4"))


register_robot("three-link-biped", build=_build, states=STATES, params=ThreeLinkParams,
               actuated=True, presets={"three-link-biped": _preset},
               summary="a three-link biped with a torso and two hip torques (Grizzle et al. "
                       "2001; robot.r, m, m_h, m_t, l, g, step_angle), its preset on level "
                       "ground under output-zeroing control")
