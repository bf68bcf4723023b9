"""Every path runs the settings it is given: one contract over every registered controller x
every path it declares (:data:`rimless.control.PATHS`) x one setting it reads.

For each case (see ``conftest.py``) the walk on a path equals the Python walk
(:func:`rimless.sim.simulate`) of the same settings -- to the bit where both run the same
arithmetic (trajectory hash and JSON summary), or in the quantities the path reports -- and the
probed setting changes the result on that path, so that no cache or fallback can hand back
another run's walk.  A path a controller does not declare refuses it with a one-line
``ParameterError`` (exit status 2 on the command line), never a silent fallback.  The cases
come from the registry: a newly registered controller joins every path it declares.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from conftest import (
    BASE,
    BASE_3D,
    cases,
    config_3d,
    config_of,
    probe_of,
    reference,
    reference_3d,
    refusals,
    summary_of,
    walk_hash,
)
from processes import run_export
from rimless.control import CONTROLLERS, PATHS, available_controllers, make_controller
from rimless.params import ParameterError

PY = sys.executable
HAS_CC = shutil.which("cc") is not None or shutil.which("gcc") is not None
#: The passive rimless wheel rolling down a slope: the gait of a controller without a section.
PASSIVE = {"model": "rimless", "sim.x0": [0.1 - np.pi / 8, 1.2], "disturbance_std_contact": 0.0,
           "disturbance_std_hip": 0.0}
BUILT_IN = ["nmpc", "nmpc-hybrid", "nmpc-ipopt", "nmpc-track", "none", "ozc"]


def _probe_changes(a, b) -> None:
    assert a["specific_resistance"] != b["specific_resistance"] or a["steps"] != b["steps"] \
        or a.get("duration_s") != b.get("duration_s"), "the probed setting changed nothing"


def _one_line(err: Exception, name: str) -> None:
    msg = str(err)
    assert "\n" not in msg and name in msg, msg


# ------------------------------------------------------------------------------ the registry
def test_every_built_in_controller_is_registered_in_a_fresh_interpreter():
    """No import-order dependence: importing ``rimless.control`` registers them all."""
    for code in ("import rimless.control as c", "import rimless; c = rimless.control"):
        out = subprocess.run([PY, "-c", f"{code}; print(' '.join(c.available_controllers()))"],
                             capture_output=True, text=True, check=True).stdout.split()
        assert out == BUILT_IN, code
    assert set(BUILT_IN) <= set(available_controllers())


def test_declarations_are_consistent():
    from rimless.native.export import WRITERS

    for name, info in CONTROLLERS.items():
        assert info.paths <= set(PATHS), name
        assert ("export-c" in info.paths) == (name in WRITERS), name
        if "gait" in info.paths:  # the return map differentiates the generated sample
            assert "native" in info.paths, name
        if "vec-env" in info.paths:
            assert "env" in info.paths, name
        assert info.control_period(config_of(name)) > 0


def test_walk_help_and_the_sweep_list_every_controller():
    from typer.testing import CliRunner

    from rimless.cli import app

    text = " ".join(CliRunner().invoke(app, ["walk", "--help"]).output.split())
    for name in available_controllers():
        assert name in text
    from rimless.experiments import expand, parse_spec

    with pytest.raises(ParameterError) as err:
        expand(parse_spec({"name": "x", "base": {"controller": "no-such"}}))
    for name in available_controllers():
        assert repr(name) in str(err.value) or name in str(err.value)


# ------------------------------------------------------------------------------ python
@pytest.mark.parametrize("name", cases("python"))
def test_python_walk_reads_the_probed_setting(name):
    a, b = reference(name), reference(name, probed=True)
    _probe_changes(summary_of(a), summary_of(b))
    assert walk_hash(a) != walk_hash(b)
    # the same settings walked again give the same walk (no state kept between walks)
    from rimless.sim import simulate

    assert walk_hash(simulate(config_of(name))) == walk_hash(a)


# ------------------------------------------------------------------------------ native
@pytest.mark.skipif(not HAS_CC, reason="no C compiler")
@pytest.mark.parametrize("name", cases("native"))
def test_native_walk_and_batch_equal_the_python_walk(name):
    from rimless.native import simulate_native
    from rimless.native.walk import program

    for probed in (False, True):
        cfg, ref = config_of(name, probed), reference(name, probed)
        walk = simulate_native(cfg)
        assert walk_hash(walk) == walk_hash(ref), (name, probed)
        assert summary_of(walk) == summary_of(ref)
        batch = program(cfg).run_batch(cfg, [cfg.sim.seed, cfg.sim.seed + 1], trajectories=True)
        assert walk_hash(batch.trajectories[0]) == walk_hash(ref), (name, probed)
        other = reference(name, probed, seed=cfg.sim.seed + 1)
        assert walk_hash(batch.trajectories[1]) == walk_hash(other)
        for key in ("specific_resistance", "speed_mps", "steps", "status"):
            assert batch.metrics[0][key] == summary_of(ref)[key], key


# ------------------------------------------------------------------------------ sweeps
def _sweep_rows(name, out, **engine):
    from rimless.experiments import expand, parse_spec, read_runs, run_sweep

    field, value = probe_of(name)
    base = config_of(name)
    section, key = field.split(".")
    values = [getattr(getattr(base, section), key), value]
    spec = parse_spec({"name": "contract", "seeds": [base.sim.seed, base.sim.seed + 1],
                       "base": {"preset": "paper-2d", "controller": name,
                                **{k: v for k, v in BASE.items() if k != "sim.seed"}},
                       "grid": {field: [list(v) if isinstance(v, tuple) else v
                                        for v in values]}})
    res = run_sweep(expand(spec), out, progress=False, **engine)
    return {(_hashable(r[field]), r["sim.seed"]): r for r in read_runs(out)}, field, res.executor


def _hashable(v):
    """A row's value of a field as the config holds it (a sequence is stored as JSON text)."""
    if isinstance(v, str) and v.startswith("["):
        v = json.loads(v)
    return tuple(v) if isinstance(v, list | tuple) else v


