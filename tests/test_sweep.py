"""Contracts of the sweep engine: specs, ids, executors, crash safety, CRN, stats."""

from __future__ import annotations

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
from rimless.experiments.runner import TIMING_COLUMNS
from rimless.experiments.spec import runs_from_overrides
from rimless.experiments.stats import mean_ci, paired
from rimless.params import ParameterError, make_config
from rimless.sim import Trajectory, disturbance_sequence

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
        assert cfg.flat() == r.settings
        assert r.id == run_id(cfg.flat())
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
    assert rows[bad[0].id]["status"] == "error" and "torso" in rows[bad[0].id]["error"]


def test_resume_reruns_error_rows_and_keeps_each_id_once(tmp_path, monkeypatch):
    import rimless.experiments.runner as runner

    runs = runs_from_overrides([SHORT], [1, 2, 3, 4])
    real = runner._simulate

    def flaky(settings):  # seeds 2 and 3 raise, as a run hit by a transient failure would
        if settings["sim.seed"] in (2, 3):
            raise RuntimeError("transient failure")
        return real(settings)

    monkeypatch.setattr(runner, "_simulate", flaky)
    first = run_sweep(runs, tmp_path / "s", progress=False, batch_size=1)
    assert (first.n_done, first.n_failed) == (4, 2)
    monkeypatch.setattr(runner, "_simulate", real)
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
    from rimless.experiments.spec import _known_controllers

    other = "nmpc" if "nmpc" in _known_controllers() else "none"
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


# ------------------------------------------------------------------------------ executors
def test_serial_and_two_worker_local_cluster_give_the_same_rows(tmp_path):
    from rimless.experiments.spec import _known_controllers

    pts = [{**SHORT, "kp": kp} for kp in (4000.0, 5000.0)]
    if "nmpc" in _known_controllers():
        pts.append({**SHORT, "controller": "nmpc"})
    runs = runs_from_overrides(pts, [1, 2, 3, 4])
    a = run_sweep(runs, tmp_path / "serial", workers=1, progress=False)
    b = run_sweep(runs, tmp_path / "dask", workers=2, batch_size=2, progress=False)
    assert (a.executor, b.executor, b.workers) == ("serial", "dask-local", 2)
    ra, rb = read_runs(tmp_path / "serial"), read_runs(tmp_path / "dask")
    ids = sorted(r.id for r in runs)
    assert [r["id"] for r in ra] == ids and _ids(tmp_path / "dask" / "runs.parquet") == ids
    assert _strip(ra) == _strip(rb)
    assert all(r["status"] == "ok" for r in ra)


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
            if len(list((out / "parts").glob("*.parquet"))) >= 3:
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
