"""The 3D walk: MuJoCo physics, the state estimator and a sampled controller in the loop.

Each physics step of ``mujoco.timestep``:

1. ``mj_step1`` (positions, contacts), then measure the state (:mod:`rimless.sim3d.estimator`)
   and pass it through the link (:mod:`rimless.sim3d.link`: ``mujoco.link_period``,
   ``mujoco.sensing_delay``, ``mujoco.estimate``; by default the controller sees every step's
   estimate at once), both in one C call that also tests the fall rules
   (:class:`~rimless.sim3d.measure.Measurement`);
2. at the controller's samples (every ``controller.period``) ask it for a
   :class:`~rimless.control.ControlAction` on the state the link delivered, passing
   ``impact=True`` at the first sample after the link delivered a stance change;
3. apply tau(t) = u + du (t - t_k) at the middle of the step (the ramp of paper notes 10, a
   zero-order hold when du = 0 or ``mujoco.hold = "zero_order"``), clipped to
   +-``mujoco.torque_limit``;
4. ``mj_step2`` (integrate), and add |tau * hip joint velocity| dt (mean of the velocities at
   both ends of the step) to the actuator work (eq 33's power, with the joint's own velocity
   instead of dtheta2 - dtheta1: the same quantity, measured by the encoder).

The controller's internal model is the nominal 2D model on level ground (the paper's Section 3.3:
"the mathematical model for the control is defined as 2D").  The control sample is the one of
the 2D simulator (:class:`rimless.sim.loop.ControlSampler`: due times, impact flag, divergence,
diagnostics).  The run stops (:data:`RULES_3D`, with the 2D walker's rules where they apply)
with status "fell" when the state is not finite, the torso is at or below horizontal, the hub
or torso touches the ground, the hub axis tilts beyond ``roll_limit``, the heading turns beyond
``yaw_limit`` or the robot leaves the terrain; "stalled" when the wheel rolls back onto the
spoke behind; "solver_diverged" when the controller fails.

The result is a :class:`rimless.sim.Trajectory` with one row per physics step, so that
``summary()`` gives the same JSON object as ``rimless walk``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from rimless.control import make_controller, require_path
from rimless.metrics import specific_resistance
from rimless.model import build_model
from rimless.params import Config, GroundParams, ParameterError
from rimless.sim.loop import ControlSampler
from rimless.sim.trajectory import Impact, Trajectory
from rimless.sim3d.builder import Robot3D, build_robot
from rimless.sim3d.measure import Measurement
from rimless.status import (
    COMPLETED,
    NOT_FINITE,
    ROLLED_BACK,
    TORSO_DOWN,
    Status,
    Stop,
    TerminalRule,
    time_stop,
)

if TYPE_CHECKING:
    from rimless.control import Controller

STATE_NAMES = ("theta1", "theta2", "dtheta1", "dtheta2")
#: The 3D rules beyond the planar walker's (NOT_FINITE, TORSO_DOWN, ROLLED_BACK).
BODY_CONTACT = TerminalRule(Status.FELL, "hub or torso touched the ground")
ROLLED_OVER = TerminalRule(Status.FELL, "roll beyond mujoco.roll_limit")
TURNED = TerminalRule(Status.FELL, "yaw beyond mujoco.yaw_limit")
OFF_TERRAIN = TerminalRule(Status.FELL, "left the terrain")
RULES_3D = (NOT_FINITE, BODY_CONTACT, TORSO_DOWN, ROLLED_OVER, TURNED, OFF_TERRAIN, ROLLED_BACK)
PLUS_WINDOW_S = 0.03  # [s] longest wait for the old stance foot to leave (end of a soft impact)


def controller_model(config: Config):
    """The controller's internal model: the 2D rimless wheel with torso on level ground."""
    return build_model("rimless-torso", config.robot, GroundParams())


def initial_state(robot: Robot3D, data: mujoco.MjData, x0: np.ndarray) -> None:
    """Put the robot at x0 = [theta1, theta2, dtheta1, dtheta2] with spoke 0 standing at the
    origin and the stance foot's velocity zero (the 2D model's pinned foot)."""
    r = robot.config.robot
    th1, th2, dth1, dth2 = (float(v) for v in x0)
    ground = robot.terrain.height(0.0, 0.0)
    rf = robot.config.mujoco.foot_radius
    hub = np.array([robot.foot_offset * math.sin(th1), 0.0,
                    ground + rf + robot.foot_offset * math.cos(th1)])
    data.qpos[:] = 0.0
    data.qvel[:] = 0.0
    data.qpos[0:3] = hub
    data.qpos[3:7] = [math.cos(0.5 * th1), 0.0, math.sin(0.5 * th1), 0.0]
    data.qpos[robot.hip_joint_qpos] = th2 - th1
    data.qvel[0:3] = [r.l1 * dth1 * math.cos(th1), 0.0, -r.l1 * dth1 * math.sin(th1)]
    data.qvel[3:6] = [0.0, dth1, 0.0]
    data.qvel[robot.hip_joint_qvel] = dth2 - dth1
    data.time = 0.0
    mujoco.mj_forward(robot.model, data)


