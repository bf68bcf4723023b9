"""Impact laws (eqs 2-5 with paper notes 1-4), checked against independent mechanics."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rimless.model import build_model
from rimless.params import preset

R3D = preset("paper-3d").robot
MODELS = {"2d": build_model("rimless-torso", preset("paper-2d").robot),
          "3d": build_model("rimless-torso", R3D)}


def bodies(r, th1, th2, dqa):
    """Positions and velocities of the hub and torso COM, by hand (independent of CasADi)."""
    dth1, dth2, dx1, dz1 = dqa
    hub = np.array([r.l1 * math.sin(th1), r.l1 * math.cos(th1)])
    v_hub = np.array([dx1 + r.l1 * math.cos(th1) * dth1, dz1 - r.l1 * math.sin(th1) * dth1])
    com = hub + r.d * np.array([math.sin(th2), math.cos(th2)])
    v_com = v_hub + r.d * dth2 * np.array([math.cos(th2), -math.sin(th2)])
    return hub, v_hub, com, v_com


def cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def angular_momentum(r, th1, th2, dqa, point):
    """About ``point`` (2D, out of plane), the clockwise-positive sign of theta is irrelevant."""
    hub, v_hub, com, v_com = bodies(r, th1, th2, dqa)
    return (r.m1 * cross(hub - point, v_hub) + r.m2 * cross(com - point, v_com)
            - r.I1 * dqa[0] - r.I2 * dqa[1])


@settings(max_examples=60, deadline=None)
@given(which=st.sampled_from(["2d", "3d"]), th2=st.floats(-1.2, 1.2),
       dth1=st.floats(0.2, 8.0), dth2=st.floats(-5.0, 5.0))
def test_impact_laws(which, th2, dth1, dth2):
    m = MODELS[which]
    r = m.robot
    th1 = m.alpha / 2  # level ground: the front foot touches at theta1 = alpha/2
    x = np.array([th1, th2, dth1, dth2])
    res = m.impact(x)
    dqa_m, dqa_p = res.dqa_minus, res.dqa_plus
    # the new stance foot stops: J dq+ = 0 (eq 2)
    J = m.foot_jacobian([th1, th2]).full()
    assert np.max(np.abs(J @ dqa_p)) < 1e-12
    # angular momentum about the new contact point is conserved (impulse acts there)
    front = m.front_foot([th1, th2]).full().ravel()
    L_m = angular_momentum(r, th1, th2, dqa_m, front)
    L_p = angular_momentum(r, th1, th2, dqa_p, front)
    assert abs(L_p - L_m) <= 1e-12 * max(1.0, abs(L_m))
    # linear impulse balance: total momentum change equals the contact impulse
    _, vh_m, _, vc_m = bodies(r, th1, th2, dqa_m)
    _, vh_p, _, vc_p = bodies(r, th1, th2, dqa_p)
    dP = r.m1 * (vh_p - vh_m) + r.m2 * (vc_p - vc_m)
    np.testing.assert_allclose(dP, res.impulse, atol=1e-12)
    # kinetic energy never increases and the loss is 1/2 (dq+ - dq-)^T M_a (dq+ - dq-)
    Ma = m.mass_matrix_aug([th1, th2]).full()
    T_m, T_p = 0.5 * dqa_m @ Ma @ dqa_m, 0.5 * dqa_p @ Ma @ dqa_p
    loss = 0.5 * (dqa_p - dqa_m) @ Ma @ (dqa_p - dqa_m)
    assert T_p <= T_m + 1e-12
    assert abs((T_m - T_p) - loss) <= 1e-12 * max(1.0, T_m)
    # the contact pushes (vertical impulse > 0) and relabelling shifts theta1 by -alpha
    assert res.impulse[1] > 0
    assert res.x_plus[0] == th1 - m.alpha
    assert res.x_plus[1] == th2


def test_foot_advance_is_step_length():
    m = MODELS["2d"]
    res = m.impact(np.array([m.alpha / 2, 0.35, 2.0, 0.0]))
    np.testing.assert_allclose(res.foot_shift, [2 * m.robot.l1 * math.sin(m.alpha / 2), 0.0],
                               atol=1e-15)
