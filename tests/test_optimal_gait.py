"""Energy-optimal periodic gaits (rimless.optimal) checked as physical laws.

Every energy term is computed here on its own (the impact loss from the model's energy function
before and after the impact map, the potential energy from the world heights of hub and torso,
the work from the collocation polynomial), not taken from the optimiser's report.
"""

import json
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from rimless.model import build_model
from rimless.optimal import GaitSettings, optimal_gait, replay
from rimless.optimal.check import gait_with_checks
from rimless.optimal.collocation import torque_divergence
from rimless.params import make_config
from rimless.sim import simulate

SPEED = 0.7324  # about the paper-2d OZC walk's speed [m/s]


@pytest.fixture(scope="module")
def cfg():
    return make_config("paper-2d")


@pytest.fixture(scope="module")
def model(cfg):
    return build_model(cfg.model, cfg.robot, cfg.ground)


@pytest.fixture(scope="module")
def level(cfg):
    return gait_with_checks(cfg, GaitSettings(speed=SPEED), replay_steps=5)


@pytest.fixture(scope="module")
def slope_cfg():
    return make_config("paper-2d", {"ground.slope": 0.03})


@pytest.fixture(scope="module")
def downhill(slope_cfg):
    return gait_with_checks(slope_cfg, GaitSettings(speed=SPEED), replay_steps=0)


def signed_work(sol, per_interval=40):
    """int u1 (dtheta2 - dtheta1) dt by the trapezoidal rule on the collocation polynomial."""
    t, x, _ = sol.dense(per_interval)
    work = 0.0
    for k in range(sol.n_intervals):
        a = k * per_interval
        seg = slice(a, a + per_interval + 1)  # the next interval's first point closes it
        p = sol.u[k] * (x[seg, 3] - x[seg, 2])
        work += np.trapezoid(p, t[seg])
    return work


def impact_loss(model, x_minus):
    """Kinetic energy lost at the touchdown: T(x-) - T(x+), the model's energy function."""
    x_plus = model.impact(x_minus).x_plus
    return float(model.energy(x_minus)[0]) - float(model.energy(x_plus)[0])


def pe_released(model, sol):
    """M g z of hub and torso at the start of the step minus at the start of the next step (the
    stance foot moved to the front foot)."""
    r = model.robot
    x_minus = sol.x[-1]
    shift = np.asarray(model.front_foot(x_minus[:2])).ravel()
    x_plus = model.impact(x_minus).x_plus

    def pe(q, foot):
        hub = foot + np.asarray(model.hub(q)).ravel()
        torso = foot + np.asarray(model.torso_com(q)).ravel()
        return r.m1 * r.g * hub[1] + r.m2 * r.g * torso[1]

    return pe(sol.x[0, :2], np.zeros(2)) - pe(x_plus[:2], shift)


def test_net_work_equals_impact_loss_on_level_ground(level, model):
    sol = level.solution
    assert sol.ok, sol.solver_status
    loss = impact_loss(model, sol.x[-1])
    assert loss > 0.1  # J: a real impact, not a degenerate gait
    assert abs(pe_released(model, sol)) < 1e-9
    assert signed_work(sol) == pytest.approx(loss, rel=1e-6)


def test_net_work_equals_impact_loss_minus_pe_on_a_slope(downhill, model, slope_cfg):
    sol = downhill.solution
    assert sol.ok, sol.solver_status
    m = build_model(slope_cfg.model, slope_cfg.robot, slope_cfg.ground)
    loss, pe = impact_loss(m, sol.x[-1]), pe_released(m, sol)
    assert pe > 0.05  # downhill: gravity pays part of the loss
    assert signed_work(sol) == pytest.approx(loss - pe, rel=1e-6, abs=1e-8)


def test_sr_bounds_the_loss_with_equality_without_negative_work(level, downhill, model,
                                                                  slope_cfg):
    for ck, m in ((level, model),
                  (downhill, build_model(slope_cfg.model, slope_cfg.robot, slope_cfg.ground))):
        sol = ck.solution
        mgL = sol.total_mass * sol.g * sol.step_length
        net = signed_work(sol)
        loss = impact_loss(m, sol.x[-1]) - pe_released(m, sol)
        assert sol.specific_resistance * mgL >= loss - 1e-9
        # |p| = p + 2 max(-p, 0): the gap is twice the negative work
        assert sol.specific_resistance * mgL == pytest.approx(
            net + 2 * sol.negative_work(), rel=1e-6)
    # level ground at the paper speed brakes a little; downhill at the same speed does not
    assert level.solution.negative_work() > 1e-3
    sol = downhill.solution
    assert sol.negative_work() < 1e-6
    assert sol.specific_resistance * sol.total_mass * sol.g * sol.step_length == pytest.approx(
        signed_work(sol), rel=1e-5)


