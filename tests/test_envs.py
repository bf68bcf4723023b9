"""The Gymnasium environments: the checker, the walk of the classical controllers driven through
the environment (the walk of ``rimless walk``), seeding, rewards and episode ends."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rimless.envs  # noqa: F401  (registers the environments)
from rimless.envs.policies import controller_policy
from rimless.envs.walk2d import Walk2DEnv
from rimless.params import ParameterError, make_config
from rimless.sim import disturbance_sequence, simulate

SIGMA = 2.733  # the calibrated disturbance (paper notes 27)


def _episode(env, policy, seed):
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    ret, n = 0.0, 0
    while True:
        obs, r, term, trunc, info = env.step(policy(obs, info))
        ret += r
        n += 1
        if term or trunc:
            return info, ret, n, term, trunc


def _check(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # unbounded rates, unnormalised actions
        check_env(env.unwrapped, skip_render_check=True)


def test_walk2d_passes_the_environment_checker():
    _check(gym.make("rimless/Walk2D-v0", sigma=SIGMA))
    _check(gym.make("rimless/Walk2D-v0", action_mode="ramp", observe_impact=True,
                    observe_time_since_impact=True))


def test_make_gives_the_documented_spaces():
    env = gym.make("rimless/Walk2D-v0")
    assert env.observation_space.shape == (4,) and env.observation_space.dtype == np.float64
    assert env.action_space.shape == (1,)
    assert env.action_space.high[0] == 10.0
    assert env.unwrapped.period == 0.005
    ramp = gym.make("rimless/Walk2D-v0", action_mode="ramp", torque_limit=5.0,
                    observe_impact=True)
    assert ramp.action_space.shape == (2,) and ramp.action_space.high[1] == 2 * 5.0 / 0.005
    assert ramp.observation_space.shape == (5,)


@pytest.mark.parametrize(("controller", "mode", "sigma", "seed"),
                         [("ozc", "hold", 0.0, 0), ("ozc", "hold", SIGMA, 3),
                          ("nmpc", "ramp", 0.0, 0), ("nmpc", "ramp", SIGMA, 5)])
def test_controllers_as_policies_walk_as_rimless_walk(controller, mode, sigma, seed):
    cfg = make_config("paper-2d", {"controller": controller, "disturbance_std_contact": sigma,
                                   "disturbance_std_hip": sigma, "seed": seed})
    ref = simulate(cfg).summary()
    env = Walk2DEnv(config=cfg, torque_limit=None, action_mode=mode)
    info, ret, n, term, trunc = _episode(env, controller_policy(env), seed)
    walk = info["walk"]
    assert walk["status"] == ref["status"] == "ok" and trunc and not term
    assert walk["steps"] == ref["steps"] == 20
    for key in ("specific_resistance", "speed_mps", "duration_s", "mean_power_w"):
        assert abs(walk[key] - ref[key]) <= 1e-12 * abs(ref[key]), key
    # the return is the walk's progress less its work in units of SR
    scale = env.reward_scale
    x = walk["speed_mps"] * walk["duration_s"]
    assert ret * scale == pytest.approx(x * (1 - walk["specific_resistance"]), rel=1e-9)


def test_the_torque_bound_is_the_clipped_controller():
    """At the default 10 N m OZC with the paper's gains (which asks for 14.6 N m at the start)
    walks as OZC with u_max = 10."""
    cfg = make_config("paper-2d", {"controller": "ozc", "u_max": 10.0})
    ref = simulate(cfg).summary()
    env = Walk2DEnv(config=make_config("paper-2d"))
    info, *_ = _episode(env, controller_policy(env), 0)
    assert info["walk"]["specific_resistance"] == ref["specific_resistance"]
    unbounded = simulate(make_config("paper-2d")).summary()["specific_resistance"]
    assert info["walk"]["specific_resistance"] != unbounded


def test_nmpc_needs_the_ramped_action():
    env = Walk2DEnv(overrides={"controller": "nmpc"})
    with pytest.raises(ParameterError, match="ramp"):
        controller_policy(env)


def test_seeded_resets_are_reproducible_and_draw_the_walk_sequence():
    env = Walk2DEnv(sigma=SIGMA)

    def rollout(seed):
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(7)
        out = [obs]
        for _ in range(200):
            obs, r, term, trunc, info = env.step(rng.uniform(-3, 3, 1))
            out.append(obs)
            if term or trunc:
                break
        return np.array(out), env._dist.copy()

    a, da = rollout(11)
    b, db = rollout(11)
    c, _ = rollout(12)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.array_equal(da, disturbance_sequence(11, len(da), SIGMA, SIGMA))
    # without a seed the next disturbance seed comes from the environment's generator
    env.reset(seed=1)
    s1 = env.reset()[1]["disturbance_seed"]
    env.reset(seed=1)
    assert env.reset()[1]["disturbance_seed"] == s1


def test_a_fall_terminates_and_a_step_limit_truncates():
    env = Walk2DEnv(fall_penalty=5.0)
    env.reset(seed=0)
    for _ in range(400):
        obs, r, term, trunc, info = env.step(np.array([10.0]))  # torso pushed back and down
        if term or trunc:
            break
    assert term and not trunc and info["walk"]["status"] == "fell"
    assert r < -4.0  # the penalty
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0.0]))
    env = Walk2DEnv(max_episode_steps=7)
    env.reset(seed=0)
    ends = [env.step(np.array([0.0]))[2:4] for _ in range(7)]
    assert ends == [(False, False)] * 6 + [(False, True)]
    summary = env.summary()
    assert summary["env_steps"] == 7 and summary["duration_s"] == pytest.approx(0.035)
