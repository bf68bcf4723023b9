"""The simulator-controller link of the 3D loop: what the controller sees, and when."""

from __future__ import annotations

import math

import pytest

from rimless.params import ParameterError, make_config
from rimless.sim3d.link import Link

H = 0.001
ALPHA = 2 * math.pi / 8


def _mj(**ov):
    return make_config("paper-3d", ov).mujoco


def _stream(n, switch_at=()):
    """Measurements x_i = (i, 10 i, 100 i, 1000 i) with a forward leg switch at the listed
    steps (stance k + 1 from there)."""
    k = 0
    for i in range(n):
        sw = 1 if i in switch_at else 0
        k += sw
        yield i, (float(i), 10.0 * i, 100.0 * i, 1000.0 * i), k, sw


def test_the_default_link_delivers_every_estimate_at_once():
    link = Link(_mj(), H, ALPHA)
    assert link.is_direct
    for i, x, k, sw in _stream(20, switch_at=(7,)):
        link.push(i, x, k, sw)
        assert link.x == x
        assert link.take_impact() == (i == 7)


def test_a_whole_step_delay_delivers_the_measurement_n_steps_old_with_its_touchdown():
    link = Link(_mj(sensing_delay=0.003), H, ALPHA)
    seen = []
    for i, x, k, sw in _stream(20, switch_at=(7,)):
        link.push(i, x, k, sw)
        seen.append((link.x[0], link.take_impact()))
    # the start until the first measurement is 3 steps old, then m[i - 3]
    assert [s[0] for s in seen[:4]] == [0.0, 0.0, 0.0, 0.0]
    assert all(s[0] == i - 3 for i, s in enumerate(seen) if i >= 3)
    assert [i for i, s in enumerate(seen) if s[1]] == [10]  # the touchdown of step 7, at 10


def test_a_fractional_delay_interpolates_and_does_not_mix_two_stance_legs():
    link = Link(_mj(sensing_delay=0.0024), H, ALPHA)  # 2 steps + 0.4
    assert (link.n, link.f) == (2, pytest.approx(0.4))
    seen = []
    for i, x, k, sw in _stream(20, switch_at=(9,)):
        link.push(i, x, k, sw)
        seen.append((link.x, link.take_impact()))
    x5 = seen[5][0]  # 0.6 m[3] + 0.4 m[2]
    assert x5 == pytest.approx((2.6, 26.0, 260.0, 2600.0))
    # at step 11 m[9] is on the new leg and m[8] on the old one: the older is delivered whole
    assert seen[11][0] == pytest.approx((8.0, 80.0, 800.0, 8000.0))
    assert [i for i, s in enumerate(seen) if s[1]] == [12]  # one step later than a 2-step delay
    assert seen[12][0] == pytest.approx((9.6, 96.0, 960.0, 9600.0))


def test_a_slower_link_holds_its_last_measurement_between_exchanges():
    link = Link(_mj(link_period=0.004), H, ALPHA)
    assert link.every == 4 and not link.is_direct
    seen = []
    for i, x, k, sw in _stream(13, switch_at=(5,)):
        link.push(i, x, k, sw)
        seen.append((link.x[0], link.take_impact()))
    assert [s[0] for s in seen] == [0.0] * 4 + [4.0] * 4 + [8.0] * 4 + [12.0]
    # the touchdown of step 5 travels with the exchange at step 8
    assert [i for i, s in enumerate(seen) if s[1]] == [8]


def test_finite_difference_rates_unwrap_the_stance_angle_across_a_leg_switch():
    """A wheel turning at a constant 3 rad/s and a torso at -1 rad/s: the differenced rates
    are exact, also over the exchanges in which theta1 jumps back by the inter-leg angle and
    the stance index wraps around (0 -> 7, as the estimator numbers the spokes)."""
    link = Link(_mj(link_period=0.002, estimate="finite_difference"), H, ALPHA)
    k, switches, rates = 0, 0, []
    for i in range(800):
        psi = -0.3 + 3.0 * i * H
        sw = 0
        if math.remainder(psi + k * ALPHA, 2 * math.pi) > ALPHA / 2:
            k, sw = (k - 1) % 8, 1  # the spoke ahead (at theta1 - alpha) takes over
            switches += 1
        theta1 = math.remainder(psi + k * ALPHA, 2 * math.pi)
        link.push(i, (theta1, 0.5 - 1.0 * i * H, 99.0, 99.0), k, sw)
        rates.append(link.x[2:])
    assert switches >= 2
    for d1, d2 in rates[2:]:
        assert d1 == pytest.approx(3.0, rel=1e-9) and d2 == pytest.approx(-1.0, rel=1e-9)


def test_link_settings_are_checked():
    with pytest.raises(ParameterError, match="mujoco.estimate"):
        make_config("paper-3d", {"estimate": "kalman"})
    with pytest.raises(ParameterError, match="mujoco.hold"):
        make_config("paper-3d", {"hold": "first_order"})
    with pytest.raises(ParameterError, match="mujoco.link_period"):
        make_config("paper-3d", {"link_period": -0.001})


def test_zero_order_hold_drops_the_ramp():
    pytest.importorskip("mujoco")
    import mujoco

    from rimless.sim3d.builder import build_robot
    from rimless.sim3d.loop import MujocoLoop

    for hold, want in (("controller", 1.0 + 2.0 * 0.0005), ("zero_order", 1.0)):
        cfg = make_config("paper-3d", {"hold": hold, "sim.duration": 0.01})
        robot = build_robot(cfg)
        loop = MujocoLoop(cfg, robot, mujoco.MjData(robot.model))
        loop.start(cfg.initial_state())
        loop.measure()
        loop.hold(1.0, 2.0)
        assert loop.torque() == pytest.approx(want)