def test_collocation_periodicity_and_bounds(level, model):
    sol, hist = level.solution, level.mesh
    s = sol.settings
    assert sol.max_defect < 1e-8
    assert sol.periodicity_error < 1e-9
    assert abs(sol.guard_end) < 1e-9
    # independent periodicity: the model's impact of the end state is the start state
    assert np.max(np.abs(model.impact(sol.x[-1]).x_plus - sol.x[0])) < 1e-8
    assert sol.speed == pytest.approx(SPEED, rel=1e-9)
    assert sol.step_length / sol.period == pytest.approx(SPEED, rel=1e-9)
    assert np.max(np.abs(sol.u)) <= s.torque_limit + 1e-6
    assert s.torso_bounds[0] - 1e-9 <= sol.x[:, 1].min() <= sol.x[:, 1].max() \
        <= s.torso_bounds[1] + 1e-9
    assert hist.converged and hist.rel_change < 5e-3 and sol.n_intervals >= 80
    assert hist.intervals == [20 * 2 ** k for k in range(len(hist.intervals))]
    # the bound holds the peak on every mesh: the refinement's verdict is an optimum
    assert hist.status == "ok" and hist.reason == ""
    assert hist.max_torque[-1] == pytest.approx(s.torque_limit, rel=1e-3)


def test_replay_in_the_hybrid_simulator_reproduces_the_orbit(level):
    sol, o, c = level.solution, level.replay_open, level.replay_closed
    assert o.status == "ok" and o.steps == 1
    assert o.periodicity_error < 1e-6
    assert o.specific_resistance == pytest.approx(sol.specific_resistance, rel=1e-4)
    assert o.speed == pytest.approx(sol.speed, rel=1e-6)
    assert c.status == "ok" and c.steps == 5 and c.drift < 1e-6
    assert c.specific_resistance == pytest.approx(sol.specific_resistance, rel=1e-4)


def test_open_loop_replay_of_a_perturbed_start_does_not_stay_periodic(cfg, level):
    """The replay measures something: a start 1e-3 rad/s off leaves the orbit."""
    sol = level.solution
    x = sol.x.copy()
    x[0, 3] += 1e-3
    r = replay(cfg, replace(sol, x=x), steps=1)
    assert r.periodicity_error > 1e-5


def test_optimum_is_below_ozc_at_the_same_speed(cfg):
    traj = simulate(cfg.replace(**{"sim.steps": 40}))
    imp = traj.impacts
    a, b = imp[-11].index + 1, imp[-1].index
    speed = (traj.hub[b, 0] - traj.hub[a, 0]) / (traj.t[b] - traj.t[a])
    mg = cfg.robot.total_mass * cfg.robot.g
    sr_ozc = (traj.work[b] - traj.work[a]) / (mg * (traj.hub[b, 0] - traj.hub[a, 0]))
    peak = float(np.max(np.abs(traj.u[a:b + 1])))
    limit = 20.0
    assert peak < limit  # the bound does not hold OZC's own torques
    sol, _ = optimal_gait(cfg, GaitSettings(speed=float(speed), torque_limit=limit))
    assert sol.ok, sol.solver_status
    assert sol.specific_resistance < sr_ozc
    assert sr_ozc / sol.specific_resistance > 1.05  # OZC's cycle is measurably above it


def test_second_start_from_nmpc_reaches_the_same_optimum(cfg, level):
    sol, _ = optimal_gait(cfg, GaitSettings(speed=SPEED), start="nmpc")
    assert sol.ok
    assert sol.specific_resistance == pytest.approx(level.solution.specific_resistance,
                                                    rel=1e-5)


def test_infeasible_requests_are_reported_not_raised(cfg, level):
    sol, hist = optimal_gait(cfg, GaitSettings(speed=5.0))
    assert sol.status == "infeasible" and sol.solver_status
    assert not hist.converged
    sol, _ = optimal_gait(cfg, GaitSettings(speed=SPEED, torso_bounds=(0.5, 0.2)))
    assert sol.status == "infeasible" and "torso bounds" in sol.solver_status
    # the free-speed optimum is no worse than the optimum at any fixed speed
    free, _ = optimal_gait(cfg, GaitSettings(speed=None))
    assert free.ok and free.specific_resistance <= level.solution.specific_resistance


