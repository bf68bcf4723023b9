"""The contract over every registered robot and controller: each robot walks its first preset
and the first preset of every other controller it has (OZC for the paper's robot, the biped
and the compass gait's compass-gait-ozc; none for the passive walkers), three disturbed steps, on
every path a robot runs (the Python walk, the native walk and batch, the serial sweep engine,
the return map), and each path equals the Python walk; a steeper slope changes the walk.  The
cases come from the robot registry: a newly registered robot (a package in rimless.robots) is
checked with no edit here."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from conftest import summary_of, walk_hash
from rimless.model import ROBOTS, build_model
from rimless.params import discover_robots, make_config

discover_robots()
HAS_CC = shutil.which("cc") is not None
BASE = {"sim.steps": 3, "sim.seed": 3}


def robot_cases() -> list:
    """One preset per robot and controller (the first of each), its name as the case."""
    cases = []
    for n in sorted(ROBOTS):
        seen = set()
        for preset in sorted(ROBOTS[n].presets):
            controller = make_config(preset).controller
            if controller not in seen:
                seen.add(controller)
                cases.append(pytest.param(preset, id=preset))
    return cases


def config_of(preset: str, steeper: bool = False, seed: int = 3):
    base = make_config(preset)
    # the disturbance's scale from the robot itself, never from its name: 0.2% of M g L, with
    # L the hub's distance from the stance foot at the start (a plug-in gets the same share)
    model = build_model(base.model, base.robot, base.ground)
    hub = np.asarray(model.checks(np.asarray(base.sim.x0, float))[1], float).ravel()
    sigma = 0.002 * model.total_mass * model.g * float(np.linalg.norm(hub))
    slope = base.ground.slope + (0.002 if steeper else 0.0)  # rad
    return make_config(preset, {**BASE, "sim.seed": seed, "ground.slope": slope,
                                "sim.disturbance_std_contact": sigma,
                                "sim.disturbance_std_hip": sigma})


def test_every_built_in_robot_has_a_preset():
    models = {make_config(p.values[0]).model for p in robot_cases()}
    assert {"rimless-torso", "rimless", "simplest-walker", "compass-gait"} <= models
    assert {"compass-gait", "compass-gait-ozc"} <= {p.values[0] for p in robot_cases()}


@pytest.mark.skipif(not HAS_CC, reason="no C compiler")
@pytest.mark.parametrize("name", robot_cases())
def test_native_walk_batch_and_sweep_rows_equal_the_python_walk(name, tmp_path):
    from rimless.experiments import expand, parse_spec, read_runs, run_sweep
    from rimless.native import simulate_native
    from rimless.native.walk import program
    from rimless.sim import simulate

    refs = {}
    for steeper in (False, True):
        for seed in (3, 4):
            cfg = config_of(name, steeper, seed)
            ref = refs[cfg.ground.slope, seed] = simulate(cfg)
            # the whole walk is compared: all three steps, not a fall after the first
            assert ref.status.value == "ok" and len(ref.impacts) == 3, (
                name, ref.status, ref.reason)
            assert walk_hash(simulate_native(cfg)) == walk_hash(ref), (name, steeper, seed)
        batch = program(cfg).run_batch(cfg, [3, 4], trajectories=True)
        for traj, seed in zip(batch.trajectories, (3, 4), strict=True):
            assert walk_hash(traj) == walk_hash(refs[cfg.ground.slope, seed])
    slopes = sorted({s for s, _ in refs})
    assert walk_hash(refs[slopes[0], 3]) != walk_hash(refs[slopes[1], 3])
    cfg = config_of(name)
    spec = parse_spec({"name": "robots", "seeds": [3, 4],
                       "base": {"preset": name, **BASE,
                                "sim.disturbance_std_contact": cfg.sim.disturbance_std_contact,
                                "sim.disturbance_std_hip": cfg.sim.disturbance_std_hip},
                       "grid": {"ground.slope": slopes}})
    run_sweep(expand(spec), tmp_path, progress=False, workers=1)
    rows = read_runs(tmp_path)
    assert len(rows) == 4
    for row in rows:
        ref = summary_of(refs[row["ground.slope"], row["sim.seed"]])
        for key in ("status", "steps", "speed_mps", "duration_s", "specific_resistance"):
            assert row[key] == ref[key], (name, key)


@pytest.mark.skipif(not HAS_CC, reason="no C compiler")
@pytest.mark.parametrize("name", robot_cases())
def test_return_map_steps_as_the_walk(name):
    """From the state after two undisturbed steps, one map step with its clocks started at
    that touchdown is the walk's third step to the bit."""
    from rimless.control import make_controller
    from rimless.gait.returnmap import ReturnMap, analysis_config
    from rimless.sim.simulator import run

    cfg = config_of(name).replace(**{"sim.disturbance_std_contact": 0.0,
                                     "sim.disturbance_std_hip": 0.0})
    rmap = ReturnMap(cfg, compile=False)
    z2 = rmap.settled_state(steps=2)
    acfg = analysis_config(cfg)
    ctrl = make_controller(acfg, rmap.model)
    walk = run(rmap.system, ctrl, x0=acfg.initial_state(),
               sim=dataclasses.replace(acfg.sim, steps=3))
    assert walk.status == "ok" and len(walk.impacts) == 3, (walk.status, walk.reason)
    res = rmap.evaluate(z2, jacobian=False, t0=walk.impacts[1].t)
    assert res.status == "ok" and np.array_equal(res.z, walk.impacts[2].x_plus)
    assert res.period == walk.impacts[2].t - walk.impacts[1].t