class MujocoLoop:
    """The one MuJoCo loop: a 3D walk's physics steps, resumable, shared by :func:`run_walk3d`
    and ``rimless/Walk3D-v0`` (which add the controller's samples and the rows, or the action
    and the reward).

    * :meth:`start`: the robot at x0 (spoke 0 standing at the origin), a fresh estimator;
    * :meth:`measure`: at physics step ``i`` (time ``t = i h``), ``mj_step1`` (after the first),
      the state estimate, what the link delivers of it (:attr:`x_seen`, and
      :attr:`impact_seen` when a touchdown arrived), the touchdowns (counted at the switch of
      the stance spoke, :attr:`switches`), then the terminal rules in
      order: rolled back (a switch backwards), the 3D rules (:data:`RULES_3D`), ``sim.steps``
      touchdowns, the end of the time;
    * :meth:`hold`: the input from now on, u + du (t - t_k) (du dropped by
      ``mujoco.hold = "zero_order"``);
    * :meth:`torque` and :meth:`step`: the torque over the physics step (the input at its
      middle, clipped to +-``torque_limit``), ``mj_step2`` and the actuator work |tau * hip
      velocity| h (mean of the velocities at both ends of the step).

    Attributes read by the callers: ``i``, ``t``, ``e`` (the estimate), ``hub`` (x, y, z),
    ``x_seen``, ``impact_seen``, ``switches``, ``stop``, ``work``, ``u``, ``du``, ``t_k``."""

    def __init__(self, config: Config, robot: Robot3D, data: mujoco.MjData, *,
                 torque_limit: float | None = None) -> None:
        mj, sim = config.mujoco, config.sim
        self.config, self.robot, self.data = config, robot, data
        self.model = robot.model
        self.h = float(self.model.opt.timestep)
        self.limit = float(mj.torque_limit if torque_limit is None else torque_limit)
        self.t_stop = sim.duration if sim.duration is not None else sim.max_duration
        self.has_duration = sim.duration is not None
        self.n_phys = int(round(self.t_stop / self.h))
        self.ramp = mj.hold == "controller"
        self.steps_target = sim.steps if sim.duration is None else None
        self._mj = mj
        self._qvel, self._ctrl = data.qvel, data.ctrl
        self._hip_v = robot.hip_joint_qvel

    def start(self, x0: np.ndarray) -> None:
        """The robot at ``x0`` at t = 0, before the first :meth:`measure`."""
        initial_state(self.robot, self.data, x0)
        self.meas = Measurement(self.robot, self._mj, self.h, self.data)
        self.i = 0
        self.t = 0.0
        self.work = 0.0
        self.switches = 0
        self.u = self.du = self.t_k = 0.0
        self.stop: Stop | None = None

    def measure(self) -> None:
        """The top of physics step ``i`` (class docstring); sets ``stop`` when the walk ends
        here."""
        i = self.i
        t = self.t = i * self.h
        if i:
            # mj_step1: kinematics and contacts of the current state (after mj_step, xpos and
            # xmat would still be those of the state before the step); mj_step2 integrates.
            mujoco.mj_step1(self.model, self.data)
        meas = self.meas
        e = self.e = meas.measure(i)
        self.hub = meas.hub
        stop = None
        if e.switched:
            self.switches += 1
            if e.switched < 0:
                stop = Stop.of(ROLLED_BACK)
        if stop is None and meas.rule:
            stop = _fall_stop(meas.rule, e)
        if stop is None and self.steps_target is not None \
                and self.switches >= self.steps_target:
            stop = Stop.of(COMPLETED)
        if stop is None and i >= self.n_phys:
            stop = time_stop(t, self.t_stop, self.has_duration) or Stop.of(COMPLETED)
        self.x_seen = meas.x_seen
        self.impact_seen = meas.impact_seen
        self.stop = stop

    def hold(self, u: float, du: float) -> None:
        """The input of a control sample now: u from here on, ramping by du."""
        self.u, self.du, self.t_k = u, du if self.ramp else 0.0, self.t

    def torque(self) -> float:
        """The torque over the coming physics step (the input at its middle, clipped)."""
        lim = self.limit
        return min(lim, max(-lim, self.u + self.du * (self.t + 0.5 * self.h - self.t_k)))

    def step(self, tau: float) -> None:
        """Physics step ``i`` with the torque ``tau``: ``mj_step2`` and the work; then
        ``i + 1``."""
        qvel, hv = self._qvel, self._hip_v
        self._ctrl[0] = tau
        v0 = qvel[hv]
        mujoco.mj_step2(self.model, self.data)
        self.work += abs(tau * 0.5 * (v0 + qvel[hv])) * self.h
        self.i += 1