def test_torque_divergence_criterion():
    """The peak growth exponent over the last two refinements, on the measured numbers."""
    h = [0.0209, 0.01045, 0.005225, 0.0026125]  # paper speed, 20/40/80/160 intervals
    impulse = [14.05, 27.38, 38.41, 75.92]  # max|u1| [N m] without a bound
    why = torque_divergence(h, impulse, None)
    assert why.startswith("the torque peak max|u1| grew 27.4 -> 38.4 -> 75.9 N m")
    assert "h^-0.74" in why and "no minimiser" in why and "--torque-limit" in why
    # the same peaks under a 100 N m bound that they have not reached: not converged either
    assert "below the 100 N m bound" in torque_divergence(h, impulse, 100.0)
    # a bound held on the finest mesh, a settled peak, a single 1.4x step: no divergence
    assert torque_divergence(h, [14.1, 27.4, 30.0, 30.0], 30.0) == ""
    assert torque_divergence(h, [9.0, 9.8, 10.0, 10.02], None) == ""
    assert torque_divergence(h[1:3], impulse[1:3], None) == ""
    assert torque_divergence(h[:1], impulse[:1], None) == ""


def test_without_a_torque_bound_the_refinement_reports_no_minimiser(cfg):
    """Coarse meshes (10, 20, 40): without a bound the peak runs away with the mesh while SR
    creeps; with the 10 N m bound on the same meshes the peak sits at the bound."""
    kw = {"min_intervals": 40, "max_intervals": 40}
    sol, hist = optimal_gait(cfg, GaitSettings(speed=SPEED, torque_limit=None, n_intervals=10),
                             **kw)
    assert sol.ok and hist.intervals == [10, 20, 40]
    assert hist.status == "unbounded" and not hist.converged
    assert hist.max_torque[-1] > 2 * hist.max_torque[0]  # h quartered, peak more than doubled
    assert "torque peak" in hist.reason and "no minimiser" in hist.reason
    assert hist.as_dict()["reason"] == hist.reason
    sol, hist = optimal_gait(cfg, GaitSettings(speed=SPEED, torque_limit=10.0, n_intervals=10),
                             **kw)
    assert sol.ok and hist.status == "ok" and hist.reason == ""
    assert hist.max_torque[-1] == pytest.approx(10.0, rel=1e-3)


# ------------------------------------------------------------------------------ CLI
def invoke(*args):
    import typer
    from typer.testing import CliRunner

    import rimless.cli as cli

    def entry():
        sys.argv = ["rimless", *args]
        cli.main()

    t = typer.Typer()
    t.command()(entry)
    return CliRunner().invoke(t, [])


def test_cli_json_contract(tmp_path):
    r = invoke("optimal-gait", "--speed", "0.7", "--replay-steps", "2", "--json",
               "--out", str(tmp_path))
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["status"] == "ok" and out["reason"] is None
    assert out["mesh"]["status"] == "ok" and out["mesh"]["converged"]
    assert out["speed_mps"] == pytest.approx(0.7, rel=1e-9)
    for key in ("specific_resistance", "period_s", "step_length_m"):
        assert out[key] > 0
    assert out["step_length_m"] / out["period_s"] == pytest.approx(0.7, rel=1e-9)
    assert out["replay"]["periodicity_error"] < 1e-6
    # |p| integrated at the collocation points vs the simulator's integral of |p|: they differ
    # where p changes sign inside an interval (a few 1e-4 at N = 160)
    assert abs(out["replay"]["sr_rel_diff"]) < 1e-3
    assert out["mesh"]["intervals"] >= 80 and out["mesh"]["rel_change"] < 5e-3
    for name in ("gait.csv", "gait.npz", "gait.json", "fig_optimal_gait.png"):
        assert (tmp_path / name).stat().st_size > 100
    assert json.loads((tmp_path / "gait.json").read_text())["status"] == "ok"


