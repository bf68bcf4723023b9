"""The reference integration (DOP853 at 1e-12 in the one hybrid loop) and what it says of the
integrators: its own convergence, and RK4's and the default DOP853's distance to it."""

from __future__ import annotations

import pytest

from rimless.params import make_config
from rimless.sim import simulate
from rimless.sim.reference import ReferenceStepper, distance, reference_walk


def _walk(cfg, tol):
    return simulate(cfg, stepper_for=lambda system: ReferenceStepper(system, rtol=tol,
                                                                     atol=tol))


def test_the_reference_is_converged_and_rk4_converges_to_it():
    """OZC's Table IV walk: the reference at 1e-12 and at 1e-13 agree in SR to 1e-8 and in the
    post-impact states to 1e-11.  RK4 at the default 0.5 ms substeps has the post-impact states
    of the reference to 1e-10 but its SR only to 2e-5: the actuator power |u (dtheta2 -
    dtheta1)| has kinks where it changes sign, which fixed steps integrate to low order; at
    1/8 of the substep its SR is within 1e-7.  DOP853 at one 5 ms step per sample, which
    integrates the work between the power's sign changes, has SR within 1e-8."""
    cfg = make_config("paper-2d", {"controller": "ozc"})
    ref = reference_walk(cfg)
    tighter = distance(_walk(cfg, 1e-13), ref)
    assert tighter.same_steps and tighter.sr_rel < 1e-8 and tighter.x_plus_max < 1e-11
    rk4_cfg = cfg.replace(**{"sim.integrator": "rk4"})
    rk4 = distance(simulate(rk4_cfg), ref)
    assert rk4.same_steps and rk4.x_plus_max < 1e-10 and rk4.speed_rel < 1e-10
    assert 1e-7 < rk4.sr_rel < 2e-5
    fine = distance(simulate(rk4_cfg.replace(**{"sim.substep": 6.25e-5})), ref)
    assert fine.sr_rel < 1e-7 < rk4.sr_rel
    # the default, DOP853: one 5 ms step per sample, the work integrated between the power's
    # sign changes
    assert cfg.sim.integrator == "dop853"
    dop = distance(simulate(cfg), ref)
    assert dop.same_steps and dop.sr_rel < 1e-8 and dop.x_plus_max < 1e-8


def test_the_reference_walk_is_the_same_walk():
    """Same loop, samples, disturbance and records: only the integration differs, so the
    disturbed NMPC walk has the same steps, the same sample times and its states within 1e-6."""
    cfg = make_config("paper-2d", {"controller": "nmpc", "seed": 2,
                                   "disturbance_std_contact": 2.733,
                                   "disturbance_std_hip": 2.733})
    ref, walk = reference_walk(cfg), simulate(cfg)
    assert ref.status == walk.status == "ok" and len(ref.impacts) == len(walk.impacts) == 20
    assert ref.sample_t[:100] == pytest.approx(walk.sample_t[:100], abs=1e-12)
    assert distance(walk, ref).x_plus_max < 1e-6
    assert ref.metadata["integrator"].startswith("reference")
