"""The impact-aware NMPC (controller "nmpc-hybrid"): its residual is the exact gradient of its
discretised hybrid cost, the event is the guard crossing with the model's impact map, its optimum
is continuous through a real impact, it walks on both paths to the bit, and C/GMRES follows the
exact optimum of the same problem right after an impact."""

from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest

from numerics import central_gradient, recorded_walk
from rimless.control import make_controller
from rimless.control.nmpc import ocp_parameters, walker_ocp
from rimless.control.nmpc_hybrid import HybridNMPCController
from rimless.control.ocp import discrete_cost, residual
from rimless.control.ocp_hybrid import HybridWalkerProblem
from rimless.hybrid import WalkerHybridSystem
from rimless.model import build_model
from rimless.params import make_config
from rimless.sim import simulate

PAPER = make_config("paper-2d", {"controller": "nmpc-hybrid"})
N = PAPER.nmpc.N
P = ocp_parameters(PAPER.nmpc)


@pytest.fixture(scope="module")
def model():
    return build_model(PAPER.model, PAPER.robot, PAPER.ground)


@pytest.fixture(scope="module")
def problem(model):
    return HybridWalkerProblem(walker_ocp(model), model, N)


@pytest.fixture(scope="module")
def smooth_walk():
    """The paper's NMPC walk: states before, at and after touchdowns."""
    return simulate(make_config("paper-2d", {"controller": "nmpc"}))


def _states_around_impact(walk, k: int = 3) -> list[np.ndarray]:
    """[x, u1] at the rows from 12 before the k-th impact to 2 after it."""
    i = walk.impacts[k].index
    return [np.concatenate([walk.x[r], walk.u[r]]) for r in range(i - 12, i + 3)]


def test_residual_is_the_gradient_of_the_hybrid_cost(problem, smooth_walk):
    rng = np.random.default_rng(3)
    events = 0
    for xa in _states_around_impact(smooth_walk):
        for T in (0.05, 0.031):
            U = rng.normal(size=N) * 20.0
            events += float(problem.event(U, xa, T, P)[0]) >= 0
            grad = central_gradient(lambda U, xa=xa, T=T: float(problem.cost(U, xa, T, P)),
                                    U, 1e-5)
            got = np.asarray(problem.residual(U, xa, T, P)).ravel()
            np.testing.assert_allclose(got, grad / (T / N), rtol=1e-5,
                                       atol=1e-6 * np.abs(grad / (T / N)).max())
    assert events >= 10  # most of these horizons hold a touchdown


def test_without_an_event_it_is_the_smooth_problem(model, problem, smooth_walk):
    F, J = residual(walker_ocp(model), N), discrete_cost(walker_ocp(model), N)
    rows = [10, 200, smooth_walk.impacts[2].index + 1]
    rng = np.random.default_rng(4)
    for r in rows:
        xa = np.concatenate([smooth_walk.x[r], smooth_walk.u[r]])
        U = rng.normal(size=N)
        assert float(problem.event(U, xa, 0.05, P)[0]) == -1
        np.testing.assert_allclose(np.asarray(problem.residual(U, xa, 0.05, P)).ravel(),
                                   np.asarray(F(U, xa, 0.05, P)).ravel(), rtol=1e-12,
                                   atol=1e-12)
        assert float(problem.cost(U, xa, 0.05, P)) == pytest.approx(
            float(J(U, xa, 0.05, P)), rel=1e-13)


def test_the_event_is_the_guard_crossing_and_the_model_impact(model, problem, smooth_walk):
    guard = WalkerHybridSystem(model).guard
    seen = []
    for xa in _states_around_impact(smooth_walk):
        U = np.zeros(N)
        j, s, xm, xp = problem.event(U, xa, 0.05, P)
        j, s = float(j), float(s)
        xm, xp = np.asarray(xm).ravel(), np.asarray(xp).ravel()
        if j < 0:
            continue
        assert -1e-12 <= s <= 1.0
        seen.append(int(j))
        assert abs(float(guard(xm[:4]))) < 1e-12
        ref = model.impact(xm[:4])
        np.testing.assert_allclose(xp[:4], ref.x_plus, rtol=0, atol=1e-12)
        assert xp[4] == xm[4]  # the hip torque state is continuous
    # the event moves through every step of the horizon towards its start
    assert len(seen) >= 9 and set(seen) == set(range(N)) and seen == sorted(seen, reverse=True)