def test_cli_infeasible_speed_exits_zero():
    r = invoke("optimal-gait", "--speed", "5", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["status"] == "infeasible" and out["solver_status"]
    assert out["specific_resistance"] is None


def test_cli_without_a_torque_bound_is_not_an_optimum_exit_1():
    """`--torque-limit 0` at the paper speed: SR changes by < 0.5% from one mesh to the next,
    but the torque peak grows like 1/h, so the run says "unbounded" and exits 1 (JSON still on
    stdout).  From the default start (a simulated walk) the peak's growth shows at 80
    intervals (14.1, 19.7, 54.2 N m at 20, 40, 80); from the RK4 walk's start it showed at
    160."""
    r = invoke("optimal-gait", "--torque-limit", "0", "--replay-steps", "0", "--json")
    assert r.exit_code == 1, r.output
    out = json.loads(r.stdout)
    assert out["status"] == "unbounded" and out["torque_limit_nm"] is None
    mesh = out["mesh"]
    assert not mesh["converged"] and mesh["rel_change"] < 5e-3  # the SR test alone was fooled
    peaks = [m["max_abs_torque_nm"] for m in mesh["history"]]
    intervals = [m["intervals"] for m in mesh["history"]]
    assert intervals[:3] == [20, 40, 80] and intervals == [20 * 2 ** k for k in
                                                           range(len(intervals))]
    assert peaks[-1] > 1.5 * peaks[-2] and peaks[-1] > 50
    assert "torque peak" in out["reason"] and "no minimiser" in out["reason"]
    assert out["reason"] in r.stderr and "Traceback" not in r.output


@pytest.mark.parametrize("args,needle", [
    (["--torque-limit", "-1"], "--torque-limit"),
    (["--start", "pid"], "--start"),
    (["--speed", "abc"], "--speed"),
    (["--speed", "-0.5"], "--speed"),
    (["--set", "robot.g=0"], "robot.g"),
    (["frontier", "--out", "x", "--speed-step", "0"], "--speed-step"),
])
def test_cli_bad_options_one_line_exit_2(args, needle):
    r = invoke("optimal-gait", *args)
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.output


def test_cli_help():
    env = {**os.environ, "COLUMNS": "200"}
    for cmd in (["optimal-gait", "--help"], ["optimal-gait", "frontier", "--help"]):
        r = subprocess.run([sys.executable, "-m", "rimless.cli", *cmd], capture_output=True,
                           text=True, timeout=120, env=env)
        assert r.returncode == 0, r.stderr
        assert "--torque-limit" in r.stdout and "[N m]" in r.stdout


@pytest.mark.slow
def test_small_frontier_study(cfg, tmp_path):
    from rimless.experiments.optimal_report import frontier_study, write_frontier

    st = frontier_study(cfg, speeds=(0.6, 0.7), ozc_theta2d=(0.3,), nmpc_r=(), seeds=(),
                        torque_limits=(10.0,), nmpc=False)
    files = write_frontier(tmp_path, st)
    assert [p.status for p in st.curve] == ["ok", "ok"]
    assert st.curve[0].sr_min < st.curve[1].sr_min  # faster costs more
    (ozc,) = st.controllers
    assert ozc.sr > ozc.sr_min > 0
    for f in ("frontier.csv", "controllers.csv", "report.md", "fig_frontier.png"):
        assert f in files and (tmp_path / f).stat().st_size > 100
    assert "SR_min at the paper's walking speed" in (tmp_path / "report.md").read_text()


def test_reference_for_the_reproduce_report(cfg, level, tmp_path):
    """The section `rimless reproduce 2d` adds: SR_min at the paper speed and ratios to it."""
    from rimless.experiments.optimal_report import (
        OptimalReference,
        optimal_reference,
        reference_section,
        write_reference,
    )

    sr_ozc = 0.0773
    ref = optimal_reference(cfg, SPEED, [("OZC", sr_ozc, SPEED)])
    assert ref.status == "ok"
    assert ref.sr_min == pytest.approx(level.solution.specific_resistance, rel=1e-5)
    (row,) = ref.rows
    assert row["ratio"] == pytest.approx(sr_ozc / ref.sr_min)
    assert row["sr_min_own_speed"] == pytest.approx(ref.sr_min, rel=1e-5)
    write_reference(tmp_path, ref, inputs={"x": 1})
    back = OptimalReference.from_dict(json.loads((tmp_path / "optimal_reference.json")
                                                 .read_text()))
    assert back.sr_min == ref.sr_min and back.rows[0]["ratio"] == row["ratio"]
    text = "\n".join(reference_section(back))
    assert f"**{ref.sr_min:.4f}**" in text and f"{row['ratio']:.2f}" in text


# ------------------------------------------------------------------------------ NMPC tracking
def test_nmpc_track_with_a_constant_reference_is_the_papers_nmpc(model):
    from rimless.control.nmpc_track import NMPCTrackController, constant_reference

    c = make_config("paper-2d", {"controller": "nmpc", "sim.steps": 3})
    a = simulate(c)
    b = simulate(c, controller=NMPCTrackController(model, c.nmpc,
                                                   constant_reference(c.nmpc.theta2d)))
    assert a.x.shape == b.x.shape
    assert np.max(np.abs(a.x - b.x)) < 1e-9 and np.max(np.abs(a.u - b.u)) < 1e-9


@pytest.mark.slow
def test_tracking_study_is_paired_and_tracks_the_reference(cfg):
    from rimless.optimal.tracking import tracking_study

    st = tracking_study(cfg, sigma=1.0, seeds=(1, 2), reference_speed=SPEED,
                        frontier_speeds=(0.55, 0.65, 0.75, 0.85))
    assert st.fit_error < 0.02
    assert st.n_ok == {"constant": 2, "tracking": 2, "paired": 2}
    assert [r["seed"] for r in st.rows] == [1, 2]
    # the reference's lower mean torso angle slows the walk (the measured effect)
    assert st.paired["speed"].mean < 0 and st.paired["speed"].n == 2
    for r in st.rows:
        assert r["constant_sr"] > r["constant_sr_min"] > 0
        assert r["tracking_sr"] > r["tracking_sr_min"] > 0
