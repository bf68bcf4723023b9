"""The native fast path: the same walk through the Python simulator and through one
native call gives the same trajectory and impacts; the exported controller C computes the
Python controller's inputs."""

from __future__ import annotations

import math
import shutil
import subprocess

import numpy as np
import pytest

from processes import run_export
from rimless.params import make_config
from rimless.sim import simulate

native = pytest.importorskip("rimless.native")
pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler")

TOL = 1e-9


def assert_same_walk(a, b):
    """Trajectories equal to 1e-9, the same impacts (count, rows, times), the same JSON."""
    assert a.status == b.status
    assert a.t.shape == b.t.shape and a.x.shape == b.x.shape
    for name in ("t", "x", "u", "w", "work", "hub", "foot", "sample_t"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=TOL,
                                   err_msg=name)
    np.testing.assert_allclose(b.residual, a.residual, rtol=TOL, atol=TOL, equal_nan=True)
    assert np.isnan(a.update_s).all() == np.isnan(b.update_s).all()
    assert len(a.impacts) == len(b.impacts)
    for ia, ib in zip(a.impacts, b.impacts, strict=True):
        assert ia.index == ib.index
        assert abs(ia.t - ib.t) <= TOL
        for f in ("x_minus", "x_plus", "impulse", "foot"):
            np.testing.assert_allclose(getattr(ib, f), getattr(ia, f), rtol=0, atol=TOL)
    sa, sb = a.summary(), b.summary()
    for s in (sa, sb):
        s.pop("controller_update_us", None)
    assert sa.keys() == sb.keys()
    for k in sa:
        if isinstance(sa[k], float):
            assert sb[k] == pytest.approx(sa[k], rel=1e-9, abs=1e-12), k
        elif k != "impacts":
            assert sb[k] == sa[k], k


DISTURBED = {"disturbance_std_contact": 0.3, "disturbance_std_hip": 0.3, "sim.seed": 11}
#: The passive wheel rolls down a 0.1 rad slope: impacts without a controller.
PASSIVE = {"model": "rimless", "controller": "none", "slope": 0.1,
           "sim.x0": [0.1 - math.pi / 8, 1.2], "sim.steps": 8}


@pytest.mark.parametrize("overrides", [
    {"controller": "ozc"},
    {"controller": "ozc", **DISTURBED},
    {"controller": "nmpc"},
    {"controller": "nmpc", **DISTURBED},
    PASSIVE,
    {**PASSIVE, **DISTURBED},
    {"controller": "none"},  # the torso falls: a terminal status, no impact
], ids=["ozc", "ozc-disturbed", "nmpc", "nmpc-disturbed", "none", "none-disturbed",
        "none-falls"])
def test_native_equals_python(overrides):
    cfg = make_config("paper-2d", overrides)
    assert native.native_supported(cfg)
    a, b = simulate(cfg), native.simulate_native(cfg)
    assert b.metadata["simulator"] == "native"
    assert_same_walk(a, b)
    if cfg.controller != "none" or cfg.model == "rimless":
        assert a.steps == b.steps == cfg.sim.steps
    else:
        assert a.status == "fell" and b.steps == 0
    if cfg.controller in ("ozc", "nmpc"):  # the update is timed inside the native loop
        assert np.all(np.isfinite(b.update_s)) and np.all(b.update_s > 0)


@pytest.mark.parametrize("overrides", [
    {"controller": "ozc", "sim.impact_detection": "next_sample", "sim.steps": 5},
    {"controller": "nmpc", "sim.steps": None, "sim.duration": 1.3, "disturbance_dt": 0.002,
     **DISTURBED},
    {"controller": "nmpc", "nmpc.u_max": 5.0, "sim.steps": 6, **DISTURBED},
    {"controller": "nmpc", "shooting": "multiple", "sim.steps": 6, **DISTURBED},
    {"controller": "nmpc", "shooting": "multiple", "nmpc.u_max": 5.0, "sim.steps": 6},
], ids=["next-sample", "duration-finer-disturbance", "nmpc-bounded", "nmpc-multiple",
        "nmpc-multiple-bounded"])
def test_native_equals_python_variants(overrides):
    """Impacts applied at the next sample; a run of fixed duration whose disturbance is redrawn
    between control samples (cuts of both grids)."""
    cfg = make_config("paper-2d", overrides)
    a, b = simulate(cfg), native.simulate_native(cfg)
    assert_same_walk(a, b)
    assert a.status == "ok"


def test_native_draws_more_disturbance_when_needed(monkeypatch):
    """A run longer than the first batch of disturbance rows draws the whole sequence and still
    equals the Python path (the rows of a seeded sequence do not depend on its length)."""
    from rimless.native import walk

    monkeypatch.setattr(walk, "_FIRST_DRAW", 16)
    cfg = make_config("paper-2d", {"controller": "ozc", "sim.steps": 3, **DISTURBED})
    assert_same_walk(simulate(cfg), native.simulate_native(cfg))


