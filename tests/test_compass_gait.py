"""The compass gait, a robot added as one package (rimless/robots/compass_gait): its laws, the
closed forms of Goswami, Thuilot and Espiau (1996), and its passive gait on Drake's slope."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from rimless.model import build_model
from rimless.params import ParameterError, make_config

R = dict(m_h=10.0, m=5.0, l=1.0, b=0.5, g=9.81)


def _model(slope=0.0525):
    cfg = make_config("compass-gait", {"ground.slope": slope})
    return cfg, build_model(cfg.model, cfg.robot, cfg.ground)


def test_mass_matrix_and_bias_are_goswamis_closed_forms():
    _, model = _model()
    m_h, m, l, b, g = R["m_h"], R["m"], R["l"], R["b"], R["g"]
    a = l - b
    rng = np.random.default_rng(1)
    for _ in range(20):
        st, sw, dst, dsw = rng.uniform(-0.6, 0.6, 4)
        M = np.array([[m_h * l**2 + m * (l**2 + a**2), -m * l * b * np.cos(sw - st)],
                      [-m * l * b * np.cos(sw - st), m * b**2]])
        h = np.array([-m * l * b * dsw**2 * np.sin(st - sw) - (m_h * l + m * (a + l)) * g
                      * np.sin(st),
                      m * l * b * dst**2 * np.sin(st - sw) + m * b * g * np.sin(sw)])
        np.testing.assert_allclose(np.asarray(model.mass_matrix([st, sw])), M, atol=1e-12)
        np.testing.assert_allclose(np.asarray(model.bias([st, sw], [dst, dsw])).ravel(), h,
                                   atol=1e-12)


def _masses(x, model):
    """Positions and velocities of the hip and the two legs' centres (from the stance foot)."""
    st, sw, dst, dsw = x
    l, b = R["l"], R["b"]
    a = l - b

    def p(angle):
        return np.array([np.sin(angle), np.cos(angle)])

    def v(angle, rate):
        return rate * np.array([np.cos(angle), -np.sin(angle)])

    hip, vhip = l * p(st), l * v(st, dst)
    return [(R["m_h"], hip, vhip), (R["m"], a * p(st), a * v(st, dst)),
            (R["m"], hip - b * p(sw), vhip - b * v(sw, dsw))]


def test_heelstrike_stops_the_new_foot_and_conserves_angular_momentum_about_it():
    _, model = _model()
    rng = np.random.default_rng(2)
    for _ in range(20):
        half = rng.uniform(0.1, 0.4)
        st, sw = 0.0525 + half, 0.0525 - half  # st + sw = 2 gamma: the swing foot on the slope
        x = np.array([st, sw, rng.uniform(0.5, 2.0), rng.uniform(-1.0, 1.0)])
        assert abs(float(model.guard(x))) < 1e-14
        r = model.impact(x)
        foot = r.foot_shift  # the new contact, from the old stance foot
        before = _masses(x, model)
        # after: the same positions, the velocities of the swapped post-impact state about the
        # new foot (the old swing leg is the new stance leg)
        xp = r.x_plus
        after = [(mass, pos, None) for mass, pos, _ in before]
        new = _masses(xp, model)  # from the new foot: hip, new stance leg, new swing leg
        v_after = {0: new[0][2], 2: new[1][2], 1: new[2][2]}  # old body order
        for i, (mass, pos, _) in enumerate(after):
            after[i] = (mass, pos, v_after[i])

        def L(bodies, foot=foot):  # the planar cross product r x (m v)
            return sum(mass * ((pos - foot)[0] * vel[1] - (pos - foot)[1] * vel[0])
                       for mass, pos, vel in bodies)

        def E(bodies):
            return sum(0.5 * mass * vel @ vel for mass, _, vel in bodies)

        # the positions agree: the new stance leg is the old swing leg
        np.testing.assert_allclose(new[0][1] + foot, before[0][1], atol=1e-14)
        assert abs(L(after) - L(before)) < 1e-12
        # the new foot (old swing foot) had velocity v_f before and stops: the impulse's work
        # J . (v_f + 0) / 2 is the kinetic energy change
        l = R["l"]
        v_f = before[0][2] - l * np.array([np.cos(sw), -np.sin(sw)]) * x[3]
        lost = E(before) - E(after)
        assert lost > 0 and abs(lost + r.impulse @ v_f / 2) < 1e-12 * lost
        np.testing.assert_allclose(sum(m * v for m, _, v in after)
                                   - sum(m * v for m, _, v in before), r.impulse, atol=1e-12)


def test_passive_flow_conserves_energy_and_native_equals_python():
    from rimless.native import simulate_native
    from rimless.sim.simulator import simulate

    cfg, model = _model()
    cfg = cfg.replace(**{"sim.steps": 3})
    a = simulate(cfg)
    cuts = [0, *[i.index + 1 for i in a.impacts]]
    for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
        E = [float(np.asarray(model.energy(x), float).sum()) for x in a.x[lo:hi]]
        assert np.ptp(E) < 1e-9 * max(E)
    b = simulate_native(cfg)

    def digest(t):
        return hashlib.sha256(b"".join(np.ascontiguousarray(v, float).tobytes()
                                       for v in (t.t, t.x, t.hub, t.foot))).hexdigest()

    assert a.status == b.status == "ok" and digest(a) == digest(b)


