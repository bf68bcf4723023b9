"""The Gymnasium environments: the checker, the walk of the classical controllers driven through
the environment (the walk of ``rimless walk``), seeding, rewards and episode ends."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import rimless.envs  # noqa: F401  (registers the environments)
from rimless.envs.policies import OZCBatchPolicy, controller_policy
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
        return np.array(out), env.disturbance.copy()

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


# ------------------------------------------------------------------------- vector environment
def test_vector_walks_equal_the_single_environment(monkeypatch):
    """Walk i of the vector env is the single env's walk of seed s + i, to the last bit, also
    after the disturbance rows drawn first run out (a small first draw here)."""
    import rimless.envs.vec2d as vec2d

    monkeypatch.setattr(vec2d, "_FIRST_DRAW", 16)
    n, seed = 3, 40
    venv = vec2d.Walk2DVectorEnv(n, sigma=SIGMA, observe_impact=True,
                                 observe_time_since_impact=True)
    env = Walk2DEnv(sigma=SIGMA, observe_impact=True, observe_time_since_impact=True)
    ozc = OZCBatchPolicy(venv, n)
    rng = np.random.default_rng(0)
    obs, _ = venv.reset(seed=seed)
    log, ended = [obs], np.zeros(n, bool)
    actions = []
    while not ended.all():
        a = ozc(obs) + rng.uniform(-1.0, 1.0, (n, 1))
        actions.append(a)
        obs, r, term, trunc, info = venv.step(a)
        log.append((obs, r, term, trunc, info))
        ended |= term | trunc
        assert len(actions) < 4000
    for i in range(n):
        o, _ = env.reset(seed=seed + i)
        assert np.array_equal(o, log[0][i])
        for k, a in enumerate(actions):
            o, r, term, trunc, inf = env.step(a[i])
            vo, vr, vt, vtr, vinfo = log[k + 1]
            assert np.array_equal(o, vo[i]) and r == vr[i]
            assert (term, trunc) == (vt[i], vtr[i])
            if term or trunc:
                assert vinfo["_walk"][i]
                for key in ("specific_resistance", "speed_mps", "duration_s", "steps"):
                    assert inf["walk"][key] == vinfo["walk"][key][i]
                break


def test_vector_nmpc_walks_as_rimless_walk_and_autoresets():
    n, seed = 2, 8
    venv = gym.make_vec("rimless/Walk2D-v0", num_envs=n, vectorization_mode="vector_entry_point",
                        overrides={"controller": "nmpc"}, sigma=SIGMA, action_mode="ramp",
                        torque_limit=None)
    pols = [controller_policy(venv, "nmpc") for _ in range(n)]
    obs, info = venv.reset(seed=seed)
    for i, p in enumerate(pols):
        p.reset(obs[i], {"t": 0.0})
    done = np.zeros(n, bool)
    walks = {}
    while not done.all():
        a = np.array([p(o, {"t": t, "impact": False}) for p, o, t in zip(pols, obs, info["t"],
                                                                          strict=True)])
        obs, r, term, trunc, info = venv.step(a)
        for i in np.flatnonzero((term | trunc) & ~done):
            walks[i] = info["walk"]["specific_resistance"][i]
        done |= term | trunc
        if not done.all():
            continue
        # the next step resets the walks that ended in this one: reward 0, a fresh start
        last = term | trunc
        obs2, r2, t2, tr2, info2 = venv.step(a)
        assert np.all(r2[last] == 0.0) and not (t2 | tr2)[last].any()
        assert np.all(info2["t"][last] == 0.0) and np.all(info2["steps"][last] == 0)
    for i in range(n):
        cfg = make_config("paper-2d", {"controller": "nmpc", "seed": seed + i,
                                       "disturbance_std_contact": SIGMA,
                                       "disturbance_std_hip": SIGMA})
        assert walks[i] == simulate(cfg).summary()["specific_resistance"]
    # the seeds of later episodes come from each walk's generator, as in Walk2DEnv.reset()
    env = Walk2DEnv(sigma=SIGMA)
    env.reset(seed=seed + 1)
    assert env.reset()[1]["disturbance_seed"] == venv.unwrapped.disturbance_seeds[1]


# ------------------------------------------------------------------------- learned baseline
def test_cmaes_training_is_reproducible_and_improves_the_start():
    from rimless.envs.baseline import evaluate, train_cmaes, walk_cost
    from rimless.envs.policies import LinearPolicy

    kw = dict(seeds=[5000, 5001], generations=3, popsize=6, sigma0=0.5, seed=3)
    a, b = train_cmaes(**kw), train_cmaes(**kw)
    assert np.array_equal(a.policy.params, b.policy.params) and a.best_cost == b.best_cost
    start = LinearPolicy(np.array([0.0, 0.0, -1.0, 0.0, -1.0]))
    cost0 = np.mean([walk_cost(w["specific_resistance"], w["speed_mps"], w["duration_s"],
                               w["status"] == "ok") for w in evaluate(start, [5000, 5001])])
    assert a.best_cost < cost0
    # the vector environment's training walks are the single environment's
    walks = evaluate(a.policy, [5000, 5001])
    cost = np.mean([walk_cost(w["specific_resistance"], w["speed_mps"], w["duration_s"],
                              w["status"] == "ok") for w in walks])
    assert cost == pytest.approx(a.best_cost, abs=1e-12)


def test_saved_policy_round_trips(tmp_path):
    from rimless.envs.policies import MLPPolicy, load_policy

    rng = np.random.default_rng(1)
    p = MLPPolicy(rng.normal(size=MLPPolicy.n_params(4, 3)), hidden=3)
    p.save(tmp_path / "p.json", note="test")
    q = load_policy(tmp_path / "p.json")
    obs = rng.normal(size=(5, 4))
    assert np.array_equal(p.action_batch(obs), q.action_batch(obs))
    assert np.all(np.abs(q.action_batch(obs * 100)) <= 10.0)


# ------------------------------------------------------------------------------------- 3D
def _cfg3d(controller, **over):
    return make_config("paper-3d", {"controller": controller, "sim.duration": 1.5, **over})


def test_walk3d_passes_the_environment_checker_and_renders():
    env = gym.make("rimless/Walk3D-v0", render_mode="rgb_array", width=64, height=48,
                   overrides={"sim.duration": 0.2})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        check_env(env.unwrapped)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 0
    assert env.unwrapped.period == 0.005 and env.action_space.high[0] == 10.0
    env.close()


@pytest.mark.parametrize(("controller", "over", "mode", "period"),
                         [("ozc", {"ozc.dt": 0.005}, "hold", 0.005),
                          ("nmpc", {"horizon_alpha": 10.0}, "ramp", 0.01)])
def test_controllers_as_policies_walk_as_rimless_walk3d(controller, over, mode, period):
    from rimless.envs.walk3d import Walk3DEnv
    from rimless.sim3d import run_walk3d

    cfg = _cfg3d(controller, **over)
    ref = run_walk3d(cfg).summary()
    env = Walk3DEnv(config=cfg, control_period=period, action_mode=mode)
    info, ret, n, term, trunc = _episode(env, controller_policy(env), 0)
    walk = info["walk"]
    assert walk["status"] == ref["status"] == "ok" and trunc
    assert n == round(1.5 / period)
    for key in ("specific_resistance", "speed_mps", "duration_s", "steps"):
        assert walk[key] == ref[key], key
    with pytest.raises(ParameterError, match="period"):
        controller_policy(Walk3DEnv(config=cfg, control_period=2 * period, action_mode=mode))


def test_cli_env_check_prints_both_environments():
    import json

    from typer.testing import CliRunner

    from rimless.cli import app

    r = CliRunner().invoke(app, ["env", "check", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert [e["id"] for e in out] == ["rimless/Walk2D-v0", "rimless/Walk3D-v0"]
    assert all(e["checker"] == "passed" for e in out)
    assert out[0]["action"][0]["high"] == 10.0 and "[N m]" in out[0]["action"][0]["name"]
    r = CliRunner().invoke(app, ["env", "check"])
    assert r.exit_code == 0 and "theta2 [rad]" in r.stdout