@pytest.mark.parametrize("controller", ["ozc", "nmpc"])
def test_last_impacts_are_the_runs_last_post_impact_states(controller):
    """The Markov chain's batched one-step walks (one plan, one set of buffers for all) give
    what a Trajectory per walk gives: the last post-impact state of an "ok" walk to the bit, a
    NaN row and the status code of a walk that failed, and every walk's work and advance."""
    from rimless.native.walk import program
    from rimless.status import Status

    cfg = make_config("paper-2d", {"controller": controller, "sim.steps": 1,
                                   "sim.sample_clock": "impact", "sim.max_duration": 3.0})
    prog = program(cfg)
    rng = np.random.default_rng(5)
    x0 = np.asarray(cfg.initial_state(), float)
    starts = x0 + rng.normal(0.0, 0.05, (6, 4)) * [0, 1, 1, 1]
    memory = np.asarray(prog.run(cfg, x0=x0).metadata["memory"], float)
    dists = rng.normal(0.0, [[6.0, 6.0]], (6, 700, 2))
    starts[-1, 2] = 0.3  # too slow to vault over the stance spoke: it stalls
    x_plus, codes, work, advance = prog.last_impacts(cfg, starts, dists, memory=memory)
    for k in range(len(starts)):
        traj = prog.run(cfg, x0=starts[k], memory=memory, disturbance=dists[k])
        assert codes[k] == traj.status.code, k
        assert work[k] == traj.work[-1] - traj.work[0] and work[k] > 0, k
        assert advance[k] == traj.hub[-1, 0] - traj.hub[0, 0], k
        if traj.status == Status.OK:
            assert np.array_equal(x_plus[k], traj.impacts[-1].x_plus), k
        else:
            assert np.all(np.isnan(x_plus[k])), k
    assert Status.from_code(int(codes[-1])) != Status.OK


def test_last_impacts_walks_again_alone_what_outgrows_the_batch(monkeypatch):
    """A walk of the batch that needs more room than its plan foresaw (here: one impact of room
    for three-step walks) is walked again alone with room to spare, and gives what
    :meth:`run` gives."""
    from rimless.native.walk import NativeProgram, program

    cfg = make_config("paper-2d", {"controller": "ozc", "sim.steps": 3,
                                   "sim.sample_clock": "impact", "sim.max_duration": 6.0})
    prog = program(cfg)
    plan_of = NativeProgram._plan

    def tight(self, *a, **k):
        plan = plan_of(self, *a, **k)
        plan.imp_cap = 1
        return plan

    rng = np.random.default_rng(2)
    x0 = np.asarray(cfg.initial_state(), float)
    starts = x0 + rng.normal(0.0, 0.02, (3, 4)) * [0, 1, 1, 1]
    dists = rng.normal(0.0, 2.0, (3, 1300, 2))
    monkeypatch.setattr(NativeProgram, "_plan", tight)
    x_plus, codes, work, advance = prog.last_impacts(cfg, starts, dists)
    monkeypatch.undo()
    for k in range(3):
        traj = prog.run(cfg, x0=starts[k], disturbance=dists[k])
        assert codes[k] == traj.status.code == 0 and len(traj.impacts) == 3, k
        assert np.array_equal(x_plus[k], traj.impacts[-1].x_plus), k
        assert work[k] == traj.work[-1] - traj.work[0], k
        assert advance[k] == traj.hub[-1, 0] - traj.hub[0, 0], k
    with pytest.raises(ValueError, match="disturbances"):
        prog.last_impacts(cfg, starts, dists[:2])


def test_native_support_and_dispatch(monkeypatch):
    assert not native.native_supported(make_config("paper-2d", {"controller": "nmpc-ipopt"}))
    cfg = make_config("paper-2d", {"controller": "nmpc-ipopt"})
    with pytest.raises(native.NativeUnsupportedError, match="controller"):
        native.simulate_native(cfg)
    monkeypatch.setenv("RIMLESS_NO_COMPILE", "1")
    assert not native.native_supported(make_config("paper-2d", {"controller": "ozc"}))
    monkeypatch.delenv("RIMLESS_NO_COMPILE")
    monkeypatch.setenv("RIMLESS_NATIVE", "0")
    assert not native.native_enabled()
    monkeypatch.setenv("RIMLESS_NATIVE", "1")
    assert native.native_enabled()


