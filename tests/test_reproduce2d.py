"""Contracts of `rimless reproduce 2d` and of the disturbance calibration."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from rimless.experiments.calibrate import calibrate
from rimless.experiments.reproduce2d import reproduce_2d
from rimless.experiments.spec import _known_controllers

PY = sys.executable


def test_calibration_finds_the_sigma_of_the_target_mean_sr(tmp_path):
    # 3-step walks: a cheap, monotone SR(sigma); the target is inside the grid's range
    cal = calibrate(out=tmp_path, seeds=[1000, 1001], target_sr=0.09, base={"sim.steps": 3},
                    sigma_grid=(0.0, 2.0, 4.0), controllers=("ozc",), tol=5e-4,
                    progress=False)
    assert cal.monotone
    assert 0.0 < cal.sigma < 4.0
    assert abs(cal.achieved_sr - 0.09) < 5e-4
    ozc = sorted((c["sigma"], c["sr_mean"]) for c in cal.curve if c["controller"] == "ozc")
    assert [s for s, _ in ozc] == sorted({0.0, 2.0, 4.0, cal.sigma})
    # the SR at the calibrated sigma sits between its neighbours on the curve
    i = [s for s, _ in ozc].index(cal.sigma)
    assert ozc[i - 1][1] <= ozc[i][1] <= ozc[i + 1][1]


def test_reproduce_2d_tiny_writes_every_file(tmp_path):
    out = tmp_path / "rep"
    res = reproduce_2d(out=out, seeds=2, steps=3, sigma=1.0, r_grid=(0.045, 0.1),
                       kp_grid=(1000.0, 5000.0), kd_grid=(90.0,), progress=False)
    has_nmpc = "nmpc" in _known_controllers()
    assert res.nmpc == has_nmpc and res.sigma == 1.0
    figs = ["fig02_ozc_torso", "fig03_ozc_torso_disturbed", "fig_gain_sweep"]
    if has_nmpc:
        figs += ["fig04_nmpc_torso", "fig05_nmpc_torso_disturbed", "fig06_sr_vs_R",
                 "fig07_speed_vs_R", "fig08_sr_vs_R_disturbed", "fig09_speed_vs_R_disturbed",
                 "fig10_comparison", "fig_paired"]
    for name in figs:
        assert (out / f"{name}.png").stat().st_size > 1000, name
        assert (out / f"{name}.csv").stat().st_size > 0, name
    for name in ["table4.csv", "table4.md", "report.md", "timings.json", "gain_sweep.json"]:
        assert (out / name).exists(), name
    rows = list(csv.DictReader((out / "table4.csv").open()))
    assert len(rows) == (8 if has_nmpc else 4)
    assert {r["quantity"] for r in rows} == {"SR", "speed_mps"}
    # the disturbed rows are means over both seeds; the undisturbed one is a single run
    dist = next(r for r in rows if r["row"].endswith("in disturbance") and r["quantity"] == "SR")
    assert dist["n"] == "2" and float(dist["ours_ci_lo"]) <= float(dist["ours"]) <= float(
        dist["ours_ci_hi"])
    report = (out / "report.md").read_text()
    assert "Table IV" in report and "reproduce" in report
    if has_nmpc:
        assert (out / "paired.csv").exists() and "sign test" in report
    # a re-run into the same directory reuses every stored run
    again = reproduce_2d(out=out, seeds=2, steps=3, sigma=1.0, r_grid=(0.045, 0.1),
                         kp_grid=(1000.0, 5000.0), kd_grid=(90.0,), progress=False)
    assert again.table == res.table


def test_gain_report_says_whether_the_best_gains_sit_on_the_grid_edge():
    from rimless.experiments.reproduce2d import _grid_position

    kp, kd = (25.0, 100.0, 5000.0), (5.0, 15.0, 90.0)
    assert "inside the grid" in _grid_position({"kp": 100.0, "kd": 15.0}, kp, kd)
    edge = _grid_position({"kp": 25.0, "kd": 90.0}, kp, kd)
    assert "edge" in edge and "lowest Kp" in edge and "highest Kd" in edge
    assert "Kp" not in _grid_position({"kp": 100.0, "kd": 5.0}, kp, kd).split("at its")[1]


@pytest.mark.parametrize("args", [["4d"], ["2d", "--seeds", "1"], ["2d", "--sigma", "-1"]])
def test_reproduce_bad_arguments_exit_2_with_one_line(tmp_path, args):
    r = subprocess.run([PY, "-m", "rimless.cli", "reproduce", *args, "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


