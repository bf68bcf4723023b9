"""Simulator contracts and the paper's first Table IV row (output-zeroing, no disturbance)."""

import math

import numpy as np
import pytest

from rimless.params import preset
from rimless.sim import disturbance_sequence, simulate


@pytest.fixture(scope="module")
def ozc_walk():
    return simulate(preset("paper-2d"))


def test_table4_row1_output_zeroing(ozc_walk):
    s = ozc_walk.summary()
    print(f"OZC: speed {s['speed_mps']:.4f} m/s (paper 0.757), SR {s['specific_resistance']:.4f}"
          f" (paper 0.071)")
    assert s["status"] == "ok" and s["steps"] == 20
    assert s["speed_mps"] == pytest.approx(0.757, rel=0.05)
    assert s["specific_resistance"] == pytest.approx(0.071, rel=0.15)


def test_output_zeroing_holds_torso(ozc_walk):
    """After the start-up, theta2 is within 1e-3 rad of theta2d except in the 0.1 s after each
    impact, whose velocity jump the controller has to absorb."""
    tr = ozc_walk
    t_imp = np.array([i.t for i in tr.impacts])
    last = np.array([t_imp[t_imp <= t].max() if np.any(t_imp <= t) else 0.0 for t in tr.t])
    mask = (tr.t > 1.0) & (tr.t - last > 0.1)
    assert mask.sum() > 500
    assert np.max(np.abs(tr.x[mask, 1] - 0.35)) < 1e-3


def test_impacts_exact_and_single(ozc_walk):
    tr = ozc_walk
    from rimless.hybrid import WalkerHybridSystem
    from rimless.model import build_model

    system = WalkerHybridSystem(build_model("rimless-torso", preset("paper-2d").robot))
    for i in tr.impacts:
        assert abs(float(system.guard(i.x_minus))) < 1e-10  # located on the guard
        # the dense output jumps exactly once: pre and post rows at the same instant
        assert tr.t[i.index] == tr.t[i.index + 1] == i.t
        np.testing.assert_array_equal(tr.x[i.index + 1], i.x_plus)
        assert tr.x[i.index, 0] == pytest.approx(math.pi / 8, abs=1e-9)
    assert np.all(np.diff(tr.t) >= 0)
    # the reset never fires twice: steps are a full stride apart
    assert np.min(np.diff([i.t for i in tr.impacts])) > 0.2
    # the foot advances by the step length each impact on level ground
    feet = np.array([i.foot[0] for i in tr.impacts])
    np.testing.assert_allclose(np.diff(feet), 2 * 0.4 * math.sin(math.pi / 8), rtol=1e-12)


def test_same_seed_bit_identical():
    cfg = preset("paper-2d").replace(disturbance_std_contact=1.0, disturbance_std_hip=1.0,
                                     seed=7, steps=5)
    a, b = simulate(cfg), simulate(cfg)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.t, b.t) and np.array_equal(a.u, b.u)
    c = simulate(cfg.replace(seed=8))
    assert not np.array_equal(a.x[-1], c.x[-1])


def test_disturbance_is_common_random_numbers():
    """The sequence depends only on the seed; the first rows do not depend on its length."""
    a = disturbance_sequence(3, 100, 1.0, 2.0)
    b = disturbance_sequence(3, 1000, 1.0, 2.0)
    np.testing.assert_array_equal(a, b[:100])
    assert a[:, 1].std() > 1.5 * a[:, 0].std()
    cfg = preset("paper-2d").replace(disturbance_std_contact=0.5, disturbance_std_hip=0.5,
                                     seed=3, steps=3)
    t1 = simulate(cfg)
    t2 = simulate(cfg.replace(controller="none", steps=1, max_duration=0.1, duration=None))
    # the disturbance held at the sample times is the same for two different controllers
    k = min(len(t1.t), len(t2.t))
    rows = np.round(t1.t[:k] / 0.005) == t1.t[:k] / 0.005
    both = rows & (t1.t[:k] == t2.t[:k])
    np.testing.assert_array_equal(t1.w[:k][both], t2.w[:k][both])


def test_disturbance_changes_the_walk_but_it_still_walks():
    cfg = preset("paper-2d").replace(disturbance_std_contact=0.5, disturbance_std_hip=0.5,
                                     seed=1)
    s = simulate(cfg).summary()
    assert s["status"] == "ok" and s["steps"] == 20


def test_next_sample_impact_mode_changes_speed_a_little():
    base = simulate(preset("paper-2d")).summary()["speed_mps"]
    late = simulate(preset("paper-2d").replace(impact_detection="next_sample")).summary()
    assert late["status"] == "ok"
    rel = abs(late["speed_mps"] - base) / base
    print(f"next-sample impacts change the speed by {100 * rel:.2f}%")
    assert 0 < rel < 0.1


def test_falls_are_reported():
    cfg = preset("paper-2d").replace(controller="none", steps=20)
    s = simulate(cfg).summary()
    assert s["status"] == "fell"  # without control the torso drops


def test_save_load_roundtrip(tmp_path, ozc_walk):
    from rimless.sim import Trajectory

    p = tmp_path / "w.npz"
    ozc_walk.save(p)
    back = Trajectory.load(p)
    np.testing.assert_array_equal(back.x, ozc_walk.x)
    assert back.summary() == ozc_walk.summary()


class _StepGuardBall:
    """A point moving at constant speed whose guard jumps from +1 to -1 at p = 1: Brent's
    method then finds the jump, where |g| is not small, and the loop takes the interval's end
    as the event (the "bracket end is the better root" rule)."""

    n_x, n_u, n_w = 2, 0, 2
    state_names = ("p", "v")

    def __init__(self):
        import casadi as ca

        x, u, w = ca.SX.sym("x", 2), ca.SX.sym("u", 0), ca.SX.sym("w", 2)
        self.flow = ca.Function("flow", [x, u, w], [ca.vertcat(x[1], 0)])
        self.guard = ca.Function("guard", [x], [ca.if_else(x[0] < 1.0, 1.0, -1.0)])
        self.power = ca.Function("power", [x, u], [ca.SX(0)])

    def reset(self, x, foot):
        from rimless.hybrid import Reset

        return Reset(x=np.array([x[0] - 1.0, x[1]]), foot=np.asarray(foot, float) + 1.0)

    def terminal(self, x, foot):
        return None

    def base_position(self, x, foot):
        return np.asarray(foot, float) + np.array([x[0], 0.0])


def test_an_event_at_the_interval_end_carries_the_state_of_that_time():
    """When the located root is not a root (|g| > tolerance) the event is the interval's end:
    the pre-impact state must be the state at that time, not at Brent's last abscissa."""
    from rimless.control.passive import ZeroController
    from rimless.params import SimParams
    from rimless.sim import run

    v = 0.37
    traj = run(_StepGuardBall(), ZeroController(0, 0.005, 2), x0=np.array([0.0, v]),
               sim=SimParams(steps=2, x0=(0.0, v), substep=5e-4))
    assert len(traj.impacts) == 2
    first = traj.impacts[0]
    assert abs(round(first.t / 0.005) * 0.005 - first.t) < 1e-12  # a cut, not the jump
    np.testing.assert_allclose(first.x_minus[0], v * first.t, rtol=0, atol=1e-12)
