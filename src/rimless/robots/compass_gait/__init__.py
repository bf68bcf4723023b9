"""The compass gait (Goswami, Thuilot and Espiau 1996; the parameters Drake uses), as a plug-in
robot: two legs of mass m with their centres of mass a = l - b from the foot and b from the hip,
a hip mass m_h, a hip torque u, on a slope gamma (``ground.slope``).

Coordinates q = [st, sw]: the stance and the swing leg's angles from the vertical, positive
forward (the leg from its foot to the hip points along (sin q, cos q)); walking is down the
slope, in +x.  Everything is derived with CasADi from the kinetic and potential energy of the
three point masses in the augmented coordinates [q, x1, z1] (x1, z1: the stance foot), as for
the rimless wheel (:mod:`rimless.model.mechanics`):

* stance: M(q) ddq + h(q, dq) = B u + W w with B = [-1, 1]^T (the torque acts on the swing leg,
  its reaction on the stance leg) and W = [[1, -1], [0, 1]] for the disturbance torques at the
  stance foot and the hip; the tests check M and h against Goswami's closed forms;
* guard: the swing foot's height above the slope, l (cos(st - gamma) - cos(sw - gamma)), with
  the swing leg ahead (sw < st); with it behind (sw > st), where the swing foot passes through
  the ground at mid-stance (scuffing, ignored as in the model's definition), the guard is -1;
* reset: a perfectly inelastic impact at the swing foot (the floating-base projection, solved in
  KKT form; the old stance foot leaves the ground), then the legs swap and the stance foot moves
  to the swing foot;
* terminal rules: "fell" when the hip reaches the ground, "stalled" when the stance leg rotates
  back behind the slope normal;
* output-zeroing control (``ozc``) holds the legs' opening angle st - sw at ``ozc.theta2d``
  (here an opening angle, not a torso's): after each touchdown the swing leg is driven from
  behind to that angle ahead, and touchdown comes when the stance leg passes
  slope + theta2d / 2 (the preset ``compass-gait-ozc``: Kp 400, Kd 40, 0.5 rad).

Published behaviour: a stable period-one passive gait at the default slope of 0.0525 rad (about
3 degrees), and period doubling as the slope grows.
"""

from __future__ import annotations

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
    OZCParams,
    ParameterError,
    Section,
    SimParams,
    parameter,
)
from rimless.status import NOT_FINITE, Status, TerminalRule

HIP_DOWN = TerminalRule(Status.FELL, "hip reached the ground")
ROLLED_BACK = TerminalRule(Status.STALLED, "stance leg rotated back behind the slope normal")
RULES = (NOT_FINITE, HIP_DOWN, ROLLED_BACK)
STATES = ("st", "sw", "dst", "dsw")


@dataclass(frozen=True, kw_only=True)
class CompassParams(Section):
    """The compass gait's ``robot`` section (Drake's defaults)."""

    _section = "robot"
    m_h: float = parameter(10.0, "hip mass [kg]", 0.0, None, lo_open=True, role=CODE)
    m: float = parameter(5.0, "leg mass [kg]", 0.0, None, lo_open=True, role=CODE)
    l: float = parameter(1.0, "leg length [m]", 0.0, None, lo_open=True, role=CODE)  # noqa: E741
    b: float = parameter(0.5, "hip to the leg's centre of mass [m]", 0.0, None, lo_open=True,
                         role=CODE)
    g: float = parameter(9.81, "gravitational acceleration [m/s^2]", 0.0, None, lo_open=True,
                         role=CODE)

    def _check(self) -> None:
        if not self.b < self.l:
            raise ParameterError(f"robot.b: must be shorter than the leg robot.l = {self.l}, "
                                 f"got {self.b}")


