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

The link is written once, in C (``measure.c``, :mod:`rimless.sim3d.measure`), where the 3D loop
runs it with the estimator at every physics step; :class:`Link` is the same C link on its own.
"""

from __future__ import annotations

import numpy as np

from rimless.params import MujocoParams
from rimless.sim3d.measure import link_settings, new_state


class Link:
    """Measurements in, the controller's view out: :meth:`push` at every physics step (in
    order), then :attr:`x` (the state the controller sees) and :meth:`take_impact` (whether a
    touchdown has arrived since the last call).

    A delay of n + f physics steps (0 < f < 1, a link every physics step) delivers
    (1 - f) m[i - n] + f m[i - n - 1], the first-order fractional delay; across a leg switch it
    delivers the older measurement m[i - n - 1] (theta1 jumps there), so the touchdown arrives
    one step later.  With a slower link the delay rounds to whole physics steps.  Between
    deliveries the controller sees the last measurement delivered; with finite differences the
    rates are the angles' backward differences over the link's period (the stance angle
    unwrapped across a leg switch by the spokes it moved on)."""

    def __init__(self, mj: MujocoParams, h: float, alpha: float) -> None:
        self.every, self.n, self.f, self.fd, self.dt = link_settings(mj, h)
        self.alpha = alpha
        self._state = new_state(every=self.every, n=self.n, f=self.f, fd=self.fd, dt=self.dt,
                                alpha=alpha)
        self._x = np.zeros(4)

    @property
    def is_direct(self) -> bool:
        """The controller sees each step's estimate at once (the default link)."""
        return self.every == 1 and self.n == 0 and self.f == 0.0 and not self.fd

    def push(self, i: int, x: tuple[float, float, float, float], stance: int,
             switched: int) -> None:
        """The estimate at physics step ``i``; delivers what is due at step ``i``."""
        m = np.array(x, float)
        lib = self._state.lib
        lib.r3_link_push(self._state.ptr, i, m.ctypes.data, int(stance), int(switched))

    @property
    def x(self) -> tuple[float, float, float, float] | None:
        """What the controller sees now (None before the first measurement)."""
        if not self._state.lib.r3_link_x(self._state.ptr, self._x.ctypes.data):
            return None
        a, b, c, d = self._x.tolist()
        return (a, b, c, d)

    def take_impact(self) -> bool:
        """A touchdown arrived with the measurements delivered since the last call."""
        return bool(self._state.lib.r3_link_take(self._state.ptr))


__all__ = ["Link"]
