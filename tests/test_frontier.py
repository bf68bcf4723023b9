"""``rimless gait frontier``: the disturbed SR of whole walks against the MFPT, the Pareto
fronts and the dominance test."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from rimless.experiments.robust_frontier import RobustFrontier, RobustPoint, pareto


def _p(label, sr, mfpt, *, paper=False, family="ozc", lo=None, hi=None):
    return RobustPoint(family, label, {}, paper, 8.0, "ok", sr=sr, sr_lo=sr - 0.01,
                         sr_hi=sr + 0.01, mfpt=mfpt, mfpt_lo=lo if lo is not None else
                         (mfpt or 100.0) * 0.8, mfpt_hi=hi if hi is not None else
                         (None if mfpt is None else mfpt * 1.2), failures=1, walks=10)


def test_the_front_is_the_points_nothing_beats_in_both():
    pts = [_p("a", 0.10, 10.0), _p("b", 0.20, 50.0), _p("c", 0.15, 5.0),  # c: beaten by a
           _p("d", 0.30, None, lo=400.0),  # no failure: its lower bound counts
           _p("e", 0.35, 300.0)]  # beaten by d's bound
    assert [p.label for p in pareto(pts)] == ["a", "b", "d"]


def test_a_point_dominates_the_paper_only_with_both_a_longer_mfpt_and_a_lower_sr():
    paper = [_p("stiff", 0.40, 80.0, paper=True), _p("soft", 0.20, 30.0, paper=True),
             _p("nmpc", 0.27, 50.0, paper=True, family="nmpc")]
    res = RobustFrontier(sigmas=(8.0,), points=[*paper, _p("x", 0.25, 90.0)], sr_min=None,
                         sr_min_speed=None, wall_s=0.0)
    d = res.dominating(8.0)
    assert d["found"] is None and d["target"]["mfpt_at_least"] == 80.0
    assert d["target"]["sr_at_most"] == 0.20
    res.points.append(_p("y", 0.19, 85.0, lo=82.0))
    d = res.dominating(8.0)
    assert d["found"] == "y" and not d["intervals_clear"]  # 82 < stiff's 96, 0.18 < 0.19


def test_the_reproduction_section_reads_the_paper_claim_from_the_numbers():
    from rimless.experiments.robust_frontier import reproduction_section

    paper = [_p("OZC (Kp 5000, Kd 90)", 0.42, 74.0, paper=True, lo=63.0, hi=87.0),
             _p("OZC retuned (Kp 100, Kd 15)", 0.22, 29.0, paper=True),
             _p("NMPC (R 0.045)", 0.27, 48.0, paper=True, family="nmpc", lo=42.0, hi=56.0)]
    res = RobustFrontier(sigmas=(8.0,), points=[*paper, _p("OZC Kp 100 Kd 45", 0.23, 80.0)],
                         sr_min=0.0652, sr_min_speed=0.73, wall_s=0.0,
                         settings={"walks": 10, "max_steps": 100})
    text = "\n".join(reproduction_section(res, table_sigma=2.733))
    assert "NMPC's SR is below that of the paper's OZC (0.270 against 0.420), as the paper " \
           "says; it falls more often (MFPT 48 against 74 steps; the intervals are apart)" in text
    assert "OZC (Kp 5000, Kd 90) is off the front: OZC Kp 100 Kd 45 has both" in text
    assert "NMPC (R 0.045) is off the front: OZC Kp 100 Kd 45 has both" in text
    assert "retuned (Kp 100, Kd 15) is off" not in text and "0.0652" in text
    assert "No controller here dominates all three" in text
    # NMPC above the stiff OZC: the claim fails, said so
    res.points[2] = _p("NMPC (R 0.045)", 0.45, 48.0, paper=True, family="nmpc")
    assert "unlike the paper" in "\n".join(reproduction_section(res))


def test_cli_frontier_json_files_and_the_sr_of_whole_walks(tmp_path):
    """A small frontier end to end: the JSON has, per sigma, each family's front with the
    parameters, SR with CI, MFPT with interval and method, the paper's points and the
    dominance answer; the retuned OZC's SR is the first-passage ratio of the same walks as
    the Monte Carlo MFPT of the gait tools."""
    out = tmp_path / "fr"
    res = subprocess.run(
        [sys.executable, "-m", "rimless.cli", "gait", "frontier", "--out", str(out),
         "--sigmas", "8", "--walks", "16", "--max-steps", "40", "--ozc-kp", "100",
         "--ozc-kd", "15", "--nmpc-r", "0.1", "--nmpc-torso", "1", "--nmpc-tf", "0.05",
         "--no-bound", "--workers", "1", "--json"], capture_output=True, text=True,
        timeout=600)
    assert res.returncode == 0, res.stderr
    js = json.loads(res.stdout)
    assert js["method"] == "montecarlo" and js["points"] == 4  # Kp 100 Kd 15: the paper's
    s8 = js["by_sigma"]["8.0"]
    assert set(s8["fronts"]) == {"ozc", "nmpc", "all"}
    for p in s8["fronts"]["all"]:
        assert p["method"] == "montecarlo" and p["parameters"]["controller"] in ("ozc", "nmpc")
        assert p["sr_lo"] <= p["sr"] <= p["sr_hi"]
        assert p["mfpt_lo"] <= (p["mfpt"] if p["mfpt"] is not None else math.inf)
    assert {p["label"] for p in s8["paper"]} == {"OZC (Kp 5000, Kd 90)",
                                                  "OZC retuned (Kp 100, Kd 15)",
                                                  "NMPC (R 0.045)"}
    assert "found" in s8["dominating"]
    for name in ("frontier.csv", "frontier.json", "fig_sr_mfpt.png", "frontier.md"):
        assert (out / name).stat().st_size > 0
    from rimless.experiments.gait_study import GAIT_CONTROLLERS, mfpt_montecarlo
    from rimless.gait.fixedpoint import find_fixed_point
    from rimless.params import make_config

    cfg = make_config("paper-2d", GAIT_CONTROLLERS["OZC retuned (Kp 100, Kd 15)"])
    mc = mfpt_montecarlo(cfg, find_fixed_point(cfg), 8.0, walks=16, max_steps=40, workers=1)
    retuned = next(p for p in s8["paper"] if p["label"].startswith("OZC retuned"))
    assert retuned["sr"] == pytest.approx(mc.detail["specific_resistance_whole_walks"],
                                          rel=1e-12)
    assert retuned["failures"] == mc.detail["failures"]
    assert np.isclose(retuned["mfpt"], mc.mfpt_steps)


def test_the_ozc_family_may_hold_other_torso_angles():
    """A grid point's third entry is the torso angle the law holds: its label and its
    configuration carry it, and a point without one keeps the preset's angle."""
    from rimless.experiments.robust_frontier import family_points, point_config

    pts = family_points("paper-2d", [(100.0, 45.0), (100.0, 45.0, 0.65)], nmpc_grid=())
    grid = {label: ov for fam, label, ov in pts if fam == "ozc"}
    assert grid["OZC Kp 100 Kd 45 theta2d 0.65"]["ozc.theta2d"] == 0.65
    assert point_config("paper-2d", grid["OZC Kp 100 Kd 45"]).ozc.theta2d == 0.35
    assert point_config("paper-2d", grid["OZC Kp 100 Kd 45 theta2d 0.65"]).ozc.theta2d == 0.65


