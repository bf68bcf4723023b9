"""The integrators between samples (``sim.integrator``): their tableaux, the work integral
across the power's kinks, the same walk on every path, the exact gait tools on top."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from rimless import native
from rimless.gait.fixedpoint import find_fixed_point
from rimless.gait.returnmap import ReturnMap
from rimless.hybrid import WalkerHybridSystem
from rimless.model import build_model
from rimless.params import ParameterError, make_config
from rimless.sim import simulate
from rimless.sim.integrator import METHODS, abs_terms, build_stepper, tableau
from test_gait import GAMMA, A, analytic_omega, drake_wheel
from test_native import assert_same_walk


@pytest.mark.parametrize("method,order", [("rk4", 4), ("dop853", 8)])
def test_tableau_has_its_order_on_quadrature(method, order):
    """b . c^k = 1 / (k + 1) for k < order (the quadrature conditions), rows of A sum to c,
    A strictly lower triangular (explicit)."""
    A_, b, c = tableau(method)
    assert np.allclose(np.triu(A_), 0.0)
    assert np.allclose(A_.sum(axis=1), c, atol=1e-14)
    for k in range(order):
        assert b @ c ** k == pytest.approx(1.0 / (k + 1), abs=1e-14)


def test_unknown_method_is_refused():
    with pytest.raises(ParameterError, match="sim.integrator"):
        make_config("paper-2d", {"sim.integrator": "euler"})
    with pytest.raises(ValueError, match="sim.integrator"):
        tableau("euler")
    assert set(METHODS) == {"rk4", "dop853"}


def test_abs_terms_splits_a_sum_of_absolute_values():
    x = ca.SX.sym("x", 3)
    two = abs_terms(ca.sum1(ca.fabs(x[:2] * x[2])))
    assert [str(t) for t in two] == ["(x_0*x_2)", "(x_1*x_2)"]
    assert abs_terms(ca.SX(0)) == []
    assert abs_terms(x[0] ** 2 + ca.fabs(x[1])) is None


def _system():
    cfg = make_config("paper-2d")
    return WalkerHybridSystem(build_model(cfg.model, cfg.robot, cfg.ground))


#: One 5 ms interval of the paper's robot ([x, u, E], the input rate, the disturbance, h) in
#: which the ramped torque and the hip's rate both change sign.
KINKED = (np.array([-0.3789, 0.364, 1.4637, 1.7020, 0.0279, 0.0]), np.array([-870.0]),
          np.array([3.0, -3.0]), 0.005)


def _tight(system, xs, du, w, h):
    """The interval by scipy's adaptive DOP853 at 1e-13 over [x, u, E], with dense output."""
    z = ca.SX.sym("z", 6)
    rhs = ca.Function("rhs", [z], [ca.vertcat(system.flow(z[:4], z[4:5], w), du,
                                              system.power(z[:4], z[4:5]))])
    return solve_ivp(lambda t, y: np.asarray(rhs(y)).ravel(), (0.0, h), xs, method="DOP853",
                     rtol=1e-13, atol=1e-14, dense_output=True)


def test_dop853_interval_has_the_work_across_both_kinks():
    """One 5 ms interval in which the ramped torque and the hip's rate both change sign, so
    |u (dtheta2 - dtheta1)| has two kinks: one DOP853 step has the state of a tight adaptive
    integration to 1e-11 and the work of a quadrature of |p| on it to 1e-12 J (RK4 at 0.5 ms:
    its work is 2.6e-6 J off, 0.3% of the interval's)."""
    system = _system()
    xs, du, w, h = KINKED
    sol = _tight(system, *KINKED)
    ts = np.linspace(0.0, h, 2001)
    Y = sol.sol(ts)
    u, om = Y[4], Y[3] - Y[2]
    assert np.count_nonzero(np.diff(np.sign(u))) == 1
    assert np.count_nonzero(np.diff(np.sign(om))) == 1
    kinks = [brentq(lambda t: sol.sol(t)[4], 0.0, h),
             brentq(lambda t: sol.sol(t)[3] - sol.sol(t)[2], 0.0, h)]
    work = quad(lambda t: abs(sol.sol(t)[4] * (sol.sol(t)[3] - sol.sol(t)[2])), 0.0, h,
                points=kinks, epsabs=1e-16, epsrel=1e-14, limit=200)[0]
    dp, n = build_stepper(system, h, None, "dop853")
    assert n == 1
    x_next = np.asarray(dp(xs, du, w, h)[0]).ravel()
    assert np.max(np.abs(x_next[:5] - sol.y[:5, -1])) < 1e-11
    assert abs(x_next[5] - work) < 1e-12
    rk4, n4 = build_stepper(system, h, None, "rk4")
    assert n4 == 10
    e_rk4 = float(np.asarray(rk4(xs, du, w, h)[0]).ravel()[5])
    assert abs(e_rk4 - work) > 1e-7  # 2.6e-6 J, 0.3% of the interval's work


