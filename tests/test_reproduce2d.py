"""Contracts of `rimless reproduce 2d` and of the disturbance calibration."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest

from rimless.control import available_controllers
from rimless.experiments.calibrate import calibrate
from rimless.experiments.paper2d import grid_edges
from rimless.experiments.report2d import grid_position_text
from rimless.experiments.reproduce2d import reproduce_2d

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
                       kp_grid=(1000.0, 5000.0), kd_grid=(90.0,), progress=False,
                       frontier_walks=4, frontier_ozc=())
    has_nmpc = "nmpc" in available_controllers()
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
        # the efficiency-robustness section: the paper's three controllers at sigma = 8 N m
        assert "Efficiency against robustness" in report and "paper's claim" in report
        for name in ("frontier.csv", "frontier.json", "frontier.md", "fig_sr_mfpt.png"):
            assert (out / "frontier" / name).stat().st_size > 0, name
        pts = list(csv.DictReader((out / "frontier" / "frontier.csv").open()))
        assert len(pts) == 3 and all(p["paper"] == "True" and p["walks"] == "4" for p in pts)
    # the reference walks of Figs 2-5 are runs of the sweep engine with their trajectories kept
    walks = sorted((out / "sweeps" / "walks" / "traj").glob("*.npz"))
    assert len(walks) == (4 if has_nmpc else 2)
    # a re-run into the same directory reuses every stored run
    again = reproduce_2d(out=out, seeds=2, steps=3, sigma=1.0, r_grid=(0.045, 0.1),
                         kp_grid=(1000.0, 5000.0), kd_grid=(90.0,), progress=False,
                         frontier_walks=0)
    assert again.table == res.table


def test_gain_report_says_whether_the_best_gains_sit_on_the_grid_edge():
    kp, kd = (25.0, 100.0, 5000.0), (5.0, 15.0, 90.0)
    assert grid_edges(100.0, 15.0, kp, kd) == ()
    assert "inside the grid" in grid_position_text(grid_edges(100.0, 15.0, kp, kd))
    edge = grid_position_text(grid_edges(25.0, 90.0, kp, kd))
    assert "edge" in edge and "lowest Kp" in edge and "highest Kd" in edge
    assert grid_edges(100.0, 5.0, kp, kd) == ("lowest Kd",)
    assert "Kp" not in grid_position_text(grid_edges(100.0, 5.0, kp, kd)).split("at its")[1]


@pytest.mark.parametrize("args", [["4d"], ["2d", "--seeds", "1"], ["2d", "--sigma", "-1"],
                                  ["2d", "--frontier-walks", "1"]])
def test_reproduce_bad_arguments_exit_2_with_one_line(tmp_path, args):
    r = subprocess.run([PY, "-m", "rimless.cli", "reproduce", *args, "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr




# ------------------------------------------------------------------------------ analysis
def _row(sr=None, speed=0.75, rms=0.01, status="ok"):
    ok = status == "ok"
    return {"status": status, "specific_resistance": sr if ok else None,
            "speed_mps": speed if ok else None, "torso_rms_error_rad": rms if ok else None,
            "error": None if ok else "fell"}


def _synthetic():
    """Three seeds, R in {0.01, 0.045}, a 2 x 2 gain grid; every mean known by hand."""
    from rimless.experiments.paper2d import Setup2D

    setup = Setup2D(seeds=(1, 2, 3), steps=3, sigma=1.0, sigma_ratio=1.0, nmpc=True,
                    r_grid=(0.01, 0.045), table_r=(0.01, 0.045), r_ref=0.045,
                    kp_grid=(100.0, 5000.0), kd_grid=(15.0, 90.0))
    rows = {
        "ozc": {None: [_row(0.071, 0.757)]},
        "ozc_disturbed": {None: [_row(0.15, 0.70), _row(0.16, 0.72), _row(0.17, 0.74)]},
        "nmpc": {0.01: [_row(0.070, 0.74)], 0.045: [_row(0.080, 0.76)]},
        "nmpc_disturbed": {0.01: [_row(0.11), _row(0.12), _row(0.13)],
                           0.045: [_row(0.09, rms=0.05), _row(0.10, rms=0.05),
                                   _row(0.12, rms=0.05)]},
        "gains": {
            # the lowest SR of all, but one seed fell: left out of the search
            (100.0, 15.0): [_row(0.05), _row(0.05), _row(status="fell")],
            # the lowest SR among complete gain sets: the grid's lowest Kp, highest Kd
            (100.0, 90.0): [_row(0.07, rms=0.04), _row(0.08, rms=0.04), _row(0.09, rms=0.04)],
            (5000.0, 15.0): [_row(0.20, rms=0.002)] * 3,
            (5000.0, 90.0): [_row(0.15, rms=0.005), _row(0.16, rms=0.005),
                             _row(0.17, rms=0.005)],
        },
    }
    return setup, rows


def test_table4_has_the_means_intervals_and_verdicts_of_known_rows():
    from rimless.experiments.paper2d import PAPER_2D, table4

    setup, rows = _synthetic()
    t = table4(rows, setup)
    assert len(t.entries) == 8
    oz = t.get("ozc", "SR")
    assert oz.ours == pytest.approx(0.071) and oz.difference == pytest.approx(0.0)
    assert oz.n == oz.n_ok == 1 and oz.reproduces
    d = t.get("ozc_disturbed", "SR")
    half = 4.302652729911275 * 0.01 / 3 ** 0.5  # t(0.975, 2) s / sqrt(n)
    assert d.ours == pytest.approx(0.16)
    assert (d.ours_ci_lo, d.ours_ci_hi) == pytest.approx((0.16 - half, 0.16 + half))
    assert d.paper == PAPER_2D.ozc_disturbed[0] and d.reproduces  # 0.158 inside the CI
    sp = t.get("ozc_disturbed", "speed_mps")
    assert sp.ours == pytest.approx(0.72) and not sp.reproduces  # 0.806: 12% off
    nm = t.get("nmpc", "SR")  # range 0.070-0.080 overlaps the paper's 0.073-0.078
    assert (nm.ours_range_lo, nm.ours_range_hi) == pytest.approx((0.070, 0.080))
    assert nm.reproduces and nm.ours == pytest.approx(0.080)
    assert nm.paper_at_R == PAPER_2D.nmpc_at_r[0] and not nm.reproduces_at_R  # 5.3% off
    nd = t.get("nmpc_disturbed", "SR")
    assert nd.ours == pytest.approx(0.31 / 3) and nd.n_ok == 3
    assert (nd.ours_range_lo, nd.ours_range_hi) == pytest.approx((0.31 / 3, 0.12))


def test_gain_sweep_leaves_out_gain_sets_with_falls_and_finds_the_grid_edge():
    from rimless.experiments.paper2d import gain_sweep

    setup, rows = _synthetic()
    g = gain_sweep(rows, setup)
    assert g.excluded_labels == ("100/15",) and g.excluded_runs == 1
    assert (g.best.kp, g.best.kd) == (100.0, 90.0) and g.best.sr == pytest.approx(0.08)
    assert g.best_edges == ("lowest Kp", "highest Kd")
    assert g.paper_point.label == "5000/90" and g.paper_point.sr == pytest.approx(0.16)
    assert g.nmpc_ref.R == 0.045 and g.nmpc_ref.sr == pytest.approx(0.31 / 3)
    # NMPC - best OZC is +0.02, +0.02, +0.03: the best gains are lower at 95%
    assert g.best_vs_nmpc.diff.mean == pytest.approx(0.07 / 3) and g.verdict == "ozc_lower"
    assert g.best_vs_nmpc.n_positive == 3
    # the gap 0.16 - 0.1033 is closed by 0.16 - 0.08: 141%
    assert g.gap_closed == pytest.approx(0.08 / (0.16 - 0.31 / 3))
    assert g.tighter == pytest.approx(0.05 / 0.005)
    assert (g.matched.kp, g.matched.kd) == (100.0, 90.0)  # RMS 0.04 closest to 0.05


def test_paired_and_r_sweep_and_calibration_summary_of_known_rows():
    from rimless.experiments.calibrate import Calibration
    from rimless.experiments.paper2d import calibration_summary, paired_2d, r_sweep, trend

    setup, rows = _synthetic()
    p = paired_2d(rows, setup)
    assert p.diff_sr == pytest.approx((-0.06, -0.06, -0.05))
    assert p.sr.n_negative == 3 and p.sr.diff.mean == pytest.approx(-0.17 / 3)
    assert p.paper_diff_sr == pytest.approx(0.084 - 0.158)
    r = r_sweep(rows, setup)
    assert r.nominal.sr_trend == "increasing" and r.disturbed.sr_trend == "decreasing"
    assert r.no_walk == ()
    assert trend([1.0]) == "n/a" and trend([1.0, 2.0, 1.5]) == "not monotone"
    curve = [{"controller": c, "sigma": s, "sr_mean": m}
             for c, s, m in (("ozc", 0.0, 0.07), ("ozc", 1.0, 0.10), ("nmpc", 0.0, 0.072),
                             ("nmpc", 1.0, 0.08))]
    adv = [{"controller": "nmpc", "sigma": 0.0, "diff_mean": 0.002, "diff_lo": float("nan"),
            "diff_hi": float("nan"), "n": 1, "sign_pvalue": 1.0},
           {"controller": "nmpc", "sigma": 1.0, "diff_mean": -0.02, "diff_lo": -0.03,
            "diff_hi": -0.01, "n": 3, "sign_pvalue": 0.25}]
    cal = Calibration(sigma=1.0, ratio=1.0, target_sr=0.158, achieved_sr=0.1, achieved_ci=(
        0.09, 0.11), n_ok=3, seeds=[1000, 1001, 1002], monotone=True,
        evaluations=[{}, {}, {}], curve=curve, advantage=adv,
        settings={"sigma_grid": [0.0, 1.0]})
    c = calibration_summary(cal, rows, setup)
    assert c.refinements == 1 and c.holds == (1.0,) and c.not_holds == (0.0,) and c.grows
    assert c.evaluation_sr.mean == pytest.approx(0.16)


def test_report_is_rendered_from_the_analysis_and_computes_nothing(monkeypatch):
    import dataclasses

    import rimless.experiments.engine as engine
    import rimless.experiments.report2d as report2d
    import rimless.experiments.stats as stats
    import rimless.sim as sim
    from rimless.experiments.paper2d import analyse_2d

    setup, rows = _synthetic()
    a = analyse_2d(rows, setup)
    # a hand-made entry: the report prints the object's numbers, whatever they are
    e = a.table4.get("ozc_disturbed", "SR")
    e2 = dataclasses.replace(e, ours=0.4242, ours_ci_lo=0.4141, ours_ci_hi=0.4343)
    a = dataclasses.replace(a, table4=dataclasses.replace(
        a.table4, entries=tuple(e2 if x is e else x for x in a.table4.entries)))

    def forbidden(*args, **kwargs):
        raise AssertionError("the report must not compute statistics or run walks")

    for mod, name in ((stats, "mean_ci"), (stats, "paired"), (sim, "simulate"),
                      (engine, "sweep_rows"), (engine, "run_sweep")):
        monkeypatch.setattr(mod, name, forbidden)
    assert not hasattr(report2d, "mean_ci") and not hasattr(report2d, "paired")
    text = report2d.render_report(a, figures=["fig02_ozc_torso.png"],
                                  timings={"total_s": 1.5})
    assert isinstance(text, str)
    assert "0.424 [0.414, 0.434]" in text  # the hand-made entry
    assert "Kp = 100, Kd = 90" in text and "on the edge of the grid" in text
    assert "100/15" in text  # the excluded gain set
    assert "-0.0567 [" in text  # the paired difference
    assert "`fig02_ozc_torso.png`" in text and "wall time 1.5 s" in text
    md = report2d.table4_markdown(a.table4)
    assert "| Output-zeroing control in disturbance | 0.158 | 0.424 [0.414, 0.434] |" in md
