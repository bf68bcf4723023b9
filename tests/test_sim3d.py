"""The 3D robot in MuJoCo (Section 5): model laws, estimator, walking, rendering, CLI contract."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

import rimless.sim3d  # noqa: F401  (MUJOCO_GL before mujoco is imported)
from rimless.control import available_controllers
from rimless.experiments.paper3d import NMPC_3D_OVERRIDES
from rimless.params import ParameterError, make_config
from rimless.sim3d.builder import build_robot
from rimless.sim3d.loop import RULES_3D, run_walk3d
from rimless.sim3d.terrain import gaussian_field, make_terrain

mujoco = pytest.importorskip("mujoco")


def _cfg(**ov):
    return make_config("paper-3d", ov)


# ------------------------------------------------------------------------------ model and world
def test_masses_and_inertias_are_table_v():
    cfg = _cfg()
    r = cfg.robot
    rb = build_robot(cfg)
    m = rb.model
    assert m.body_mass[rb.wheel_body] == pytest.approx(r.m1)
    assert m.body_mass[rb.torso_body] == pytest.approx(r.m2)
    # wheel inertia about the hub axis (y) is I1; the torso's pitch inertia about its COM is I2
    assert m.body_inertia[rb.wheel_body][1] == pytest.approx(r.I1)
    assert m.body_inertia[rb.torso_body][1] == pytest.approx(r.I2)
    assert np.allclose(m.body_ipos[rb.torso_body], [0, 0, r.d])
    assert np.allclose(m.body_ipos[rb.wheel_body], 0.0)
    # only the foot spheres, the hub and the torso collide; two rims of n_legs feet
    colliding = [m.geom(i).name for i in range(m.ngeom)
                 if m.geom_contype[i] and i != rb.ground_geom]
    assert sum(n.startswith("foot") for n in colliding) == 2 * r.n_legs
    assert set(n for n in colliding if not n.startswith("foot")) == {"hub", "torso"}
    assert m.actuator_ctrlrange[rb.actuator].tolist() == [-cfg.mujoco.torque_limit,
                                                          cfg.mujoco.torque_limit]


def test_standing_spoke_puts_the_hub_l1_above_the_ground():
    """Spoke 0 vertical, at rest: after settling the hub is at l1 minus the contact's
    compliance (MuJoCo's soft contact under the robot's weight: well under a millimetre)."""
    from rimless.sim3d.loop import initial_state

    cfg = _cfg()
    rb = build_robot(cfg)
    d = mujoco.MjData(rb.model)
    initial_state(rb, d, np.zeros(4))
    for _ in range(200):  # hold the torso upright with a stiff hip
        d.ctrl[0] = -50 * d.qpos[rb.hip_joint_qpos] - 2 * d.qvel[rb.hip_joint_qvel]
        mujoco.mj_step(rb.model, d)
    assert d.qpos[2] == pytest.approx(cfg.robot.l1, abs=1e-3)


# ------------------------------------------------------------------------------ terrain laws
def test_gaussian_field_has_unit_rms_and_the_stated_correlation():
    rng = np.random.default_rng(0)
    dx, lc = 0.02, 0.2
    f = gaussian_field(rng, (400, 1200), dx, lc)
    assert f.std() == pytest.approx(1.0)
    # E[h(x) h(x + r)] = exp(-r^2 / lc^2): check at r = lc / 2 and lc along x
    for lag_m in (0.5 * lc, lc):
        k = int(round(lag_m / dx))
        rho = np.mean(f[:, :-k] * f[:, k:])
        assert rho == pytest.approx(math.exp(-(lag_m / lc) ** 2), abs=0.05)


def test_terrain_has_its_rms_and_a_flat_start_pad():
    cfg = _cfg(terrain="2", roughness_rms=0.004)
    t = make_terrain(cfg.mujoco)
    x = t.x0 + t.spacing * np.arange(t.heights.shape[1])
    assert np.all(t.heights[:, x < cfg.mujoco.start_pad] == 0.0)
    beyond = t.heights[:, x > cfg.mujoco.start_pad + 1.0]
    assert beyond.std() == pytest.approx(0.004, rel=0.05)
    assert t.length >= cfg.mujoco.terrain_length - t.spacing
    # same seed, same ground; another seed, another ground
    assert np.array_equal(make_terrain(cfg.mujoco).heights, t.heights)
    other = make_terrain(_cfg(terrain="seed:7", roughness_rms=0.004).mujoco)
    assert not np.array_equal(other.heights, t.heights)


def test_hills_have_the_stated_altitude_difference_on_a_level_start():
    """The paper's terrain tool at a maximum altitude of 0.6 m: the hills' highest and lowest
    points over the field differ by ``relief`` (before the start's blend), the start pad is
    level at height zero, the slopes are smooth (RMS ~ 0.06 rad at 4 m correlation), and the
    roughness on top is the terrain without hills plus the hills exactly."""
    from rimless.sim3d.terrain import hills

    cfg = _cfg(terrain="2", relief=0.6)
    t = make_terrain(cfg.mujoco)
    x = t.x0 + t.spacing * np.arange(t.heights.shape[1])
    assert np.all(t.heights[:, x < cfg.mujoco.start_pad] == 0.0)
    far = x > cfg.mujoco.start_pad + cfg.mujoco.relief_correlation
    h = hills(cfg.mujoco, 2, t.heights.shape, x)
    assert 0.45 <= float(np.ptp(h[:, far])) <= 0.6 + 1e-12
    assert float(np.ptp(h)) <= 0.6 + 1e-12
    gy, gx = np.gradient(h[:, far], t.spacing)
    assert 0.03 < float(np.sqrt(np.mean(gx ** 2 + gy ** 2) / 2)) < 0.09
    plain = make_terrain(_cfg(terrain="2").mujoco)
    assert np.array_equal(t.heights, plain.heights + h)
    # the walk on them starts level and finishes (OZC, 3 s), climbing or descending the hills
    traj = run_walk3d(make_config("paper-3d", {"terrain": "2", "relief": 0.6,
                                               "sim.duration": 3.0}))
    assert traj.status == "ok"


def test_terrain_names_are_checked():
    for bad in ("bumpy", "seed:-1", "4", "seed:"):
        with pytest.raises(ParameterError, match="mujoco.terrain"):
            _cfg(terrain=bad)
    assert _cfg(terrain=3).mujoco.terrain == "3"  # `--set terrain=3` parses as an integer


# ------------------------------------------------------------------------------ estimator
def test_estimator_matches_generalised_coordinates_between_impacts():
    """On flat ground (no roll, no yaw) theta1 = wheel pitch + k alpha of the spoke nearest the
    vertical (the lowest foot) and theta2 = wheel pitch + hip angle, from qpos; the rates from
    qvel; within 1e-6 rad."""
    cfg = _cfg(**{"sim.duration": 2.0})
    rb = build_robot(cfg)
    alpha = cfg.robot.inter_leg_angle
    rows = []

    def wrap(a):
        return (a + math.pi) % (2 * math.pi) - math.pi

    def check(d, step):
        qw, qy = d.qpos[3], d.qpos[5]
        psi = 2.0 * math.atan2(qy, qw)  # pure pitch about y
        th1 = min((wrap(psi + k * alpha) for k in range(cfg.robot.n_legs)), key=abs)
        th2 = wrap(psi + d.qpos[rb.hip_joint_qpos])
        rows.append((d.time, th1, th2, d.qvel[4], d.qvel[4] + d.qvel[rb.hip_joint_qvel]))

    traj = run_walk3d(cfg, robot=rb, on_step=check)
    assert traj.status == "ok"
    gc = np.array(rows)
    assert np.allclose(gc[:, 0], traj.t)
    t_imp = np.array([i.t for i in traj.impacts])
    away = np.array([np.min(np.abs(t - t_imp)) > 0.03 if len(t_imp) else True for t in traj.t])
    assert away.sum() > 0.5 * len(away)
    err = np.abs(traj.x[away] - gc[away, 1:])
    assert err.max() < 1e-6, err.max(axis=0)


# ------------------------------------------------------------------------------ walking
def test_flat_ozc_is_periodic_and_within_15_percent_of_2d():
    from rimless.sim import simulate

    cfg = _cfg(controller="ozc")
    traj = run_walk3d(cfg)
    assert traj.status == "ok"
    s3 = traj.summary()
    s2 = simulate(cfg).summary()
    # periodic: the last ten steps repeat (period and pre-impact rate)
    late = [i for i in traj.impacts if i.t > 10.0]
    periods = np.diff([i.t for i in late])
    rates = np.array([i.x_minus[2] for i in late])
    assert len(periods) >= 10
    assert np.std(periods[-10:]) < 0.01 * np.mean(periods[-10:])
    assert np.std(rates[-10:]) < 0.01 * np.abs(np.mean(rates[-10:]))
    rel = s3["speed_mps"] / s2["speed_mps"] - 1.0
    print(f"3D speed {s3['speed_mps']:.4f} m/s, 2D {s2['speed_mps']:.4f} m/s: {rel:+.1%}; "
          f"step 3D {s3['step_length_m']:.4f} m, 2D {s2['step_length_m']:.4f} m")
    assert abs(rel) < 0.15


def test_passive_torso_falls_and_says_so():
    traj = run_walk3d(_cfg(controller="none", **{"sim.duration": 5.0}))
    assert traj.status == "fell"
    assert traj.reason in {r.reason for r in RULES_3D if r.status == "fell"}
    assert traj.t[-1] < 5.0


def _nmpc_available() -> bool:
    return "nmpc" in available_controllers()


@pytest.mark.slow
@pytest.mark.parametrize("terrain", ["flat", "1", "2", "3"])
@pytest.mark.parametrize("controller", ["ozc", "nmpc"])
def test_both_controllers_walk_20_s(controller, terrain):
    if controller == "nmpc" and not _nmpc_available():
        pytest.skip("controller 'nmpc' is not registered (rimless.control.nmpc missing)")
    ov = dict(NMPC_3D_OVERRIDES) if controller == "nmpc" else {}
    traj = run_walk3d(_cfg(controller=controller, terrain=terrain, **ov))
    s = traj.summary()
    assert traj.status == "ok", traj.reason
    assert s["duration_s"] == pytest.approx(20.0)
    assert s["steps"] > 80
    assert s["speed_mps"] > 0.5


# ------------------------------------------------------------------------------ render, CLI
@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_render_has_the_expected_frame_count(tmp_path, suffix):
    import imageio.v3 as iio

    from rimless.sim3d.render import walk_and_render

    duration, fps = 0.8, 15.0
    path = tmp_path / f"walk{suffix}"
    traj = walk_and_render(_cfg(**{"sim.duration": duration}), path, fps=fps, width=160,
                           height=96)
    expected = round(duration * fps)
    assert traj.metadata["video_frames"] == expected
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == expected
    assert frames.shape[1:3] == (96, 160)
    assert not list(tmp_path.glob(".*tmp*"))


def test_cli_walk3d_json_and_errors(tmp_path):
    exe = [sys.executable, "-m", "rimless.cli"]
    res = subprocess.run([*exe, "walk3d", "--duration", "1", "--terrain", "1", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    for key in ("status", "steps", "duration_s", "speed_mps", "specific_resistance",
                "mean_power_w", "controller", "params", "impacts"):
        assert key in out
    assert out["params"]["mujoco"]["terrain"] == "1"
    for args, word in ((["--terrain", "bumpy"], "mujoco.terrain"),
                       (["--render", str(tmp_path / "x.avi")], "--render"),
                       (["--set", "nope=1"], "nope")):
        res = subprocess.run([*exe, "walk3d", "--duration", "0.1", *args],
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 2
        assert word in res.stderr and "Traceback" not in res.stderr
        assert res.stdout == ""


@pytest.mark.slow
def test_reproduce_3d_writes_tables_figures_and_report(tmp_path):
    from rimless.experiments.reproduce3d import reproduce_3d

    res = reproduce_3d(out=tmp_path, seeds=2, duration=1.0, progress=False)
    has_nmpc = "nmpc" in available_controllers()
    names = ["table8.md", "table9.md", "table10.md", "tables.csv", "report3d.md",
             "fig15_16_18_19_torso.png", "sr_vs_roughness.png", "sr_vs_roughness.csv",
             "sr_vs_control_period.png", "sr_vs_sensing_delay.png", "terrain_1.png",
             "fig17_ozc_comparison.png", "fig17_ozc_comparison.csv",
             "fig13_flat_stills.png", "fig14_terrain1_stills.png", "runs/runs.parquet",
             "link_fit.png", "link_fit.csv", "link_prediction.csv", "sr_vs_relief.png",
             "fig14_hills_stills.png", "terrain_hills.png"]
    if has_nmpc:
        names += ["fig21_24_input_weight.png", "fig20_nmpc_comparison.png"]
    for name in names:
        assert (tmp_path / name).stat().st_size > 0, name
    assert "| OZC | flat | 0.383 |" in (tmp_path / "table8.md").read_text()
    report = (tmp_path / "report3d.md").read_text()
    assert "Table VIII" in report and "fig17_ozc_comparison.png" in report
    assert "the link identified from one row" in report
    assert not list(tmp_path.glob(".*tmp*"))
    # the walks of the torso figures and the stills are sweep runs with their trajectories kept
    # (flat, terrain 1 and terrain 1 with hills, per studied controller)
    assert len(list((tmp_path / "walks" / "traj").glob("*.npz"))) == (6 if has_nmpc else 3)
    # a second call finds every run stored (resume by run id) and simulates none again
    from rimless.experiments.engine import read_runs

    n = len(read_runs(tmp_path / "runs"))
    assert n == res.analysis.n_runs
    n_link = len(read_runs(tmp_path / "link_fit"))
    if res.link.fit.delay is not None:
        n_link += len(read_runs(tmp_path / "link_predict"))
    assert res.n_runs == n + n_link
    again = reproduce_3d(out=tmp_path, seeds=2, duration=1.0, progress=False)
    assert len(read_runs(tmp_path / "runs")) == n
    subs = ("runs", "walks", "model2d", "link_fit") + (
        ("link_predict",) if res.link.fit.delay is not None else ())
    for sub in subs:
        sweep = json.loads((tmp_path / sub / "sweep.json").read_text())
        assert sweep["n_done"] == 0 and sweep["n_skipped"] == sweep["n_runs"], sub
    assert [{k: v for k, v in t.items() if k != "realtime_factor"} for t in again.tables] == \
        [{k: v for k, v in t.items() if k != "realtime_factor"} for t in res.tables]