def _check_rows(name, rows, field):
    assert len(rows) == 4
    base = config_of(name)
    for (value, seed), row in rows.items():
        probed = value != _hashable(getattr(getattr(base, field.split(".")[0]),
                                            field.split(".")[1]))
        ref = summary_of(reference(name, probed, seed=seed))
        for key in ("status", "steps", "specific_resistance", "speed_mps", "duration_s",
                    "mean_power_w"):
            assert row[key] == ref[key], (name, value, seed, key)
    seeds = {s for _, s in rows}
    for s in seeds:
        a, b = (row for (v, s2), row in sorted(rows.items()) if s2 == s)
        _probe_changes(a, b)


@pytest.mark.parametrize("name", cases("python"))
def test_serial_sweep_rows_equal_their_single_walks(name, tmp_path):
    rows, field, _ = _sweep_rows(name, tmp_path, workers=1)
    _check_rows(name, rows, field)


@pytest.mark.parametrize("name", cases("native"))
def test_threaded_sweep_rows_equal_their_single_walks(name, tmp_path):
    """Two workers on native walks: threads of one in-process worker (the walks release the
    GIL), one run per task so that both threads walk at once, sharing the program."""
    rows, field, executor = _sweep_rows(name, tmp_path, workers=2, batch_size=1)
    assert executor == "dask-local-threads"
    _check_rows(name, rows, field)


@pytest.mark.slow
@pytest.mark.parametrize("name", cases("python"))
def test_cluster_sweep_rows_equal_their_single_walks(name, tmp_path, cluster):
    rows, field, _ = _sweep_rows(name, tmp_path, scheduler=cluster, batch_size=1)
    _check_rows(name, rows, field)


def test_dask_workers_register_every_controller(cluster):
    from distributed import Client

    with Client(cluster) as client:
        names = client.run(lambda: __import__("rimless.control").control.available_controllers())
    assert all(v == available_controllers() for v in names.values())


# ------------------------------------------------------------------------------ environments
def _episode(env, policy, seed):
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    while True:
        obs, r, term, trunc, info = env.step(policy(obs, info))
        if term or trunc:
            return info["walk"]


_ENV_KEYS = ("status", "steps", "duration_s", "speed_mps", "specific_resistance",
             "mean_power_w")


def _env_kwargs(name, cfg):
    mode = "ramp" if CONTROLLERS[name].input_ramps(cfg) else "hold"
    return {"config": cfg, "torque_limit": None, "action_mode": mode}


@pytest.mark.parametrize("name", cases("env"))
def test_walk2d_with_the_controller_as_policy_walks_as_simulate(name):
    import gymnasium as gym

    import rimless.envs  # noqa: F401  (registers the environments)
    from rimless.envs.policies import controller_policy

    for probed in (False, True):
        cfg = config_of(name, probed)
        env = gym.make("rimless/Walk2D-v0", **_env_kwargs(name, cfg))
        walk = _episode(env, controller_policy(env), cfg.sim.seed)
        ref = summary_of(reference(name, probed))
        assert {k: walk[k] for k in _ENV_KEYS} == {k: ref[k] for k in _ENV_KEYS}, probed
    _probe_changes(summary_of(reference(name)), summary_of(reference(name, True)))


