"""Robots as plug-ins: the registry, and the simplest walker's laws and published numbers.

Garcia, Chatterjee, Ruina and Coleman (1998), "The simplest walking model": at slope
gamma = 0.009 the stable period-one gait has post-impact stance angle 0.20031090049483 and rate
-0.19983247291764 (their Table, in units of sqrt(l / g)); it is stable for 0 < gamma < about
0.015 and period-doubles beyond.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from rimless.model import ROBOTS, build_model, robot_info
from rimless.params import GroundParams, ParameterError, make_config

GARCIA_0009 = (0.20031090049483, -0.19983247291764)


def _digest(traj) -> str:
    h = hashlib.sha256()
    for a in (traj.t, traj.x, traj.hub, traj.foot, traj.work):
        h.update(np.ascontiguousarray(a, float).tobytes())
    return h.hexdigest()


def test_the_registry_lists_every_robot_and_refuses_an_unknown_one():
    make_config("paper-2d")
    assert {"rimless-torso", "rimless", "simplest-walker"} <= set(ROBOTS)
    assert robot_info("simplest-walker").presets
    with pytest.raises(ParameterError, match="model: 'compass' is not one of 'rimless-torso'"):
        build_model("compass")
    with pytest.raises(ParameterError, match="model: 'compass'"):
        make_config("paper-2d", {"model": "compass"})
    out = subprocess.run([sys.executable, "-m", "rimless.cli", "models", "--json"],
                         capture_output=True, text=True, check=True)
    listed = json.loads(out.stdout)
    assert listed["simplest-walker"]["states"] == ["theta", "phi", "dtheta", "dphi"]
    assert "paper-2d" in listed["rimless-torso"]["presets"]


def test_simplest_walker_conserves_the_stance_energy_in_the_flow():
    from rimless.sim.simulator import simulate

    cfg = make_config("simplest-walker", {"sim.steps": 3})
    model = build_model(cfg.model, cfg.robot, cfg.ground)
    traj = simulate(cfg)
    cuts = [0, *[i.index + 1 for i in traj.impacts]]  # rows of each stance phase
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        E = np.array([float(np.asarray(model.energy(x), float).sum()) for x in traj.x[a:b]])
        assert np.ptp(E) < 1e-9, np.ptp(E)


def test_simplest_walker_heelstrike_conserves_angular_momentum_about_the_new_foot():
    model = build_model("simplest-walker", ground=GroundParams(slope=0.009))
    rng = np.random.default_rng(0)
    for _ in range(20):
        th = -rng.uniform(0.1, 0.4)
        x = np.array([th, 2 * th, -rng.uniform(0.1, 0.5), rng.uniform(-0.2, 0.2)])
        assert abs(float(model.guard(x))) < 1e-14  # at heelstrike
        r = model.impact(x)
        hip_old = np.asarray(model.checks(x)[1]).ravel()  # hip from the old stance foot
        arm = hip_old - r.foot_shift  # hip from the new stance foot
        # the hip's velocity before and after, from the stance leg's rate
        g = model.ground.slope
        down, normal = np.array([np.cos(g), -np.sin(g)]), np.array([np.sin(g), np.cos(g)])

        def v(theta, rate, down=down, normal=normal):
            return rate * (-np.cos(theta) * down - np.sin(theta) * normal)

        v_minus, v_plus = v(x[0], x[2]), v(r.x_plus[0], r.x_plus[2])
        np.testing.assert_allclose(r.impulse, v_plus - v_minus, atol=1e-15)

        def cross(a, b):
            return a[0] * b[1] - a[1] * b[0]

        assert abs(cross(arm, v_plus) - cross(arm, v_minus)) < 1e-14
        # the new stance leg is the old swing leg: the hip is l = 1 from the new foot
        assert abs(np.linalg.norm(arm) - 1.0) < 1e-14
        # energy lost = minus the impulse's work, J . (v+ + v-) / 2
        lost = 0.5 * (v_minus @ v_minus - v_plus @ v_plus)
        assert lost > 0
        assert abs(lost + r.impulse @ (v_plus + v_minus) / 2) < 1e-15


def test_simplest_walker_native_walk_equals_the_python_walk_to_the_bit():
    from rimless.native import simulate_native
    from rimless.sim.simulator import simulate

    cfg = make_config("simplest-walker", {"sim.disturbance_std_contact": 0.002, "sim.seed": 3})
    a, b = simulate(cfg), simulate_native(cfg)
    assert a.status == b.status == "ok" and len(a.impacts) == 20
    assert _digest(a) == _digest(b)
    assert float(np.ptp(a.w)) > 0  # the disturbance did act


def test_simplest_walker_has_garcias_gait_with_exact_multipliers():
    from rimless.gait.fixedpoint import find_fixed_point
    from rimless.gait.returnmap import ReturnMap

    cfg = make_config("simplest-walker")
    rmap = ReturnMap(cfg)
    fp = find_fixed_point(rmap)
    assert fp.status == "ok"
    theta, dtheta = fp.z[0], fp.z[2]
    assert abs(theta - GARCIA_0009[0]) < 1e-7 and abs(dtheta - GARCIA_0009[1]) < 1e-7
    assert abs(fp.z[1] - 2 * theta) < 1e-12  # phi+ = -2 theta- = 2 theta+
    lam = np.sort_complex(fp.multipliers)
    mags = np.sort(np.abs(lam))
    assert mags[1] < 1e-9  # the two zero multipliers of the four-state map
    assert 0.5 < mags[-1] < 0.7  # the stable pair
    # the exact Jacobian against central differences (their error is O(step^2): 7.7e-6 at
    # 1e-5, 7.7e-8 at 1e-6): eight digits
    J = rmap.evaluate(fp.z).jacobian
    J_fd = rmap.fd_jacobian(fp.z, step=1e-6)
    assert np.max(np.abs(J - J_fd)) < 1e-8 * np.max(np.abs(J))


def test_simplest_walker_period_doubles_beyond_gamma_about_0_015():
    from rimless.gait.fixedpoint import find_fixed_point

    z = None
    radius = {}
    for gamma in (0.012, 0.015, 0.018):
        fp = find_fixed_point(make_config("simplest-walker", {"ground.slope": gamma}), z0=z)
        z = fp.z
        lam = fp.multipliers[np.argmax(np.abs(fp.multipliers))]
        radius[gamma] = (float(np.abs(lam)), float(lam.real))
    assert radius[0.012][0] < 1 and radius[0.015][0] < 1
    assert radius[0.018][0] > 1 and radius[0.018][1] < -1  # a flip: the multiplier left at -1


def test_continuation_finds_the_flip_and_the_stable_period_two_gait_beyond_it():
    from rimless.gait.continuation import continue_gait

    branch = continue_gait(make_config("simplest-walker"), param="slope", start=0.0135,
                           stop=0.0165, steps=2, bisections=4)
    assert [p.status for p in branch.points] == ["ok"] * 3
    assert [p.stable for p in branch.points] == [True, True, False]
    (flip,) = branch.bifurcations
    assert flip.kind == "flip" and 0.015 < flip.value < 0.0152 and flip.bracket < 1e-4
    (p2,) = branch.period_two
    assert p2.status == "ok" and p2.value == 0.0165
    a, b = p2.z
    assert abs(a[0] - b[0]) > 0.01  # two different steps ...
    assert min(a[0], b[0]) < branch.points[-1].z[0] < max(a[0], b[0])  # ... around the gait
    assert np.max(np.abs(p2.multipliers)) < 1  # the period-two gait is stable there


def test_gait_cli_for_a_plugged_in_robot(tmp_path):
    from test_cli import invoke

    r = invoke("gait", "fixed-point", "--preset", "simplest-walker", "--slope", "0.009", "--json")
    assert r.exit_code == 0, r.output
    fp = json.loads(r.stdout)
    assert fp["status"] == "ok" and fp["state_names"] == ["theta", "phi", "dtheta", "dphi"]
    assert abs(fp["state"][0] - GARCIA_0009[0]) < 1e-7
    for args, field in ((["--from", "0.01", "--to", "0.01"], "from/to"),
                        (["--from", "0.01", "--to", "0.02", "--steps", "0"], "steps"),
                        (["--param", "nope", "--from", "0.01", "--to", "0.02"], "nope"),
                        (["--from", "0.01", "--to", "0.02", "--plot",
                          str(tmp_path / "x.gif")], "--plot")):
        bad = invoke("gait", "continuation", "--preset", "simplest-walker", *args)
        assert bad.exit_code == 2 and bad.stderr.count("\n") == 1 and field in bad.stderr, \
            (args, bad.stderr)


def test_a_robot_from_outside_the_repository_gets_the_cli_the_gait_tools_and_dask_sweeps(
        tmp_path, monkeypatch):
    """examples/my_walker.py, the simplest walker written as a user would (docs/robots.md),
    loaded with --plugin: its gait equals the built-in simplest walker's to the last bit, and a
    sweep over its slope runs on a two-worker Dask cluster (the workers load it from
    $RIMLESS_PLUGINS)."""
    from pathlib import Path

    from test_cli import invoke

    monkeypatch.delenv("RIMLESS_PLUGINS", raising=False)
    example = str(Path(__file__).parents[1] / "examples" / "my_walker.py")
    r = invoke("--plugin", example, "gait", "fixed-point", "--preset", "my-walker", "--json")
    assert r.exit_code == 0, r.output
    mine = json.loads(r.stdout)
    r = invoke("gait", "fixed-point", "--preset", "simplest-walker", "--json")
    builtin = json.loads(r.stdout)
    assert mine["state"] == builtin["state"] and mine["multipliers"] == builtin["multipliers"]
    spec = tmp_path / "mine.toml"
    spec.write_text('name = "mine"\nseeds = [1]\n[base]\npreset = "my-walker"\n'
                    '[base.sim]\ndisturbance_std_contact = 0.001\n'
                    '[grid]\n"ground.slope" = [0.008, 0.01]\n')
    # the Python path (RIMLESS_NATIVE=0): worker processes, which must load the plug-in too
    # (native walks would run on threads of this process)
    cmd = [sys.executable, "-m", "rimless.cli", "--plugin", example, "sweep", str(spec),
           "--workers", "2", "--json"]
    out = subprocess.run([*cmd, "--out", str(tmp_path / "out")], capture_output=True, text=True,
                         timeout=300, env={**os.environ, "RIMLESS_NATIVE": "0"})
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads(out.stdout)
    assert summary["done"] == 2 and summary["failed"] == 0 and summary["executor"] == "dask-local"
    native = subprocess.run([*cmd, "--out", str(tmp_path / "native")], capture_output=True,
                            text=True, timeout=300)
    assert json.loads(native.stdout)["executor"] == "dask-local-threads", native.stderr[-2000:]
    import pyarrow.parquet as pq

    rows = pq.read_table(tmp_path / "out" / "runs.parquet").to_pydict()
    assert rows["model"] == ["my-walker"] * 2 and rows["status"] == ["ok"] * 2
    bad = invoke("--plugin", "no_such_module_here", "models")
    assert bad.exit_code == 2 and "plugin: cannot load 'no_such_module_here'" in bad.stderr


def test_the_markov_chain_refuses_a_section_whose_states_are_tied():
    """The simplest walker's post-impact phi is 2 theta exactly: the chain's Gaussian mesh
    would spread mass off that set (it reported 1.3e5 steps at sigma = 0.01 where 100 Monte
    Carlo walks give 199 [163, 244]), so it refuses with its reason."""
    from rimless.gait.fixedpoint import find_fixed_point
    from rimless.gait.mfpt import mfpt_markov

    cfg = make_config("simplest-walker")
    fp = find_fixed_point(cfg)
    with pytest.raises(ParameterError, match="linearly dependent .* rank 3 of 4"):
        mfpt_markov(cfg, fp, 0.01, workers=1)


def test_a_robot_without_disturbance_inputs_walks_on_both_paths():
    """n_w = 0 (no disturbance torque): the Python and the native walk (they crashed building
    the trajectory's empty disturbance column)."""
    import casadi as ca

    from rimless.model import register_robot
    from rimless.native import simulate_native
    from rimless.robots.simplest_walker import STATES, SimplestWalker
    from rimless.sim.simulator import simulate

    class Undisturbed(SimplestWalker):
        n_w = 0

        def __init__(self, ground):
            super().__init__(ground)
            x, u, w = ca.SX.sym("x", 4), ca.SX.sym("u", 0), ca.SX.sym("w", 0)
            self.flow = ca.Function("flow", [x, u, w], [self.flow(x, u, ca.DM.zeros(1))])

    register_robot("undisturbed-walker", build=lambda robot, ground: Undisturbed(ground),
                   states=STATES, summary="the simplest walker without a disturbance input")
    cfg = make_config("simplest-walker", {"model": "undisturbed-walker", "sim.steps": 3,
                                          "sim.x0": (0.2003, 0.4006, -0.1998, -0.0146)})
    a, b = simulate(cfg), simulate_native(cfg)
    assert a.status == b.status == "ok" and a.w.shape == (len(a.t), 0)
    assert _digest(a) == _digest(b)
    assert a.summary()["impacts"][0]["dtheta_pre"] < 0


def test_an_installed_package_registers_its_robot_through_the_entry_point_group(tmp_path):
    """A package that declares ``[project.entry-points."rimless.robots"]`` (here: its
    installed metadata written by hand, a dist-info directory on the path) gets its robot
    registered with no --plugin: ``rimless models`` lists it and ``rimless walk`` walks it;
    a plug-in that fails to import is named in a warning and the others still load."""
    import os
    import shutil
    from pathlib import Path

    example = Path(__file__).parents[1] / "examples" / "my_walker.py"
    shutil.copy(example, tmp_path / "rimless_user_walker.py")
    (tmp_path / "broken_walker.py").write_text("raise ImportError('a broken plug-in')\n")
    meta = tmp_path / "rimless_user_walker-0.1.dist-info"
    meta.mkdir()
    (meta / "METADATA").write_text("Metadata-Version: 2.1\nName: rimless-user-walker\n"
                                   "Version: 0.1\n")
    (meta / "entry_points.txt").write_text("[rimless.robots]\nmy-walker = rimless_user_walker\n"
                                           "broken = broken_walker\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    env.pop("RIMLESS_PLUGINS", None)
    r = subprocess.run([sys.executable, "-m", "rimless.cli", "models"], capture_output=True,
                       text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert "my-walker:" in r.stdout and "simplest-walker:" in r.stdout
    assert "broken" in r.stderr and "a broken plug-in" in r.stderr
    r = subprocess.run([sys.executable, "-m", "rimless.cli", "walk", "--preset", "my-walker",
                        "--steps", "2", "--json"], capture_output=True, text=True, timeout=120,
                       env=env)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["steps"] == 2


def test_a_robot_registered_again_walks_natively_as_its_new_model():
    """The per-process cache of native programs is keyed by the robot's registration too: a
    robot registered again under its name (an edited model reloaded in a notebook) walks
    natively as the new model, equal to its Python walk, not as the first version's program."""
    import dataclasses

    from rimless.model import register_robot
    from rimless.model.registry import MODEL_STATES, REGISTRATIONS
    from rimless.native import simulate_native
    from rimless.params import PRESETS
    from rimless.robots.simplest_walker import STATES, SimplestWalker, _preset
    from rimless.sim.simulator import simulate

    name = "walker-registered-twice"

    def preset():
        return dataclasses.replace(_preset(), model=name)

    def register(slope_factor: float) -> None:
        register_robot(name, states=STATES, summary="a test robot", presets={name: preset},
                       build=lambda robot, ground: SimplestWalker(
                           dataclasses.replace(ground, slope=ground.slope * slope_factor)))

    try:
        walks = []
        for factor in (1.0, 1.2):
            register(factor)
            cfg = make_config(name, {"sim.steps": 3})
            py, nat = simulate(cfg), simulate_native(cfg)
            assert _digest(py) == _digest(nat), factor
            walks.append(_digest(py))
        assert walks[0] != walks[1]  # the second model is another walk
    finally:
        for table in (ROBOTS, MODEL_STATES, REGISTRATIONS, PRESETS):
            table.pop(name, None)
