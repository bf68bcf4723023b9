"""Contracts of the sweep engine: specs, ids, executors, crash safety, CRN, stats."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from rimless.experiments import expand, parse_spec, read_runs, run_id, run_one, run_sweep
from rimless.experiments.engine import ResultStore, row_schema
from rimless.experiments.spec import runs_from_overrides
from rimless.experiments.stats import mean_ci, paired
from rimless.params import ParameterError, from_flat, make_config
from rimless.rows import TIMING_COLUMNS
from rimless.sim import Trajectory, disturbance_sequence
from rimless.simulators import SECTIONS_2D

PY = sys.executable
SHORT = {"sim.steps": 3, "disturbance_std": 1.0}


def _spec_text(steps: int = 3, kp=(4000.0, 5000.0), seeds: int = 4) -> str:
    return (f'name = "t"\nseeds = {{count = {seeds}, start = 1}}\n[base]\n"sim.steps" = {steps}\n'
            f'disturbance_std = 1.0\n[grid]\nkp = {list(kp)}\n')


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def _ids(path: Path) -> list[str]:
    return pq.read_table(path, columns=["id"]).column("id").to_pylist()


# ------------------------------------------------------------------------------ specs
def test_expansion_is_the_cartesian_product_with_ids_from_full_settings():
    spec = parse_spec({"base": {"sim": {"steps": 3}}, "grid": {"kp": [1.0, 2.0], "kd": [3.0,
                                                                                        4.0]},
                       "list": [{"controller": "ozc"}, {"controller": "none"}],
                       "seeds": {"count": 3, "start": 5}})
    runs = expand(spec)
    assert len(runs) == 2 * 2 * 2 * 3
    assert len({r.id for r in runs}) == len(runs)
    for r in runs:
        cfg = make_config("paper-2d", {k: v for k, v in r.settings.items()})
        assert cfg.flat(sections=SECTIONS_2D) == r.settings
        assert r.id == run_id(cfg.flat(sections=SECTIONS_2D))
        assert from_flat(r.settings) == cfg  # the sections a 2D run lacks are at defaults
    assert {r.seed for r in runs} == {5, 6, 7}
    # the id is a function of the settings, not of the spec that produced them
    again = runs_from_overrides([{"sim.steps": 3, "kp": 2.0, "kd": 4.0, "controller": "none"}],
                                [6])
    assert again[0].id in {r.id for r in runs}


@pytest.mark.parametrize(("text", "needle"), [
    ('[grid]\nkpp = [1.0]\n', "kpp"),
    ('[grid]\nkp = [-5.0]\n', "ozc.kp"),
    ('[grid]\nkp = []\n', "grid.kp"),
    ('[grid]\n', "empty grid"),
    ('[base]\ncontroller = "pid"\n', "controller"),
    ('seeds = []\n', "seeds"),
    ('simulator = "4d"\n', "simulator"),
])
def test_bad_spec_fails_before_any_run_with_one_line(tmp_path, text, needle):
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    out = tmp_path / "out"
    r = subprocess.run([PY, "-m", "rimless.cli", "sweep", str(spec), "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr
    assert not (out / "runs.parquet").exists()


def test_refuses_to_overwrite_without_resume(tmp_path):
    runs = runs_from_overrides([SHORT], [1])
    run_sweep(runs, tmp_path, progress=False)
    with pytest.raises(ParameterError, match="--resume"):
        run_sweep(runs, tmp_path, progress=False)


# ------------------------------------------------------------------------------ rows
def test_failing_run_is_an_error_row_and_the_sweep_goes_on(tmp_path):
    good = runs_from_overrides([SHORT], [1])
    bad = runs_from_overrides([{**SHORT, "model": "rimless"}], [1])  # OZC needs a torso
    res = run_sweep(good + bad, tmp_path, progress=False)
    rows = {r["id"]: r for r in read_runs(tmp_path)}
    assert res.n_done == 2 and res.n_failed == 1
    assert rows[good[0].id]["status"] == "ok"
    assert rows[bad[0].id]["status"] == "error" and "outputs to zero" in rows[bad[0].id]["error"]


def test_resume_reruns_error_rows_and_keeps_each_id_once(tmp_path, monkeypatch):
    import rimless.native.batch as batch2d

    runs = runs_from_overrides([SHORT], [1, 2, 3, 4])
    real = batch2d.simulate_2d

    def flaky(settings):  # seeds 2 and 3 raise, as a run hit by a transient failure would
        if settings["sim.seed"] in (2, 3):
            raise RuntimeError("transient failure")
        return real(settings)

    monkeypatch.setattr(batch2d, "simulate_2d", flaky)
    first = run_sweep(runs, tmp_path / "s", progress=False, batch_size=1)
    assert (first.n_done, first.n_failed) == (4, 2)
    monkeypatch.setattr(batch2d, "simulate_2d", real)
    again = run_sweep(runs, tmp_path / "s", resume=True, progress=False, batch_size=1)
    assert (again.n_skipped, again.n_done, again.n_failed) == (2, 2, 0)
    ids = _ids(tmp_path / "s" / "runs.parquet")
    assert len(ids) == len(set(ids)) == 4 and set(ids) == {r.id for r in runs}
    rows = read_runs(tmp_path / "s")
    assert all(r["status"] == "ok" and r["error"] is None for r in rows)
    fresh = run_sweep(runs, tmp_path / "fresh", progress=False)
    assert fresh.n_failed == 0 and _strip(rows) == _strip(read_runs(tmp_path / "fresh"))
    # nothing left to retry: a further resume runs nothing
    assert run_sweep(runs, tmp_path / "s", resume=True, progress=False).n_done == 0


def test_store_never_loses_or_duplicates_on_a_crash_between_merge_and_cleanup(tmp_path):
    runs = runs_from_overrides([SHORT], [1, 2, 3])
    rows = [run_one(r.settings, run_id=r.id) for r in runs]
    store = ResultStore(tmp_path, row_schema(list(runs[0].settings)))
    store.add(rows[:2])
    store.consolidate()
    # a crash after runs.parquet was replaced but before the parts were deleted: same rows twice
    store.add(rows[1:])
    store.add(rows[:1])
    assert sorted(r["id"] for r in read_runs(tmp_path)) == sorted(r.id for r in runs)
    assert store.existing_ids() == {r.id for r in runs}
    store.consolidate()
    assert sorted(_ids(tmp_path / "runs.parquet")) == sorted(r.id for r in runs)
    assert store.part_files() == []


def test_common_random_numbers_same_disturbance_for_both_controllers(tmp_path):
    other = "nmpc"
    seed, sigma = 7, 1.5
    over = {"sim.steps": 3, "disturbance_std": sigma}
    runs = runs_from_overrides([{**over, "controller": "ozc"}, {**over, "controller": other}],
                               [seed])
    for r in runs:
        run_one(r.settings, run_id=r.id, traj_dir=str(tmp_path))
    trajs = [Trajectory.load(tmp_path / f"{r.id}.npz") for r in runs]
    dt = runs[0].settings["sim.disturbance_dt"]
    seq = disturbance_sequence(seed, 2000, sigma, sigma)
    seen = []
    for tr in trajs:
        k = np.rint(tr.t / dt)
        on_grid = np.abs(tr.t - k * dt) < 1e-12
        # the row at a redraw time holds that sample's torque, whatever the controller
        np.testing.assert_array_equal(tr.w[on_grid], seq[k[on_grid].astype(int)])
        seen.append(set(k[on_grid].astype(int)))
    assert len(seen[0] & seen[1]) > 20
    assert np.any(seq[:20] != 0)


def test_sweep_cli_runs_a_3d_spec_in_mujoco(tmp_path):
    spec = tmp_path / "s3d.toml"
    spec.write_text('name = "s3d"\nsimulator = "3d"\n[base]\ncontroller = "ozc"\n'
                    '"sim.duration" = 1.0\n[grid]\nterrain = ["flat", "1"]\n')
    out = tmp_path / "out"
    r = subprocess.run([PY, "-m", "rimless.cli", "sweep", str(spec), "--out", str(out),
                        "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["executor"] == "serial" and summary["done"] == 2
    rows = read_runs(out)
    runs = expand(parse_spec({"simulator": "3d", "base": {"controller": "ozc",
                                                          "sim.duration": 1.0},
                              "grid": {"terrain": ["flat", "1"]}}))
    assert sorted(r["id"] for r in rows) == sorted(x.id for x in runs)
    for row in rows:
        assert row["status"] == "ok", row["error"]
        assert 0.05 < row["specific_resistance"] < 1.0
        # MuJoCo's columns: the 3D batch function ran, with the paper-3d preset by default
        assert row["roll_max_rad"] is not None and row["mujoco.terrain"] in ("flat", "1")
        assert row["robot.I2"] == make_config("paper-3d").robot.I2
    # the same settings in the 2D simulator are another run, with another id
    assert runs[0].id != run_id(runs[0].settings)


# ------------------------------------------------------------------------------ simulators
def test_runs_hold_only_the_sections_their_simulator_reads(monkeypatch, tmp_path):
    from rimless.params import MujocoParams
    from rimless.simulators import get_simulator

    spec2 = {"base": {"sim.steps": 3}, "grid": {"kp": [4000.0, 5000.0]}}
    spec3 = {"simulator": "3d", "base": {"sim.duration": 1.0}}
    runs2, runs3 = expand(parse_spec(spec2)), expand(parse_spec(spec3))
    assert not any(k.startswith("mujoco.") for r in runs2 for k in r.settings)
    assert sum(k.startswith("mujoco.") for k in runs3[0].settings) == len(
        dataclasses.fields(MujocoParams))
    assert get_simulator("2d").sections == SECTIONS_2D
    # a changed MuJoCo default leaves every 2D run id as it was, and changes the 3D ones
    defaults = MujocoParams.__init__.__kwdefaults__
    monkeypatch.setitem(defaults, "friction", defaults["friction"] + 0.25)
    assert [r.id for r in expand(parse_spec(spec2))] == [r.id for r in runs2]
    assert [r.id for r in expand(parse_spec(spec3))] != [r.id for r in runs3]
    # ... and the 2D rows have no MuJoCo column
    run_sweep(runs2[:1], tmp_path, progress=False)
    (row,) = read_runs(tmp_path)
    assert row["status"] == "ok" and not any(k.startswith("mujoco.") for k in row)


def test_a_setting_the_simulator_does_not_read_is_an_error():
    with pytest.raises(ParameterError, match=r"terrain: simulator '2d' does not read section "
                                             r"mujoco .*\(in grid terrain='1'\)"):
        expand(parse_spec({"grid": {"terrain": ["1"]}}))
    with pytest.raises(ParameterError, match="mujoco.friction: simulator '2d'"):
        expand(parse_spec({"base": {"mujoco": {"friction": 0.5}}}))
    assert expand(parse_spec({"simulator": "3d", "base": {"terrain": "1", "theta2d": 0.6}}))


def test_unknown_simulator_is_one_line_naming_the_registered_ones():
    from rimless.simulators import get_simulator

    with pytest.raises(ParameterError) as e:
        get_simulator("4d")
    assert str(e.value) == "simulator: '4d' is not one of '2d', '3d'"
    with pytest.raises(ParameterError, match="simulator: '4d'"):
        parse_spec({"simulator": "4d"})


def _echo_batch(batch, traj_dir=None):
    """A toy simulator: a 2D walk, with one more column."""
    from rimless.native.batch import run_batch2d

    return [{**row, "echo": row["id"][:4]} for row in run_batch2d(batch, traj_dir)]


def test_a_registered_simulator_runs_through_the_engine(monkeypatch, tmp_path):
    import rimless.simulators as simulators

    monkeypatch.setattr(simulators, "SIMULATORS", dict(simulators.SIMULATORS))
    entry = simulators.register_simulator("echo", _echo_batch, sections=["robot", "sim", "ozc"],
                                          preset="paper-2d", extra_columns={"echo": "str"})
    assert entry.sections == ("robot", "sim", "ozc")
    runs = expand(parse_spec({"simulator": "echo", "base": {"sim.steps": 3}}))
    assert {k.split(".")[0] for k in runs[0].settings if "." in k} == {"robot", "sim", "ozc"}
    assert runs[0].id == run_id(runs[0].settings, "echo") != run_id(runs[0].settings)
    run_sweep(runs, tmp_path, progress=False)
    (row,) = read_runs(tmp_path)
    assert row["status"] == "ok" and row["echo"] == row["id"][:4]
    for bad, needle in [({"sections": ["gui"]}, "section 'gui'"),
                        ({"preset": "paper-4d"}, "preset 'paper-4d'"),
                        ({"extra_columns": {"steps": "int"}}, "clashes"),
                        ({"extra_columns": {"x": "complex"}}, "kind 'complex'")]:
        kw = {"sections": ["sim"], "preset": "paper-2d", **bad}
        with pytest.raises(ParameterError, match=needle):
            simulators.register_simulator("bad", _echo_batch, **kw)


# ------------------------------------------------------------------------------ executors
def test_serial_and_two_worker_local_clusters_give_the_same_rows(tmp_path):
    """Native walks run on two threads of one in-process worker by default (they release the
    GIL) and on two worker processes when asked: the rows are the serial sweep's, bit for bit
    (the native program and its controllers shared between threads)."""
    pts = [{**SHORT, "kp": kp} for kp in (4000.0, 5000.0)]
    pts.append({**SHORT, "controller": "nmpc"})
    runs = runs_from_overrides(pts, [1, 2, 3, 4])
    a = run_sweep(runs, tmp_path / "serial", workers=1, progress=False)
    b = run_sweep(runs, tmp_path / "threads", workers=2, batch_size=2, progress=False)
    c = run_sweep(runs, tmp_path / "procs", workers=2, batch_size=2, progress=False,
                  threads=False)
    assert (a.executor, b.executor, b.workers) == ("serial", "dask-local-threads", 2)
    assert (c.executor, c.workers) == ("dask-local", 2)
    ra = read_runs(tmp_path / "serial")
    ids = sorted(r.id for r in runs)
    assert [r["id"] for r in ra] == ids and all(r["status"] == "ok" for r in ra)
    for name in ("threads", "procs"):
        assert _ids(tmp_path / name / "runs.parquet") == ids
        assert _strip(read_runs(tmp_path / name)) == _strip(ra), name


def test_threads_only_for_batches_that_release_the_gil(tmp_path, monkeypatch):
    """The 2D simulator says its batch releases the GIL only when every run is a batched
    native walk; a Python-path controller (IPOPT) or RIMLESS_NATIVE=0 keeps worker processes."""
    import rimless.simulators as simulators
    from rimless.native.batch import releases_gil_2d

    sim2d = simulators.get_simulator("2d")
    native = [r.settings for r in runs_from_overrides([{**SHORT, "controller": "nmpc"}], [1, 2])]
    ipopt = [r.settings for r in runs_from_overrides([{**SHORT, "controller": "nmpc-ipopt"}],
                                                     [1])]
    assert sim2d.releases_gil is releases_gil_2d
    assert releases_gil_2d(native) and not releases_gil_2d(native + ipopt)
    monkeypatch.setenv("RIMLESS_NATIVE", "0")
    assert not releases_gil_2d(native)


@pytest.fixture
def cluster():
    from distributed import Client, LocalCluster

    cl = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None)
    client = Client(cl)
    yield cl, client
    client.close()
    cl.close()


def test_killing_a_worker_mid_sweep_still_gives_every_run_once(tmp_path, cluster):
    cl, client = cluster
    pids = client.run(os.getpid)  # {worker address: pid}
    victim = sorted(pids.values())[0]
    runs = runs_from_overrides([{**SHORT, "kp": kp} for kp in (3000.0, 4000.0, 5000.0)],
                               list(range(1, 9)))
    killed = {}

    def kill_once(done: int, total: int, failed: int) -> None:
        if done >= 3 and not killed:
            os.kill(victim, signal.SIGKILL)
            killed["at"] = (done, total)

    res = run_sweep(runs, tmp_path, scheduler=cl.scheduler_address, batch_size=1,
                    progress=False, on_progress=kill_once)
    assert killed and killed["at"][0] < killed["at"][1]
    assert victim not in client.run(os.getpid).values()  # the worker really died
    ids = _ids(tmp_path / "runs.parquet")
    assert sorted(ids) == sorted(r.id for r in runs)  # each exactly once
    errors = [r["error"] for r in read_runs(tmp_path) if r["status"] != "ok"]
    assert res.n_failed == 0 and not errors, errors


def test_killed_sweep_resumes_without_loss_or_duplicate(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(_spec_text(steps=3, kp=(3000.0, 4000.0, 5000.0), seeds=8))
    out = tmp_path / "out"
    cmd = [PY, "-m", "rimless.cli", "sweep", str(spec), "--out", str(out), "--batch-size", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t_end = time.time() + 60
        while time.time() < t_end and proc.poll() is None:
            # whole parts only (a part being written is a dot file: .NAME.tmp.parquet)
            if len([p for p in (out / "parts").glob("*.parquet")
                    if not p.name.startswith(".")]) >= 3:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    partial = read_runs(out)
    n_all = 24
    assert 3 <= len(partial) < n_all
    r = subprocess.run(cmd + ["--resume", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["skipped"] == len(partial) and summary["done"] == n_all - len(partial)
    ids = _ids(out / "runs.parquet")
    assert len(ids) == len(set(ids)) == n_all
    assert set(ids) == {x.id for x in expand(parse_spec({
        "base": {"sim.steps": 3, "disturbance_std": 1.0},
        "grid": {"kp": [3000.0, 4000.0, 5000.0]}, "seeds": {"count": 8, "start": 1}}))}


# ------------------------------------------------------------------------------ stats
def test_mean_ci_is_the_t_interval():
    ci = mean_ci([1, 2, 3, 4, 5, None, float("nan")])
    assert ci.n == 5 and ci.mean == 3.0
    assert ci.hi - 3.0 == pytest.approx(2.7764451 * np.sqrt(2.5) / np.sqrt(5), rel=1e-6)
    assert np.isnan(mean_ci([1.0]).lo)


def test_t_interval_covers_the_true_mean_about_95_percent(rng):
    draws = [rng.normal(2.0, 3.0, 6) for _ in range(2000)]
    hits = sum(mean_ci(d).lo <= 2.0 <= mean_ci(d).hi for d in draws)
    assert 0.93 < hits / 2000 < 0.97


def test_paired_tests_see_a_consistent_shift():
    a = [0.15, 0.16, 0.14, 0.17, 0.15, 0.16]
    b = [x - 0.07 + 0.001 * i for i, x in enumerate(a)]
    p = paired(a, b)
    assert p.n == 6 and p.n_negative == 6 and p.n_positive == 0
    assert p.sign_pvalue == pytest.approx(2 / 2**6)
    assert p.diff.hi < 0 and p.t_pvalue < 1e-4
    q = paired([1.0, None, 3.0], [2.0, 5.0, None])  # unpaired seeds are dropped
    assert q.n == 1


@pytest.mark.parametrize("controller", ["nmpc-hybrid", "nmpc-track"])
def test_a_sweep_over_a_run_time_field_runs_each_value(tmp_path, controller):
    """The native batch builds one controller per value of the field (its cache keys on the
    controller's declared settings, not on its name): each row is its own single walk."""
    from rimless.sim import simulate

    spec = parse_spec({"name": "r", "seeds": [1],
                       "base": {"preset": "paper-2d", "controller": controller,
                                "sim": {"steps": 4}},
                       "grid": {"nmpc.R": [0.01, 0.2]}})
    run_sweep(expand(spec), tmp_path, workers=1, progress=False)
    rows = {r["nmpc.R"]: r["specific_resistance"] for r in read_runs(tmp_path)}
    assert rows[0.01] != rows[0.2]
    for R, sr in rows.items():
        cfg = make_config("paper-2d", {"controller": controller, "sim.steps": 4, "seed": 1,
                                       "nmpc.R": R})
        assert sr == simulate(cfg).summary()["specific_resistance"]