def test_sweep_runner_uses_native(monkeypatch):
    """The sweep engine's run function takes the native path where it applies, and the
    Python one with RIMLESS_NATIVE=0; both rows agree."""
    from rimless.experiments import run_one

    settings = make_config("paper-2d", {"controller": "ozc", "sim.steps": 3}).flat()
    calls = []
    real = native.simulate_native
    monkeypatch.setattr("rimless.native.simulate_native",
                        lambda cfg: calls.append(cfg) or real(cfg))
    fast = run_one(settings)
    assert len(calls) == 1
    monkeypatch.setenv("RIMLESS_NATIVE", "0")
    slow = run_one(settings)
    assert len(calls) == 1
    assert (fast["status"], fast["steps"]) == (slow["status"], slow["steps"]) == ("ok", 3)
    for k in ("speed_mps", "specific_resistance", "mean_power_w"):
        assert fast[k] == pytest.approx(slow[k], rel=1e-9), k


# ------------------------------------------------------------------------------ export-c
@pytest.mark.parametrize("overrides", [
    {"controller": "nmpc"},
    # fixed horizon: the Newton-GMRES initialisation iterates (T(t0) = Tf > 0)
    {"controller": "nmpc", "horizon_alpha": 0.0, "input_mode": "step"},
    {"controller": "ozc", "kp": 3000.0, "u_max": 8.0},
    {"controller": "nmpc", "shooting": "multiple", "nmpc.u_max": 5.0},
], ids=["nmpc", "nmpc-fixed-horizon-step", "ozc", "nmpc-multiple-bounded"])
def test_export_c_matches_python_controller(overrides, tmp_path):
    from rimless.control import make_controller
    from rimless.model import build_model
    from rimless.native.export import export_c

    cfg = make_config("paper-2d", overrides)
    out = tmp_path / "export"
    files = {p.name for p in export_c(cfg, out, samples=300)}
    name = f"rimless_{cfg.controller}"
    assert {f"{name}.h", f"{name}.c", "example_main.c", "states.txt"} <= files
    source = (out / f"{name}.c").read_text()
    includes = {line.split()[1] for line in source.splitlines() if line.startswith("#include")}
    assert includes <= {"<math.h>", f'"{name}.h"'}  # dependency-free
    got = run_export(out, cfg.controller)
    states = np.loadtxt(out / "states.txt")
    assert got.shape[0] == states.shape[0] == 300
    model = build_model(cfg.model, cfg.robot, cfg.ground)
    ctrl = make_controller(cfg, model)
    ctrl.reset(states[0, 0], states[0, 1:].copy())
    want = []
    for row in states:
        act = ctrl.update(float(row[0]), row[1:].copy())
        want.append([act.u[0], act.du[0]])
    want = np.array(want)
    np.testing.assert_array_equal(got[:, 0], states[:, 0])
    np.testing.assert_allclose(got[:, 1:3], want, rtol=TOL, atol=TOL)
    assert np.ptp(want[:, 0]) > 0.1  # the inputs do vary over the recorded states


def test_export_c_rejects_unexportable(tmp_path):
    from rimless.native.export import export_c
    from rimless.params import ParameterError

    with pytest.raises(ParameterError, match="does not run on the C export"):
        export_c(make_config("paper-2d", {"controller": "nmpc-ipopt"}), tmp_path / "x")
    assert not (tmp_path / "x").exists()


# ------------------------------------------------------------------------------ CLI, bench
def test_cli_export_c_and_bench_errors(tmp_path):
    """Bad input: exit status 2, one line on stderr naming the option, nothing written."""
    import sys

    for args, needle in [
        (["export-c", "--controller", "nmpc-ipopt", "--out", str(tmp_path / "a")],
         "controller: 'nmpc-ipopt'"),
        (["export-c", "--out", str(tmp_path / "b"), "--set", "R=-1"], "nmpc.R"),
        (["bench", "--mc-runs", "-1"], "--mc-runs"),
    ]:
        proc = subprocess.run([sys.executable, "-m", "rimless.cli", *args], capture_output=True,
                              text=True, check=False)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], proc.stderr
        assert proc.stdout == ""
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_bench_figures_and_ratios():
    """`rimless bench` measures every figure and each ratio is the quotient of its figures."""
    from rimless.experiments.bench import BenchSettings, run_bench

    res = run_bench(BenchSettings(native_repeats=2, python_repeats=1, ipopt_repeats=0,
                                  mc_runs=0, reference_seeds=0))
    upd = res["cgmres_update_us"]
    for k in ("native_loop", "python_controller", "python_solver"):
        assert upd[k]["n"] > 1000 and 0 < upd[k]["median"] <= upd[k]["p99"]
    walks = res["walk_20_steps_ms"]
    assert set(walks) == {"ozc/native", "ozc/python", "nmpc/native", "nmpc/python"}
    r = res["walk_ratios"]
    assert r["nmpc/python"]["nmpc/native"] == pytest.approx(
        walks["nmpc/python"] / walks["nmpc/native"])
    assert r["nmpc/python"]["nmpc/native"] > 1  # the native path is the fast one
    assert res["cgmres_update_ratios"]["python_controller"]["native_loop"] == pytest.approx(
        upd["python_controller"]["median"] / upd["native_loop"]["median"])