def test_cli_frontier_refuses_bad_input_in_one_line(tmp_path):
    for args, word in ((["--sigmas", "0"], "--sigmas"), (["--walks", "1"], "--walks"),
                       (["--ozc-kp", "x"], "--ozc-kp"), (["--seed0", "-1"], "--seed0"),
                       (["--set", "sim.integrator=euler"], "sim.integrator"),
                       (["--ozc-theta2d", "0.5,2"], "theta2d"),
                       (["--ozc-theta2d", "-0.1"], "--ozc-theta2d")):
        res = subprocess.run([sys.executable, "-m", "rimless.cli", "gait", "frontier", "--out",
                              str(tmp_path / "o"), *args], capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 2 and word in res.stderr and "Traceback" not in res.stderr
        assert not (tmp_path / "o" / "frontier.md").exists()


def test_another_robot_has_its_own_reference_and_the_ozc_family(tmp_path):
    """For the three-link biped the references are its preset's OZC, the family OZC's (no
    NMPC points); a preset whose controller is not OZC is refused in one line."""
    from rimless.experiments.robust_frontier import family_points, point_config, reference_points
    from rimless.params import ParameterError

    assert len(reference_points("paper-2d")) == 3
    (ref,) = reference_points("three-link-biped")
    assert ref[0] == "ozc" and ref[1] == "OZC of the preset (Kp 400, Kd 40)"
    with pytest.raises(ParameterError, match="--preset compass-gait"):
        reference_points("compass-gait")
    # --set is every point's start; a point's own gains win over it
    cfg = point_config("three-link-biped", {"ozc.kp": 200.0},
                       {"sim.integrator": "dop853", "ozc.kp": 1.0})
    assert cfg.sim.integrator == "dop853" and cfg.ozc.kp == 200.0
    assert all(point_config("three-link-biped", ov, {"sim.integrator": "dop853"})
               .sim.integrator == "dop853" for _, _, ov in family_points(
                   "three-link-biped", [(200.0, 40.0)], sets={"sim.integrator": "dop853"}))
    out = tmp_path / "biped"
    r = subprocess.run([sys.executable, "-m", "rimless.cli", "gait", "frontier", "--preset",
                        "three-link-biped", "--out", str(out), "--sigmas", "60", "--walks", "4",
                        "--max-steps", "20", "--ozc-kp", "200", "--ozc-kd", "40", "--no-bound",
                        "--set", "sim.integrator=dop853", "--workers", "1", "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(r.stdout)
    assert d["settings"]["preset"] == "three-link-biped" and d["settings"]["nmpc_grid"] == []
    assert d["settings"]["set"] == {"sim.integrator": "dop853"}
    (paper,) = d["by_sigma"]["60.0"]["paper"]
    assert paper["label"] == ref[1] and paper["walks"] == 4
    assert "the preset's controller" in (out / "frontier.md").read_text()
    bad = subprocess.run([sys.executable, "-m", "rimless.cli", "gait", "tune", "--preset",
                          "three-link-biped", "--family", "nmpc", "--out", str(tmp_path / "t")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--family" in bad.stderr and not (tmp_path / "t").exists()
