"""Switching between memoryless controllers at every touchdown: policy iteration on one mesh,
and walks that take each step by the policy's controller."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from typer.testing import CliRunner

from rimless.cli import app
from rimless.gait.switching import (
    SwitchingChain,
    best_policy,
    expected_steps,
    policy_walks,
    switching_chain,
)
from rimless.params import ParameterError, make_config


def _toy(Qs, fails):
    n = len(fails[0])
    return SwitchingChain(radius=1.0, sigma=1.0, step_configs=(), coords=(0,), scale=np.ones(1),
                          states=np.zeros((n, 4)), Q=[sp.csr_matrix(q) for q in Qs],
                          fail=[np.array(f) for f in fails], samples=1, wall_s=0.0,
                          capped=False)


def test_policy_iteration_finds_the_longest_expected_time_to_failure():
    """Two states, two controllers, solved by hand.  Controller 0: from state 0 fail with 0.5,
    else stay; from state 1 to state 0 with 0.95, else fail.  Controller 1: from state 0 to
    state 1 surely; from state 1 stay with 0.5, else fail.  Alone: V = (2, 2.9) and (3, 2).
    Controller 1 at state 0 and 0 at state 1: V(0) = 1 + V(1), V(1) = 1 + 0.95 V(0), so
    V = (40, 39), the best of the four policies."""
    Q0 = [[0.5, 0.0], [0.95, 0.0]]
    Q1 = [[0.0, 1.0], [0.0, 0.5]]
    chain = _toy([Q0, Q1], [[0.5, 0.0], [0.05, 0.5]])
    assert expected_steps(chain.Q[0]) == pytest.approx([2.0, 2.9])
    assert expected_steps(chain.Q[1]) == pytest.approx([3.0, 2.0])
    pol = best_policy(chain)
    assert pol.choice.tolist() == [1, 0] and pol.steps == pytest.approx([40.0, 39.0])
    # the same with controller 0 never failing from state 1: that loop never fails
    chain = _toy([[[0.5, 0.0], [1.0, 0.0]], Q1], [[0.5, 0.0], [0.0, 0.5]])
    pol = best_policy(chain)
    assert pol.choice.tolist() == [1, 0] and np.all(np.isinf(pol.steps))


@pytest.fixture(scope="module")
def small():
    cfgs = [make_config("paper-2d", {"controller": "ozc", "ozc.kp": kp, "ozc.kd": kd})
            for kp, kd in ((5000.0, 90.0), (100.0, 45.0))]
    chain = switching_chain(cfgs, 8.0, radius=3.0, samples=4, max_states=200, seed=3)
    return cfgs, chain


def test_the_mesh_holds_every_controllers_transitions(small):
    cfgs, chain = small
    assert chain.n_states > 1 and len(chain.Q) == len(chain.fail) == 2
    for q, f in zip(chain.Q, chain.fail, strict=True):
        # each state's samples go somewhere on the mesh or fail
        assert np.asarray(q.sum(axis=1)).ravel() + f == pytest.approx(np.ones(chain.n_states))


def test_policy_walks_are_the_same_on_any_number_of_workers(small):
    cfgs, chain = small
    choice = best_policy(chain).choice
    a = policy_walks(chain, choice, walks=6, max_steps=15, seed=5, workers=1)
    b = policy_walks(chain, choice, walks=6, max_steps=15, seed=5, workers=2)
    assert a.steps.tolist() == b.steps.tolist() and a.failed.tolist() == b.failed.tolist()
    assert a.sr == b.sr and np.array_equal(a.share, b.share)
    assert a.share.sum() == pytest.approx(1.0) and 0 < a.sr < 1
    # a constant policy takes every step with its controller
    c = policy_walks(chain, np.ones(chain.n_states, int), walks=6, max_steps=15,
                     seed=5)
    assert c.share.tolist() == [0.0, 1.0]


def test_switching_refuses_what_it_cannot_do():
    nmpc = make_config("paper-2d", {"controller": "nmpc"})
    ozc = make_config("paper-2d", {"controller": "ozc"})
    with pytest.raises(ParameterError, match="memoryless"):
        switching_chain([ozc, nmpc], 8.0)
    with pytest.raises(ParameterError, match="at least two"):
        switching_chain([ozc], 8.0)


@pytest.mark.parametrize("args,msg", [
    (["--gains", "5000/90"], "at least two"),
    (["--gains", "5000/x,100/15"], "Kp/Kd or Kp/Kd/theta2d"),
    (["--gains", "5000/90,100/15/0.6/1"], "Kp/Kd or Kp/Kd/theta2d"),
    (["--gains", "100/15,100/15/2.0"], "theta2d"),
    (["--gains", "5000/90,-1/15"], "must be > 0"),
    (["--walks", "0"], "must be >= 1"),
    (["--set", "sim.integrator=euler"], "sim.integrator"),
])
def test_cli_switch_refuses_bad_input_in_one_line(args, msg):
    r = CliRunner().invoke(app, ["gait", "switch", *args])
    assert r.exit_code == 2
    assert msg in r.output and len(r.output.strip().splitlines()) == 1


def test_switching_study_reports_the_policy_against_each_controller_alone():
    from rimless.experiments.switching import format_switching, switching_study

    base = make_config("paper-2d", {"sim.integrator": "rk4"})
    res = switching_study(((5000.0, 90.0), (100.0, 45.0)), 8.0, base=base, radius=3.0,
                          samples=4, max_states=200, walks=6, max_steps=15, seed=3, workers=1)
    assert res["settings"]["integrator"] == "rk4"
    names = [r["name"] for r in res["walked"]]
    assert names == ["OZC Kp 5000 Kd 90", "OZC Kp 100 Kd 45", "switching policy"]
    best = next(r for r in res["walked"] if r["name"] == res["best_single"])
    sw = res["walked"][-1]
    assert res["mfpt_ratio_to_best_single"] == pytest.approx(sw["mfpt_steps"]
                                                            / best["mfpt_steps"])
    assert res["longer_than_best_single"] == (sw["interval"][0] > best["interval"][1])
    assert sum(res["chain"]["policy_share_of_states"]) == pytest.approx(1.0)
    assert "switching / best alone" in format_switching(res)


def test_switching_between_torso_angles_walks_each_law_at_its_angle():
    """A controller may hold another angle (Kp/Kd/theta2d): it is named by it, the settings
    record it, and its one-step walks are configured with it."""
    from rimless.experiments.switching import switching_study
    from rimless.gait.switching import switching_chain

    res = switching_study(((100.0, 15.0), (100.0, 15.0, 0.6)), 8.0, radius=3.0, samples=4,
                          max_states=100, walks=4, max_steps=10, seed=3, workers=1)
    assert [r["name"] for r in res["walked"]] == [
        "OZC Kp 100 Kd 15", "OZC Kp 100 Kd 15 theta2d 0.6", "switching policy"]
    assert res["settings"]["gains"] == [[100.0, 15.0], [100.0, 15.0, 0.6]]
    cfgs = [make_config("paper-2d", {"controller": "ozc", "ozc.kp": 100.0, "ozc.kd": 15.0,
                                     "ozc.theta2d": th}) for th in (0.35, 0.6)]
    chain = switching_chain(cfgs, 8.0, radius=3.0, samples=2, max_states=20)
    assert [c.ozc.theta2d for c in chain.step_configs] == [0.35, 0.6]
