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
  foot has been off the ground for 0.03 s, so a bouncing front foot is not counted as
  two steps;
* theta1 = angle of the stance spoke, theta2 = torso pitch atan2(a . f, a . u) with a the torso's
  z axis; dtheta1 = the gyro rate about y_w, dtheta2 = dtheta1 + the hip encoder rate;
* an impact flag when the stance spoke changes.

On level ground without roll these are the generalised coordinates of the 2D model exactly.

The estimator is written once, in C (``measure.c``, :class:`rimless.sim3d.measure.Measurement`,
which the 3D loop calls after every ``mj_step1``); this module is its description and the
:class:`Estimate` it returns.
"""

from __future__ import annotations

from dataclasses import dataclass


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


__all__ = ["Estimate"]