@pytest.mark.parametrize("substep", [None, 0.005 / 3])
def test_dop853_dense_output_is_the_flow_inside_the_interval(substep):
    """The continuous extension the step returns, on the kinked interval (one step of 5 ms, or
    three): the state s into it within 1e-11 of the tight integration at 41 points, its work
    (integrated exactly to s, across both kinks) within 1e-12 J, ``guard_at`` the guard of
    ``state_at``'s state, and at s = h the step's own end to rounding (measured 4e-13, 1e-13)."""
    system = _system()
    xs, du, w, h = KINKED
    sol = _tight(system, *KINKED)
    st, n = build_stepper(system, h, substep, "dop853")
    assert n == (1 if substep is None else 3)
    end = st(xs, du, w, h)
    assert st.n_ext == n * (6 + 7 * 5) == end[2].size
    for s in np.linspace(0.0, h, 41):
        x_s, g_s = st.state_at(end[2], h, s)
        assert np.max(np.abs(x_s[:5] - sol.sol(s)[:5])) < 1e-11
        assert abs(x_s[5] - sol.sol(s)[5]) < 1e-12
        assert st.guard_at(end[2], h, s)[0][0] == g_s[0]
        assert g_s[0] == pytest.approx(float(system.guard(x_s[:4])), abs=1e-15)
    np.testing.assert_allclose(st.state_at(end[2], h, 0.0)[0], xs, rtol=0, atol=0)
    np.testing.assert_allclose(st.state_at(end[2], h, h)[0], end[0], rtol=1e-15, atol=1e-16)


@pytest.mark.parametrize("method", METHODS)
def test_the_touchdown_is_located_on_the_extension_or_by_integrating_again(method):
    """DOP853's touchdown is the root of ``guard_at`` (Brent's method makes no step call) and
    its state is ``state_at``'s, within 1e-12 of integrating the interval again to the crossing
    (the way RK4's is located, to the bit); the guard there is zero to the loop's tolerance."""
    from rimless.sim.hybrid_loop import HybridLoop
    from rimless.sim.loop import SampleClock
    from rimless.status import LOOP

    system = _system()
    st, _ = build_stepper(system, 0.005, None, method)
    calls = {"step": 0}

    class Counted:  # the stepper, its step calls counted
        guard_at, state_at, n_ext = st.guard_at, st.state_at, st.n_ext

        def clone(self):
            return self

        def bind(self, inputs, outputs):
            run = st.bind(inputs, outputs)

            def counted():
                calls["step"] += 1
                return run()
            return counted

    loop = HybridLoop(system, Counted(), dt_d=0.005, clock=SampleClock(0.0, 0.005))
    loop.start(np.array([-0.3, 0.3, 1.4, 0.0]), t0=0.0, t_stop=2.0)
    while True:
        loop.redraw()
        if loop.clock.due(loop.t):
            loop.hold(np.zeros(1), np.zeros(1))
        xs0 = loop.xs.copy()
        n_before = calls["step"]
        if loop.advance():
            break
    assert loop.dense == (method == "dop853")
    assert 0.0 < loop.last_h < loop.cut_h
    again = st(xs0, np.zeros(1), np.zeros(2), loop.last_h)[0]
    assert abs(float(system.guard(loop.xs[:4]))) <= LOOP.guard
    if method == "dop853":
        assert calls["step"] == n_before + 1  # the interval, and no step again
        assert np.max(np.abs(loop.xs - again)) < 1e-12
    else:
        assert calls["step"] > n_before + 3  # Brent's trial steps, then the crossing
        np.testing.assert_array_equal(loop.xs, again)


@pytest.mark.parametrize("overrides", [
    {"controller": "ozc", "disturbance_std_contact": 0.3, "disturbance_std_hip": 0.3,
     "sim.seed": 11},
    {"controller": "nmpc", "disturbance_std_contact": 0.3, "disturbance_std_hip": 0.3,
     "sim.seed": 11},
    {"model": "rimless", "controller": "none", "slope": 0.1,
     "sim.x0": [0.1 - math.pi / 8, 1.2], "sim.steps": 8},
], ids=["ozc-disturbed", "nmpc-disturbed", "passive"])
def test_dop853_walk_is_the_same_on_both_paths(overrides):
    cfg = make_config("paper-2d", {**overrides, "sim.integrator": "dop853"})
    a, b = simulate(cfg), native.simulate_native(cfg)
    assert_same_walk(a, b)
    assert a.status == "ok"


def test_passive_wheel_multiplier_is_exact_with_dop853():
    """The return map through DOP853 steps and their event: the passive wheel's fixed point
    and multiplier cos^2(2a) to 1e-9, as with RK4."""
    cfg = drake_wheel().replace(**{"sim.integrator": "dop853"})
    fp = find_fixed_point(ReturnMap(cfg))
    assert fp.status == "ok"
    assert abs(fp.x[1] - analytic_omega()) < 1e-9
    assert abs(fp.x[0] - (-A + GAMMA)) < 1e-12
    assert abs(np.max(np.abs(fp.multipliers)) - math.cos(2 * A) ** 2) < 1e-9


def test_dop853_integrates_a_power_of_another_form_in_its_stages():
    """A power that is no sum of |terms| with linear factors (here the square of the hip's
    power) rides the 12 stages with the flow: one DOP853 step has the state to 1e-11 of a tight
    adaptive integration and the work to 1e-9 J (measured 1.8e-10 of 2.5e-4 J)."""
    base = _system()

    class Squared:
        n_x, n_u, n_w = base.n_x, base.n_u, base.n_w
        flow, guard = base.flow, base.guard

        def power(self, x, u):
            return (u[0] * (x[3] - x[2])) ** 2

    system = Squared()
    xs, du, w, h = KINKED
    sol = _tight(system, *KINKED)
    dp, _ = build_stepper(system, h, None, "dop853")
    x_next = np.asarray(dp(xs, du, w, h)[0]).ravel()
    assert np.max(np.abs(x_next[:5] - sol.y[:5, -1])) < 1e-11
    assert abs(x_next[5] - sol.y[5, -1]) < 1e-9 and x_next[5] > 1e-4
