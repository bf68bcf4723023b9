"""Gait analysis as physics: the passive rimless wheel's closed-form fixed point and multiplier,
the exact Jacobian against finite differences, a walk from a fixed point staying on it, the
return map equal to the simulators' step."""

import math

import numpy as np
import pytest

from rimless.gait.fixedpoint import find_fixed_point
from rimless.gait.returnmap import ReturnMap, analysis_config
from rimless.native.walk import program
from rimless.params import ParameterError, make_config
from rimless.status import Status

G, GAMMA = 9.81, 0.08
A = math.pi / 8  # half the inter-leg angle of 8 legs


def drake_wheel(slope: float = GAMMA, omega0: float = 1.5):
    """Drake's passive rimless wheel: point mass m = 1 on legs l = 1, g = 9.81, 8 legs."""
    return make_config("paper-2d", {
        "model": "rimless", "controller": "none", "robot.m1": 1.0, "robot.m2": 0.0,
        "robot.I1": 0.0, "robot.l1": 1.0, "robot.g": G, "ground.slope": slope,
        "sim.x0": (-A + slope, omega0)})


def analytic_omega() -> float:
    return 1.0 / math.tan(2 * A) * math.sqrt(4 * G * math.sin(A) * math.sin(GAMMA))


@pytest.fixture(scope="module")
def wheel_map():
    return ReturnMap(drake_wheel())


def test_passive_wheel_fixed_point_and_multiplier_are_the_closed_form(wheel_map):
    """omega* = cot(2a) sqrt(4 g/l sin a sin gamma), multiplier cos^2(2a), to 1e-9 by the exact
    Jacobian; finite differences reach the multiplier only to their truncation error."""
    fp = find_fixed_point(wheel_map)
    assert fp.status == "ok"
    assert abs(fp.x[1] - analytic_omega()) < 1e-9
    assert abs(fp.x[0] - (-A + GAMMA)) < 1e-12
    mult = np.sort(np.abs(fp.multipliers))[::-1]
    assert abs(mult[0] - math.cos(2 * A) ** 2) < 1e-9
    assert mult[1] < 1e-9  # the coordinate the section fixes
    fd = find_fixed_point(wheel_map, method="fd")
    fd_err = abs(np.max(np.abs(fd.multipliers)) - math.cos(2 * A) ** 2)
    ad_err = abs(mult[0] - math.cos(2 * A) ** 2)
    assert fd.method == "fd" and fd_err < 1e-6
    assert ad_err < fd_err  # the exact Jacobian is the better one


@pytest.mark.parametrize("controller", ["ozc", "nmpc"])
def test_exact_jacobian_agrees_with_central_differences(controller):
    rm = ReturnMap(make_config("paper-2d", {"controller": controller}))
    fp = find_fixed_point(rm)
    assert fp.status == "ok" and fp.residual < 1e-8
    J = rm.evaluate(fp.z).jacobian
    Jfd = rm.fd_jacobian(fp.z, step=1e-5)
    # plant rows and columns: where the closed loop's slow dynamics live
    n = rm.n_x
    np.testing.assert_allclose(J[:n, :n], Jfd[:n, :n], atol=2e-6 if controller == "ozc" else 1e-4)
    assert 0.0 < fp.spectral_radius < 1.0 and fp.speed > 0.5
    assert fp.specific_resistance > 0


def test_a_walk_from_the_fixed_point_stays_on_it(wheel_map):
    """The native walk started at the computed fixed point (controller memory included) returns
    to it after one step and after 50 to 1e-9: the map is the simulator's step."""
    for cfg in (drake_wheel(), make_config("paper-2d", {"controller": "ozc"}),
                make_config("paper-2d", {"controller": "nmpc"})):
        rm = wheel_map if cfg.model == "rimless" else ReturnMap(cfg)
        fp = find_fixed_point(rm)
        run_cfg = analysis_config(cfg).replace(**{"sim.x0": tuple(fp.x), "sim.steps": 50})
        traj = program(run_cfg).run(run_cfg, memory=fp.memory)
        assert traj.status == Status.OK and len(traj.impacts) == 50
        np.testing.assert_allclose(traj.impacts[0].x_plus, rm(fp.z)[:rm.n_x], rtol=0,
                                   atol=1e-12)
        assert np.max(np.abs(traj.impacts[-1].x_plus - fp.x)) < 1e-9


