"""The link between the 3D plant and its controller: what the controller sees, and when.

The paper's controller ran in MATLAB and exchanged data with Unity over a link whose rate and
latency it does not state.  Our link has three settings (``mujoco`` section):

* ``link_period`` L: a measurement is taken every L (whole physics steps; 0 = every step);
* ``sensing_delay`` d: each measurement reaches the controller d later (between physics steps
  by linear interpolation, see :class:`Link`), together with the touchdown it contains (the
  controller learns of an impact when the measurement that shows it arrives);
* ``estimate``: the measured state is the estimator's (angles, gyro and hip-encoder rates) or,
  with ``finite_difference``, the angles with rates as their backward differences over L (the
  angle of the stance spoke unwrapped across a leg switch), as a loop that exchanges only poses
  would compute them.

Between deliveries the controller sees the last measurement delivered.  The controller samples
at its own period; ``mujoco.hold`` says whether the plant applies its ramp or holds u.  With the
defaults (every step, no delay, the estimator) the controller sees each physics step's estimate
at once, as without a link.
"""

from __future__ import annotations

import math
from collections import deque

from rimless.params import MujocoParams


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class Link:
    """Measurements in, the controller's view out: :meth:`push` at every physics step (in
    order), then :attr:`x` (the state the controller sees) and :meth:`take_impact` (whether a
    touchdown has arrived since the last call).

    A delay of n + f physics steps (0 < f < 1, a link every physics step) delivers
    (1 - f) m[i - n] + f m[i - n - 1], the first-order fractional delay; across a leg switch it
    delivers the older measurement m[i - n - 1] (theta1 jumps there), so the touchdown arrives
    one step later.  With a slower link the delay rounds to whole physics steps."""

    def __init__(self, mj: MujocoParams, h: float, alpha: float) -> None:
        self.every = max(1, int(round(mj.link_period / h))) if mj.link_period > 0 else 1
        steps = mj.sensing_delay / h
        n = int(math.floor(steps + 1e-9))
        f = steps - n
        if self.every > 1 or f < 1e-9:
            n, f = int(round(steps)), 0.0
        self.n, self.f = n, f
        self.fd = mj.estimate == "finite_difference"
        self.dt = self.every * h
        self.alpha = alpha
        # entries (step, measurement, stance, touchdowns since the previous entry)
        self._queue: deque = deque()
        self._a: tuple | None = None  # the newest due entry
        self._b: tuple | None = None  # the one before it
        self._counted = -1  # the last entry whose touchdowns were delivered
        self._prev: tuple[float, float, int] | None = None  # theta1, theta2, stance at last take
        self._switches = 0
        self._impact = 0
        self.x: tuple[float, float, float, float] | None = None

    @property
    def is_direct(self) -> bool:
        """The controller sees each step's estimate at once (the default link)."""
        return self.every == 1 and self.n == 0 and self.f == 0.0 and not self.fd

    def push(self, i: int, x: tuple[float, float, float, float], stance: int,
             switched: int) -> None:
        """The estimate at physics step ``i``; delivers what is due at step ``i``."""
        if switched > 0:
            self._switches += 1
        if i % self.every == 0:
            meas = x
            if self.fd:
                th1, th2 = x[0], x[1]
                if self._prev is not None:
                    p1, p2, pk = self._prev
                    # spoke k is at psi + k alpha: the wheel's pitch change is the stance
                    # angle's change less the spokes it moved on by
                    d1 = _wrap(th1 - p1 - (stance - pk) * self.alpha) / self.dt
                    meas = (th1, th2, d1, _wrap(th2 - p2) / self.dt)
                self._prev = (th1, th2, stance)
            if self.x is None:  # until the first delivery the controller sees the start
                self.x = meas
            self._queue.append((i, meas, stance, self._switches))
            self._switches = 0
        q = self._queue
        while q and q[0][0] <= i - self.n:
            self._b, self._a = self._a, q.popleft()
        a, b = self._a, self._b
        if a is None:
            return
        if self.f and b is not None:
            if a[2] == b[2]:
                f = self.f
                self.x = tuple((1.0 - f) * u + f * v for u, v in zip(a[1], b[1], strict=True))
                due = (b, a)
            else:
                self.x = b[1]
                due = (b,)
        else:
            self.x = a[1]
            due = (b, a)
        for e in due:
            if e is not None and e[0] > self._counted:
                self._impact += e[3]
                self._counted = e[0]

    def take_impact(self) -> bool:
        """A touchdown arrived with the measurements delivered since the last call."""
        imp, self._impact = self._impact, 0
        return imp > 0
