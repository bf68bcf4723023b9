"""Throughput paths give what the one-run paths give: the batched native Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest

import rimless.native.batch as batch2d
from rimless.experiments.spec import runs_from_overrides
from rimless.native import native_supported, program, simulate_native
from rimless.params import from_flat, make_config
from rimless.rows import TIMING_COLUMNS
from rimless.sim import Trajectory

pytestmark = pytest.mark.skipif(not native_supported(make_config("paper-2d", {})),
                                reason="no C compiler")


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def _same(a, b):
    """Rows equal to the last bit (NaN-free: missing values are None)."""
    assert a.keys() == b.keys()
    for k in a:
        va, vb = a[k], b[k]
        if isinstance(va, float) and isinstance(vb, float):
            assert va == vb or (math.isnan(va) and math.isnan(vb)), (k, va, vb)
        else:
            assert va == vb, (k, va, vb)


# Groups that end in different ways: ok, stalled under a large disturbance, the passive wheel,
# output-zeroing control, a two-group batch in interleaved order.
CASES = [
    ([{"controller": "nmpc", "sim.steps": 4, "disturbance_std": 1.0}], [0, 1, 2, 3]),
    ([{"controller": "nmpc", "sim.steps": 6, "disturbance_std": 12.0}], [5, 6, 7]),
    ([{"controller": "ozc", "sim.steps": 3, "disturbance_std": 2.0},
      {"controller": "ozc", "sim.steps": 3, "disturbance_std": 2.0, "kp": 100.0, "kd": 15.0}],
     [1, 2]),
    ([{"model": "rimless", "controller": "none", "sim.steps": 3, "slope": 0.1,
       "m2": 0.0, "x0": [-0.29, 1.9]}], [0, 1]),
]


@pytest.mark.parametrize(("overrides", "seeds"), CASES)
def test_batched_rows_equal_the_per_run_rows(overrides, seeds, monkeypatch):
    runs = runs_from_overrides(overrides, seeds)
    if len(overrides) > 1:  # interleave the groups: rows come back in the batch's order
        runs = runs[::2] + runs[1::2]
    batch = [(r.id, r.settings) for r in runs]
    fast = batch2d.run_batch2d(batch)
    slow = [batch2d.run_walk2d_row(s, run_id=rid) for rid, s in batch]
    assert [r["id"] for r in fast] == [rid for rid, _ in batch]
    for a, b in zip(_strip(fast), _strip(slow), strict=True):
        _same(a, b)
    assert all(r["wall_s"] > 0 for r in fast)


def test_batched_walks_end_in_different_ways():
    runs = runs_from_overrides([{"controller": "nmpc", "sim.steps": 6,
                                 "disturbance_std": 12.0}], [5, 6, 7, 8])
    rows = batch2d.run_batch2d([(r.id, r.settings) for r in runs])
    assert len({r["status"] for r in rows}) > 1  # ok and not ok in one group
    assert len({r["specific_resistance"] for r in rows}) > 1  # the seeds did differ


def test_run_batch_trajectories_equal_single_native_walks():
    cfg = make_config("paper-2d", {"controller": "nmpc", "sim.steps": 3,
                                   "disturbance_std_contact": 1.5, "disturbance_std_hip": 1.5})
    res = program(cfg).run_batch(cfg, [3, 4], trajectories=True)
    for seed, tr in zip([3, 4], res.trajectories, strict=True):
        ref = simulate_native(cfg.replace(seed=seed))
        assert isinstance(tr, Trajectory)
        for name in ("t", "x", "u", "w", "work", "hub", "foot", "residual"):
            np.testing.assert_array_equal(getattr(tr, name), getattr(ref, name))
        assert tr.metadata["params"] == ref.metadata["params"]
        assert tr.summary()["specific_resistance"] == ref.summary()["specific_resistance"]
    assert np.all(res.walk_s > 0) and np.all(res.run_s >= res.walk_s)


def test_saved_trajectories_and_a_bad_group_in_a_batch(tmp_path):
    good = runs_from_overrides([{"controller": "ozc", "sim.steps": 2}], [1, 2])
    bad = runs_from_overrides([{"controller": "ozc", "sim.steps": 2, "model": "rimless"}], [1])
    batch = [(r.id, r.settings) for r in good + bad]
    rows = batch2d.run_batch2d(batch, str(tmp_path))
    assert [r["status"] for r in rows[:2]] == ["ok", "ok"]
    assert rows[2]["status"] == "error" and "outputs to zero" in rows[2]["error"]
    for r in good:
        tr = Trajectory.load(tmp_path / f"{r.id}.npz")
        ref = simulate_native(from_flat(r.settings))
        np.testing.assert_array_equal(tr.x, ref.x)


def test_sorted_median_and_percentile_are_numpys():
    from rimless.native.walk import _median_sorted, _percentile_sorted

    rng = np.random.default_rng(0)
    for n in [*range(1, 30), 1646, 1647]:
        x = rng.standard_normal(n) * rng.uniform(1e-8, 1e3)
        s = np.sort(x)
        assert _median_sorted(s) == np.median(x)
        for q in (99, 50, 1, 75.5):
            assert _percentile_sorted(s, q) == np.percentile(x, q)


def test_sampler_fast_path_gives_the_walk_of_update():
    """ControlSampler's sample_into path and the ControlAction path walk to the same bits."""
    from rimless.control.nmpc import NMPCController
    from rimless.model import build_model
    from rimless.sim import simulate
    from rimless.sim.loop import ControlSampler

    class Plain(NMPCController):  # update overridden: the sampler must call it
        def update(self, t, x, *, impact=False):
            return super().update(t, x, impact=impact)

    cfg = make_config("paper-2d", {"controller": "nmpc", "sim.steps": 3,
                                   "disturbance_std_contact": 1.0, "disturbance_std_hip": 1.0})
    model = build_model(cfg.model, cfg.robot, cfg.ground)
    fast, plain = NMPCController(model, cfg.nmpc), Plain(model, cfg.nmpc)
    assert ControlSampler(fast, t0=0.0, n_u=1)._fast is not None
    assert ControlSampler(plain, t0=0.0, n_u=1)._fast is None
    a, b = simulate(cfg, controller=fast), simulate(cfg, controller=plain)
    for name in ("t", "x", "u", "residual", "sample_t"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.x, simulate_native(cfg).x)