def test_below_the_threshold_slope_there_is_no_rolling_fixed_point():
    fp = find_fixed_point(drake_wheel(slope=0.002, omega0=0.3))
    assert fp.status == "not_found" and "stalled" in fp.message
    assert fp.to_json()["status"] == "not_found"


def test_basin_classifies_the_fixed_point_as_converged_and_a_slow_start_as_stalled():
    from rimless.gait.basin import CLASSES, basin_slice

    cfg = make_config("paper-2d", {"controller": "ozc"})
    fp = find_fixed_point(cfg)
    res = basin_slice(cfg, fp, axes=("dtheta1", "theta2"),
                      ranges=((0.05, fp.x[2]), (fp.x[1] - 0.1, fp.x[1])), n=(4, 3),
                      max_steps=60)
    assert res.cls.shape == (3, 4)
    assert CLASSES[res.cls[-1, -1]] == "converged"  # the corner at the fixed point itself
    assert res.steps[-1, -1] == 1  # early exit at the first touchdown
    assert CLASSES[res.cls[0, 0]] == "stalled"  # far too slow to vault over the stance leg
    assert set(res.cls.ravel()) <= set(range(len(CLASSES)))


def test_markov_chain_mfpt_agrees_with_monte_carlo_where_both_run():
    """The retuned OZC at sigma = 10 N m fails within tens of steps: the chain's MFPT on one
    coarse mesh is within 25% of the Monte Carlo estimate (censored walks through the sweep
    engine), and its first-passage values per step (work, distance, SR of whole walks) agree
    with the walks'."""
    from rimless.experiments.gait_study import mfpt_montecarlo
    from rimless.gait.mfpt import mfpt_markov

    cfg = make_config("paper-2d", {"controller": "ozc", "ozc.kp": 100.0, "ozc.kd": 15.0})
    fp = find_fixed_point(cfg)
    mc = mfpt_montecarlo(cfg, fp, 10.0, walks=300, workers=1)
    chain = mfpt_markov(cfg, fp, 10.0, radii=(1.0,), samples=40, workers=2)  # Gaussian kernel
    assert mc.detail["failures"] > 100 and mc.method == "montecarlo"
    # the coarse mesh's error at this sigma is of the order of its interval's width: 16.4
    # steps against the walks' 20.4 [18.2, 22.9] (inside the interval with the RK4 walks)
    assert abs(chain.mfpt_steps - mc.mfpt_steps) < 0.25 * mc.mfpt_steps, (chain.mfpt_steps,
                                                                         mc.interval)
    assert chain.to_json()["method"] == "markov" and chain.detail["mesh_size"] > 100
    assert chain.detail["kernel"] == "gaussian"
    # the first-passage values agree too: the SR of whole walks to failure (measured: 0.310
    # by Monte Carlo, 0.315 by the chain) and the work and distance per failure
    sr_mc, sr_ch = (r.detail["specific_resistance_whole_walks"] for r in (mc, chain))
    assert abs(sr_ch - sr_mc) < 0.05 * sr_mc, (sr_ch, sr_mc)
    # per step (a first-passage value is its step's mean times the MFPT, whose mesh error is
    # above): the work and the distance of a step agree to 5%
    for key in ("work_to_failure_J", "distance_to_failure_m"):
        per_ch, per_mc = chain.detail[key] / chain.mfpt_steps, mc.detail[key] / mc.mfpt_steps
        assert abs(per_ch - per_mc) < 0.05 * per_mc, (key, per_ch, per_mc)


