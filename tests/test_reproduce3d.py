"""The analysis and the report of `rimless reproduce 3d` on synthetic rows (no MuJoCo walk)."""

from __future__ import annotations

import dataclasses

import pytest

from rimless.experiments.paper3d import (
    PAPER_3D,
    RANDOM_SEED0,
    Setup3D,
    World3D,
    analyse_3d,
    failures,
    study_3d,
)

WORLD = World3D(timestep=0.001, rim_spacing=0.3, roughness_rms=0.005,
                roughness_correlation=0.2, foot_roll=0.0079, ozc_gains=(30000.0, 150.0),
                preset_horizon_alpha=0.9)
SETUP = Setup3D(seeds=2, duration=1.0, nmpc=True, world=WORLD)
ROLL = "roll beyond mujoco.roll_limit"
BACK = "rolled back onto the spoke behind"


def _fake(run) -> dict:
    """A row with known numbers: SR 0.2 (OZC) / 0.3 (NMPC) on flat ground, + 0.01 per fixed
    terrain, + 0.04 / 0.06 on the two random terrains; OZC stalls on terrain 3 at the default
    period and delay, and falls on the second random terrain at 10 mm roughness."""
    s = run.settings
    terr = s.get("mujoco.terrain", "flat")
    ozc = s["controller"] == "ozc"
    sr = (0.2 if ozc else 0.3) + {"flat": 0.0, "1": 0.01, "2": 0.02, "3": 0.03}.get(
        terr, 0.04 if terr == f"seed:{RANDOM_SEED0}" else 0.06)
    status, reason = "ok", ""
    if ozc and terr == "3" and s.get("ozc.dt") == 0.001 and s.get("mujoco.sensing_delay") == 0:
        status, reason = "stalled", BACK
    if ozc and terr == f"seed:{RANDOM_SEED0 + 1}" and s.get("mujoco.roughness_rms") == 0.01:
        status, reason = "fell", ROLL
    ok = status == "ok"
    two_d = "mujoco.terrain" not in s
    return {"id": run.id, **({} if two_d else {"mujoco.terrain": terr}), "status": status,
            "reason": reason, "error": None, "steps": 10,
            "specific_resistance": sr if ok else None,
            "speed_mps": (0.8 if two_d else 1.0) if ok else None, "step_length_m": 0.15,
            "specific_resistance_late": sr - 0.02 if ok else None, "yaw_max_rad": 0.1,
            "realtime_factor": 50.0, "heading_speed_mps": 1.25 if ok else None}


def _rows() -> dict:
    rows = {}
    for sweep in study_3d(SETUP):
        for name, by_key in sweep.groups.items():
            rows[name] = {k: [_fake(r) for r in runs] for k, runs in by_key.items()}
    return rows


def test_tables_have_the_values_means_and_intervals_of_known_rows():
    a = analyse_3d(_rows(), SETUP)
    t = a.tables
    flat = t.get("ozc", "flat")
    assert flat.sr == pytest.approx(0.2) and flat.n == 1 and flat.status == "ok"
    assert (flat.paper_sr, flat.paper_speed) == PAPER_3D.ozc["flat"]
    three = t.get("ozc", "3")
    assert three.status == "stalled" and three.reason == BACK and three.sr is None
    rand = t.get("ozc", "random x2")
    half = 12.706204736174698 * 0.01  # t(0.975, 1) s / sqrt(2), s = 0.01 sqrt(2)
    assert rand.sr == pytest.approx(0.25) and rand.n_ok == 2 and rand.status == "2/2 ok"
    assert (rand.sr_lo, rand.sr_hi) == pytest.approx((0.25 - half, 0.25 + half))
    assert rand.paper_sr == PAPER_3D.ozc["1"][0]  # the random terrains against the paper's no. 1
    nm = t.get("nmpc", "flat")
    assert nm.sr == pytest.approx(0.3) and nm.paper_sr == PAPER_3D.nmpc["flat"][0]
    ten = {x.label: x for x in t.table10}
    assert ten["NMPC (flat)"].paper_sr == PAPER_3D.table10["nmpc_flat"][0]
    o = ten["NMPC (flat)"].over_r
    assert (o.sr_lo, o.sr_hi, o.n_walked, o.n) == (pytest.approx(0.3), pytest.approx(0.3), 5, 5)
    assert ten["Output-zeroing control (flat)"].over_r is None