# ------------------------------------------------------------------------------ protocol
def test_fast_json_path_reads_and_writes_floats_exactly():
    from rimless.server.protocol import _fast_loads, encode, parse_json

    rng = np.random.default_rng(1)
    bits = rng.integers(0, 2**63, 4000, dtype=np.uint64) | (rng.integers(0, 2, 4000,
                                                                         dtype=np.uint64) << 63)
    xs = [float(v) for v in bits.view(np.float64) if math.isfinite(v)]
    xs += [0.0, -0.0, 5e-324, 1.7976931348623157e308, 1e-5, 1e20, 0.1]
    for chunk in range(0, len(xs), 7):
        state = xs[chunk:chunk + 7]
        line = encode({"ok": True, "op": "step", "u": state, "residual": state[0]})[:-1]
        fast = _fast_loads(line)
        assert fast is not None and fast["u"] == state
        assert all(math.copysign(1, a) == math.copysign(1, b)
                   for a, b in zip(fast["u"], state, strict=True))
        assert parse_json(line) == fast


@pytest.mark.parametrize("line", [
    b'{"op":"step","t":0,"t":1,"state":[0,0,0,0]}',            # duplicate key
    b'{"op":"step","\\u006fp":"step","t":0,"state":[0,0,0,0]}',  # duplicate by an escape
    b'{"op":"step","t":1e999,"state":[0,0,0,0]}',              # overflows a float64
    b'{"op":"step","t":0,"state":[NaN,0,0,0]}',
    b'{"op":"step","t":9223372036854775808,"state":[0,0,0,0]}',  # beyond 64 bits
    b'{"op":"step","t":-123456789012345678901234567890,"state":[0,0,0,0]}',
    b'{"op":"step","t":0,"state":[0,0,0,0],"id":"a\\"b"}',
    b'{"op":"st\xffep","t":0}',                                  # not UTF-8
])
def test_fast_json_path_leaves_every_strict_rule_to_the_strict_parser(line):
    from rimless.server.protocol import ProtocolError, _fast_loads, decode_line

    assert _fast_loads(line) is None
    try:
        decode_line(line)
    except ProtocolError as e:
        assert e.code == "bad_json" or "a\"b" in str(line)


# ------------------------------------------------------------------------------ bench
def test_bench_reports_overhead_outside_the_walks_and_the_service():
    from rimless.experiments.bench import BenchSettings, format_report, run_bench

    res = run_bench(BenchSettings(native_repeats=2, python_repeats=1, ipopt_repeats=0,
                                  mc_runs=40, mc_workers=(1, 2), server_samples=60,
                                  reference_seeds=1))
    ig = res["integrator"]  # both integrators against the reference, on 4 Table IV walks
    assert len(ig["walks"]) == 8 and ig["rk4"]["same_steps"] and ig["dop853"]["same_steps"]
    assert 0 < ig["rk4"]["sr_rel_max"] < 2e-5 and ig["rk4"]["x_plus_max"] < 1e-6
    assert ig["dop853"]["sr_rel_max"] < 1e-7 and ig["dop853"]["x_plus_max"] < 1e-8
    for c in ("ozc", "nmpc"):
        assert ig["dop853_over_rk4_walk_time"][c] == pytest.approx(
            ig["dop853"]["walk_20_steps_ms"][c] / ig["rk4"]["walk_20_steps_ms"][c])
    assert "against the reference" in format_report(res)
    mc = res["monte_carlo"]["1"]
    assert mc["status"] == {"ok": 40} and mc["native_walks"] == 40
    assert 0 < mc["native_walk_s"] < mc["wall_s"]  # the walks are inside the sweep's time
    assert mc["overhead_outside_walks"] == pytest.approx(mc["wall_s"] / mc["native_walk_s"] - 1)
    # two workers: threads of one in-process worker, every walk counted in this process
    mc2 = res["monte_carlo"]["2"]
    assert mc2["executor"] == "dask-local-threads" and mc2["native_walks"] == 40
    assert mc2["status"] == {"ok": 40}
    assert mc2["overhead_outside_walks"] == pytest.approx(
        mc2["wall_s"] / (mc2["native_walk_s"] / 2) - 1)
    assert set(res["monte_carlo_vs_walk"]) == {"1_workers", "2_workers"}
    srv = res["server"]
    for mode in ("back_to_back", "paced"):
        rt = srv[mode]["round_trip_us"]
        assert rt["n"] == 60 and 0 < rt["median"] <= rt["p99"]
    assert srv["paced_over_back_to_back"] == pytest.approx(
        srv["paced"]["round_trip_us"]["median"] / srv["back_to_back"]["round_trip_us"]["median"])
    upd = res["cgmres_update_us"]
    assert res["cgmres_python_minus_native_us"] == pytest.approx(
        upd["python_controller"]["median"] - upd["native_loop"]["median"])
    text = format_report(res)
    assert "outside the walks" in text and "paced" in text
