"""State estimation for the 3D robot, from what a robot measures.

A real rimless-wheel robot has an IMU on the wheel (orientation and gyro), an encoder on the hip
and a contact switch on each foot.  From those, in the 2D model's coordinates (paper notes, Model):

* sagittal frame: the hub axis y_w (the wheel's y axis in the world), the forward direction
  f = (y_w x z) / |y_w x z| and the sagittal up direction u = f x y_w;
* wheel pitch psi = atan2(e_z . f, e_z . u) with e_z the wheel's z axis; spoke k, at k alpha in
  the wheel frame, is at psi + k alpha from the (sagittal) vertical, positive forward, so that
  hub = foot + l1 (sin theta, cos theta) as in the 2D model;
* stance leg: the spoke whose foot touches the ground; of several, the forward one (the smallest
  angle), so a new stance starts at the first touch, like the 2D impact; when no foot touches the
  stance leg is kept; a switch backwards (rolling back) happens only after the current stance
  foot has been off the ground for ``ROLLBACK_S``, so a bouncing front foot is not counted as
  two steps;
* theta1 = angle of the stance spoke, theta2 = torso pitch atan2(a . f, a . u) with a the torso's
  z axis; dtheta1 = the gyro rate about y_w, dtheta2 = dtheta1 + the hip encoder rate;
* an impact flag when the stance spoke changes.

On level ground without roll these are the generalised coordinates of the 2D model exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco

from rimless.sim3d.builder import Robot3D

ROLLBACK_S = 0.03  # [s] stance foot off the ground before a backward switch is accepted


@dataclass(slots=True)
class Estimate:
    """One measurement.  ``x`` = (theta1, theta2, dtheta1, dtheta2) in rad and rad/s."""

    x: tuple[float, float, float, float]
    stance: int  # spoke index of the stance leg
    switched: int  # 0: same stance; +1: switched to the forward spoke; -1: backwards
    theta_prev: float  # angle of the previous stance spoke (on a switch) [rad]
    n_contact: int  # number of spokes touching the ground
    fall_contact: bool  # hub or torso touching the ground
    roll: float  # tilt of the hub axis from the horizontal [rad]
    yaw: float  # heading of the forward direction from +x [rad]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class StateEstimator:
    """Measure ``[theta1, theta2, dtheta1, dtheta2]`` of a :class:`Robot3D` from ``MjData``."""

    def __init__(self, robot: Robot3D, *, stance: int = 0) -> None:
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
        self._data: mujoco.MjData | None = None

    def reset(self, stance: int) -> None:
        self.stance = stance
        self._off_since = None

    # ------------------------------------------------------------------------------------
    def _bind(self, data: mujoco.MjData) -> None:
        """Keep ``data``'s arrays (views into its buffers, valid for its life)."""
        self._data, self._xmat, self._qvel = data, data.xmat, data.qvel

    def pitch_angles(self, data: mujoco.MjData) -> tuple[float, float, float, float]:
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

    def contacts(self, data: mujoco.MjData) -> tuple[list[int], bool]:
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

    def measure(self, data: mujoco.MjData) -> Estimate:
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