class CompassGait(ChainRobot):
    """The symbolic model of the compass gait with ``robot`` on ``ground`` (module docstring)."""

    name = "compass-gait"
    n_q, n_u, n_w, n_x = 2, 1, 2, 4
    state_names = STATES
    rules = RULES
    has_torso = False

    def __init__(self, robot: CompassParams, ground: GroundParams) -> None:
        self.robot, self.ground = robot, ground
        r = robot
        a, b, l, m, m_h, g = r.l - r.b, r.b, r.l, r.m, r.m_h, r.g
        self.total_mass, self.g = m_h + 2 * m, g
        #: a length scale of its step, the leg length [m] (the environments' reward scale)
        self.nominal_step_length = l
        q, dq = ca.SX.sym("q", 2), ca.SX.sym("dq", 2)
        foot, dfoot = ca.SX.sym("foot", 2), ca.SX.sym("dfoot", 2)
        u, w = ca.SX.sym("u", 1), ca.SX.sym("w", 2)
        st, sw = q[0], q[1]

        def along(angle: ca.SX) -> ca.SX:
            return ca.vertcat(ca.sin(angle), ca.cos(angle))

        hip = foot + l * along(st)
        com_st = foot + a * along(st)
        com_sw = hip - b * along(sw)
        swing_foot = hip - l * along(sw)
        chain = point_mass_chain(q, dq, foot, dfoot, [(m_h, hip), (m, com_st), (m, com_sw)], g)
        zero2 = ca.DM.zeros(2)
        T_s, V_s, M, h = chain.T_s, chain.V_s, chain.M, chain.h
        B = ca.DM([[-1.0], [1.0]])
        W = ca.DM([[1.0, -1.0], [0.0, 1.0]])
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
        ref = ca.SX.sym("ref")
        #: the virtual constraint of output-zeroing control: the legs held at the opening
        #: angle ref (``ozc.theta2d``) [rad], stance ahead of swing after the swing is over
        self.ozc_outputs = ca.Function("outputs", [q, ref], [(st - sw) - ref], ["q", "ref"],
                                       ["y"])

        n = ca.DM(self.ground_normal())
        rel_swing = ca.substitute(swing_foot, foot, zero2)
        rel_hip = ca.substitute(hip, foot, zero2)
        height = ca.dot(n, rel_swing)
        self.guard = ca.Function("guard", [x], [ca.if_else(sw < st, height, -1.0)], ["x"],
                                 ["g"])
        rule = ca.if_else(ca.dot(n, rel_hip) <= 0.0, 1,
                          ca.if_else((dq[0] < 0.0) * (st < ground.slope), 2, -1))
        self.checks = ca.Function("checks", [x], [rule, rel_hip], ["x"], ["rule", "hub"])
        self.hub = ca.Function("hub", [q], [rel_hip], ["q"], ["r"])
        self.skeleton = leg_skeleton(q, rel_hip, -l * along(sw), size=l)
        # impact at the swing foot (the floating-base projection), then the legs swap
        self._leg_swap_reset(chain, swing_foot, q, dq, foot, order=(1, 0))


def _build(robot: CompassParams, ground: GroundParams) -> CompassGait:
    return CompassGait(robot, ground)


def _preset() -> Config:
    # Drake's compass gait on its default slope, started near its passive limit cycle
    return Config(model="compass-gait", controller="none", robot=CompassParams(),
                  ground=GroundParams(slope=0.0525),
                  sim=SimParams(x0=(-0.2188, 0.3238, 1.0929, 0.3761), steps=20,
                                disturbance_dt=0.005))


def _preset_ozc() -> Config:
    # the same robot on the same slope walked by output-zeroing control of the legs' opening
    # angle (0.5 rad), started at that gait's fixed point (spectral radius 0.64, 0.45 s steps)
    return Config(model="compass-gait", controller="ozc", robot=CompassParams(),
                  ground=GroundParams(slope=0.0525),
                  ozc=OZCParams(kp=400.0, kd=40.0, theta2d=0.5),
                  sim=SimParams(x0=(-0.1969, 0.3019, 1.3397, 0.649), steps=20,
                                disturbance_dt=0.005))


register_robot("compass-gait", build=_build, states=STATES, params=CompassParams, actuated=True,
               presets={"compass-gait": _preset, "compass-gait-ozc": _preset_ozc},
               summary="the compass gait (Goswami et al. 1996) with a hip torque; Drake's "
                       "parameters (robot.m_h, m, l, b, g), its preset on a 0.0525 rad slope "
                       "(passive) and compass-gait-ozc (OZC of the legs' opening angle)")
