"""The one sampled-control loop: typed outcomes, the same in 2D, native and 3D; the solver
divergence criterion; run-time settings that share one native program."""

import math

import numpy as np
import pytest

import rimless.native.walk as nw
from rimless.native import simulate_native
from rimless.params import make_config
from rimless.sim import simulate
from rimless.sim.loop import SampleClock
from rimless.status import (
    DIVERGED_RAISED,
    DIVERGED_RESIDUAL,
    OUT_OF_TIME,
    WALKER_RULES,
    Status,
    c_defines,
)

# One walk per way a 2D walk can end (the passive wheel rolls back on a too-slow start).
ENDINGS = {
    "ok": {"controller": "ozc", "sim.steps": 3},
    "fell": {"controller": "none", "sim.steps": 3},
    "stalled": {"model": "rimless", "controller": "none", "sim.x0": [0.1, 0.1]},
    "solver_diverged": {"controller": "nmpc", "nmpc.zeta": 1e9},
    "time_limit": {"controller": "ozc", "sim.steps": 20, "sim.max_duration": 0.3},
}


@pytest.mark.parametrize("name", list(ENDINGS))
def test_python_and_native_end_the_same_way(name):
    """Status, reason and the last row agree between the paths for every kind of ending: the
    native walk gets its status codes and rule table from the Python table."""
    cfg = make_config("paper-2d", ENDINGS[name])
    a, b = simulate(cfg), simulate_native(cfg)
    assert a.status is Status(name) and b.status is Status(name)
    assert a.reason == b.reason
    assert a.metadata.get("detail") == b.metadata.get("detail")
    np.testing.assert_array_equal(a.x, b.x)
    assert a.summary()["reason"] == a.reason
    if name == "time_limit":
        assert a.reason == OUT_OF_TIME.reason
    elif name in ("fell", "stalled"):
        assert a.reason in {r.reason for r in WALKER_RULES if r.status == name}


def test_status_codes_in_c_are_the_python_table():
    d = c_defines()
    for s in Status:
        assert d[f"NW_{s.name}"] == s.code and Status.from_code(s.code) is s
    assert d["NW_RULE_STATUS_TABLE"] == "{" + ", ".join(
        str(r.status.code) for r in WALKER_RULES) + "}"
    assert Status.FELL == "fell" and str(Status.SOLVER_DIVERGED) == "solver_diverged"


@pytest.mark.parametrize("overrides", [{"nmpc.zeta": 1e9}, {"nmpc.Tf": 5.0}])
def test_a_diverging_solver_is_solver_diverged_not_fell(overrides):
    """zeta = 1e9 and Tf = 5 s make C/GMRES diverge (||F|| -> 1e37 and 1e135); the walk ends at
    the first sample whose residual passes nmpc.divergence_residual, with that as its reason."""
    cfg = make_config("paper-2d", {"controller": "nmpc", **overrides})
    traj = simulate(cfg)
    assert traj.status == Status.SOLVER_DIVERGED
    assert traj.reason == DIVERGED_RESIDUAL
    assert traj.residual[-1] > cfg.nmpc.divergence_residual
    assert np.all(traj.residual[:-1] <= cfg.nmpc.divergence_residual)
    assert traj.metadata["detail"].startswith("||F|| = ")
    # without the criterion the same walk runs on with a garbage input until it falls
    loose = simulate(cfg.replace(**{"nmpc.divergence_residual": 1e300}))
    assert loose.status == Status.FELL and loose.summary()["optimality_residual"]["max"] > 1e30


def test_walks_of_the_paper_stay_far_below_the_divergence_limit():
    cfg = make_config("paper-2d", {"controller": "nmpc", "disturbance_std_contact": 2.7,
                                   "disturbance_std_hip": 2.7, "sim.seed": 4})
    traj = simulate_native(cfg)
    assert traj.status == Status.OK
    assert np.nanmax(traj.residual) < 1e-4 * cfg.nmpc.divergence_residual


def test_a_controller_that_raises_ends_the_walk_with_its_reason():
    class Breaks:
        name, period, n_u = "breaks", 0.005, 1

        def reset(self, t0, x0):
            self.k = 0

        def update(self, t, x, *, impact=False):
            self.k += 1
            if self.k == 4:
                raise RuntimeError("no input")
            from rimless.control import ControlAction
            return ControlAction(u=np.zeros(1), du=np.zeros(1))

    traj = simulate(make_config("paper-2d"), controller=Breaks())
    assert traj.status == Status.SOLVER_DIVERGED and traj.reason == DIVERGED_RAISED
    assert traj.metadata["detail"] == "RuntimeError: no input"
    assert len(traj.sample_t) == 4 and math.isnan(traj.update_s[-1])