def test_studies_findings_and_failures_of_known_rows():
    a = analyse_3d(_rows(), SETUP)
    p = a.roughness.at("ozc", 0.01)
    assert (p.n, p.n_ok, p.fell) == (2, 1, 1) and p.sr.mean == pytest.approx(0.24)
    assert p.fell_share == pytest.approx(0.5)
    d = a.delay.at("ozc", 0.0)  # flat, 1, 2 walk; 3 stalls
    assert (d.n, d.fell, d.sr_flat) == (4, 1, pytest.approx(0.2))
    assert d.sr.mean == pytest.approx(0.21)
    f = a.findings
    assert f.speed_3d_vs_2d == pytest.approx(1.0 / 0.8 - 1)
    assert f.ozc_terrain == pytest.approx(0.25 / 0.2 - 1)
    assert f.paper_ozc_terrain == pytest.approx(0.445 / 0.383 - 1)
    assert f.nmpc_vs_ozc_flat == pytest.approx(0.3 / 0.2 - 1)
    assert a.heading.speed_ratio == pytest.approx(0.8)
    assert a.realtime == {"ozc": 50.0, "nmpc": 50.0}
    # the stalled run is in three groups (table, period 1 ms, delay 0): counted once; grouped
    # by the structured status and reason, not by splitting prose
    assert {(x.status, x.reason, x.count) for x in a.failures} == {("stalled", BACK, 1),
                                                                   ("fell", ROLL, 1)}
    assert a.n_runs == len({r["id"] for g in ("table", "input_weight", "roughness", "relief",
                                              "period", "delay") for rr in _rows()[g].values()
                            for r in rr})
    # the hills study: relief 0 is the table's random-terrain runs (the same ids), and each
    # level has a point per controller
    rows = _rows()
    assert [r["id"] for r in rows["relief"][("ozc", 0.0)]] == \
        [rows["table"][("ozc", t)][0]["id"] for t in SETUP.randoms]
    assert {p.x for p in a.relief.of("nmpc")} == {0.0, 0.15, 0.3, 0.6}


def test_failures_group_by_status_and_reason_verbatim():
    rows = {"g": {1: [{"id": "a", "status": "fell", "reason": ROLL, "error": "roll 0.52 rad"},
                      {"id": "b", "status": "fell", "reason": ROLL, "error": "roll 0.61 rad"},
                      {"id": "c", "status": "error", "reason": "", "error": "ValueError: x"},
                      {"id": "d", "status": "ok", "reason": "", "error": None}],
                  2: [{"id": "a", "status": "fell", "reason": ROLL, "error": "roll 0.52 rad"}]}}
    got = failures(rows)
    assert [(x.status, x.reason, x.count) for x in got] == [("fell", ROLL, 2),
                                                            ("error", "ValueError: x", 1)]


def test_report_is_rendered_from_the_analysis_and_computes_nothing(monkeypatch):
    import numpy as np

    import rimless.experiments.engine as engine
    import rimless.experiments.report3d as report3d
    import rimless.experiments.stats as stats
    import rimless.sim as sim

    a = analyse_3d(_rows(), SETUP)
    a = dataclasses.replace(a, findings=dataclasses.replace(a.findings, speed_3d_vs_2d=0.4242))

    def forbidden(*args, **kwargs):
        raise AssertionError("the report must not compute statistics or run walks")

    for mod, name in ((stats, "mean_ci"), (stats, "paired"), (sim, "simulate"),
                      (engine, "sweep_rows"), (engine, "run_sweep"), (np, "mean"),
                      (np, "median")):
        monkeypatch.setattr(mod, name, forbidden)
    text = report3d.render_report(a, figures=["fig17_ozc_comparison.png"], wall_s=2.0,
                                  notes=["a note."])
    assert isinstance(text, str)
    assert "(+42%)" in text  # the hand-made finding
    assert f"stalled ({BACK}): 1" in text and f"fell ({ROLL}): 1" in text
    assert "| OZC | flat | 0.383 | 0.200 |" in text  # Table VIII
    assert "| OZC | random x2 | 0.445 | 0.250 [" in text
    assert "0.300-0.300; 1.000-1.000 (5/5 walked)" in text  # Table X, NMPC over R
    assert "fig17_ozc_comparison.png" in text and text.rstrip().endswith("a note.")