@pytest.mark.parametrize("name", cases("vec-env"))
def test_vector_env_walks_as_simulate(name):
    from rimless.envs.policies import controller_policy
    from rimless.envs.vec2d import Walk2DVectorEnv

    cfg = config_of(name)
    n, seed = 2, cfg.sim.seed
    venv = Walk2DVectorEnv(num_envs=n, **_env_kwargs(name, cfg))
    pols = [controller_policy(venv) for _ in range(n)]
    obs, info = venv.reset(seed=seed)
    for i, p in enumerate(pols):
        p.reset(obs[i], {"t": 0.0})
    done, walks = np.zeros(n, bool), {}
    while not done.all():
        a = np.array([p(o, {"t": t, "impact": imp}) for p, o, t, imp
                      in zip(pols, obs, info["t"], info["impact"], strict=True)])
        obs, r, term, trunc, info = venv.step(a)
        for i in np.flatnonzero((term | trunc) & ~done):
            walks[i] = {k: info["walk"][k][i] for k in _ENV_KEYS}
        done |= term | trunc
    for i in range(n):
        ref = summary_of(reference(name, seed=seed + i))
        got = {k: (v.item() if hasattr(v, "item") else v) for k, v in walks[i].items()}
        assert got == {k: ref[k] for k in _ENV_KEYS}, i


# ------------------------------------------------------------------------------ the service
@pytest.mark.parametrize("name", cases("service"))
def test_remote_walk_equals_the_in_process_walk(name, service):
    from rimless.server.client import RemoteController
    from rimless.sim import simulate

    for probed in (False, True):
        cfg = config_of(name, probed)
        with RemoteController.connect(service.url, cfg) as remote:
            walk = simulate(cfg, controller=remote)
        ref = reference(name, probed)
        assert walk_hash(walk) == walk_hash(ref), probed
        a, b = summary_of(walk), summary_of(ref)
        a.pop("controller"), b.pop("controller")
        assert a == b


# ------------------------------------------------------------------------------ export-c
def _exported_inputs(cfg, out):
    from rimless.native.export import export_c

    export_c(cfg, out, samples=120)
    return np.loadtxt(out / "states.txt"), run_export(out, cfg.controller)


@pytest.mark.skipif(not HAS_CC, reason="no C compiler")
@pytest.mark.parametrize("name", cases("export-c"))
def test_exported_c_computes_the_python_controller(name, tmp_path):
    from rimless.model import build_model

    got = {}
    for probed in (False, True):
        cfg = config_of(name, probed)
        states, printed = _exported_inputs(cfg, tmp_path / f"p{int(probed)}")
        ctrl = make_controller(cfg, build_model(cfg.model, cfg.robot, cfg.ground))
        ctrl.reset(states[0, 0], states[0, 1:].copy())
        want = np.array([[a.u[0], a.du[0]] for a in
                         (ctrl.update(float(r[0]), r[1:].copy()) for r in states)])
        # generated C compiled with other flags than the library's: equal to rounding
        np.testing.assert_allclose(printed[:, 1:3], want, rtol=1e-9, atol=1e-9)
        got[probed] = printed[:, 1]
    n = min(len(got[False]), len(got[True]))
    assert not np.array_equal(got[False][:n], got[True][:n])


# ------------------------------------------------------------------------------ 3D
@pytest.mark.slow
@pytest.mark.parametrize("name", [c for c in cases("walk3d")
                                  if "env" in CONTROLLERS[c.values[0]].paths])
def test_walk3d_env_with_the_controller_as_policy_walks_as_walk3d(name):
    from rimless.envs.policies import controller_policy
    from rimless.envs.walk3d import Walk3DEnv

    refs = {}
    for probed in (False, True):
        cfg = config_3d(name, probed)
        ref = refs[probed] = reference_3d(name, probed)
        info = CONTROLLERS[name]
        env = Walk3DEnv(config=cfg, control_period=info.control_period(cfg),
                        action_mode="ramp" if info.input_ramps(cfg) else "hold")
        walk = _episode(env, controller_policy(env), 0)
        assert {k: walk[k] for k in _ENV_KEYS} == {k: ref[k] for k in _ENV_KEYS}, probed
    _probe_changes(refs[False], refs[True])


@pytest.mark.slow
@pytest.mark.parametrize("name", cases("walk3d"))
def test_3d_sweep_rows_equal_their_single_walks(name, tmp_path):
    """The sweep engine's "3d" simulator: each row is its walk3d, the probe changes it."""
    from rimless.experiments import expand, parse_spec, read_runs, run_sweep

    field, value = probe_of(name)
    section, key = field.split(".")
    base = config_3d(name)
    values = [getattr(getattr(base, section), key), value]
    spec = parse_spec({"name": "contract3d", "simulator": "3d",
                       "base": {"preset": "paper-3d", "controller": name, **BASE_3D},
                       "grid": {field: [list(v) if isinstance(v, tuple) else v
                                        for v in values]}})
    run_sweep(expand(spec), tmp_path, progress=False, workers=1)
    rows = {_hashable(r[field]) != _hashable(values[0]): r for r in read_runs(tmp_path)}
    assert len(rows) == 2
    for probed, row in rows.items():
        ref = reference_3d(name, probed)
        for k in _ENV_KEYS:
            assert row[k] == ref[k], (name, probed, k)
    _probe_changes(rows[False], rows[True])