def test_the_mesh_index_finds_the_nearest_key_while_the_mesh_grows():
    """Searches made for many keys at once and finished one at a time, with keys appended in
    between and the tree rebuilt every REBUILD keys, find what a search over every key finds
    (the nearest key, its distance)."""
    from rimless.gait.mfpt import MeshIndex

    rng = np.random.default_rng(3)
    keys = [rng.normal(size=3)]
    index = MeshIndex(keys)
    index.REBUILD = 7
    for _ in range(60):
        batch = rng.normal(size=(9, 3)) * 1.5
        found = index.query(batch)
        for r, key in enumerate(batch):
            d, j = index.resolve(found, r)
            dist = np.linalg.norm(np.array(keys) - key, axis=1)
            assert j == int(np.argmin(dist)) and d == pytest.approx(dist.min(), abs=1e-14)
            assert (d, j) == index.nearest(key)
            if d > 0.8:
                index.append(key)
        index.refresh()
    assert len(keys) > 100 and index.n > len(keys) - 8  # it grew, and the tree with it


def test_the_markov_chain_is_the_same_on_any_number_of_threads():
    """The mesh states' one-step walks run on threads ahead of the mesh's growth; each state's
    draws are its own, so one thread and two give the same chain to the bit."""
    from rimless.gait.mfpt import markov_chain

    cfg = make_config("paper-2d", {"controller": "ozc", "ozc.kp": 100.0, "ozc.kd": 15.0})
    fp = find_fixed_point(cfg)
    one, two = (markov_chain(cfg, fp, 8.0, radius=1.5, samples=12, kernel=k, workers=w)
                for k, w in (("gaussian", 1), ("gaussian", 2)))
    assert one.n_states == two.n_states > 20
    assert (one.Q != two.Q).nnz == 0 and np.array_equal(one.fail, two.fail)
    assert one.mfpt_steps == two.mfpt_steps and np.array_equal(one.work, two.work)


def test_monte_carlo_walks_until_its_interval_is_as_narrow_as_asked(tmp_path):
    """With rel_tol the walks after the pilot are added in rounds until the 95% interval's
    half-width is within rel_tol of the MFPT; the result is the fixed-size Monte Carlo of the
    same seeds, to the bit.  A pilot without a failure stops (not converged)."""
    from rimless.experiments import read_runs
    from rimless.experiments.gait_study import mfpt_montecarlo

    cfg = make_config("paper-2d", {"controller": "ozc", "ozc.kp": 100.0, "ozc.kd": 15.0})
    fp = find_fixed_point(cfg)
    mc = mfpt_montecarlo(cfg, fp, 10.0, walks=10, max_steps=200, workers=2, rel_tol=0.25,
                         out=tmp_path / "w")
    d = mc.detail
    assert d["converged"] and d["rel_half_width"] <= 0.25 and len(d["rounds"]) >= 2
    assert sum(d["rounds"]) == d["walks"] == len(read_runs(tmp_path / "w"))
    half = (mc.interval[1] - mc.interval[0]) / (2 * mc.mfpt_steps)
    assert half == pytest.approx(d["rel_half_width"]) and d["failures"] >= (1.96 / 0.25) ** 2
    fixed = mfpt_montecarlo(cfg, fp, 10.0, walks=d["walks"], max_steps=200, workers=1)
    assert (fixed.mfpt_steps, fixed.interval) == (mc.mfpt_steps, mc.interval)
    calm = mfpt_montecarlo(cfg, fp, 1.0, walks=4, max_steps=5, workers=1, rel_tol=0.05)
    assert calm.detail["failures"] == 0 and not calm.detail["converged"]
    assert calm.detail["rounds"] == [4] and calm.mfpt_steps == math.inf
    with pytest.raises(ParameterError, match="rel_tol"):
        mfpt_montecarlo(cfg, fp, 10.0, walks=4, rel_tol=1.5)


