"""C/GMRES: the residual is the gradient of the discretised cost, GMRES solves, the continuation
tracks the exact LQ optimum (Riccati), and the fused compiled update equals the reference path."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from numerics import central_gradient
from rimless.control.cgmres import CGMRESSolver, Horizon, SolverSettings, gmres
from rimless.control.ipopt_ref import IpoptReference
from rimless.control.ocp import OptimalControlProblem, discrete_cost, residual


# ------------------------------------------------------------------------------------ problems
def nonlinear_ocp() -> OptimalControlProblem:
    """A forced Van der Pol oscillator with a third, input-coupled state; p = [mu, c]."""
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", 2)
    f = ca.vertcat(x[1],
                   -x[0] + p[0] * (1 - x[0] ** 2) * x[1] + u[0],
                   ca.sin(x[0]) * u[1] - p[1] * x[2] + 0.3 * u[0] * x[2])
    L = 0.5 * (x[0] ** 2 + 2 * x[1] ** 2 + 0.5 * x[2] ** 2) + 0.5 * ca.dot(u, u) + 0.1 * u[0] ** 4
    phi = 0.5 * (3 * x[0] ** 2 + x[1] ** 2 + x[2] ** 2) + 0.2 * ca.cos(x[0]) * x[2]
    return OptimalControlProblem(x=x, u=u, p=p, f=f, L=L, phi=phi, name="vdp")


VDP_P = np.array([0.8, 0.5])


def lq_problem() -> tuple[OptimalControlProblem, dict[str, np.ndarray]]:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3)) * 0.8
    B = rng.normal(size=(3, 2))
    Q = np.diag([2.0, 1.0, 0.5])
    R = np.diag([0.3, 0.7])
    S = np.diag([4.0, 2.0, 1.0])
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    ocp = OptimalControlProblem(x=x, u=u, p=ca.SX(0, 1), f=ca.mtimes(A, x) + ca.mtimes(B, u),
                                L=0.5 * ca.bilin(Q, x, x) + 0.5 * ca.bilin(R, u, u),
                                phi=0.5 * ca.bilin(S, x, x), name="lq")
    return ocp, {"A": A, "B": B, "Q": Q, "R": R, "S": S}


def riccati_gain(m: dict[str, np.ndarray], N: int, T: float) -> np.ndarray:
    """The optimal U = M x0 of the Euler-discretised LQ problem (continuous cost form).

    x_{i+1} = (I + tau A) x_i + tau B u_i, J = x_N' S x_N / 2 + sum tau (x'Qx + u'Ru) / 2:
    the discrete Riccati recursion with Ad = I + tau A, Bd = tau B, Qd = tau Q, Rd = tau R.
    """
    tau = T / N
    Ad, Bd = np.eye(3) + tau * m["A"], tau * m["B"]
    Qd, Rd = tau * m["Q"], tau * m["R"]
    P = m["S"]
    gains = []
    for _ in range(N):
        K = np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Qd + Ad.T @ P @ (Ad - Bd @ K)
        gains.append(K)
    gains.reverse()
    # Roll the closed loop forward symbolically: x_i = Phi_i x0, u_i = -K_i Phi_i x0.
    Phi = np.eye(3)
    rows = []
    for K in gains:
        rows.append(-K @ Phi)
        Phi = (Ad - Bd @ K) @ Phi
    return np.vstack(rows)


def _settings(**kw) -> SolverSettings:
    base = {"sampling_time": 0.005, "zeta": 100.0, "finite_difference_epsilon": 1e-6,
            "kmax": 3}
    base.update(kw)
    return SolverSettings(**base)


# ------------------------------------------------------------------------- residual = gradient


@pytest.mark.parametrize("form", ["continuous", "literal"])
def test_residual_is_the_gradient_of_the_discretised_cost(form):
    ocp, N = nonlinear_ocp(), 4
    J, F = discrete_cost(ocp, N, form), residual(ocp, N, form)
    rng = np.random.default_rng(1)
    for _ in range(3):
        U = rng.normal(size=N * ocp.nu)
        x0 = rng.normal(size=3)
        T = 0.8
        grad = central_gradient(lambda U, x0=x0, T=T: float(J(U, x0, T, VDP_P)), U)
        scale = T / N if form == "continuous" else 1.0
        got = np.asarray(F(U, x0, T, VDP_P)).ravel()
        np.testing.assert_allclose(got, grad / scale, rtol=1e-6, atol=1e-6 * np.abs(grad).max())


def test_residual_at_zero_horizon_is_Hu_at_the_initial_state():
    ocp, N = nonlinear_ocp(), 3
    x0 = np.array([0.4, -0.3, 0.9])
    U = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.4])
    lam = ocp.phix(x0, VDP_P)
    want = np.concatenate([np.asarray(ocp.Hu(x0, U[2 * i:2 * i + 2], lam, VDP_P)).ravel()
                           for i in range(N)])
    np.testing.assert_allclose(np.asarray(residual(ocp, N)(U, x0, 0.0, VDP_P)).ravel(), want,
                               rtol=1e-14)


def test_AD_hamiltonian_gradients_match_finite_differences():
    ocp = nonlinear_ocp()
    rng = np.random.default_rng(2)
    x, u, lam = rng.normal(size=3), rng.normal(size=2), rng.normal(size=3)
    H = ocp.hamiltonian
    Hx_fd = central_gradient(lambda x: float(H(x, u, lam, VDP_P)), x)
    Hu_fd = central_gradient(lambda u: float(H(x, u, lam, VDP_P)), u)
    phix_fd = central_gradient(lambda x: float(ocp.terminal_cost(x, VDP_P)), x)
    np.testing.assert_allclose(np.asarray(ocp.Hx(x, u, lam, VDP_P)).ravel(), Hx_fd, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ocp.Hu(x, u, lam, VDP_P)).ravel(), Hu_fd, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ocp.phix(x, VDP_P)).ravel(), phix_fd, rtol=1e-6)


def test_problem_with_free_symbols_is_rejected():
    x, u, q = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("q")
    with pytest.raises(ValueError, match="free symbols"):
        OptimalControlProblem(x=x, u=u, p=ca.SX(0, 1), f=q * x + u, L=x ** 2, phi=x ** 2)


# ----------------------------------------------------------------------------------- gmres
def test_gmres_with_full_dimension_solves_a_well_conditioned_system():
    rng = np.random.default_rng(4)
    n = 12
    A = np.eye(n) * 4 + rng.normal(size=(n, n))
    assert np.linalg.cond(A) < 50
    b = rng.normal(size=n)
    x = gmres(lambda v: A @ v, b, rng.normal(size=n), n)
    assert np.linalg.norm(A @ x - b) <= 1e-10 * np.linalg.norm(b)


def test_gmres_residual_does_not_increase_with_kmax():
    rng = np.random.default_rng(5)
    n = 10
    A = np.eye(n) * 3 + rng.normal(size=(n, n))
    b, x0 = rng.normal(size=n), np.zeros(n)
    res = [np.linalg.norm(A @ gmres(lambda v: A @ v, b, x0, k) - b) for k in range(1, n + 1)]
    assert all(r1 <= r0 * (1 + 1e-12) for r0, r1 in zip(res, res[1:], strict=False))


def test_gmres_with_zero_right_hand_side_returns_the_guess_without_nan():
    A = np.diag([1.0, 2.0, 3.0])
    x = gmres(lambda v: A @ v, np.zeros(3), np.zeros(3), 3)
    assert np.all(np.isfinite(x)) and np.all(x == 0.0)
    # An already exact guess: r0 = 0 as well.
    x1 = gmres(lambda v: A @ v, np.array([1.0, 2.0, 3.0]), np.ones(3), 2)
    np.testing.assert_array_equal(x1, np.ones(3))


# --------------------------------------------------------------------- LQ: exact reference
N_LQ, T_LQ = 4, 0.6


def test_ipopt_reference_matches_riccati():
    ocp, m = lq_problem()
    M = riccati_gain(m, N_LQ, T_LQ)
    ref = IpoptReference(ocp, N=N_LQ, horizon=Horizon(Tf=T_LQ))
    x0 = np.array([1.0, -0.5, 0.3])
    U, info = ref.solve(0.0, x0)
    assert info["success"]
    np.testing.assert_allclose(U, M @ x0, rtol=0, atol=1e-6)


@pytest.mark.parametrize("directional", ["forward_difference", "exact"])
def test_init_solves_the_lq_problem_exactly(directional):
    ocp, m = lq_problem()
    solver = CGMRESSolver(ocp, N=N_LQ, horizon=Horizon(Tf=T_LQ),
                          settings=_settings(kmax=8, directional=directional))
    x0 = np.array([1.0, -0.5, 0.3])
    U = solver.init(0.0, x0)
    np.testing.assert_allclose(U, riccati_gain(m, N_LQ, T_LQ) @ x0, rtol=0, atol=1e-9)
    assert solver.residual_norm < 1e-8


@pytest.mark.parametrize(("directional", "kmax"), [("forward_difference", 8), ("exact", 8),
                                                   ("forward_difference", 3)])
def test_continuation_converges_to_the_riccati_solution_along_the_closed_loop(directional, kmax):
    """After a state jump, with a plant that moves as the solver predicts (Euler, the input u_0
    used for xdot), dF/dt = -zeta F holds exactly for a linear F: with kmax = dim, F shrinks by
    (1 - zeta dt) per sample; with any kmax U converges to the Riccati optimum at the state."""
    ocp, m = lq_problem()
    dt, zeta = 0.005, 100.0
    solver = CGMRESSolver(ocp, N=N_LQ, horizon=Horizon(Tf=T_LQ),
                          settings=_settings(sampling_time=dt, zeta=zeta, kmax=kmax,
                                             directional=directional))
    M = riccati_gain(m, N_LQ, T_LQ)
    solver.init(0.0, np.array([1.0, -0.5, 0.3]))
    x = np.array([0.4, 0.2, -0.9])  # the state jumps (an impact): F is no longer zero
    norms = []
    for k in range(120 if kmax == 8 else 400):
        u0 = solver.U[:2]
        F_before = np.linalg.norm(solver.residual(solver.U, x, 0.0))
        solver.update(k * dt, x)
        x = x + dt * (m["A"] @ x + m["B"] @ u0)
        if F_before > 1e-5:  # below, rounding in the products dominates the ratio
            norms.append(np.linalg.norm(solver.residual(solver.U, x, 0.0)) / F_before)
    if kmax == 8:
        assert len(norms) >= 10
        np.testing.assert_allclose(norms, 1 - zeta * dt, rtol=1e-4)
    np.testing.assert_allclose(solver.U, M @ x, rtol=0, atol=1e-6)


def test_updates_at_a_fixed_state_converge_to_the_optimum_one_prediction_ahead():
    """At a fixed state the continuation's fixed point solves zeta F(U, x) + F_x f(x, u_0) = 0,
    i.e. (F linear) F(U, x + f(x, u_0) / zeta) = 0: the Riccati optimum at x + f / zeta."""
    ocp, m = lq_problem()
    zeta = 100.0
    solver = CGMRESSolver(ocp, N=N_LQ, horizon=Horizon(Tf=T_LQ),
                          settings=_settings(zeta=zeta, kmax=8, directional="exact"))
    M = riccati_gain(m, N_LQ, T_LQ)
    x = np.array([1.0, -0.5, 0.3])
    solver.init(0.0, x)
    for k in range(200):
        solver.update(k * 0.005, x)
    M0 = M[:2]
    u0 = np.linalg.solve(np.eye(2) - M0 @ m["B"] / zeta, M0 @ (x + m["A"] @ x / zeta))
    want = M @ (x + (m["A"] @ x + m["B"] @ u0) / zeta)
    np.testing.assert_allclose(solver.U, want, rtol=0, atol=1e-6)


@pytest.mark.parametrize("fused", [True, False])
def test_update_at_rest_gives_zero_without_nan(fused):
    """x = 0 is an equilibrium of the LQ problem with U = 0: F = 0 and xdot = 0, so ||b|| = 0."""
    ocp, _ = lq_problem()
    solver = CGMRESSolver(ocp, N=N_LQ, horizon=Horizon(Tf=T_LQ, alpha=1.0),
                          settings=_settings(kmax=3), fused=fused)
    solver.init(0.0, np.zeros(3))
    for k in range(5):
        U = solver.update(0.005 * k, np.zeros(3))
        assert np.all(U == 0.0)
        assert solver.residual_norm == 0.0


# ------------------------------------------------------------- fused == reference == VM
def _run(solver: CGMRESSolver, states: list[np.ndarray], dt: float) -> list[np.ndarray]:
    solver.init(0.0, states[0], VDP_P)
    return [solver.update(k * dt, x) for k, x in enumerate(states)]


def _states(n: int = 25) -> list[np.ndarray]:
    t = np.arange(n) * 0.005
    return [np.array([0.5 + 0.3 * np.sin(3 * s), -0.4 + s, 0.8 * np.cos(2 * s)]) for s in t]


@pytest.mark.parametrize("directional", ["forward_difference", "exact"])
def test_fused_compiled_update_equals_reference_path(directional):
    ocp = nonlinear_ocp()
    kw = {"N": 4, "horizon": Horizon(Tf=0.5, alpha=2.0),
          "settings": _settings(directional=directional, finite_difference_epsilon=1e-3)}
    fused = CGMRESSolver(ocp, **kw)
    ref = CGMRESSolver(ocp, **kw, fused=False)
    assert fused.compiled
    states = _states()
    for U_f, U_r in zip(_run(fused, states, 0.005), _run(ref, states, 0.005), strict=True):
        np.testing.assert_allclose(U_f, U_r, rtol=1e-12, atol=1e-12)
    assert fused.residual_norm == pytest.approx(ref.residual_norm, rel=1e-10, abs=1e-13)
    assert fused.prior_residual_norm == pytest.approx(ref.prior_residual_norm, rel=1e-10)
    assert fused.residual_norm == pytest.approx(
        np.linalg.norm(fused.residual(fused.U, states[-1], 0.005 * (len(states) - 1))),
        rel=1e-12)


def test_compiled_update_equals_vm_fallback():
    ocp = nonlinear_ocp()
    kw = {"N": 4, "horizon": Horizon(Tf=0.5, alpha=2.0), "settings": _settings()}
    compiled = CGMRESSolver(ocp, **kw)
    vm = CGMRESSolver(ocp, **kw, compile=False)
    assert compiled.compiled and not vm.compiled
    states = _states()
    for U_c, U_v in zip(_run(compiled, states, 0.005), _run(vm, states, 0.005), strict=True):
        np.testing.assert_allclose(U_c, U_v, rtol=1e-12, atol=1e-12)


def test_forward_difference_and_exact_directional_derivatives_agree(capsys):
    ocp = nonlinear_ocp()
    kw = {"N": 4, "horizon": Horizon(Tf=0.5, alpha=2.0)}
    fd = CGMRESSolver(ocp, **kw, settings=_settings(finite_difference_epsilon=1e-3))
    ex = CGMRESSolver(ocp, **kw, settings=_settings(directional="exact"))
    states = _states()
    diffs = [np.linalg.norm(a - b) / np.linalg.norm(b)
             for a, b in zip(_run(fd, states, 0.005), _run(ex, states, 0.005), strict=True)]
    with capsys.disabled():
        print(f"\n[fd vs exact directional, h = 1e-3] relative ||U_fd - U_exact||: "
              f"median {np.median(diffs):.2e}, max {max(diffs):.2e}")
    assert max(diffs) < 1e-3


# --------------------------------------------------------------------------- settings
def test_horizon_grows_from_zero_to_Tf():
    hz = Horizon(Tf=0.05, alpha=0.9)
    assert hz.length(0.0) == 0.0
    assert hz.length(100.0) == pytest.approx(0.05, rel=1e-12)
    assert hz.rate(0.0) == pytest.approx(0.05 * 0.9)
    assert Horizon(Tf=0.05).length(3.0) == 0.05


@pytest.mark.parametrize(("kw", "needle"), [
    ({"zeta": -1.0}, "SolverSettings.zeta"),
    ({"kmax": 0}, "SolverSettings.kmax"),
    ({"directional": "central"}, "SolverSettings.directional"),
    ({"cost_form": "discrete"}, "SolverSettings.cost_form"),
])
def test_bad_settings_name_the_field(kw, needle):
    with pytest.raises(ValueError, match=needle):
        _settings(**kw)


def test_kmax_above_dimension_is_rejected():
    ocp, _ = lq_problem()
    with pytest.raises(ValueError, match="kmax") as e:
        CGMRESSolver(ocp, N=2, horizon=Horizon(Tf=0.5), settings=_settings(kmax=5))
    # one line naming the field and the dimension it exceeds, raised before any code generation
    msg = str(e.value)
    assert "\n" not in msg and "5 exceeds the dimension" in msg
    assert f"= {2 * ocp.nu} of U" in msg


def test_clone_shares_the_code_but_not_the_state():
    ocp = nonlinear_ocp()
    kw = {"N": 4, "horizon": Horizon(Tf=0.5, alpha=2.0), "settings": _settings()}
    a = CGMRESSolver(ocp, **kw)
    b = a.clone()
    states = _states()
    a.init(0.0, states[0], VDP_P)
    b.init(0.0, states[0], VDP_P)
    for k, x in enumerate(states):
        a.update(k * 0.005, x)
        if k % 2 == 0:  # b lags: its buffers must not be touched by a's updates
            b.update(k * 0.005, x)
    fresh = CGMRESSolver(ocp, **kw)
    fresh.init(0.0, states[0], VDP_P)
    for k, x in enumerate(states):
        if k % 2 == 0:
            fresh.update(k * 0.005, x)
    np.testing.assert_array_equal(b.U, fresh.U)
    assert not np.array_equal(a.U, b.U)