def test_multiple_shooting_steps_chain_to_the_same_cost(problem, smooth_walk):
    steps = [problem.step_function(i) for i in range(N)]
    rng = np.random.default_rng(6)
    for xa in _states_around_impact(smooth_walk)[::2]:
        U = rng.normal(size=N) * 20.0
        x, m, total = xa, 0.0, 0.0
        for i in range(N):
            x, m, ell = steps[i](x, m, U[i], 0.05, P)
            total += float(ell)
        total += float(problem.ocp.terminal_cost(x, P))
        assert total == pytest.approx(float(problem.cost(U, xa, 0.05, P)), rel=1e-12)
        assert float(m) == (float(problem.event(U, xa, 0.05, P)[0]) >= 0)


def test_the_optimum_is_continuous_through_a_real_impact(model, problem, smooth_walk):
    """An event at the start of the horizon (s = 0, state on the guard) is the smooth problem
    from the post-impact state."""
    imp = smooth_walk.impacts[4]
    xm = np.append(imp.x_minus, 0.7)
    xp = np.append(imp.x_plus, 0.7)
    J = discrete_cost(walker_ocp(model), N)
    U = np.random.default_rng(5).normal(size=N) * 10
    assert float(problem.event(U, xm, 0.05, P)[1]) == pytest.approx(0.0, abs=1e-9)
    assert float(problem.cost(U, xm, 0.05, P)) == pytest.approx(float(J(U, xp, 0.05, P)),
                                                                rel=1e-8)


@pytest.fixture(scope="module")
def recorded(model):
    ctrl = HybridNMPCController(model, PAPER.nmpc)
    walk, samples = recorded_walk(PAPER, ctrl)
    return ctrl, walk, samples


def test_hybrid_controller_walks(recorded, capsys):
    _, walk, _ = recorded
    s = walk.summary()
    with capsys.disabled():
        print(f"\n[nmpc-hybrid] speed {s['speed_mps']:.4f} m/s, SR "
              f"{s['specific_resistance']:.4f}, update "
              f"{s['controller_update_us']['median']:.2f} us median (Python path)")
    assert s["status"] == "ok" and s["steps"] == 20
    assert s["optimality_residual"]["median"] < 1.0


def test_cgmres_follows_the_hybrid_optimum_through_impacts(recorded, capsys):
    ctrl, _, samples = recorded
    U, x0, T, p = ca.SX.sym("U", N), ca.SX.sym("x0", 5), ca.SX.sym("T"), ca.SX.sym("p", 12)
    nlp = {"x": U, "p": ca.vertcat(x0, T, p), "f": ctrl.problem.cost(U, x0, T, p)}
    ipopt = ca.nlpsol("hyb", "ipopt", nlp, {"ipopt.tol": 1e-12, "ipopt.print_level": 0,
                                            "ipopt.sb": "yes", "print_time": False})
    U_opt = np.zeros(N)
    rel, since, k = [], [], 10**6
    for t, xa, U_held, impact in samples:
        k = 0 if impact else k + 1
        sol = ipopt(x0=U_opt, p=np.concatenate([xa, [ctrl.solver.horizon_length(t)], ctrl.p]))
        assert ipopt.stats()["success"]
        U_opt = np.asarray(sol["x"]).ravel()
        if t == 0.0:
            continue
        rel.append(np.linalg.norm(U_held - U_opt) / np.linalg.norm(U_opt))
        since.append(k)
    rel, since = np.asarray(rel), np.asarray(since)
    after = [float(np.median(rel[since == j])) for j in range(3)]
    settled = float(np.median(rel[since >= 5]))
    with capsys.disabled():
        print(f"\n[nmpc-hybrid vs IPOPT on the hybrid problem] 0/1/2 samples after an impact: "
              f"{after[0]:.3f} / {after[1]:.3f} / {after[2]:.3f}; settled median "
              f"{settled:.2e}")
    assert max(after) < 0.05
    assert settled < 0.01


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no C compiler")
@pytest.mark.parametrize("overrides", [
    {}, {"sim.disturbance_std_contact": 2.733, "sim.disturbance_std_hip": 2.733, "sim.seed": 3}])
def test_native_walk_equals_python_walk(overrides):
    from rimless.native import simulate_native

    cfg = make_config("paper-2d", {"controller": "nmpc-hybrid", **overrides})
    a, b = simulate(cfg), simulate_native(cfg)
    assert a.status == b.status and len(a.impacts) == len(b.impacts) > 0
    for name in ("t", "x", "u", "w", "work", "hub", "foot", "sample_t"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.residual, b.residual, equal_nan=True)


def test_registered_and_rejects_the_literal_form(model):
    assert isinstance(make_controller(PAPER, model), HybridNMPCController)
    with pytest.raises(ValueError, match="continuous"):
        make_controller(make_config("paper-2d", {"controller": "nmpc-hybrid",
                                                 "cost_form": "literal"}), model)
