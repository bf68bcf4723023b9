"""The three-link biped with a torso (Grizzle, Abba and Plestan 2001), a robot with two inputs
added as one package (rimless/robots/three_link): its laws, the published mass matrix, and its
walk under output-zeroing control of two outputs, natively and in Python to the bit."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from rimless.model import build_model
from rimless.params import ParameterError, make_config

R = dict(r=1.0, m=5.0, m_h=15.0, m_t=10.0, l=0.5, g=9.81)


def _model(**over):
    cfg = make_config("three-link-biped", over)
    return cfg, build_model(cfg.model, cfg.robot, cfg.ground)


def test_mass_matrix_is_grizzles_closed_form():
    _, model = _model()
    r, m, m_h, m_t, l = R["r"], R["m"], R["m_h"], R["m_t"], R["l"]
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(-0.8, 0.8, 3)
        c12, c13 = math.cos(q[0] - q[1]), math.cos(q[0] - q[2])
        D = np.array([[(1.25 * m + m_h + m_t) * r**2, -0.5 * m * r**2 * c12, m_t * r * l * c13],
                      [-0.5 * m * r**2 * c12, 0.25 * m * r**2, 0.0],
                      [m_t * r * l * c13, 0.0, m_t * l**2]])
        np.testing.assert_allclose(np.asarray(model.mass_matrix(q)), D, atol=1e-12)


def _bodies(x):
    """(mass, position, velocity) of the hip, the stance leg's, the swing leg's and the torso's
    masses, from the stance foot."""
    st, sw, th, dst, dsw, dth = x
    r, l = R["r"], R["l"]

    def p(a):
        return np.array([np.sin(a), np.cos(a)])

    def v(a, rate):
        return rate * np.array([np.cos(a), -np.sin(a)])

    hip, vhip = r * p(st), r * v(st, dst)
    return [(R["m_h"], hip, vhip), (R["m"], 0.5 * r * p(st), 0.5 * r * v(st, dst)),
            (R["m"], hip - 0.5 * r * p(sw), vhip - 0.5 * r * v(sw, dsw)),
            (R["m_t"], hip + l * p(th), vhip + l * v(th, dth))]


def test_impact_stops_the_new_foot_conserves_momentum_about_it_and_loses_the_impulses_work():
    _, model = _model()
    rng = np.random.default_rng(2)
    for _ in range(20):
        half = rng.uniform(0.2, 0.45)
        x = np.array([half, -half, rng.uniform(0.0, 0.7), rng.uniform(0.5, 2.0),
                      rng.uniform(-2.0, 0.0), rng.uniform(-1.0, 1.0)])
        r = model.impact(x)
        foot = r.foot_shift  # the new contact (the swing foot, on the ground)
        before = _bodies(x)
        new = _bodies(r.x_plus)  # from the new foot: hip, new stance leg, new swing leg, torso
        np.testing.assert_allclose(new[0][1] + foot, before[0][1], atol=1e-14)
        np.testing.assert_allclose(new[3][1] + foot, before[3][1], atol=1e-14)
        after = [(before[0][0], before[0][1], new[0][2]), (before[1][0], before[1][1], new[2][2]),
                 (before[2][0], before[2][1], new[1][2]), (before[3][0], before[3][1], new[3][2])]

        def L(bodies, about):
            return sum(mass * ((pos - about)[0] * vel[1] - (pos - about)[1] * vel[0])
                       for mass, pos, vel in bodies)

        def E(bodies):
            return sum(0.5 * mass * vel @ vel for mass, _, vel in bodies)

        assert abs(L(after, foot) - L(before, foot)) < 1e-12 * abs(L(before, foot))
        v_f = before[0][2] - R["r"] * np.array([np.cos(x[1]), -np.sin(x[1])]) * x[4]
        lost = E(before) - E(after)
        assert lost > 0 and abs(lost + r.impulse @ v_f / 2) < 1e-11 * lost
        np.testing.assert_allclose(sum(mm * v for mm, _, v in after)
                                   - sum(mm * v for mm, _, v in before), r.impulse, atol=1e-11)
        # the torso's absolute angle continues; the legs swap
        assert r.x_plus[2] == x[2] and r.x_plus[0] == x[1] and r.x_plus[1] == x[0]


def test_unactuated_flow_conserves_energy():
    from rimless.sim.integrator import build_stepper
    from rimless.sim.simulator import WalkerHybridSystem

    _, model = _model()
    system = WalkerHybridSystem(model)
    step, _ = build_stepper(system, 0.001, 0.0005)
    xs = np.zeros(6 + 2 + 1)
    xs[:6] = [-0.3, 0.3, 0.2, 1.0, -0.5, 0.3]
    E0 = float(np.sum(np.asarray(model.energy(xs[:6]))))
    for _ in range(300):
        xs = np.asarray(step.fn(xs, np.zeros(2), np.zeros(2), 0.001)[0], float).ravel()
    assert abs(float(np.sum(np.asarray(model.energy(xs[:6])))) - E0) < 1e-9 * abs(E0)


@pytest.mark.slow
def test_ozc_of_two_outputs_walks_it_natively_as_in_python_and_its_gait_is_stable():
    """The preset's output-zeroing control (torso at pi/6, swing leg mirroring the stance leg)
    walks 20 steps on level ground; the native walk equals the Python one to the last bit; the
    fixed point of its return map has its multipliers inside the unit circle, the exact
    Jacobian agreeing with central differences."""
    from rimless.gait.fixedpoint import find_fixed_point
    from rimless.gait.returnmap import ReturnMap
    from rimless.native import simulate_native
    from rimless.sim.simulator import simulate

    cfg = make_config("three-link-biped")
    a, b = simulate(cfg), simulate_native(cfg)

    def digest(t):
        return hashlib.sha256(b"".join(np.ascontiguousarray(v, float).tobytes()
                                       for v in (t.t, t.x, t.u, t.hub, t.foot))).hexdigest()

    assert a.status == b.status == "ok" and len(a.impacts) == 20
    assert digest(a) == digest(b)
    s = a.summary()
    assert s["torso_rms_error_rad"] < 0.05 and 0.7 < s["speed_mps"] < 1.2
    assert 0.0 < s["specific_resistance"] < 0.3
    model = build_model(cfg.model, cfg.robot, cfg.ground)
    misses = [float(model.swing_foot(i.x_minus[:3])[1]) for i in a.impacts[5:]]
    assert max(abs(v) for v in misses) < 1e-4  # the mirrored swing foot touches the ground
    feet = np.array([i.foot[1] for i in a.impacts])  # it steps down or up by the miss
    assert np.max(np.abs(np.diff(feet))) < 1e-4
    rmap = ReturnMap(cfg)
    fp = find_fixed_point(rmap, z0=a.impacts[-1].x_plus)
    assert fp.status == "ok" and fp.spectral_radius < 1
    r = rmap.evaluate(fp.z)
    # sampled at 1 kHz, the map is smooth only between the states whose touchdown crosses a
    # sample instant; central differences of 1e-5 (about 1e-5 s of touchdown time) stay on the
    # fixed point's piece and agree with the exact Jacobian to six digits
    J = r.jacobian
    D = rmap.fd_jacobian(fp.z, step=1e-5)
    assert np.max(np.abs(J - D)) < 1e-6 * np.max(np.abs(J))
    assert 0.4 < fp.spectral_radius < 0.7  # the one-dimensional zero dynamics' multiplier


def test_cli_walks_draws_and_animates_it(tmp_path):
    """``rimless walk --preset three-link-biped`` with its figure (two inputs) and its
    animation (drawn by the model's skeleton: legs and torso)."""
    import json

    from typer.testing import CliRunner

    from rimless.cli import app

    png, gif = tmp_path / "b.png", tmp_path / "b.gif"
    r = CliRunner().invoke(app, ["walk", "--preset", "three-link-biped", "--steps", "2",
                                 "--json", "--plot", str(png), "--animate", str(gif)])
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["status"] == "ok" and s["steps"] == 2 and s["torso_rms_error_rad"] < 0.05
    assert png.stat().st_size > 1000 and gif.stat().st_size > 1000
    cfg, model = _model()
    pts = model.skeleton.at(cfg.initial_state()[:3])
    np.testing.assert_allclose(pts[:, 2], [-2 * math.sin(math.pi / 8), 0.0], atol=1e-15)
    np.testing.assert_allclose(pts[:, 3] - pts[:, 1], [0.5 * math.sin(math.pi / 6),
                                                       0.5 * math.cos(math.pi / 6)], atol=1e-15)


@pytest.mark.slow
def test_cgmres_nmpc_of_two_inputs_walks_it_natively_as_in_python():
    """The paper's NMPC (the inputs as integrator states, their rates solved by C/GMRES) over
    the biped's two outputs: 20 steps on level ground, the native walk equal to the Python
    one to the last bit, the torso held near its set point."""
    from rimless.native import simulate_native
    from rimless.sim.simulator import simulate

    cfg = make_config("three-link-biped", {"controller": "nmpc"})
    a, b = simulate(cfg), simulate_native(cfg)
    assert a.status == b.status == "ok" and len(a.impacts) == 20
    for k in ("t", "x", "u", "hub", "foot"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    s = a.summary()
    assert s["torso_rms_error_rad"] < 0.05 and 0.7 < s["speed_mps"] < 1.2
    assert np.all(np.isfinite(a.residual)) and np.median(a.residual) < 1.0
    with pytest.raises(ParameterError, match="nmpc.u_max"):
        simulate(cfg.replace(**{"nmpc.u_max": 50.0}))


def test_the_gymnasium_environments_walk_it_as_simulate():
    """Walk2D-v0 and the vector env for a robot with two inputs: the observation its six
    states, the action both torques; the OZC policy (one walk, and batched over the vector
    env's walks) gives the walk of ``rimless walk`` to the last bit."""
    import gymnasium as gym

    import rimless.envs  # noqa: F401 (registers the environments)
    from rimless.envs.policies import OZCBatchPolicy, controller_policy
    from rimless.envs.vec2d import Walk2DVectorEnv
    from rimless.sim.simulator import simulate

    keys = ("status", "steps", "duration_s", "speed_mps", "specific_resistance")
    cfg = make_config("three-link-biped", {"sim.steps": 2})
    ref = simulate(cfg).summary()
    env = gym.make("rimless/Walk2D-v0", config=cfg, torque_limit=None).unwrapped
    assert env.observation_space.shape == (6,) and env.action_space.shape == (2,)
    pol = controller_policy(env)
    obs, info = env.reset(seed=0)
    pol.reset(obs, info)
    while True:
        obs, _, term, trunc, info = env.step(pol(obs, info))
        if term or trunc:
            break
    assert {k: info["walk"][k] for k in keys} == {k: ref[k] for k in keys}
    venv = Walk2DVectorEnv(num_envs=2, config=cfg, torque_limit=None)
    batch = OZCBatchPolicy(venv, 2)
    obs, _ = venv.reset(seed=0)
    done, walks = np.zeros(2, bool), [None, None]
    while not done.all():
        obs, _, term, trunc, info = venv.step(batch(obs))
        for i in np.flatnonzero((term | trunc) & ~done):
            walks[i] = {k: info["walk"][k][i] for k in keys}
        done |= term | trunc
    assert all(w == {k: ref[k] for k in keys} for w in walks)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["ozc", "nmpc"])
def test_export_c_of_two_inputs_computes_the_python_controller(controller, tmp_path):
    """``rimless export-c`` for the biped: the exported C, compiled and run on the recorded
    states, gives both inputs (and rates) of the Python controller at every sample."""
    import shutil

    from processes import run_export
    from rimless.control import make_controller
    from rimless.native.export import export_c

    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    cfg, model = _model(controller=controller)
    export_c(cfg, tmp_path, samples=150)
    states = np.loadtxt(tmp_path / "states.txt")
    assert states.shape == (150, 7)
    printed = run_export(tmp_path, controller)
    ctrl = make_controller(cfg, model)
    ctrl.reset(states[0, 0], states[0, 1:].copy())
    want = np.array([[*a.u, *a.du] for a in
                     (ctrl.update(float(r[0]), r[1:].copy()) for r in states)])
    assert want.shape == (150, 4) and np.ptp(want[:, 0]) > 1.0
    np.testing.assert_allclose(printed[:, 1:5], want, rtol=1e-9, atol=1e-9)


def test_optimal_gait_of_two_inputs_is_below_ozc_at_its_speed_and_replays_in_the_simulator():
    """Direct collocation for a robot with two inputs, at the OZC gait's speed on a coarse
    mesh: IPOPT solves it, the swing foot touches the ground at the end of the step (the new
    stance foot on the ground line), the work balances the impact loss, the specific
    resistance is below OZC's, and the simulator's replay of the step (each interval's two
    torques held) comes back to the start and measures the same SR."""
    from rimless.optimal.check import energy_balance
    from rimless.optimal.collocation import GaitSettings, guess_from_walk, solve_gait
    from rimless.optimal.replay import replay
    from rimless.sim.simulator import simulate

    cfg, model = _model()
    ozc = simulate(cfg).summary()  # the preset's 20-step OZC walk
    ozc_sr, ozc_speed = ozc["specific_resistance"], ozc["speed_mps"]
    sol = solve_gait(model, GaitSettings(torque_limit=100.0, n_intervals=20, speed=ozc_speed),
                     guess_from_walk(cfg, "ozc"))
    assert sol.ok, sol.solver_status
    assert sol.u.shape == (20, 2) and abs(sol.speed - ozc_speed) < 1e-9
    assert abs(float(model.swing_foot(sol.x[-1, :3])[1])) < 1e-9
    b = energy_balance(model, sol)
    assert abs(b.balance_error) < 1e-4 * b.impact_loss
    assert 0.0 < sol.specific_resistance < 0.8 * ozc_sr
    r = replay(cfg, sol, steps=1, model=model)
    assert r.status == "ok" and r.periodicity_error < 1e-5
    assert abs(r.specific_resistance / sol.specific_resistance - 1) < 0.05
