"""The passive rimless wheel against its closed-form results (McGeer 1990; Coleman 1998)."""

import math

import numpy as np
import pytest

from rimless.control.passive import ZeroController
from rimless.hybrid import WalkerHybridSystem
from rimless.model import build_model
from rimless.params import GroundParams, RobotParams, SimParams
from rimless.sim import run

L, G, N_LEGS = 0.4, 9.8, 8
A = math.pi / N_LEGS  # half the inter-leg angle


def wheel(slope):
    robot = RobotParams(m1=1.0, m2=0.0, l1=L, d=0.0, I1=0.0, g=G, n_legs=N_LEGS)  # point mass
    return WalkerHybridSystem(build_model("rimless", robot, GroundParams(slope=slope)))


def omega_star(slope):
    return (1 / math.tan(2 * A)) * math.sqrt(4 * (G / L) * math.sin(A) * math.sin(slope))


def walk(system, omega_plus, steps):
    slope = system.model.ground.slope
    x0 = np.array([slope - A, omega_plus])  # just after an impact
    sim = SimParams(steps=steps, max_duration=60.0, x0=(0, 0, 0, 0), disturbance_dt=0.01)
    return run(system, ZeroController(0, 0.01, system.n_x), x0=x0, sim=sim)


@pytest.mark.parametrize("omega0_factor", [0.8, 1.0, 1.8])
def test_converges_to_analytic_fixed_point(omega0_factor):
    """From anywhere in the basin (the wheel must pass over the vertical: omega+ above
    sqrt(2 g/l (1 - cos(a - gamma))) = 0.75 omega+* here) omega+ converges to omega+*."""
    slope = 0.1
    system = wheel(slope)
    w_star = omega_star(slope)
    traj = walk(system, omega0_factor * w_star, 45)
    assert traj.status == "ok"
    w_plus = traj.impacts[-1].x_plus[1]
    print(f"omega+* = {w_star:.9f}, simulated {w_plus:.9f}")
    assert abs(w_plus - w_star) / w_star < 1e-6
    # step length 2 l sin(a) along the slope, every step
    feet = np.array([i.foot for i in traj.impacts])
    steps = np.linalg.norm(np.diff(feet, axis=0), axis=1)
    np.testing.assert_allclose(steps, 2 * L * math.sin(A), rtol=1e-12)
    # every event is located exactly on the guard
    for i in traj.impacts:
        assert abs(float(system.guard(i.x_minus))) < 1e-10


def test_return_map_slope():
    """d omega+_{k+1} / d omega+_k = cos^2(2a) at the fixed point."""
    slope = 0.1
    system = wheel(slope)
    w_star, eps = omega_star(slope), 1e-4
    nxt = [walk(system, w_star + s * eps, 1).impacts[-1].x_plus[1] for s in (-1, 1)]
    slope_num = (nxt[1] - nxt[0]) / (2 * eps)
    assert slope_num == pytest.approx(math.cos(2 * A) ** 2, rel=1e-5)


def test_no_walking_below_threshold():
    """Below the threshold slope the fixed point cannot pass over the vertical: the wheel
    slows down step after step and finally rolls back."""
    slope = 0.02
    w_star = omega_star(slope)
    assert 0.5 * w_star**2 < (G / L) * (1 - math.cos(A - slope))  # the closed form says so
    traj = walk(wheel(slope), 3.0, 200)
    assert traj.status == "stalled"
    w = [i.x_plus[1] for i in traj.impacts]
    assert all(b < a for a, b in zip(w, w[1:], strict=False))
