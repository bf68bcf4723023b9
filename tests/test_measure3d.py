"""The 3D measurement in C (``rimless/sim3d/measure.c``) is the estimator's and the link's
formulas to the bit: at every physics step of whole walks (flat and rough terrain, hills,
a fractional sensing delay, a slower link with finite-difference rates, NMPC, a fall) its
estimate, what the link delivers, the touchdown flag and the fall rule equal those of the same
formulas evaluated in Python on the same MuJoCo state (``tests/measure3d_reference.py``)."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest

from measure3d_reference import Link as ReferenceLink
from measure3d_reference import StateEstimator, fall_rule
from rimless.params import make_config
from rimless.sim3d import measure
from rimless.sim3d.loop import run_walk3d

CASES = {
    "ozc-terrain1": ("ozc", {"mujoco.terrain": "1"}),
    "nmpc-random": ("nmpc", {"mujoco.terrain": "seed:3", "mujoco.sensing_delay": 0.003}),
    "ozc-fractional-delay": ("ozc", {"mujoco.sensing_delay": 0.0024}),
    "ozc-hills": ("ozc", {"mujoco.terrain": "seed:5", "mujoco.relief": 0.6}),
    "ozc-slow-link-fd-falls": ("ozc", {"mujoco.terrain": "2", "mujoco.link_period": 0.004,
                                       "mujoco.estimate": "finite_difference"}),
}


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("case", CASES)
def test_the_c_measurement_is_the_python_formulas_to_the_bit(case, monkeypatch):
    controller, overrides = CASES[case]
    duration = 6.0 if case.endswith("falls") else 3.0
    cfg = make_config("paper-3d", {"controller": controller, "sim.duration": duration,
                                   **overrides})
    seen = {"steps": 0, "switches": 0, "impacts": 0, "rules": set()}
    c_measure = measure.Measurement.measure

    def checked(self, i):
        e = c_measure(self, i)
        if not hasattr(self, "_ref"):
            est = StateEstimator(self.robot, stance=0)
            self._ref = (est, ReferenceLink(self.mj, self.h, est.alpha))
        est, link = self._ref
        r = est.measure(self._data)
        assert e.x == r.x and e.stance == r.stance and e.switched == r.switched
        assert _same(e.theta_prev, r.theta_prev)
        assert (e.n_contact, e.fall_contact, e.roll, e.yaw) == (r.n_contact, r.fall_contact,
                                                                r.roll, r.yaw)
        hub = tuple(self._data.xpos[self.robot.wheel_body].tolist())
        assert self.hub == hub
        terrain = None if self.robot.terrain.is_flat else self.robot.terrain
        assert self.rule == fall_rule(r, hub[0], hub[1], terrain, self.mj)
        link.push(i, r.x, r.stance, r.switched)
        assert self.x_seen == link.x and self.impact_seen == link.take_impact()
        seen["steps"] += 1
        seen["switches"] += e.switched != 0
        seen["impacts"] += self.impact_seen
        seen["rules"].add(self.rule)
        return e

    monkeypatch.setattr(measure.Measurement, "measure", checked)
    traj = run_walk3d(cfg)
    assert seen["steps"] == len(traj.t) and seen["switches"] >= 5 and seen["impacts"] >= 5
    if case.endswith("falls"):
        assert traj.status == "fell" and seen["rules"] - {0}
    else:
        assert traj.status == "ok" and seen["rules"] == {0}


def test_without_a_compiler_the_3d_walk_says_so_in_one_line(tmp_path):
    env = {**os.environ, "RIMLESS_NO_COMPILE": "1", "RIMLESS_CACHE_DIR": str(tmp_path)}
    r = subprocess.run([sys.executable, "-m", "rimless.cli", "walk3d", "--duration", "0.1"],
                       capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("rimless: error")]
    assert len(errors) == 1  # (before it, the controller's warning that it runs on the VM)
    assert "needs a C compiler" in errors[0] and "RIMLESS_NO_COMPILE" in errors[0]
