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
    with pytest.raises(ParameterError, match="mujoco.relief: hills need a random terrain"):
        make_config("paper-3d", {"relief": 0.6})  # on the preset's flat ground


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


# ------------------------------------------------------------------------------ identification
def _fit_rows(sr_of_delay, status_of_delay=lambda d: "ok"):
    from rimless.experiments.link3d import FIT_DELAYS

    return {"link_fit": {d: [{"status": status_of_delay(d), "specific_resistance":
                              sr_of_delay(d), "speed_mps": 0.8 + 10 * d}] for d in FIT_DELAYS}}


def test_the_delay_is_where_the_sr_crosses_the_papers_by_linear_interpolation():
    from rimless.experiments.link3d import fit_delay

    # SR = 0.2 + 80 d: 0.383 at d = 2.2875 ms, between the grid's 2.2 and 2.3 ms
    fit = fit_delay(_fit_rows(lambda d: 0.2 + 80.0 * d))
    assert fit.target_sr == 0.383
    assert fit.bracket == (0.0022, 0.0023)
    assert fit.delay == pytest.approx(0.00229, abs=1e-12)  # to the 0.01 ms resolution
    # a walk that fell is no bracket end, and a curve that never reaches it gives no delay
    fit = fit_delay(_fit_rows(lambda d: 0.2 + 80.0 * d,
                              lambda d: "fell" if 0.0022 <= d <= 0.0023 else "ok"))
    assert fit.bracket == (0.0021, 0.0024)
    assert fit_delay(_fit_rows(lambda d: 0.2 + d)).delay is None


def test_the_preset_carries_the_identified_delay():
    from rimless.params import PAPER_3D_LINK_DELAY

    cfg = make_config("paper-3d-link")
    assert cfg.mujoco.sensing_delay == PAPER_3D_LINK_DELAY
    assert cfg.replace(**{"mujoco.sensing_delay": 0.0}) == make_config("paper-3d")


def _prediction_rows(setup, sr):
    from rimless.experiments.link3d import prediction_sweep

    sweep = prediction_sweep(setup, 0.002)
    return {"table": {k: [{"id": r.id, "status": "ok", "reason": "",
                           "specific_resistance": sr(*k), "speed_mps": 0.75,
                           "specific_resistance_late": None, "yaw_max_rad": 0.0,
                           "realtime_factor": 10.0} for r in runs]
                      for k, runs in sweep.groups["table"].items()}}


def test_verdicts_and_the_papers_claims_on_known_predictions():
    from rimless.experiments.link3d import analyse_link, fit_delay, render_link
    from rimless.experiments.paper3d import RANDOM_SEED0, Setup3D, World3D

    world = World3D(timestep=0.001, rim_spacing=0.3, roughness_rms=0.005,
                    roughness_correlation=0.2, foot_roll=0.0079, ozc_gains=(30000.0, 150.0),
                    preset_horizon_alpha=0.9)
    setup = Setup3D(seeds=3, duration=20.0, nmpc=True, world=world)
    fit = fit_delay(_fit_rows(lambda d: 0.2 + 80.0 * d))

    def paperlike(c, t):  # OZC 0.38 flat and 0.45 rough, NMPC 0.27 everywhere
        rough = t != "flat"
        jitter = 0.001 * (int(t.split(":")[1]) - RANDOM_SEED0) if t.startswith("seed:") else 0
        return (0.45 if rough else 0.38) + jitter if c == "ozc" else 0.27 + jitter

    a = analyse_link(fit, _prediction_rows(setup, paperlike), setup)
    by = {(v.controller, v.terrain, v.quantity): v for v in a.verdicts}
    assert by[("ozc", "flat", "SR")].fitted and not by[("ozc", "flat", "speed")].fitted
    assert by[("ozc", "1", "SR")].lands and by[("nmpc", "flat", "SR")].lands
    assert not by[("ozc", "flat", "speed")].lands  # 0.75 against 0.562: +33%
    assert by[("nmpc", "1", "speed")].lands  # against 0.693: +8.2%
    assert [c.holds for c in a.claims] == [True, True]
    text = render_link(a, speed_2d=0.756)
    assert "fitted delay 2.29 ms" in text and "**holds**" in text

    def flat_everywhere(c, t):  # OZC does not rise on rough ground: the second claim fails
        return 0.38 if c == "ozc" else 0.27

    a = analyse_link(fit, _prediction_rows(setup, flat_everywhere), setup)
    assert a.claims[1].holds is False


def test_the_preset_link_walks_the_papers_flat_ground_sr():
    """The identification's claim: output-zeroing control on flat ground through the preset's
    link has the paper's SR (Table VIII, 0.383) to 2%; without the link it has less than half."""
    pytest.importorskip("mujoco")
    from rimless.sim3d.loop import run_walk3d

    sr = {}
    for preset in ("paper-3d-link", "paper-3d"):
        traj = run_walk3d(make_config(preset, {"controller": "ozc", "terrain": "flat"}))
        assert traj.status == "ok"
        sr[preset] = traj.summary()["specific_resistance"]
    assert sr["paper-3d-link"] == pytest.approx(0.383, rel=0.02)
    assert sr["paper-3d"] < 0.5 * 0.383
