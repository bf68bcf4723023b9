"""The config schema: every field's role (code-shaping or run-time), ``code_key``, ``sim.x0`` sized
by the model, partial flat rows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rimless.model import ROBOTS, build_model
from rimless.params import (
    CODE,
    MODEL_STATES,
    ROLES,
    RUNTIME,
    SECTIONS,
    Config,
    ParameterError,
    code_key,
    field_role,
    from_flat,
    make_config,
)


def test_every_field_of_every_section_has_a_role():
    for sec, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            assert f.metadata.get("role") in ROLES, f"{sec}.{f.name}: no role"
            assert field_role(sec, f.name) == f.metadata["role"]


@pytest.mark.parametrize(("key", "role"), [
    ("robot.m1", CODE), ("robot.l2", RUNTIME), ("ground.slope", CODE), ("sim.substep", CODE),
    ("sim.disturbance_dt", CODE), ("sim.x0", RUNTIME), ("sim.seed", RUNTIME),
    ("sim.impact_detection", RUNTIME), ("sim.disturbance_std_hip", RUNTIME),
    ("ozc.kp", RUNTIME), ("ozc.kd", RUNTIME), ("ozc.dt", CODE), ("nmpc.N", CODE),
    ("nmpc.apply", CODE), ("nmpc.R", RUNTIME), ("nmpc.Q", RUNTIME), ("nmpc.theta2d", RUNTIME),
    ("mujoco.timestep", RUNTIME), ("mujoco.terrain", RUNTIME),
])
def test_roles_of_some_fields(key, role):
    assert field_role(*key.split(".")) == role


def test_code_key_ignores_run_time_fields_only():
    base = make_config("paper-2d", {"controller": "nmpc"})
    key = code_key(base, ("robot", "ground", "sim", "nmpc"))
    hash(key)
    assert key[:2] == (("", "model", "rimless-torso"), ("", "controller", "nmpc"))
    assert all(field_role(sec, name) == CODE for sec, name, _ in key[2:])
    # a sweep over R, seeds, x0 or disturbances: one key, one compilation
    for over in ({"R": 1.0}, {"sim.seed": 3}, {"disturbance_std": 0.5}, {"Q": [0, 1, 0, 1, 0]},
                 {"sim.x0": [-0.1, 0.3, 1.4, 0.0]}, {"mujoco.friction": 0.5}, {"ozc.kp": 1.0}):
        over = {"sim.disturbance_std_contact": 0.5} if "disturbance_std" in over else over
        assert code_key(base.replace(**over), ("robot", "ground", "sim", "nmpc")) == key, over
    for over in ({"N": 4}, {"nmpc.dt": 0.01}, {"m1": 2.5}, {"slope": 0.01}, {"substep": 1e-4},
                 {"controller": "ozc"}):
        assert code_key(base.replace(**over), ("robot", "ground", "sim", "nmpc")) != key, over
    # the sections asked for only
    assert {sec for sec, _, _ in code_key(base, ["nmpc"])[2:]} == {"nmpc"}
    with pytest.raises(ParameterError, match="sections: 'gui'"):
        code_key(base, ["gui"])


def test_model_states_are_the_models_state_names():
    make_config("paper-2d")  # the built-in robots register on first use
    assert set(MODEL_STATES) == set(ROBOTS) >= {"rimless-torso", "rimless", "simplest-walker"}
    robot = make_config("paper-2d").robot
    for name in ROBOTS:
        assert build_model(name, robot).state_names == MODEL_STATES[name]


def test_x0_is_sized_by_the_model():
    cfg = make_config("paper-2d")
    assert cfg.state_names == ("theta1", "theta2", "dtheta1", "dtheta2")
    np.testing.assert_array_equal(cfg.initial_state(), [-0.20, 0.35, 1.50, 0.00])
    # switching the model without x0 projects the preset's x0 onto its states (theta1, dtheta1)
    passive = make_config("paper-2d", {"model": "rimless"})
    assert passive.sim.x0 == (-0.20, 1.50) and passive.state_names == ("theta1", "dtheta1")
    assert passive.initial_state().shape == (2,)
    assert make_config("paper-2d", {"model": "rimless", "x0": [0.1, 1.2]}).sim.x0 == (0.1, 1.2)
    back = passive.replace(model="rimless-torso")  # states it lacked start at 0
    assert back.sim.x0 == (-0.20, 0.0, 1.50, 0.0)
    assert make_config("paper-3d", {"model": "rimless"}).sim.x0 == (0.0, 8.0)


@pytest.mark.parametrize(("over", "needle"), [
    ({"sim.x0": [1.0, 2.0]}, "sim.x0: model 'rimless-torso' has 4 states [theta1, theta2, "
                             "dtheta1, dtheta2], got 2 values"),
    ({"model": "rimless", "sim.x0": [1, 2, 3, 4]}, "sim.x0: model 'rimless' has 2 states "
                                                   "[theta1, dtheta1]"),
    ({"sim.x0": [1.0, 2.0, 3.0]}, "sim.x0: expected 4 values"),
    ({"sim.x0": 1.0}, "sim.x0: expected a list of numbers"),
])
def test_bad_x0_is_one_line_naming_it(over, needle):
    with pytest.raises(ParameterError) as e:
        make_config("paper-2d", over)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg


def test_flat_of_some_sections_and_back():
    cfg = make_config("paper-2d", {"controller": "nmpc", "R": 0.5, "mujoco.friction": 0.7})
    full = cfg.flat()
    assert from_flat(full) == cfg
    part = cfg.flat(sections=["nmpc", "robot"])
    assert list(part)[:2] == ["model", "controller"]
    assert {k.split(".")[0] for k in part if "." in k} == {"robot", "nmpc"}
    assert list(part) == [k for k in full if k in part]  # the order of SECTIONS
    back = from_flat(part)
    assert (back.nmpc, back.robot, back.controller) == (cfg.nmpc, cfg.robot, "nmpc")
    assert back.mujoco == Config().mujoco and back.sim == Config().sim  # defaults, not preset
    with pytest.raises(ParameterError, match="nmpc.RR: unknown parameter"):
        from_flat({**part, "nmpc.RR": 1.0})
    # a passive row without sim.x0: the default x0 projected onto the model
    assert from_flat({"model": "rimless", "controller": "none"}).sim.x0 == (-0.20, 1.50)
