"""``rimless/Walk3D-v0``: the MuJoCo robot of :mod:`rimless.sim3d` as a Gymnasium environment.

One environment step is one control period (``control_period``, default 5 ms: the Walk2D
step) of the loop of :func:`rimless.sim3d.run_walk3d`, unchanged: at every physics step
(``mujoco.timestep``, 1 ms) ``mj_step1``, the state estimate
(:class:`~rimless.sim3d.estimator.StateEstimator`, through the link of
:mod:`rimless.sim3d.link`), the touchdown bookkeeping and the fall rules
(:data:`rimless.sim3d.loop.RULES_3D`), then the torque tau = u + du (t + h/2 - t_k) clipped to
+-``mujoco.torque_limit``, ``mj_step2``, and the actuator work |tau * hip velocity| h.  Driven
by OZC with the same period (:mod:`rimless.envs.policies`) it walks as ``rimless walk3d``.

Spaces: the observation is the estimate the controller sees, ``[theta1, theta2, dtheta1,
dtheta2]`` [rad, rad/s] (the 2D model's coordinates of the stance spoke), optionally with the
impact flag and the time since the last touchdown [s]; the action is ``[u1]`` [N m] held, or
``[u1 [N m], du1 [N m/s]]`` ramped (``action_mode``), bounded by the motor's torque limit
(10 N m).  Reward as Walk2D's, the progress being the hub's displacement along x [m] and the
scale the 3D robot's nominal step length.  Terminated when the robot falls (torso or hub on the
ground, torso below horizontal, roll or yaw beyond their limits, off the terrain) or stalls;
truncated at ``sim.steps`` touchdowns or after ``sim.duration`` (20 s for ``paper-3d``; each
episode at most that long), or after ``max_episode_steps``.  ``render_mode="rgb_array"``
renders the ``follow`` camera.  ``reset(seed=...)`` seeds the generator of the optional initial
perturbation (``init_noise``); the terrain is the config's (``mujoco.terrain``).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from rimless.envs.walk2d import step_outcome, walker_spaces
from rimless.metrics import specific_resistance
from rimless.params import Config, ParameterError, make_config
from rimless.sim.loop import SampleClock
from rimless.sim3d.builder import build_robot
from rimless.sim3d.loop import MujocoLoop, controller_model

__all__ = ["Walk3DEnv"]


class Walk3DEnv(gym.Env):
    """The 3D rimless wheel with a torso in MuJoCo, one control period per step.

    Parameters
    ----------
    preset, config, overrides
        The configuration (default ``paper-3d``: Table V robot, flat ground, 20 s).
    control_period : float
        One step [s], a multiple of ``mujoco.timestep`` (default 0.005).
    action_mode : {"hold", "ramp"}
    observe_impact, observe_time_since_impact : bool
    reward, energy_weight, reward_scale, fall_penalty, max_episode_steps
        As :class:`~rimless.envs.walk2d.Walk2DEnv`.
    init_noise : float
        Standard deviation of a Gaussian perturbation of x0 at each reset (0: none).
    render_mode : None or "rgb_array"
    width, height : int
        Size of the rendered image [px].
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    #: the controller paths a controller policy of this environment needs
    controller_paths = ("env", "walk3d")

    def __init__(self, *, preset: str = "paper-3d", config: Config | None = None,
                 overrides: dict[str, Any] | None = None, control_period: float = 0.005,
                 action_mode: str = "hold", observe_impact: bool = False,
                 observe_time_since_impact: bool = False, reward: str = "progress_energy",
                 energy_weight: float = 1.0, reward_scale: float | None = None,
                 fall_penalty: float = 0.0, max_episode_steps: int | None = None,
                 init_noise: float = 0.0, render_mode: str | None = None, width: int = 480,
                 height: int = 272) -> None:
        super().__init__()
        if render_mode not in (None, "rgb_array"):
            raise ParameterError(f"render_mode: {render_mode!r} is not one of None, "
                                 f"'rgb_array'")
        if action_mode not in ("hold", "ramp"):
            raise ParameterError(f"action_mode: {action_mode!r} is not one of 'hold', 'ramp'")
        if reward not in ("progress_energy", "progress"):
            raise ParameterError(f"reward: {reward!r} is not one of 'progress_energy', "
                                 f"'progress'")
        cfg = make_config(preset, overrides) if config is None else \
            config.replace(**(overrides or {}))
        if cfg.model != "rimless-torso":
            raise ParameterError(f"model: the 3D robot is the wheel with a torso "
                                 f"('rimless-torso'), got {cfg.model!r}")
        if cfg.sim.sample_clock != "free":
            raise ParameterError("sim.sample_clock: the 3D walk runs the free clock ('free')")
        self.config = cfg
        # mujoco after rimless.sim3d (imported above), which picks the offscreen GL backend
        # before mujoco's first import
        import mujoco

        self._mj = mujoco
        self.robot = build_robot(cfg)
        self.model = self.robot.model
        self.data = mujoco.MjData(self.model)
        self.h = h = float(self.model.opt.timestep)
        self.period = float(control_period)
        n_sub = self.period / h
        if not (self.period > 0 and abs(n_sub - round(n_sub)) < 1e-9 and round(n_sub) >= 1):
            raise ParameterError(f"control_period: must be a positive multiple of "
                                 f"mujoco.timestep = {h:g} s, got {control_period}")
        #: the controllers' model: the nominal 2D model on level ground (run_walk3d's)
        self.controller_model = controller_model(cfg)
        r, mj = cfg.robot, cfg.mujoco
        self.torque_limit = float(mj.torque_limit)
        self.action_mode = action_mode
        self.observe_impact = bool(observe_impact)
        self.observe_time = bool(observe_time_since_impact)
        self.energy_weight = float(energy_weight) if reward == "progress_energy" else 0.0
        self.total_mass, self.g = float(r.m1) + float(r.m2), float(r.g)
        self._mg = self.total_mass * self.g
        step_length = 2.0 * r.l1 * math.sin(0.5 * r.inter_leg_angle)
        self.reward_scale = float(step_length if reward_scale is None else reward_scale)
        self.fall_penalty = float(fall_penalty)
        self.max_episode_steps = max_episode_steps
        self.init_noise = float(init_noise)
        self.render_mode = render_mode
        self._size = (int(height), int(width))
        self._renderer: Any = None
        # the one MuJoCo loop (physics steps, estimate, touchdowns, terminal rules, torque)
        self._loop = MujocoLoop(cfg, self.robot, self.data, torque_limit=self.torque_limit)
        self.observation_space, self.action_space = walker_spaces(
            self.observe_impact, self.observe_time, self.torque_limit, self.period, action_mode)
        self._ready = False

    # ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        x0 = options.pop("x0", None)
        if options:
            raise ParameterError(f"options: unknown key {next(iter(options))!r} (x0)")
        x0 = self.config.initial_state() if x0 is None else np.array(x0, float).reshape(-1)
        if self.init_noise > 0:
            x0 = x0 + self.init_noise * self.np_random.standard_normal(x0.shape)
        self.x0 = x0
        loop = self._loop
        loop.start(x0)
        self._clock = SampleClock(0.0, self.period)
        self.steps = 0
        self.n_steps = 0
        self._impact_flag = False
        self._t_impact = 0.0
        self._measure()
        self.hub0 = self._hub_x
        self._clock.advance()  # the sample at t = 0 is the first action's
        self._ready = True
        return self._obs(), {"t": 0.0, "impact": False}

    def _measure(self) -> None:
        """The loop's top of a physics step (:meth:`rimless.sim3d.loop.MujocoLoop.measure`),
        and the time of the last forward touchdown."""
        loop = self._loop
        loop.measure()
        self.steps = loop.switches
        if loop.impact_seen:
            self._t_impact = loop.t
        self._x_seen = loop.x_seen
        self._hub_x = loop.hub[0]
        self._t = loop.t
        self._stop = loop.stop

    def _obs(self) -> np.ndarray:
        x = list(self._x_seen)
        if self.observe_impact:
            x.append(1.0 if self._impact_flag else 0.0)
        if self.observe_time:
            x.append(self._t - self._t_impact)
        return np.array(x, float)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("Walk3DEnv.step: call reset() first (or after the episode end)")
        a = np.asarray(action, dtype=float).reshape(-1)
        n = 1 if self.action_mode == "hold" else 2
        if a.size != n or not np.all(np.isfinite(a)):
            raise ValueError(f"action: expected {n} finite values, got {a.tolist()}")
        # the torque is clipped where it is applied (run_walk3d's rule), not the action
        u = float(a[0])
        du = float(a[1]) if n == 2 else 0.0
        loop = self._loop
        hub_before, work_before = self._hub_x, loop.work
        loop.hold(u, du)
        impacts_before = self.steps
        while True:
            loop.step(loop.torque())  # the torque over this physics step, as run_walk3d's
            self._measure()
            if self._stop is not None:
                break
            clock = self._clock
            if clock.due(self._t):
                while clock.due(self._t):
                    clock.advance()
                break
        self._impact_flag = self.steps > impacts_before
        self.n_steps += 1
        dx, dw = self._hub_x - hub_before, loop.work - work_before
        reward, terminated, truncated = step_outcome(self, dx, dw)
        info: dict[str, Any] = {"t": self._t, "impact": self._impact_flag, "steps": self.steps}
        if terminated or truncated:
            self._ready = False
            info["walk"] = self.summary()
        return self._obs(), reward, terminated, truncated, info

    def summary(self) -> dict[str, Any]:
        """The walk so far (status, steps, duration [s], speed along x [m/s], SR, mean power
        [W]), as :meth:`rimless.sim.Trajectory.summary` computes them for ``run_walk3d``."""
        T = float(self._t)
        work = self._loop.work
        speed = float((self._hub_x - self.hub0) / T) if T > 0 else float("nan")
        power = float(work / T) if T > 0 else float("nan")
        stop = self._stop
        return {"status": "running" if stop is None else stop.status.value,
                "reason": "" if stop is None else stop.reason, "steps": self.steps,
                "duration_s": T, "speed_mps": speed,
                "specific_resistance": specific_resistance(power, self.total_mass, self.g,
                                                           speed),
                "mean_power_w": power, "work_j": work, "env_steps": self.n_steps}

    # ------------------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self.model.light_castshadow[:] = False  # shadows double the time per frame
            self._renderer = self._mj.Renderer(self.model, height=self._size[0],
                                             width=self._size[1])
        self._renderer.update_scene(self.data, camera="follow")
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
