"""``rimless gait tune``: CMA-ES for efficiency and robustness together, verified on fresh
walks."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from rimless.experiments.robust_tune import PENALTY, VERIFY_SEED0, score


def test_the_score_prefers_a_longer_mfpt_and_punishes_an_sr_over_the_target():
    assert score(0.20, 80.0, 0.21) < score(0.20, 40.0, 0.21)  # longer MFPT: better
    assert score(0.20, 40.0, 0.21) == score(0.10, 40.0, 0.21)  # below the target: SR is free
    over = score(0.2121, 80.0, 0.21)  # 1% over the target
    assert over == pytest.approx(-math.log(80.0) + PENALTY * 0.01)
    assert score(None, 80.0, 0.21) == math.inf and score(0.2, 0.0, 0.21) == math.inf


def test_the_reverse_score_prefers_a_lower_sr_and_punishes_an_mfpt_short_of_the_target():
    from rimless.experiments.robust_tune import PENALTY_MFPT, feasible

    rev = {"objective": "sr", "mfpt_min": 80.0}
    assert score(0.19, 100.0, 0.21, **rev) < score(0.20, 100.0, 0.21, **rev)  # lower SR
    assert score(0.20, 100.0, 0.21, **rev) == score(0.20, 1e4, 0.21, **rev)  # MFPT above: free
    short = score(0.20, 72.0, 0.21, **rev)  # 10% short of the target
    assert short == pytest.approx(math.log(0.20) + PENALTY_MFPT * math.log(80.0 / 72.0))
    assert feasible(0.5, 80.0, 0.21, **rev) and not feasible(0.1, 79.0, 0.21, **rev)
    assert feasible(0.21, 1.0, 0.21) and not feasible(0.211, 1e9, 0.21)
    assert score(0.0, 100.0, 0.21, **rev) == math.inf


def test_cli_tune_searches_then_verifies_on_fresh_seeds(tmp_path):
    """A tiny search (one generation of three) writes its files; the JSON's verification is
    the paper's three controllers and the best candidate on fresh seeds, and its verdict is
    the dominance rule's on those walks."""
    out = tmp_path / "t"
    r = subprocess.run([sys.executable, "-m", "rimless.cli", "gait", "tune", "--out", str(out),
                        "--generations", "1", "--popsize", "3", "--walks", "4",
                        "--max-steps", "20", "--verify-walks", "4", "--workers", "1",
                        "--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(r.stdout)
    assert d["family"] == "ozc" and d["evaluations"] == 3 and d["method"] == "montecarlo"
    pts = d["verified"]["points"]
    assert d["verified"]["seed0"] == VERIFY_SEED0 > 1000 and len(pts) == 4
    assert sum(p["paper"] for p in pts) == 3 and all(p["walks"] == 4 for p in pts)
    tuned = next(p for p in pts if not p["paper"])
    assert tuned["label"] == "tuned " + d["best_in_search"]["label"]
    assert d["verdict"]["tuned"]["label"] == tuned["label"]
    assert d["verdict"]["dominates"] == (d["verdict"]["found"] == tuned["label"])
    # the target is the paper's lowest SR on the tuning seeds
    assert d["targets"]["sr_max"] > 0 and d["best_in_search"]["feasible"] == (
        d["best_in_search"]["sr"] <= d["targets"]["sr_max"])
    for name in ("tune.json", "tune.md", "history.csv", "verified/frontier.csv",
                 "verified/fig_sr_mfpt.png"):
        assert (out / name).stat().st_size > 0, name
    assert "Verification" in (out / "tune.md").read_text()
    # every candidate's row is its own: the label, the parameters and the walks agree
    import csv

    rows = list(csv.DictReader((out / "history.csv").open()))
    assert len(rows) == 3
    for row in rows:
        assert row["label"] == f"OZC kp {float(row['kp']):.4g} kd {float(row['kd']):.4g}"
        if row["status"] == "ok":
            assert int(row["failures"]) <= 4 and float(row["sr"]) > 0


@pytest.mark.parametrize(("args", "field"), [
    (["--family", "pid"], "--family"), (["--walks", "1"], "--walks"),
    (["--generations", "0"], "--generations"), (["--sigma", "0"], "--sigma"),
    (["--objective", "speed"], "--objective"),
    (["--set", "sim.integrator=euler"], "sim.integrator")])
def test_cli_tune_refuses_bad_input_in_one_line(tmp_path, args, field):
    r = subprocess.run([sys.executable, "-m", "rimless.cli", "gait", "tune", "--out",
                        str(tmp_path / "t"), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "t").exists()


def test_the_torso_family_searches_the_angle_the_law_holds():
    """``ozc-torso`` tunes theta2d with the gains: a candidate's configuration holds its torso
    angle, and the angle is a lever the gains are not: leaning further forward walks faster,
    at a higher undisturbed SR (measured, Kp 116.8, Kd 11.72, at 0.877 and 0.35 rad: 0.2226
    against 0.4185 s per step, 1.24 against 0.72 m/s, SR 0.167 against 0.074). It is the paper
    robot's family only, refused in one line for another preset."""
    from rimless.experiments.robust_tune import FAMILIES, STARTS, _overrides, check_settings
    from rimless.gait.fixedpoint import find_fixed_point
    from rimless.native import simulate_native
    from rimless.params import ParameterError, make_config

    assert [n for n, _, _ in FAMILIES["ozc-torso"]] == ["kp", "kd", "theta2d"]
    assert STARTS["ozc-torso"] == (100.0, 15.0, make_config("paper-2d").ozc.theta2d)
    ov = _overrides("ozc-torso", (116.8, 11.72, 0.877), "paper-2d")
    assert ov == {"controller": "ozc", "ozc.kp": 116.8, "ozc.kd": 11.72, "ozc.theta2d": 0.877}
    upright, lean = (make_config("paper-2d", _overrides("ozc-torso", (116.8, 11.72, th),
                                                          "paper-2d")) for th in (0.35, 0.877))
    fp_u, fp_l = find_fixed_point(upright), find_fixed_point(lean)
    assert fp_u.status == fp_l.status == "ok" and fp_l.period < 0.6 * fp_u.period
    sr_u, sr_l = (simulate_native(c).summary()["specific_resistance"] for c in (upright, lean))
    assert sr_l > 2 * sr_u
    with pytest.raises(ParameterError, match="--family"):
        check_settings(family="ozc-torso", sigma=8.0, walks=4, max_steps=10, generations=1,
                       popsize=2, verify_walks=4, workers=1, preset="three-link-biped")