def test_sample_clock_meets_a_sample_computed_by_another_sum():
    clock = SampleClock(0.0, 0.005)
    for _ in range(3):
        clock.advance()
    assert clock.due(0.001 * 15) and clock.due(0.015 - 5e-13) and not clock.due(0.0149)


def test_a_sweep_over_R_shares_one_native_program(monkeypatch):
    """R is a run-time parameter of the generated update: six R values, one program, and every
    walk the same as the Python path's with that R (to the last bit)."""
    built = []
    init = nw.NativeProgram.__init__
    monkeypatch.setattr(nw.NativeProgram, "__init__",
                        lambda self, cfg: built.append(cfg) or init(self, cfg))
    monkeypatch.setattr(nw, "_PROGRAMS", type(nw._PROGRAMS)())
    for R in (0.01, 0.02, 0.045, 0.1, 0.5, 1.0):
        cfg = make_config("paper-2d", {"controller": "nmpc", "nmpc.R": R, "sim.steps": 4})
        a, b = simulate(cfg), simulate_native(cfg)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.u, b.u)
    assert len(built) == 1
    # a code-shaping field does need its own program
    simulate_native(make_config("paper-2d", {"controller": "nmpc", "nmpc.N": 4,
                                             "sim.steps": 2}))
    assert len(built) == 2


def test_run_time_solver_settings_stay_the_controllers_own():
    """Controllers share generated code by the code-shaping fields only; a run-time field
    (the Newton tolerance) is still each controller's own."""
    from rimless.control import make_controller
    from rimless.model import build_model

    cfg = make_config("paper-2d", {"controller": "nmpc"})
    model = build_model(cfg.model, cfg.robot, cfg.ground)
    loose = make_controller(cfg.replace(**{"nmpc.tolerance": 1e-3}), model)
    tight = make_controller(cfg, model)
    assert loose.solver.settings.tolerance == 1e-3 and tight.solver.settings.tolerance == 1e-8
    assert loose.native_spec().sample is tight.native_spec().sample


@pytest.mark.parametrize("controller", ["ozc", "nmpc"])
def test_clock_restarted_at_touchdown_samples_at_each_impact_on_both_paths(controller):
    """sim.sample_clock = "impact": a sample at every touchdown instant and every period after
    it, the redraws likewise; the Python and native walks agree to the last bit, and the free
    clock is left as it was."""
    over = {"controller": controller, "sim.steps": 4, "sim.seed": 2,
            "sim.disturbance_std_contact": 1.0, "sim.disturbance_std_hip": 1.0}
    cfg = make_config("paper-2d", {**over, "sim.sample_clock": "impact"})
    a, b = simulate(cfg), simulate_native(cfg)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.sample_t, b.sample_t)
    st, dt = a.sample_t, cfg.nmpc.dt if controller == "nmpc" else cfg.ozc.dt
    for imp, nxt in zip(a.impacts[:-1], a.impacts[1:], strict=True):  # the walk ends at the last
        k = np.searchsorted(st, imp.t)
        assert st[k] == imp.t  # sampled at the touchdown itself
        gaps = np.diff(st[k:np.searchsorted(st, nxt.t)])
        np.testing.assert_allclose(gaps, dt, atol=1e-12)
    free = simulate(make_config("paper-2d", over))
    assert not any(i.t in set(free.sample_t) for i in free.impacts)
    assert a.summary()["specific_resistance"] != free.summary()["specific_resistance"]


def test_exactly_one_python_module_and_one_c_file_locate_events():
    """The event loop is written once in Python (rimless.sim.hybrid_loop) and once in C
    (rimless/native/loop.c): no other source calls Brent's method on the guard, and no
    tolerance of the loop is written outside its table (rimless.status.LOOP)."""
    from pathlib import Path

    import rimless

    root = Path(rimless.__file__).parent
    py = sorted(str(p.relative_to(root)) for p in root.rglob("*.py")
                if "brentq(" in p.read_text())
    c = sorted(str(p.relative_to(root)) for p in root.rglob("*.c")
               if "rl_brentq(" in p.read_text().replace("static double rl_brentq(", ""))
    assert py == ["sim/hybrid_loop.py"], py
    assert c == ["native/loop.c"], c
    for p in [*root.rglob("*.c"), root / "sim" / "hybrid_loop.py", root / "envs" / "walk2d.py",
              root / "gait" / "returnmap.py", root / "sim" / "simulator.py"]:
        text = p.read_text()
        for literal in ("1e-12", "1e-10", "1e-15", "maxiter=200"):
            assert literal not in text, (p.name, literal)