def test_monte_carlo_reports_the_first_passage_values_of_whole_walks(tmp_path):
    """Beside the MFPT, the work and distance per failure and the SR of all the walks together
    (failing walks in full): each is the sum over the stored rows, the walks' own metrics."""
    from rimless.experiments import read_runs
    from rimless.experiments.gait_study import mfpt_montecarlo

    cfg = make_config("paper-2d", {"controller": "ozc", "ozc.kp": 100.0, "ozc.kd": 15.0})
    fp = find_fixed_point(cfg)
    mc = mfpt_montecarlo(cfg, fp, 10.0, walks=8, max_steps=30, workers=1, out=tmp_path / "w")
    rows = read_runs(tmp_path / "w")
    d = mc.detail
    work = sum(r["mean_power_w"] * r["duration_s"] for r in rows)
    dist = sum(r["speed_mps"] * r["duration_s"] for r in rows)
    assert d["failures"] >= 1 and math.isclose(d["work_J"], work, rel_tol=1e-12)
    assert math.isclose(d["work_to_failure_J"], work / d["failures"], rel_tol=1e-12)
    assert math.isclose(d["distance_to_failure_m"], dist / d["failures"], rel_tol=1e-12)
    assert math.isclose(d["specific_resistance_whole_walks"], work / (3.0 * 9.8 * dist),
                        rel_tol=1e-12)  # M = m1 + m2 = 3 kg
    # each walk's own SR is its work over M g times its distance: the whole-walk SR is their
    # distance-weighted mean, inside their range
    if all(r["speed_mps"] > 0 for r in rows):
        srs = [r["specific_resistance"] for r in rows]
        assert min(srs) <= d["specific_resistance_whole_walks"] <= max(srs)


def test_gait_cli_contract_and_bad_options(tmp_path):
    import json
    import subprocess
    import sys

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "rimless.cli", "gait", *args],
                              capture_output=True, text=True)

    r = cli("fixed-point", "--controller", "ozc", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for k in ("status", "state", "multipliers", "spectral_radius", "speed_mps",
              "specific_resistance", "period_s", "method"):
        assert k in out
    assert out["status"] == "ok" and out["method"] == "ad" and len(out["state"]) == 4
    for args, field in ((("basin", "--out", str(tmp_path), "--axes", "dtheta1,knee"), "axes"),
                        (("basin", "--out", str(tmp_path), "--grid", "0"), "--grid"),
                        (("fixed-point", "--method", "newton"), "--method"),
                        (("mfpt", "--disturbance-std", "0"), "disturbance_std"),
                        (("mfpt", "--disturbance-std", "8", "--rel-tol", "0.05"), "--rel-tol"),
                        (("mfpt", "--disturbance-std", "8", "--method", "montecarlo",
                          "--rel-tol", "2"), "--rel-tol"),
                        (("mfpt", "--disturbance-std", "8", "--method", "montecarlo",
                          "--walks", "50", "--max-walks", "10"), "--max-walks")):
        r = cli(*args)
        assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_gait_report_writes_its_tables_figures_and_report(tmp_path):
    import json

    from rimless.experiments.gait_study import gait_report

    gait_report(tmp_path, sigmas=(10.0,), mc_sigmas=(10.0,), basin_grid=4, radii=(1.0,),
                samples=10, mc_walks=20, workers=1,
                controllers={"OZC retuned": {"controller": "ozc", "ozc.kp": 100.0,
                                             "ozc.kd": 15.0}})
    for name in ("report.md", "gait_report.json", "mfpt.csv", "basins.csv", "fig_basins.png",
                 "fig_mfpt.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    summary = json.loads((tmp_path / "gait_report.json").read_text())
    methods = {r["method"] for r in summary["mfpt"]}
    assert methods == {"markov", "montecarlo"}
    text = (tmp_path / "report.md").read_text()
    assert "OZC retuned" in text and "horizon at full length" in text
    assert "## Answers" in text and summary["answers"]["most_stable"] == "OZC retuned"
