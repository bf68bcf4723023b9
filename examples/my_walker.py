"""A robot from outside rimless: Garcia et al.'s simplest walker written as a user would.

Load it with ``rimless --plugin examples/my_walker.py ...`` (or, from an installed package, the
entry point group ``rimless.robots``); then every tool runs it:

    rimless --plugin examples/my_walker.py models
    rimless --plugin examples/my_walker.py walk --preset my-walker --json
    rimless --plugin examples/my_walker.py gait fixed-point --preset my-walker --json

docs/robots.md explains each part; rimless's own ``simplest-walker`` is the same model.
"""

import casadi as ca
import numpy as np

from rimless.model import register_robot
from rimless.model.mechanics import ImpactResult
from rimless.params import Config, GroundParams, SimParams
from rimless.status import NOT_FINITE, Status, TerminalRule


class MyWalker:
    name, n_q, n_u, n_w, n_x = "my-walker", 2, 0, 1, 4
    state_names = ("theta", "phi", "dtheta", "dphi")
    rules = (NOT_FINITE, TerminalRule(Status.FELL, "hip reached the ground"),
             TerminalRule(Status.STALLED, "stance leg rotated back before mid-stance"))
    total_mass, g = 1.0, 1.0  # units of M and g

    def __init__(self, robot, ground):
        self.ground, gam = ground, ground.slope
        x, u, w = ca.SX.sym("x", 4), ca.SX.sym("u", 0), ca.SX.sym("w", 1)
        th, ph, dth, dph = x[0], x[1], x[2], x[3]
        ddth = ca.sin(th - gam) + w[0]  # the stance leg: an inverted pendulum
        ddph = ca.sin(ph) * (dth ** 2 - ca.cos(th - gam)) + ddth
        self.flow = ca.Function("flow", [x, u, w], [ca.vertcat(dth, dph, ddth, ddph)])
        self.actuator_power = ca.Function("power", [x, u], [ca.SX(0)])
        self.energy = ca.Function("energy", [x], [ca.vertcat(dth ** 2 / 2, ca.cos(th - gam))])
        down, up = ca.DM([np.cos(gam), -np.sin(gam)]), ca.DM(self.ground_normal())
        hip = -ca.sin(th) * down + ca.cos(th) * up
        swing = (ca.sin(th - ph) - ca.sin(th)) * down + (ca.cos(th) - ca.cos(th - ph)) * up
        height = ca.cos(th) - ca.cos(th - ph)  # the swing foot above the slope
        self.guard = ca.Function("guard", [x], [ca.if_else((th < 0) * (ph < 0), height, -1.0)])
        rule = ca.if_else(ca.cos(th - gam) <= 0, 1, ca.if_else((dth >= 0) * (th > 0), 2, -1))
        self.checks = ca.Function("checks", [x], [rule, hip])
        c2 = ca.cos(2 * th)
        v = [ca.vertcat(-ca.cos(a), -ca.sin(a)) * r for a, r in ((th, dth), (-th, c2 * dth))]
        impulse = (v[1][0] - v[0][0]) * down + (v[1][1] - v[0][1]) * up
        x_plus = ca.vertcat(-th, -2 * th, c2 * dth, c2 * (1 - c2) * dth)
        self.reset_map = ca.Function("reset", [x], [x_plus, impulse, swing])

    def ground_normal(self):
        return np.array([np.sin(self.ground.slope), np.cos(self.ground.slope)])

    def impact(self, x):
        xp, imp, shift = (np.asarray(a, float).ravel() for a in self.reset_map(x))
        return ImpactResult(xp, np.asarray(x[2:], float), xp[2:], imp, shift)


register_robot(
    "my-walker", build=MyWalker, states=MyWalker.state_names,
    summary="the simplest walker, from examples/my_walker.py",
    presets={"my-walker": lambda: Config(
        model="my-walker", controller="none", ground=GroundParams(slope=0.009),
        sim=SimParams(x0=(0.2003, 0.4006, -0.1998, -0.0146), steps=20, max_duration=1000.0,
                      disturbance_dt=0.01, substep=0.01))})