# ------------------------------------------------------------------------------ gait
@pytest.mark.skipif(not HAS_CC, reason="no C compiler")
@pytest.mark.parametrize("name", cases("gait"))
def test_return_map_steps_as_the_walk(name):
    """One step of the return map from the state after two steps is the walk's third step."""
    from rimless.gait.returnmap import ReturnMap, analysis_config
    from rimless.model import build_model
    from rimless.sim.simulator import run

    images = {}
    for probed in (False, True):
        cfg = config_of(name, probed, **{"disturbance_std_contact": 0.0,
                                         "disturbance_std_hip": 0.0})
        if not CONTROLLERS[name].sections:  # uncontrolled: the passive wheel on a slope
            cfg = config_of(name, **{**PASSIVE, "slope": 0.08 if probed else 0.1})
        rmap = ReturnMap(cfg, compile=False)  # CasADi's VM: no minutes of compiling its AD
        z2 = rmap.settled_state(steps=2)
        acfg = analysis_config(cfg)
        ctrl = make_controller(acfg, build_model(acfg.model, acfg.robot, acfg.ground))
        walk = run(rmap.system, ctrl, x0=acfg.initial_state(),
                   sim=dataclasses.replace(acfg.sim, steps=3))
        assert walk.status == "ok" and len(walk.impacts) == 3, walk.status
        z3 = np.concatenate([walk.impacts[2].x_plus, ctrl.native_spec().memory])
        # from the time of the walk's second touchdown: the walk's own clocks, to the bit
        images[probed] = res = rmap.evaluate(z2, jacobian=False, t0=walk.impacts[1].t)
        assert res.status == "ok"
        assert np.array_equal(res.z, z3), np.max(np.abs(res.z - z3))
        assert res.period == walk.impacts[2].t - walk.impacts[1].t
        # from t = 0 (the map's default) the interval lengths round differently: equal to
        # rounding, amplified in nmpc-hybrid once the touchdown is inside its horizon
        # (measured: 2e-9 in the state, 2e-8 in dU; nmpc 8e-15 and 3e-12)
        at0 = rmap.evaluate(z2, jacobian=False)
        np.testing.assert_allclose(at0.z[:rmap.n_x], z3[:rmap.n_x], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(at0.z[rmap.n_x:], z3[rmap.n_x:], rtol=1e-7, atol=1e-12)
    assert not np.array_equal(images[False].z, images[True].z)


# ------------------------------------------------------------------------------ refusals
def _refuse(name, path, tmp, request):
    """Run ``name`` on ``path`` through the path's own entry point."""
    cfg = config_of(name)
    if path == "native":
        from rimless.native import simulate_native

        simulate_native(cfg)
    elif path in ("env", "vec-env"):
        from rimless.envs.policies import controller_policy
        from rimless.envs.vec2d import Walk2DVectorEnv
        from rimless.envs.walk2d import Walk2DEnv

        env = Walk2DVectorEnv(num_envs=1, config=cfg) if path == "vec-env" \
            else Walk2DEnv(config=cfg)
        controller_policy(env)
    elif path == "service":
        from rimless.server.client import RemoteController

        RemoteController.connect(request.getfixturevalue("service").url, cfg)
    elif path == "export-c":
        from rimless.native.export import export_c

        export_c(cfg, tmp / "export")
    elif path == "walk3d":
        from rimless.sim3d import run_walk3d

        run_walk3d(config_3d(name))
    elif path == "gait":
        from rimless.gait.returnmap import ReturnMap

        ReturnMap(cfg)
    else:
        raise AssertionError(f"no entry point for path {path!r}")


_CLI = {"export-c": ["export-c", "--out", "{tmp}/cli-export"],
        "walk3d": ["walk3d", "--duration", "0.05"],
        "gait": ["gait", "fixed-point"]}


@pytest.mark.parametrize(("name", "path"), refusals())
def test_a_path_refuses_a_controller_it_does_not_run(name, path, tmp_path, request):
    with pytest.raises(ParameterError) as err:
        _refuse(name, path, tmp_path, request)
    _one_line(err.value, name)
    assert not (tmp_path / "export").exists()
    if path in _CLI:
        args = [a.format(tmp=tmp_path) for a in _CLI[path]]
        proc = subprocess.run([PY, "-m", "rimless.cli", *args, "--controller", name],
                              capture_output=True, text=True, check=False)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and name in lines[0], proc.stderr
        assert not (tmp_path / "cli-export").exists()
