"""The walker's NMPC (eqs 19-26): its residual is the gradient of its cost, it walks like the
paper's Table IV row 3, and C/GMRES follows the exact optimum IPOPT finds at the same state."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from numerics import central_gradient, recorded_walk
from rimless.control import make_controller
from rimless.control.ipopt_ref import IpoptReference
from rimless.control.nmpc import NMPCController, ocp_parameters, walker_ocp
from rimless.control.ocp import discrete_cost, residual
from rimless.model import build_model
from rimless.params import make_config
from rimless.sim import simulate

PAPER = make_config("paper-2d", {"controller": "nmpc"})


@pytest.fixture(scope="module")
def model():
    return build_model(PAPER.model, PAPER.robot, PAPER.ground)


@pytest.fixture(scope="module")
def walk():
    """A no-disturbance 20-step NMPC walk of preset paper-2d (Table III, R = 0.045)."""
    return simulate(PAPER)


def _sample_states(walk, n: int = 6) -> list[np.ndarray]:
    """Augmented states [x, u1] at samples spread over the walk (including right after an
    impact, where the state jumped)."""
    rows = np.linspace(5, len(walk.t) - 5, n).astype(int).tolist()
    rows.append(walk.impacts[3].index + 1)
    return [np.concatenate([walk.x[r], walk.u[r]]) for r in rows]




@pytest.mark.parametrize("form", ["continuous", "literal"])
def test_walker_residual_is_the_gradient_of_the_discretised_cost(model, walk, form):
    ocp, N = walker_ocp(model), PAPER.nmpc.N
    p = ocp_parameters(PAPER.nmpc)
    J, F = discrete_cost(ocp, N, form), residual(ocp, N, form)
    rng = np.random.default_rng(7)
    for xa in _sample_states(walk):
        for T in (0.05, 0.012):
            U = rng.normal(size=N) * 20.0
            grad = central_gradient(lambda U, xa=xa, T=T: float(J(U, xa, T, p)), U, 1e-4)
            scale = T / N if form == "continuous" else 1.0
            got = np.asarray(F(U, xa, T, p)).ravel()
            np.testing.assert_allclose(got, grad / scale, rtol=1e-6,
                                       atol=1e-6 * np.abs(grad / scale).max())


def test_walker_hamiltonian_gradients_match_finite_differences(model, walk):
    ocp = walker_ocp(model)
    p = ocp_parameters(PAPER.nmpc)
    rng = np.random.default_rng(8)
    for xa in _sample_states(walk, 3):
        du, lam = rng.normal(size=1) * 20, rng.normal(size=5) * 50
        Hx_fd = central_gradient(lambda x, du=du, lam=lam: float(ocp.hamiltonian(x, du, lam, p)),
                                  xa, 1e-6)
        Hu_fd = central_gradient(lambda u, xa=xa, lam=lam: float(ocp.hamiltonian(xa, u, lam, p)),
                                  du, 1e-6)
        np.testing.assert_allclose(np.asarray(ocp.Hx(xa, du, lam, p)).ravel(), Hx_fd,
                                   rtol=1e-6, atol=1e-6 * np.abs(Hx_fd).max())
        np.testing.assert_allclose(np.asarray(ocp.Hu(xa, du, lam, p)).ravel(), Hu_fd, rtol=1e-6)


def test_augmented_dynamics_are_the_model_with_u1_as_integrator(model):
    """Eq (19) in continuous form (paper notes 5-6):
    d/dt [q, dq, u1] = [dq, ddq(q, dq, u1), du1]."""
    ocp = walker_ocp(model)
    xa = np.array([0.1, 0.3, 1.2, -0.4, 2.5])
    f = np.asarray(ocp.dynamics(xa, 7.0, ocp_parameters(PAPER.nmpc))).ravel()
    ddq = np.asarray(model.ddq(xa[:2], xa[2:4], xa[4], np.zeros(2))).ravel()
    np.testing.assert_allclose(f, [*xa[2:4], *ddq, 7.0], rtol=1e-14)


def test_controller_returns_finite_inputs_and_integrates_u1(model, walk):
    ctrl = make_controller(PAPER, model)
    assert isinstance(ctrl, NMPCController)
    x0 = np.asarray(PAPER.sim.x0)
    ctrl.reset(0.0, x0)
    assert ctrl.u1 == 0.0
    dt = PAPER.nmpc.dt
    for k in range(40):
        x = walk.x[min(k, len(walk.x) - 1)]
        u1_before = ctrl.u1
        act = ctrl.update(k * dt, x, impact=(k == 20))
        assert np.all(np.isfinite(act.u)) and np.all(np.isfinite(act.du))
        assert act.u.shape == (1,) and act.du.shape == (1,)
        assert act.u[0] == u1_before  # ramp mode: the plant starts the sample at u1
        assert ctrl.u1 == pytest.approx(u1_before + dt * act.du[0], rel=1e-15, abs=1e-15)
        assert np.isfinite(act.residual) and act.update_s > 0


def test_step_input_mode_applies_the_increment_at_the_sample(model):
    params = dataclasses.replace(PAPER.nmpc, input_mode="step")
    ctrl = NMPCController(model, params)
    ctrl.reset(0.0, np.asarray(PAPER.sim.x0))
    for k in range(5):
        du1 = ctrl.U[0]  # the rate the update applies (the U held at the sample)
        before = ctrl.u1
        act = ctrl.update(k * params.dt, np.asarray(PAPER.sim.x0))
        assert act.du[0] == 0.0
        assert act.u[0] == ctrl.u1 == pytest.approx(before + params.dt * du1, rel=1e-15)
    assert ctrl.u1 != 0.0


def test_compiled_and_vm_controllers_give_the_same_U(model, walk):
    compiled = NMPCController(model, PAPER.nmpc)
    vm = NMPCController(model, PAPER.nmpc, compile=False)
    assert compiled.solver.compiled and not vm.solver.compiled
    x0 = np.asarray(PAPER.sim.x0)
    compiled.reset(0.0, x0)
    vm.reset(0.0, x0)
    for k, x in enumerate(walk.x[:60]):
        a, b = compiled.update(k * 0.005, x), vm.update(k * 0.005, x)
        np.testing.assert_allclose(compiled.U, vm.U, rtol=1e-12, atol=1e-12)
        assert a.u[0] == pytest.approx(b.u[0], rel=1e-12, abs=1e-12)


def test_table_iv_row_3_no_disturbance(walk, capsys):
    """NMPC, no disturbance, R = 0.045, 20 steps: the paper reports 0.772 m/s and SR 0.076."""
    s = walk.summary()
    with capsys.disabled():
        print(f"\n[Table IV row 3] speed {s['speed_mps']:.4f} m/s (paper 0.772), "
              f"SR {s['specific_resistance']:.4f} (paper 0.076); controller update "
              f"{s['controller_update_us']['median']:.2f} us median")
    assert s["status"] == "ok" and s["steps"] == 20
    assert s["speed_mps"] == pytest.approx(0.772, rel=0.05)
    assert s["specific_resistance"] == pytest.approx(0.076, rel=0.15)
    assert s["optimality_residual"]["median"] < 1.0


@pytest.mark.parametrize("variant", [{}, {"shooting": "multiple"}, {"u_max": 5.0},
                                     {"shooting": "multiple", "u_max": 5.0}],
                         ids=["single", "multiple", "bounded", "multiple-bounded"])
def test_cgmres_follows_the_ipopt_optimum_along_the_walk(model, capsys, variant):
    """At every sample of a no-disturbance walk, the U C/GMRES holds (and applies) is compared
    with IPOPT's optimum of the same problem at the same state and time (with a torque bound:
    the condensed OCP the controller solves)."""
    params = dataclasses.replace(PAPER.nmpc, **variant)
    ctrl = NMPCController(model, params)
    walk, samples = recorded_walk(dataclasses.replace(PAPER, nmpc=params), ctrl)
    assert walk.status == "ok"
    ref = IpoptReference(ctrl.ocp, N=PAPER.nmpc.N, horizon=ctrl.solver.horizon)
    ref.reset(0.0)
    rel, since = [], []
    k_since = 10**6
    for t, xa, U, impact in samples:
        k_since = 0 if impact else k_since + 1
        U_opt, info = ref.solve(t, xa, ctrl.p)
        assert info["success"]
        if t == 0.0:
            continue  # U = U_opt = 0 at the start (T = 0)
        U = U[:PAPER.nmpc.N]  # du1 (the multiple-shooting nodes are not U)
        rel.append(np.linalg.norm(U - U_opt) / np.linalg.norm(U_opt))
        since.append(k_since)
    rel, since = np.asarray(rel), np.asarray(since)
    settled = rel[since >= 5]
    with capsys.disabled():
        print(f"\n[C/GMRES {variant} vs IPOPT, relative ||U - U*||] settled (>= 5 samples after an "
              f"impact): median {np.median(settled):.2e}, p90 {np.percentile(settled, 90):.2e}, "
              f"max {settled.max():.2e}")
        print("  k samples after an impact: " + ", ".join(
            f"{k}: {np.median(rel[since == k]):.3f}" for k in range(6)))
    assert np.median(settled) < 0.01


def test_ipopt_controller_walks_like_cgmres(walk):
    s_ip = simulate(dataclasses.replace(PAPER, controller="nmpc-ipopt")).summary()
    s = walk.summary()
    assert s_ip["status"] == "ok" and s_ip["steps"] == 20
    assert s_ip["speed_mps"] == pytest.approx(s["speed_mps"], rel=0.02)
    assert s_ip["specific_resistance"] == pytest.approx(s["specific_resistance"], rel=0.05)
    assert s_ip["optimality_residual"]["max"] < 1e-6


def test_applying_the_updated_U_also_walks(model):
    """The alternative ordering (apply U[0] of this sample's update) walks as well."""
    ctrl = NMPCController(model, PAPER.nmpc, apply="updated")
    s = simulate(PAPER, controller=ctrl).summary()
    assert s["status"] == "ok" and s["steps"] == 20
    assert s["speed_mps"] == pytest.approx(0.772, rel=0.05)


def test_literal_cost_form_falls_with_table_iii():
    """Paper notes 6: eqs (21)-(25) as printed lose the input's authority; the walker falls
    early."""
    traj = simulate(make_config("paper-2d", {"controller": "nmpc", "cost_form": "literal"}))
    assert traj.status == "fell"
    assert traj.duration < 1.0


# -- torque bound and multiple shooting ------------------------------------------------------
BOUNDED = dataclasses.replace(PAPER.nmpc, u_max=5.0)


def test_constrained_residual_is_the_gradient_of_the_lagrangian(model, walk):
    """With equality constraints (the bound's dummy-input form) F = (N/T) d/d[U, mu] of
    J + tau sum_i mu_i C_i, by central differences."""
    ocp, N = walker_ocp(model, BOUNDED, bound_form="dummy"), PAPER.nmpc.N
    assert (ocp.nu, ocp.nc, ocp.nuc) == (2, 1, 3)
    p = ocp_parameters(BOUNDED)
    F, J = residual(ocp, N), discrete_cost(ocp, N)
    from rimless.control.ocp import rollout

    Us, x0s, Ts, ps = F.sx_in()
    xs = rollout(ocp, Us, x0s, Ts, ps, N)
    lag = J(Us, x0s, Ts, ps) + Ts / N * sum(
        Us[3 * i + 2] * ocp.constraints(xs[i], Us[3 * i:3 * i + 2], ps) for i in range(N))
    import casadi as ca

    Lag = ca.Function("lag", [Us, x0s, Ts, ps], [lag])
    rng = np.random.default_rng(3)
    T = 0.03
    for xa in _sample_states(walk, 3):
        U = np.column_stack([rng.normal(size=N) * 20, 1 + rng.random(N), rng.random(N)]).ravel()
        grad = central_gradient(lambda U, xa=xa: float(Lag(U, xa, T, p)), U, 1e-5)
        got = np.asarray(F(U, xa, T, p)).ravel()
        np.testing.assert_allclose(got, grad * N / T, rtol=1e-6,
                                   atol=1e-6 * np.abs(grad * N / T).max())


def test_condensed_bound_has_the_dummy_input_optimum(model):
    """Eliminating the dummy input v = sqrt(u_max^2 - g^2) and its multiplier leaves the same
    stationary point: Newton on both forms, near the bound (u1 = 4.6 of 5 N m)."""
    from rimless.control.cgmres import CGMRESSolver
    from rimless.control.nmpc import horizon, solver_settings

    N, p = BOUNDED.N, ocp_parameters(BOUNDED)
    xa = np.array([-0.1, 0.25, 1.4, -0.6, 4.6])
    sols = {}
    for form in ("condensed", "dummy"):
        ocp = walker_ocp(model, BOUNDED, bound_form=form)
        solver = CGMRESSolver(ocp, N=N, horizon=horizon(BOUNDED),
                              settings=solver_settings(BOUNDED), compile=False)
        U0 = None
        if form == "dummy":  # v > 0 and the multiplier that zeroes H_v
            v = np.sqrt(BOUNDED.u_max ** 2 - xa[4] ** 2)
            U0 = np.tile([0.0, v, BOUNDED.u_max_weight / (2 * v)], N)
        sols[form] = solver.init(1.0, xa, p, U0=U0)
        assert solver.residual_norm < 1e-8
    du1 = sols["dummy"].reshape(N, 3)[:, 0]
    g = xa[4] + BOUNDED.dt * du1[0]
    assert abs(g) < BOUNDED.u_max and abs(g) > 4.0  # the bound matters here
    np.testing.assert_allclose(sols["condensed"], du1, rtol=1e-7, atol=1e-7)
    v = sols["dummy"].reshape(N, 3)[:, 1]
    assert np.all(v > 0)


@pytest.fixture(scope="module")
def bounded_walks():
    out = {}
    for um in (2.0, 5.0):
        cfg = make_config("paper-2d", {"controller": "nmpc", "nmpc.u_max": um})
        ctrl = make_controller(cfg, build_model(cfg.model, cfg.robot, cfg.ground))
        asked = []
        update = ctrl.update

        def recording_update(t, x, *, impact=False, ctrl=ctrl, asked=asked, update=update,
                             dt=cfg.nmpc.dt):
            asked.append(ctrl.u1 + dt * ctrl.U[0])  # the OCP's own next torque
            return update(t, x, impact=impact)

        ctrl.update = recording_update
        out[um] = (simulate(cfg, controller=ctrl), np.abs(asked))
    return out


def test_walk_with_a_torque_bound_never_exceeds_it(bounded_walks, capsys):
    """--set nmpc.u_max=2: the paper's gait needs more (it falls), but the hip torque never
    exceeds 2 N m; u_max = 5 N m is active on the cycle and the walker completes its steps."""
    for um, (tr, asked) in bounded_walks.items():
        u = np.abs(tr.u[:, 0])
        assert u.max() <= um + 1e-12
        assert tr.status in ("ok", "fell")
        with capsys.disabled():
            print(f"\n[nmpc u_max={um}] {tr.status} after {tr.steps} steps, max |u| "
                  f"{u.max():.3f}; the OCP's torque above the bound at "
                  f"{(asked > um).sum()} of {asked.size} samples (max {asked.max():.2f})")
    tr, asked = bounded_walks[5.0]
    unbounded = simulate(PAPER)
    assert np.abs(unbounded.u).max() > 7.0  # the bound is active
    assert tr.status == "ok" and tr.steps == 20 and np.abs(tr.u).max() > 4.99
    # the OCP holds the bound itself at all but a few samples after touchdowns
    assert (asked > 5.0).mean() < 0.01
    assert tr.summary()["specific_resistance"] == pytest.approx(
        unbounded.summary()["specific_resistance"], rel=0.02)


def test_multiple_shooting_nodes_and_closed_loop(model):
    """With zero defects the multiple-shooting residual is the single-shooting one; the closed
    loops agree within 1% SR, without and with the calibrated disturbance."""
    from rimless.control.ocp import shooting_residual

    ocp, N = walker_ocp(model), PAPER.nmpc.N
    G, defects = shooting_residual(ocp, N)
    F = residual(ocp, N)
    rng = np.random.default_rng(5)
    U, xa, p = rng.normal(size=N) * 10, np.array([-0.1, 0.3, 1.5, 0.2, 1.0]), \
        ocp_parameters(PAPER.nmpc)
    Fg, S = G(U, xa, 0.04, p, np.zeros(2 * N * 5))
    np.testing.assert_allclose(np.asarray(Fg).ravel(), np.asarray(F(U, xa, 0.04, p)).ravel(),
                               rtol=1e-13, atol=1e-10)
    assert np.abs(np.asarray(defects(U, xa, 0.04, p, S))).max() < 1e-12
    for dist in ({}, {"sim.disturbance_std_contact": 2.733, "sim.disturbance_std_hip": 2.733,
                      "sim.seed": 4}):
        sr = [simulate(make_config("paper-2d", {"controller": "nmpc", "nmpc.shooting": sh,
                                                **dist})).summary()["specific_resistance"]
              for sh in ("single", "multiple")]
        assert sr[1] == pytest.approx(sr[0], rel=0.01)


@pytest.mark.parametrize(("sets", "match"), [
    ({"nmpc.shooting": "multiple", "nmpc.directional": "exact"}, "forward_difference"),
    ({"nmpc.u_max": 5.0, "nmpc.cost_form": "literal"}, "continuous"),
    ({"nmpc.u_max": 0.0}, "u_max"),
    ({"nmpc.shooting": "triple"}, "shooting"),
])
def test_bound_and_shooting_settings_are_checked(sets, match):
    from rimless.params import ParameterError

    with pytest.raises(ParameterError, match=match):
        make_config("paper-2d", {"controller": "nmpc", **sets})


def test_other_nmpc_controllers_refuse_or_honour_the_bound(model):
    from rimless.params import ParameterError

    for sets in ({"nmpc.u_max": 2.0}, {"nmpc.shooting": "multiple"}):
        with pytest.raises(ParameterError, match="nmpc-hybrid"):
            make_controller(make_config("paper-2d", {"controller": "nmpc-hybrid", **sets}),
                            model)
    # the IPOPT peer solves the same bounded problem and saturates the same way
    cfg = make_config("paper-2d", {"controller": "nmpc-ipopt", "nmpc.u_max": 5.0,
                                   "sim.steps": 2})
    tr = simulate(cfg)
    assert tr.status == "ok" and np.abs(tr.u).max() <= 5.0 + 1e-12
    assert np.abs(tr.u).max() > 4.9
