"""The 3D estimator and link as Python formulas: the reference the C measurement
(``rimless/sim3d/measure.c``) is compared with, step by step and to the bit
(``tests/test_measure3d.py``).  The formulas are those ``rimless.sim3d.estimator`` and
``rimless.sim3d.link`` describe."""

from __future__ import annotations

import math
from collections import deque

from rimless.sim3d.estimator import Estimate

ROLLBACK_S = 0.03  # [s] stance foot off the ground before a backward switch is accepted


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class StateEstimator:
    """Measure ``[theta1, theta2, dtheta1, dtheta2]`` of a :class:`Robot3D` from ``MjData``."""

    def __init__(self, robot, *, stance: int = 0) -> None:
        self.robot = robot
        self.alpha = float(robot.spoke_angle[1]) if robot.n_legs > 1 else 2 * math.pi
        self.n_legs = robot.n_legs
        self.stance = stance
        self._off_since: float | None = None
        self._wb, self._tb = robot.wheel_body, robot.torso_body
        self._hip_v = robot.hip_joint_qvel
        self._foot_spoke = robot.foot_spoke
        self._fall = robot.fall_geom
        self._ground = robot.ground_geom
        self._data = None

    def reset(self, stance: int) -> None:
        self.stance = stance
        self._off_since = None

    # ------------------------------------------------------------------------------------
    def _bind(self, data) -> None:
        """Keep ``data``'s arrays (views into its buffers, valid for its life)."""
        self._data, self._xmat, self._qvel = data, data.xmat, data.qvel

    def pitch_angles(self, data) -> tuple[float, float, float, float]:
        """(psi, theta2, roll, yaw): wheel pitch, torso pitch, hub-axis tilt, heading [rad]."""
        if data is not self._data:
            self._bind(data)
        M = self._xmat.tolist()
        R, T = M[self._wb], M[self._tb]
        y0, y1, y2 = R[1], R[4], R[7]
        n = math.hypot(y0, y1)
        f0, f1 = y1 / n, -y0 / n  # f = y_w x z (normalised), f2 = 0
        # u = f x y_w
        u0, u1, u2 = f1 * y2, -f0 * y2, f0 * y1 - f1 * y0
        ez0, ez1, ez2 = R[2], R[5], R[8]
        psi = math.atan2(ez0 * f0 + ez1 * f1, ez0 * u0 + ez1 * u1 + ez2 * u2)
        a0, a1, a2 = T[2], T[5], T[8]
        th2 = math.atan2(a0 * f0 + a1 * f1, a0 * u0 + a1 * u1 + a2 * u2)
        return psi, th2, math.asin(max(-1.0, min(1.0, y2))), math.atan2(f1, f0)

    def spoke_angle(self, psi: float, k: int) -> float:
        """Angle of spoke k from the sagittal vertical [rad], in (-pi, pi]."""
        return _wrap(psi + k * self.alpha)

    def contacts(self, data) -> tuple[list[int], bool]:
        """Spokes whose foot touches the ground, and whether the hub or torso does."""
        spokes: list[int] = []
        fall = False
        if data.ncon:
            for g1, g2 in data.contact.geom.tolist():  # the ncon contacts' geom pairs
                other = g2 if g1 == self._ground else g1 if g2 == self._ground else -1
                if other < 0:
                    continue
                k = int(self._foot_spoke[other])
                if k >= 0:
                    if k not in spokes:
                        spokes.append(k)
                elif self._fall[other]:
                    fall = True
        return spokes, fall

    def measure(self, data) -> Estimate:
        """The estimate at the current state of ``data`` (after ``mj_forward`` or a step)."""
        psi, th2, roll, yaw = self.pitch_angles(data)
        spokes, fall = self.contacts(data)
        t = float(data.time)
        switched = 0
        theta_prev = float("nan")
        if spokes:
            alpha = self.alpha
            th_front, front = min((_wrap(psi + k * alpha), k) for k in spokes)
            th_now = self.spoke_angle(psi, self.stance)
            if self.stance in spokes:
                self._off_since = None
                if front != self.stance and th_front < th_now:
                    switched = 1
            elif th_front < th_now:
                switched = 1
            else:  # only spokes behind the stance spoke touch
                if self._off_since is None:
                    self._off_since = t
                elif t - self._off_since >= ROLLBACK_S:
                    switched = -1
            if switched:
                theta_prev = th_now
                self.stance = front
                self._off_since = None
        elif self._off_since is None:
            self._off_since = t
        qvel = self._qvel.tolist()
        w = qvel[4]  # gyro: free-joint angular velocity is in the wheel frame
        x = (self.spoke_angle(psi, self.stance), th2, w, w + qvel[self._hip_v])
        return Estimate(x=x, stance=self.stance, switched=switched, theta_prev=theta_prev,
                        n_contact=len(spokes), fall_contact=fall, roll=roll, yaw=yaw)


class Link:
    """The link of ``rimless.sim3d.link.Link`` (its docstring states what it delivers when),
    in Python: ``push``, ``x``, ``take_impact``."""

    def __init__(self, mj, h: float, alpha: float) -> None:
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


def fall_rule(e: Estimate, hub_x: float, hub_y: float, terrain, mj) -> int:
    """The code of the first fall rule that holds (``Measurement.rule``: 0
    none, 1 not finite, 2 hub or torso contact, 3 torso down, 4 roll, 5 yaw, 6 off the
    terrain less 0.3 m); ``terrain`` None skips the on-terrain test."""
    x = e.x
    if not all(map(math.isfinite, x)):
        return 1
    if e.fall_contact:
        return 2
    if abs(x[1]) >= 0.5 * math.pi:
        return 3
    if abs(e.roll) > mj.roll_limit:
        return 4
    if abs(e.yaw) > mj.yaw_limit:
        return 5
    if terrain is not None and not terrain.contains(hub_x, hub_y, margin=0.3):
        return 6
    return 0