def test_passive_gait_on_drakes_slope_is_stable_and_loses_at_impact_what_it_descends():
    from rimless.gait.fixedpoint import find_fixed_point
    from rimless.gait.returnmap import ReturnMap

    cfg, model = _model()
    rmap = ReturnMap(cfg)
    fp = find_fixed_point(rmap)
    assert fp.status == "ok" and fp.spectral_radius < 1
    st, sw = fp.z[:2]
    assert abs(st + sw - 2 * 0.0525) < 1e-12  # post-impact, the feet on the slope
    assert 0.2 < sw - 0.0525 < 0.35  # half the inter-leg angle: about 0.27 rad
    # the energy balance of a passive period-one step: potential energy descended = kinetic
    # energy lost at heelstrike
    r = rmap.evaluate(fp.z)
    T_minus = float(model.energy(r.x_minus)[0])
    T_plus = float(model.energy(r.z)[0])
    drop = -float(model.impact(r.x_minus).foot_shift[1])
    assert drop > 0
    assert abs((T_minus - T_plus) - model.total_mass * R["g"] * drop) < 1e-9
    # the exact Jacobian against Richardson-extrapolated central differences: eight digits
    J = r.jacobian
    D1, D2 = rmap.fd_jacobian(fp.z, step=2e-4), rmap.fd_jacobian(fp.z, step=1e-4)
    assert np.max(np.abs(J - (4 * D2 - D1) / 3)) < 1e-8 * np.max(np.abs(J))


def test_its_robot_section_is_its_own():
    cfg = make_config("compass-gait", {"robot.m_h": 12.0})
    assert cfg.robot.m_h == 12.0 and type(cfg.robot).__name__ == "CompassParams"
    with pytest.raises(ParameterError, match="robot.m1: unknown parameter"):
        make_config("compass-gait", {"robot.m1": 2.0})
    with pytest.raises(ParameterError, match="robot.b: must be shorter"):
        make_config("compass-gait", {"robot.b": 1.5})
    back = cfg.replace(model="rimless-torso", **{"sim.x0": (-0.2, 0.35, 1.5, 0.0)})
    assert back.robot == make_config("paper-2d").robot  # the wheel's section, its defaults
    from rimless.params import from_flat

    assert from_flat(cfg.flat()) == cfg


def test_output_zeroing_holds_the_legs_opening_angle():
    """OZC of the legs' opening angle (the preset compass-gait-ozc): every touchdown is where
    the swing foot meets the slope, the legs symmetric about its normal (a law of the guard,
    whatever the control); the opening there is the law's 0.5 rad to 2e-3 (finite gains); the
    gait's fixed point is stable; and the native walk is the Python walk to the bit.  The
    frontier's reference is the preset's OZC."""
    from rimless.experiments.robust_frontier import reference_points
    from rimless.gait.fixedpoint import find_fixed_point
    from rimless.native import simulate_native
    from rimless.sim.simulator import simulate

    cfg = make_config("compass-gait-ozc")
    assert cfg.controller == "ozc" and cfg.ozc.theta2d == 0.5
    traj = simulate(cfg)
    assert traj.status.value == "ok" and len(traj.impacts) == 20
    gam = cfg.ground.slope
    for imp in traj.impacts:
        st, sw = imp.x_minus[0], imp.x_minus[1]
        assert abs((st - gam) + (sw - gam)) < 1e-9
        assert abs((st - sw) - 0.5) < 2e-3
    native = simulate_native(cfg)
    assert np.array_equal(native.x, traj.x) and np.array_equal(native.work, traj.work)
    fp = find_fixed_point(cfg)
    assert fp.status == "ok" and 0.5 < fp.spectral_radius < 0.75  # measured: 0.637
    (ref,) = reference_points("compass-gait-ozc")
    assert ref[1] == "OZC of the preset (Kp 400, Kd 40)"


def test_the_gymnasium_environments_walk_it_as_simulate():
    """Walk2D-v0 and its vector env for another robot: zero action (the hip torque) is the
    passive walk of ``rimless walk --preset compass-gait``, to the last bit; a robot without
    an input is refused with its reason."""
    import gymnasium as gym

    import rimless.envs  # noqa: F401 (registers the environments)
    from rimless.envs.vec2d import Walk2DVectorEnv
    from rimless.sim.simulator import simulate

    ref = simulate(make_config("compass-gait")).summary()
    keys = ("status", "steps", "duration_s", "speed_mps", "specific_resistance")
    env = gym.make("rimless/Walk2D-v0", preset="compass-gait").unwrapped
    env.reset(seed=0)
    while True:
        _, _, term, trunc, info = env.step(np.zeros(1))
        if term or trunc:
            break
    assert {k: info["walk"][k] for k in keys} == {k: ref[k] for k in keys}
    venv = Walk2DVectorEnv(num_envs=2, preset="compass-gait")
    venv.reset(seed=0)
    done = np.zeros(2, bool)
    walks = [None, None]
    while not done.all():
        _, _, term, trunc, info = venv.step(np.zeros((2, 1)))
        for i in np.flatnonzero((term | trunc) & ~done):
            walks[i] = {k: info["walk"][k][i] for k in keys}
        done |= term | trunc
    for w in walks:  # no disturbance: both walks are the passive walk
        assert w["status"] == ref["status"] and w["steps"] == ref["steps"]
        assert w["duration_s"] == ref["duration_s"] and w["speed_mps"] == ref["speed_mps"]
    with pytest.raises(ParameterError, match="a robot with an input"):
        gym.make("rimless/Walk2D-v0", preset="simplest-walker")
