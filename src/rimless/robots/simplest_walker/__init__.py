"""Garcia, Chatterjee, Ruina and Coleman's simplest walker (1998), as a plug-in robot.

Two rigid massless legs of length l hinged at a point hip mass M, point feet of vanishing mass,
on a slope gamma (``ground.slope``); everything in units of M, l and g (time in sqrt(l / g)),
so the walker has no parameters of its own.  theta is the stance leg's angle from the slope
normal (positive with the hip behind the foot), phi the angle between the legs.  In the limit
m / M -> 0 the stance leg is an inverted pendulum the swing leg does not disturb::

    theta'' = sin(theta - gamma) + w
    phi''   = sin(phi) (theta'^2 - cos(theta - gamma)) + sin(theta - gamma) + w

(w: a disturbance torque at the stance foot, in units of M g l; ``sim.disturbance_std_contact``).
These are the Euler-Lagrange equations of T = theta'^2 / 2, V = cos(theta - gamma) for the stance
leg, the swing leg following; the energy of the stance leg is conserved in the flow.

**Guard**: the swing foot's height above the slope, cos(theta) - cos(theta - phi) = -2 sin(phi / 2)
sin(theta - phi / 2), which vanishes at heelstrike (phi = 2 theta) and when the legs pass each
other near mid-stance (phi = 0, where the swing foot scuffs).  The scuffing crossing is ignored:
the guard is the height only past mid-stance with the swing leg ahead (theta < 0 and phi < 0), and
-1 before, so that only heelstrike crosses zero from above.

**Reset** (angular momentum about the new contact and about the hip, with the legs swapped)::

    theta+ = -theta-,  theta'+ = cos(2 theta-) theta'-,
    phi+ = -2 theta-,  phi'+ = cos(2 theta-) (1 - cos(2 theta-)) theta'-

with the impulse at the new foot M (v+ - v-) of the hip's velocity, and the stance foot moving
to the swing foot (-2 l sin(theta-) down the slope).

**Terminal rules**: "fell" when the hip reaches the ground (cos(theta - gamma) <= 0); "stalled"
when the stance leg rotates back before mid-stance (theta' >= 0 with theta > 0).

Published behaviour (checked in the tests): a stable period-one gait for 0 < gamma < about 0.015,
with stance angle about 0.2003 rad at gamma = 0.009; period doubling beyond.  The post-impact
section is two-dimensional (theta, theta'); the four-state return map has two zero multipliers.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from rimless.model import register_robot
from rimless.model.mechanics import ImpactResult, slope_normal
from rimless.model.registry import leg_skeleton
from rimless.params import Config, GroundParams, RobotParams, SimParams
from rimless.status import NOT_FINITE, Status, TerminalRule

#: The walker's terminal rules, in the order of its generated ``checks``.
HIP_DOWN = TerminalRule(Status.FELL, "hip reached the ground")
ROLLED_BACK = TerminalRule(Status.STALLED, "stance leg rotated back before mid-stance")
RULES = (NOT_FINITE, HIP_DOWN, ROLLED_BACK)
STATES = ("theta", "phi", "dtheta", "dphi")


class SimplestWalker:
    """The symbolic model of the simplest walker on the slope of ``ground`` (module docstring)."""

    name = "simplest-walker"
    n_q, n_u, n_w, n_x = 2, 0, 1, 4
    state_names = STATES
    rules = RULES
    total_mass = 1.0  # units of M
    g = 1.0  # units of g
    has_torso = False

    def __init__(self, ground: GroundParams) -> None:
        self.ground = ground
        gam = float(ground.slope)
        x = ca.SX.sym("x", 4)
        u = ca.SX.sym("u", 0)
        w = ca.SX.sym("w", 1)
        th, ph, dth, dph = x[0], x[1], x[2], x[3]
        s = ca.sin(th - gam)
        ddth = s + w[0]
        ddph = ca.sin(ph) * (dth ** 2 - ca.cos(th - gam)) + ddth
        self.flow = ca.Function("flow", [x, u, w], [ca.vertcat(dth, dph, ddth, ddph)],
                                ["x", "u", "w"], ["dx"])
        self.actuator_power = ca.Function("power", [x, u], [ca.SX(0)], ["x", "u"], ["p"])
        self.energy = ca.Function("energy", [x], [ca.vertcat(0.5 * dth ** 2, ca.cos(th - gam))],
                                  ["x"], ["TV"])
        # slope frame (down the slope, along the normal) -> world [horizontal, vertical]
        down = ca.DM([math.cos(gam), -math.sin(gam)])
        normal = ca.DM(self.ground_normal())

        def world(a: ca.SX, b: ca.SX) -> ca.SX:
            return a * down + b * normal

        hip = world(-ca.sin(th), ca.cos(th))
        swing = world(ca.sin(th - ph) - ca.sin(th), ca.cos(th) - ca.cos(th - ph))
        height = ca.cos(th) - ca.cos(th - ph)
        self.guard = ca.Function("guard", [x], [ca.if_else((th < 0) * (ph < 0), height, -1.0)],
                                 ["x"], ["g"])
        rule = ca.if_else(ca.cos(th - gam) <= 0.0, 1, ca.if_else((dth >= 0.0) * (th > 0.0), 2, -1))
        self.checks = ca.Function("checks", [x], [rule, hip], ["x"], ["rule", "hub"])
        self.hub = ca.Function("hub", [x[:2]], [ca.substitute(hip, x[2:], ca.DM.zeros(2))],
                               ["q"], ["r"])
        self.skeleton = leg_skeleton(x[:2], hip, swing - hip, size=1.0)
        c2 = ca.cos(2 * th)
        dth_p = c2 * dth
        x_plus = ca.vertcat(-th, -2 * th, dth_p, c2 * (1 - c2) * dth)
        th_p = -th
        v_minus = world(-ca.cos(th) * dth, -ca.sin(th) * dth)
        v_plus = world(-ca.cos(th_p) * dth_p, -ca.sin(th_p) * dth_p)
        self.reset_map = ca.Function("reset", [x], [x_plus, v_plus - v_minus, swing],
                                     ["x"], ["x_plus", "impulse", "foot_shift"])

    def ground_normal(self) -> np.ndarray:
        """Upward unit normal of the slope."""
        return slope_normal(self.ground.slope)

    def impact(self, x: np.ndarray) -> ImpactResult:
        """Heelstrike at ``x``: the reset with numbers (the function the native walk runs)."""
        x = np.asarray(x, float)
        x_plus, impulse, shift = (np.asarray(a, float).ravel() for a in self.reset_map(x))
        return ImpactResult(x_plus=x_plus, dqa_minus=x[2:].copy(), dqa_plus=x_plus[2:].copy(),
                            impulse=impulse, foot_shift=shift)


def _build(robot: RobotParams, ground: GroundParams) -> SimplestWalker:
    return SimplestWalker(ground)


def _preset() -> Config:
    # the stable period-one gait at gamma = 0.009 (Garcia et al. 1998), units of sqrt(l / g);
    # the "none" controller's period (sim.disturbance_dt) cuts a step of about 3.9 into ~390
    return Config(model="simplest-walker", controller="none",
                  ground=GroundParams(slope=0.009),
                  sim=SimParams(x0=(0.2003, 0.4006, -0.1998, -0.0146), steps=20,
                                max_duration=1000.0, disturbance_dt=0.01, substep=0.01))


register_robot("simplest-walker", build=_build, states=STATES, presets={"simplest-walker": _preset},
               summary="Garcia et al.'s simplest walker (1998): point hip mass, massless legs, "
                       "in units of M, l and g (its preset: slope 0.009)")