def run_walk3d(config: Config, *, controller: Controller | None = None,
               robot: Robot3D | None = None,
               on_step: Callable[[mujoco.MjData, int], None] | None = None) -> Trajectory:
    """Simulate the 3D walk of ``config`` for ``config.sim.duration`` seconds.

    Parameters
    ----------
    config : Config
        Robot (``config.robot``), world (``config.mujoco``), controller (``config.controller``
        with ``config.ozc`` / ``config.nmpc``), x0 and duration (``config.sim``; ``sim.steps``
        without a duration stops after that many impacts, at most ``sim.max_duration``).
    controller : Controller, optional
        Overrides the one named in the config (e.g. a remote controller).
    robot : Robot3D, optional
        A compiled world to reuse (must be built from the same config).
    on_step : callable(data, step), optional
        Called with the initial state (step 0) and after every physics step (rendering).

    Returns
    -------
    Trajectory
        Rows at every physics step; ``x`` is the estimate the controller saw (undelayed),
        ``u`` the applied torque [N m], ``work`` the actuator work [J], ``hub`` (x, z) [m],
        ``foot`` the stance foot (x, z) = hub - l1 (sin theta1, cos theta1) [m].  Metadata holds
        the wall times (``setup_s``, ``loop_s``), the loop's real-time factor, the largest roll
        and yaw and the lateral drift; ``status`` and ``reason`` say how it ended.
    """
    if config.model != "rimless-torso":
        raise ParameterError(f"model: the 3D robot is the wheel with a torso ('rimless-torso'), "
                             f"got {config.model!r}")
    if config.ground.roughness > 0.0 or config.ground.terrain_heights:
        raise ParameterError("ground.roughness: per-step footholds are the 2D model's rough "
                             "ground; the 3D walk takes its terrain from mujoco.terrain")
    if config.sim.sample_clock != "free":
        raise ParameterError("sim.sample_clock: the 3D walk runs the free clock ('free'); "
                             "'impact' needs the exact touchdowns of the 2D model")
    wall0 = time.perf_counter()
    robot = build_robot(config) if robot is None else robot
    if controller is None:
        require_path(config, "walk3d", "the MuJoCo walk")
        controller = make_controller(config, controller_model(config))
    mj, r = config.mujoco, config.robot
    data = mujoco.MjData(robot.model)
    x0 = config.initial_state()
    loop = MujocoLoop(config, robot, data)
    loop.start(x0)
    loop0 = time.perf_counter()
    l1 = r.l1
    # one row per physics step: t, x (4), tau, work, hub x, hub z, roll, yaw
    rows: list[tuple[float, ...]] = []
    add_row = rows.append
    impacts: list[Impact] = []
    open_impact: dict | None = None
    sampler = ControlSampler(controller, t0=0.0, n_u=1)
    heading_dist = 0.0
    qvel = data.qvel
    sampler.reset(0.0, x0)
    if on_step is not None:
        on_step(data, 0)
    row = 0
    cos, sin, h = math.cos, math.sin, loop.h
    while True:
        loop.measure()
        t, e, stop = loop.t, loop.e, loop.stop
        x = e.x
        hub_x, _, hub_z = loop.hub
        # the soft impacts, from the new foot's first touch to the old foot's lift-off
        if e.switched:
            if open_impact is not None:
                impacts.append(_close(open_impact, x))
            x_minus = (e.theta_prev, *x[1:])
            open_impact = {"t": t, "index": row, "x_minus": x_minus,
                           "foot": (hub_x - l1 * math.sin(x[0]), hub_z - l1 * math.cos(x[0]))}
        elif open_impact is not None and (e.n_contact <= 1
                                          or t - open_impact["t"] >= PLUS_WINDOW_S):
            impacts.append(_close(open_impact, x))
            open_impact = None
        if loop.impact_seen:
            sampler.note_impact()
        if stop is None and sampler.due(t):
            stop = sampler.sample(t, np.array(loop.x_seen))
            loop.hold(float(sampler.u[0]), float(sampler.du[0]))
            while sampler.due(t):  # a control period shorter than the physics step
                sampler.clock.advance()
        tau = loop.torque()
        add_row((t, *x, tau, loop.work, hub_x, hub_z, e.roll, e.yaw))
        row += 1
        if stop is not None:
            break
        loop.step(tau)
        # progress along the robot's own heading (the free joint's linear velocity is in world)
        v0, v1 = qvel[:2].tolist()
        heading_dist += (v0 * cos(e.yaw) + v1 * sin(e.yaw)) * h
        if on_step is not None:
            on_step(data, loop.i)
    rec = np.array(rows, float).reshape(row, 11)
    if open_impact is not None:
        impacts.append(_close(open_impact, tuple(rec[-1, 1:5])))
    end = time.perf_counter()
    wall, loop_s = end - wall0, end - loop0
    X, hub = rec[:, 1:5], rec[:, 7:9]
    foot = hub - l1 * np.column_stack([np.sin(X[:, 0]), np.cos(X[:, 0])])
    traj = Trajectory(
        t=rec[:, 0].copy(), x=X.copy(), u=rec[:, 5:6].copy(), w=np.zeros((row, 2)),
        work=rec[:, 6].copy(), hub=hub.copy(), foot=foot, impacts=impacts,
        status=stop.status, reason=stop.reason, state_names=STATE_NAMES,
        **sampler.diagnostics())
    traj.metadata.update({
        "controller": controller.name, "model": "mujoco-3d", "params": config.to_dict(),
        "terrain": mj.terrain, "wall_s": wall, "setup_s": wall - loop_s, "loop_s": loop_s,
        # simulated seconds per wall second of the loop (without building the world and the
        # controller, which a sweep pays once per run as well: see setup_s)
        "realtime_factor": float(rec[-1, 0] / loop_s) if loop_s > 0 else float("nan"),
        "roll_max_rad": float(np.max(np.abs(rec[:, 9]))),
        "yaw_max_rad": float(np.max(np.abs(rec[:, 10]))),
        "lateral_drift_m": float(data.qpos[1]),
        # speed along the robot's heading; speed_mps of the summary is along x (the paper's
        # walking direction), which a turning robot makes less of
        "heading_speed_mps": heading_dist / rec[-1, 0] if rec[-1, 0] > 0 else float("nan"),
        "specific_resistance_late": _late_sr(rec, r.m1 + r.m2, r.g),
    })
    if stop.detail:
        traj.metadata["detail"] = stop.detail
    return traj


