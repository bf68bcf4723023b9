"""Gait metrics (eq 33, paper notes 12).

All are computed over the whole trajectory window [t0, t_end]: a run stopped after N impacts
ends at the N-th impact, as the paper measures; a run of fixed duration ends at that duration.

* average speed v_a = horizontal hub displacement / elapsed time [m/s];
* mean power p = (1/T) int |u1 (dtheta2 - dtheta1)| dt, the integral carried as a state of the
  integrator [W];
* specific resistance SR = p / (M g v_a), M = m1 + m2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rimless.control import CONTROLLERS


@dataclass(frozen=True)
class GaitMetrics:
    speed: float  # [m/s]
    mean_power: float  # [W]
    specific_resistance: float  # [-]
    step_period: float  # mean time between impacts [s]
    step_length: float  # mean horizontal foot advance per impact [m]
    torso_rms_error: float  # RMS of theta2 - theta2d over time [rad]


def specific_resistance(mean_power: float, total_mass: float, g: float, speed: float) -> float:
    """SR = p / (M g v_a) (eq 33); NaN when the robot does not advance."""
    if not speed > 0.0:
        return float("nan")
    return mean_power / (total_mass * g * speed)


def controller_target(params: dict) -> float | None:
    """The torso target theta2d [rad] of a run's controller, from the run's parameters
    (``Config.to_dict()``, a trajectory's ``metadata["params"]``): the ``theta2d`` of the first
    section its declaration reads; None for a controller without one."""
    info = CONTROLLERS.get(params.get("controller"))
    if info is None or not info.sections:
        return None
    return params.get(info.sections[0], {}).get("theta2d")


def torso_rms_error(t: np.ndarray, x: np.ndarray, theta2d: float | None,
                    index: int | None) -> float:
    """RMS over time of the torso coordinate ``x[:, index]`` minus its target ``theta2d``
    (trapezoidal); NaN without a target, a torso coordinate or a duration."""
    T = float(t[-1] - t[0]) if len(t) else 0.0
    if theta2d is None or index is None or not T > 0:
        return float("nan")
    e2 = (x[:, index] - theta2d) ** 2
    return float(np.sqrt(np.trapezoid(e2, t) / T))


def torso_index(metadata: dict, n_x: int) -> int | None:
    """The torso's coordinate in a run's state, from its metadata (``"torso_index"``, which
    the walks record from the model); a run without it: coordinate 1 for a state of at least
    four entries (the paper's robot), else none."""
    if "torso_index" in metadata:
        return metadata["torso_index"]
    return 1 if n_x >= 4 else None


def gait_metrics(traj, *, total_mass: float | None = None, g: float | None = None,
                 theta2d: float | None = None) -> GaitMetrics:
    """Metrics of a :class:`~rimless.sim.Trajectory` (mass, g and theta2d default to the run's
    parameters in ``traj.metadata["params"]``)."""
    params = traj.metadata.get("params", {})
    robot = params.get("robot", {})
    if total_mass is None:  # the model's (a walk's metadata), else the wheel's m1 + m2
        total_mass = float(traj.metadata.get(
            "total_mass", float(robot.get("m1", np.nan)) + float(robot.get("m2", np.nan))))
    if g is None:
        g = float(traj.metadata.get("g", robot.get("g", 9.8)))
    if theta2d is None:
        theta2d = controller_target(params)
    T = traj.duration
    speed = float((traj.hub[-1, 0] - traj.hub[0, 0]) / T) if T > 0 else float("nan")
    power = float((traj.work[-1] - traj.work[0]) / T) if T > 0 else float("nan")
    times = np.array([i.t for i in traj.impacts])
    feet = np.array([i.foot[0] for i in traj.impacts])
    period = float(np.mean(np.diff(times))) if len(times) > 1 else float("nan")
    length = float(np.mean(np.diff(feet))) if len(feet) > 1 else float("nan")
    rms = torso_rms_error(traj.t, traj.x, theta2d, torso_index(traj.metadata, traj.x.shape[1]))
    return GaitMetrics(speed=speed, mean_power=power,
                       specific_resistance=specific_resistance(power, total_mass, g, speed),
                       step_period=period, step_length=length, torso_rms_error=rms)
