"""The derived model equals the paper's printed equations; energy is conserved in stance."""

import math

import numpy as np
import pytest

from rimless.hybrid import WalkerHybridSystem
from rimless.model import build_model
from rimless.params import GroundParams, RobotParams, preset
from rimless.sim.integrator import build_stepper


def paper_eq1(r: RobotParams, q, dq):
    """M_o and H_cg of eq (1) as printed (with I2 as in Section 5.1)."""
    t1, t2 = q
    c12, s12 = math.cos(t1 - t2), math.sin(t1 - t2)
    M = np.array([[r.I1 + (r.m1 + r.m2) * r.l1**2, r.m2 * r.d * r.l1 * c12],
                  [r.m2 * r.d * r.l1 * c12, r.I2 + r.m2 * r.d**2]])
    H = np.array([r.m2 * r.d * r.l1 * s12 * dq[1] ** 2 - (r.m1 + r.m2) * r.l1 * r.g * math.sin(t1),
                  -r.m2 * r.d * r.l1 * s12 * dq[0] ** 2 - r.m2 * r.d * r.g * math.sin(t2)])
    return M, H


@pytest.mark.parametrize("name", ["paper-2d", "paper-3d"])
def test_derived_model_equals_printed_eq1(name, rng):
    r = preset(name).robot
    m = build_model("rimless-torso", r)
    for _ in range(50):
        q = rng.uniform(-1.2, 1.2, 2)
        dq = rng.uniform(-5, 5, 2)
        M_ref, H_ref = paper_eq1(r, q, dq)
        np.testing.assert_allclose(m.mass_matrix(q).full(), M_ref, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(m.bias(q, dq).full().ravel(), H_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(m.input_matrix(q).full().ravel(), [-1.0, 1.0])  # S of eq (1)


def test_augmented_mass_matrix_with_the_paper_notes_corrections(rng):
    """M_a after eq (5), with paper notes 1 (M11 with '+', a2 = d, M23 = +m2 d cos theta2)."""
    r = preset("paper-2d").robot
    m = build_model("rimless-torso", r)
    for _ in range(20):
        t1, t2 = rng.uniform(-1, 1, 2)
        mh, m2, l1, d = r.m1, r.m2, r.l1, r.d
        Ma = np.array([
            [r.I1 + (m2 + mh) * l1**2, m2 * l1 * d * math.cos(t1 - t2),
             (m2 + mh) * l1 * math.cos(t1), -(m2 + mh) * l1 * math.sin(t1)],
            [0, m2 * d**2, m2 * d * math.cos(t2), -m2 * d * math.sin(t2)],
            [0, 0, m2 + mh, 0],
            [0, 0, 0, m2 + mh]])
        Ma = np.triu(Ma) + np.triu(Ma, 1).T
        np.testing.assert_allclose(m.mass_matrix_aug([t1, t2]).full(), Ma, atol=1e-13)


def test_slope_enters_only_through_geometry():
    """On a slope the stance dynamics are those of level ground (theta is from the vertical);
    only the guard changes: the front foot touches when theta1 = alpha/2 + gamma."""
    r = preset("paper-2d").robot
    flat = WalkerHybridSystem(build_model("rimless-torso", r, GroundParams(slope=0.0)))
    hill = WalkerHybridSystem(build_model("rimless-torso", r, GroundParams(slope=0.05)))
    x = np.array([0.1, 0.3, 1.0, -0.2])
    np.testing.assert_array_equal(flat.flow(x, [0.3], [0, 0]).full(),
                                  hill.flow(x, [0.3], [0, 0]).full())
    a = r.inter_leg_angle
    assert abs(float(flat.guard([a / 2, 0.3, 0, 0]))) < 1e-15
    assert abs(float(hill.guard([a / 2 + 0.05, 0.3, 0, 0]))) < 1e-15


@pytest.mark.parametrize("name,x0", [("rimless-torso", [-0.3, 0.3, 1.0, 0.0]),
                                     ("rimless", [-0.3, 1.0])])
def test_energy_conserved_in_stance(name, x0):
    """Zero input, no disturbance: T + V drifts by less than 1e-8 (relative) over 1 s."""
    m = build_model(name, preset("paper-2d").robot)
    system = WalkerHybridSystem(m)
    step, _ = build_stepper(system, 0.005, 2.5e-4)
    xs = np.concatenate([x0, np.zeros(m.n_u), [0.0]])
    E0 = float(np.sum(m.energy(x0).full()))
    worst = 0.0
    for _ in range(200):
        xs = np.array(step.call_into((xs, np.zeros(m.n_u), np.zeros(2), np.array([0.005])))[0])
        E = float(np.sum(m.energy(xs[: m.n_x]).full()))
        worst = max(worst, abs(E - E0) / abs(E0))
    print(f"{name}: max relative energy drift over 1 s = {worst:.2e}")
    assert worst < 1e-8
    assert xs[-1] == 0.0  # no actuator work without input


def test_power_is_input_times_relative_rate():
    """The integrated power state is |u1 (dtheta2 - dtheta1)| (eq 33)."""
    m = build_model("rimless-torso", preset("paper-2d").robot)
    x = np.array([0.1, 0.3, 1.2, -0.4])
    assert float(m.actuator_power(x, [2.0])) == pytest.approx(abs(2.0 * (-0.4 - 1.2)))


def test_integrator_agrees_with_independent_solver():
    """RK4 between samples agrees with scipy's DOP853 at tight tolerance (independent method)."""
    from scipy.integrate import solve_ivp

    m = build_model("rimless-torso", preset("paper-2d").robot)
    system = WalkerHybridSystem(m)
    step, _ = build_stepper(system, 0.005, 2.5e-4)
    x0 = np.array([-0.2, 0.35, 1.5, 0.0])
    u, w = 0.7, np.array([0.3, -0.2])
    xs = np.concatenate([x0, [u], [0.0]])
    for _ in range(100):
        xs = np.array(step.call_into((xs, np.zeros(1), w, np.array([0.005])))[0])

    def f(t, x):
        return m.flow(x, [u], w).full().ravel()

    ref = solve_ivp(f, (0, 0.5), x0, method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(xs[:4], ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", ["rimless-torso", "rimless"])
def test_stance_model_equals_pinned_augmented_model(name, rng):
    """The stance energies (planar-chain form) and the augmented ones (generic form, used by the
    impact map) are two derivations of one kinetic energy: the stance M is the q-block of M_a."""
    for preset_name in ("paper-2d", "paper-3d"):
        m = build_model(name, preset(preset_name).robot)
        for _ in range(30):
            q = rng.uniform(-1.5, 1.5, m.n_q)
            np.testing.assert_allclose(m.mass_matrix(q).full(),
                                       m.mass_matrix_aug(q).full()[: m.n_q, : m.n_q],
                                       rtol=1e-14, atol=1e-14)