def _late_sr(rec: np.ndarray, mass: float, g: float) -> float:
    """SR (eq 33) over the walk after its start transient: from t = min(5 s, T / 2) on."""
    t = rec[:, 0]
    if len(t) < 3 or t[-1] <= 0:
        return float("nan")
    i = int(np.searchsorted(t, min(5.0, 0.5 * t[-1])))
    T = t[-1] - t[i]
    if T <= 0:
        return float("nan")
    return specific_resistance((rec[-1, 6] - rec[i, 6]) / T, mass, g,
                               (rec[-1, 7] - rec[i, 7]) / T)


def _close(open_impact: dict, x_now) -> Impact:
    """A soft impact, from the new foot's first touch (x_minus, relative to the old spoke) to
    the old foot's lift-off (x_plus, relative to the new spoke)."""
    return Impact(t=open_impact["t"], index=open_impact["index"],
                  x_minus=np.array(open_impact["x_minus"], float),
                  x_plus=np.array(x_now, float), impulse=np.zeros(2),
                  foot=np.array(open_impact["foot"], float))


def _fall_stop(rule: int, e) -> Stop:
    """The stop of the fall rule ``measure.c`` found (its code: the index into
    :data:`RULES_3D` plus one, in that order: not finite, hub or torso contact, the torso at
    or below horizontal (:func:`rimless.status.torso_beyond_horizontal`), roll, yaw, off the
    terrain less :data:`rimless.sim3d.measure.TERRAIN_MARGIN`; the stall rule is the
    estimator's, checked at the leg switch)."""
    r = RULES_3D[rule - 1]
    if r is ROLLED_OVER:
        return Stop.of(r, f"roll {e.roll:.2f} rad")
    if r is TURNED:
        return Stop.of(r, f"yaw {e.yaw:.2f} rad")
    return Stop.of(r)
