"""Rough ground in the 2D model (docs/rough-ground.md): per-step foothold heights, the same
walk on every path (Python simulator, native walk, single and vector environments)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from rimless.cli import app
from rimless.envs.policies import OZCBatchPolicy, controller_policy
from rimless.envs.walk2d import Walk2DEnv
from rimless.native import native_supported, simulate_native
from rimless.params import ParameterError, make_config
from rimless.sim import simulate
from rimless.sim.simulator import TERRAIN_STEPS, terrain_offsets
from rimless.status import LOOP

ROUGH = {"ground.roughness": 0.005, "ground.terrain_seed": 3}


def _same(a, b) -> None:
    for key in ("t", "x", "u", "w", "work", "hub", "foot"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert len(a.impacts) == len(b.impacts)
    for i, j in zip(a.impacts, b.impacts, strict=True):
        assert i.t == j.t and i.index == j.index and np.array_equal(i.foot, j.foot)
        assert np.array_equal(i.x_minus, j.x_minus) and np.array_equal(i.x_plus, j.x_plus)
    assert (a.status, a.reason) == (b.status, b.reason)


def test_terrain_offsets_draw_repeat_and_are_empty_on_flat_ground():
    g = make_config("paper-2d", ROUGH).ground
    c = terrain_offsets(g)
    assert len(c) == TERRAIN_STEPS
    assert np.array_equal(c, np.random.default_rng(3).normal(0.0, 0.005, TERRAIN_STEPS))
    # a longer walk draws more, and the first footholds are the same
    assert np.array_equal(terrain_offsets(g, 5000)[:TERRAIN_STEPS], c)
    assert len(terrain_offsets(make_config("paper-2d").ground)) == 0
    sloped = make_config("paper-2d", {"ground.terrain_heights": [0.01, -0.02],
                                      "ground.slope": 0.1}).ground
    assert np.allclose(terrain_offsets(sloped), [0.01 * math.cos(0.1), -0.02 * math.cos(0.1)])


def test_ground_parameters_are_validated():
    with pytest.raises(ParameterError, match="ground.roughness"):
        make_config("paper-2d", {"ground.roughness": -0.001})
    with pytest.raises(ParameterError, match="ground.terrain_heights"):
        make_config("paper-2d", {"ground.roughness": 0.001, "ground.terrain_heights": [0.01]})


@pytest.mark.skipif(not native_supported(make_config("paper-2d")), reason="no C compiler")
@pytest.mark.parametrize(("controller", "over"), [
    ("ozc", ROUGH), ("nmpc", ROUGH),
    ("ozc", {**ROUGH, "sim.impact_detection": "next_sample"}),
    ("ozc", {**ROUGH, "sim.sample_clock": "impact", "sim.disturbance_std_hip": 2.0}),
    ("ozc", {"ground.terrain_heights": [0.01, -0.01, 0.004]})])
def test_python_and_native_walks_are_equal_on_rough_ground(controller, over):
    cfg = make_config("paper-2d", {"controller": controller, **over})
    a, b = simulate(cfg), simulate_native(cfg)
    _same(a, b)
    assert len(a.impacts) == 20  # the walks survive 5 mm
    flat = simulate(make_config("paper-2d", {"controller": controller,
                                             **{k: v for k, v in over.items()
                                                if not k.startswith("ground.")}}))
    assert not np.array_equal(a.x, flat.x)


def test_the_impacts_happen_at_the_footholds():
    """Foot k (after touchdown k) is at the sum of dh_1..dh_k, to the guard tolerance."""
    cfg = make_config("paper-2d", ROUGH)
    traj = simulate(cfg)
    dh = np.random.default_rng(3).normal(0.0, 0.005, len(traj.impacts))
    feet = np.array([imp.foot[1] for imp in traj.impacts])
    assert np.max(np.abs(feet - np.cumsum(dh))) < 1e-9
    assert np.max(np.abs(dh)) > 0.005  # a real terrain: at least one foothold beyond 1 std


@pytest.mark.parametrize("dh", [0.02, -0.02])
def test_a_step_up_shortens_and_a_step_down_lengthens_the_step(dh):
    """In time and in the stance leg's sweep; the spoke chord between the feet is fixed, so
    the horizontal advance is sqrt(chord^2 - dh^2) either way."""
    flat = simulate(make_config("paper-2d"))
    cfg = make_config("paper-2d", {"ground.terrain_heights": [dh, 0.0, 0.0, 0.0]})
    traj = simulate(cfg)
    f0, f1 = flat.impacts[0], traj.impacts[0]
    # on flat ground the new foot is on the ground line: its height is the guard at the
    # touchdown, zero to the loop's tolerance (and to rounding: -4e-17 with DOP853's crossing
    # on the continuous extension)
    assert abs(f0.foot[1]) <= LOOP.guard
    assert f1.foot[1] == pytest.approx(dh, abs=1e-9)
    half = math.pi / cfg.robot.n_legs  # alpha / 2: the stance angle at a flat touchdown
    assert f0.x_minus[0] == pytest.approx(half, abs=1e-9)
    chord = 2 * cfg.robot.l1 * math.sin(half)
    assert f0.foot[0] == pytest.approx(chord, abs=1e-9)
    assert f1.foot[0] == pytest.approx(math.sqrt(chord**2 - dh**2), abs=1e-9)
    if dh > 0:  # the front foot meets the raised foothold earlier, after a shorter sweep
        assert f1.t < f0.t - 0.01 and f1.x_minus[0] < half - 0.03
    else:
        assert f1.t > f0.t + 0.01 and f1.x_minus[0] > half + 0.03
    # the next footholds are at the same height as this one: the foot stays up (or down)
    assert traj.impacts[1].foot[1] == pytest.approx(dh, abs=1e-9)


def test_roughness_zero_is_flat_ground_to_the_bit():
    a = simulate(make_config("paper-2d", {"ground.terrain_seed": 7}))
    b = simulate(make_config("paper-2d"))
    _same(a, b)
    assert np.max(np.abs(a.foot[:, 1])) < 1e-12  # flat: the feet stay on the line


def test_environments_walk_as_rimless_walk_on_rough_ground():
    cfg = make_config("paper-2d", {"controller": "ozc"})
    ref = simulate(cfg.replace(**ROUGH)).summary()
    env = Walk2DEnv(config=cfg, torque_limit=None, roughness=0.005, terrain_seed=3)
    obs, info = env.reset(seed=0)
    pol = controller_policy(env)
    pol.reset(obs, info)
    while True:
        obs, r, term, trunc, info = env.step(pol(obs, info))
        if term or trunc:
            break
    walk = info["walk"]
    assert walk["steps"] == ref["steps"] == 20
    for key in ("specific_resistance", "speed_mps", "duration_s", "mean_power_w"):
        assert abs(walk[key] - ref[key]) <= 1e-12 * abs(ref[key]), key
    assert walk["specific_resistance"] != simulate(cfg).summary()["specific_resistance"]


def test_vector_walks_equal_the_single_environment_on_rough_ground():
    import rimless.envs.vec2d as vec2d

    n, seed = 2, 11
    kw = {"sigma": 2.733, "roughness": 0.008, "terrain_seed": 1}
    venv = vec2d.Walk2DVectorEnv(n, **kw)
    env = Walk2DEnv(**kw)
    ozc = OZCBatchPolicy(venv, n)
    obs, _ = venv.reset(seed=seed)
    log, ended, actions = [obs], np.zeros(n, bool), []
    while not ended.all():
        a = ozc(obs)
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
            vo, vr, vt, vtr, _ = log[k + 1]
            assert np.array_equal(o, vo[i]) and r == vr[i] and (term, trunc) == (vt[i], vtr[i])
            if term or trunc:
                assert inf["walk"]["steps"] > 0
                break


def test_the_return_map_refuses_rough_ground():
    from rimless.gait.returnmap import ReturnMap

    with pytest.raises(ParameterError, match="ground.roughness"):
        ReturnMap(make_config("paper-2d", {**ROUGH, "sim.sample_clock": "impact"}))


def test_cli_walk_on_rough_ground():
    res = CliRunner().invoke(app, ["walk", "--set", "ground.roughness=0.005",
                                   "--set", "ground.terrain_seed=3", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output[res.output.index("{"):])
    ref = simulate(make_config("paper-2d", ROUGH)).summary()
    assert out["steps"] == 20
    assert out["specific_resistance"] == pytest.approx(ref["specific_resistance"], rel=1e-12)


def test_the_animation_draws_the_ground_through_the_footholds():
    """Terraces through every foothold: on flat ground (and a slope) the one ground line, on
    rough ground each touchdown's foot on its own terrace."""
    from rimless.viz.animate import ground_profile

    for over in ({}, {"slope": 0.05}):
        cfg = make_config("paper-2d", {"controller": "ozc", "sim.steps": 4, **over})
        gx, gy = ground_profile(simulate(cfg), cfg.ground.slope, (-1.0, 3.0))
        np.testing.assert_allclose(gy, -np.tan(cfg.ground.slope) * gx, atol=1e-12)
    cfg = make_config("paper-2d", {"controller": "ozc", "sim.steps": 4, "ground.roughness": 0.01})
    tr = simulate(cfg)
    gx, gy = ground_profile(tr, cfg.ground.slope, (-1.0, 3.0))
    for m in tr.impacts:
        assert np.interp(m.foot[0], gx, gy) == pytest.approx(m.foot[1], abs=1e-12)
    assert np.ptp(gy) > 1e-3
