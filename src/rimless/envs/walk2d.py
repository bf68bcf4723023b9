"""``rimless/Walk2D-v0``: the exact 2D hybrid model as a Gymnasium environment.

One environment step is one control period (``control_period``, default the config's
controller period: 5 ms for ``paper-2d``).  Within it the loop of
:func:`rimless.sim.simulator.run` runs unchanged: the period is cut at the disturbance
redraws, each cut is one call of the simulator's compiled integration interval
(:func:`rimless.sim.integrator.build_stepper`), a guard crossing is located by scipy's
``brentq`` on the same interval with the simulator's tolerances and the
:class:`~rimless.hybrid.WalkerHybridSystem` reset (impact map, leg relabelling, foot advance)
is applied there, and the time rules are :class:`rimless.sim.loop.SampleClock`'s.  The
action is the control sample: driven by OZC or NMPC (:mod:`rimless.envs.policies`) the
environment gives the walk of ``rimless walk`` to the last bit.

Spaces (float64, so that a classical controller sees the simulator's numbers exactly):

* **observation** ``[theta1 [rad], theta2 [rad], dtheta1 [rad/s], dtheta2 [rad/s]]`` at the
  sample: theta1 the stance leg from the ground normal, theta2 the torso from the vertical, both
  positive forward; optionally followed by the impact flag (1.0 when a touchdown happened
  during the last step, else 0.0; ``observe_impact``) and the time since the last touchdown or
  the reset [s] (``observe_time_since_impact``).  Angles are bounded by +-pi, rates and the
  time unbounded.
* **action**, ``action_mode="hold"``: ``[u1]``, the hip torque [N m] held over the period
  (zero-order hold), in +-``torque_limit`` (a robot with more inputs: all of them, e.g. the
  three-link biped's ``[u1, u2]``, and its observation its whole state [q, dq]).
  ``action_mode="ramp"``: ``[u1, du1]`` (``[u..., du...]``), the torque
  at the sample [N m] and its rate [N m/s] until the next sample, u(t) = u1 + du1 (t - t_k)
  (the ramp of the NMPC's u1 integrator, paper notes 10); u1 in +-``torque_limit`` and du1 in
  +-2 ``torque_limit`` / period, clipped further so that the ramp stays within the limit.
  Actions outside the space are clipped; ``torque_limit=None`` leaves them unbounded.

Reward (per step, ``reward="progress_energy"``, the default)::

    r = (dx_hub - energy_weight * dW / (M g)) / reward_scale

with dx_hub the hub's forward displacement [m] and dW the actuator work |u1 (dtheta2 -
dtheta1)| integrated over the step [J] (the integral of eq 33, carried by the integrator), M the
total mass, g gravity, ``reward_scale`` by default the nominal step length 2 l1 sin(alpha / 2)
(0.306 m for ``paper-2d``).  An episode's return is (X / step length) (1 - SR) for a walk of
hub displacement X and specific resistance SR: about the number of steps walked times
(1 - SR).  ``reward="progress"`` drops the energy term.  ``fall_penalty`` is subtracted at a
fall or stall.

Episode end: **terminated** when a terminal rule of the walker holds (:mod:`rimless.status`:
state not finite, torso at or below horizontal, hub on the ground: "fell"; rolled back onto the
spoke behind: "stalled"); **truncated** at ``sim.steps`` touchdowns (the 20-step walk of the
paper; the episode ends at the touchdown, inside the period, as ``rimless walk`` does), at
``sim.duration`` or ``sim.max_duration``, or after ``max_episode_steps`` steps.  The final
``info["walk"]`` holds the walk's summary (status, steps, duration, speed, SR, mean power),
computed as :meth:`rimless.sim.Trajectory.summary` computes it.

``reset(seed=s)`` draws the disturbance sequence :func:`rimless.sim.disturbance_sequence`
of seed ``s`` (the sequence of ``rimless walk --seed s``); a reset without a seed draws the next
disturbance seed from the environment's generator, so a seeded first reset makes the whole run
reproducible.  ``options``: ``{"x0": state}``, ``{"disturbance_seed": k}``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rimless.envs._plant import control_period as _control_period
from rimless.envs._plant import plant
from rimless.metrics import specific_resistance
from rimless.params import Config, ParameterError, make_config
from rimless.sim.disturbance import disturbance_sequence
from rimless.sim.hybrid_loop import HybridLoop
from rimless.sim.loop import SampleClock
from rimless.sim.simulator import disturbance_rows, terrain_offsets
from rimless.status import Status, Stop

__all__ = ["REWARDS", "Walk2DEnv", "env_config", "walk_summary"]

REWARDS = ("progress_energy", "progress")
ACTION_MODES = ("hold", "ramp")
#: Disturbance rows drawn at a reset (20 s at 5 ms); a longer walk draws the whole sequence.
_FIRST_DRAW = 4096


def env_config(preset: str = "paper-2d", config: Config | None = None,
               overrides: dict[str, Any] | None = None, sigma: float | None = None) -> Config:
    """The environment's Config: ``config`` or ``make_config(preset, overrides)``, with both
    disturbance standard deviations set to ``sigma`` [N m] when given."""
    cfg = make_config(preset, overrides) if config is None else config.replace(**(overrides or {}))
    if sigma is not None:
        cfg = cfg.replace(**{"sim.disturbance_std_contact": float(sigma),
                             "sim.disturbance_std_hip": float(sigma)})
    return cfg


def walk_summary(*, t: float, t0: float, hub_x: float, hub0: float, work: float, steps: int,
                 status: Status | None, reason: str, env_steps: int, total_mass: float,
                 g: float) -> dict[str, Any]:
    """A walk's summary as ``rimless walk --json`` reports it: status ("running" before the
    end), reason, steps, duration [s], speed [m/s], specific resistance, mean power [W], work
    [J] and environment steps, by the operations of :func:`rimless.metrics.gait_metrics` on
    the same numbers."""
    T = float(t - t0)
    speed = float((hub_x - hub0) / T) if T > 0 else float("nan")
    power = float((work - 0.0) / T) if T > 0 else float("nan")
    return {"status": "running" if status is None else Status(status).value, "reason": reason,
            "steps": int(steps), "duration_s": T, "speed_mps": speed,
            "specific_resistance": specific_resistance(power, total_mass, g, speed),
            "mean_power_w": power, "work_j": float(work), "env_steps": int(env_steps)}


def _box(low: list[float], high: list[float]) -> spaces.Box:
    return spaces.Box(np.array(low, float), np.array(high, float), dtype=np.float64)


def step_outcome(env: Any, dx: float, dw: float) -> tuple[float, bool, bool]:
    """Reward, terminated, truncated of one step of a walker environment (both): progress
    ``dx`` [m] minus ``energy_weight`` times the work ``dw`` over M g, in ``reward_scale``;
    terminated when the walk fell or stalled (less ``fall_penalty``), truncated when it ended
    otherwise or at ``max_episode_steps``."""
    reward = (dx - env.energy_weight * dw / env._mg) / env.reward_scale
    stop = env._stop
    terminated = stop is not None and stop.status in (Status.FELL, Status.STALLED)
    truncated = stop is not None and not terminated
    if terminated:
        reward -= env.fall_penalty
    if not (terminated or truncated) and env.max_episode_steps is not None \
            and env.n_steps >= env.max_episode_steps:
        truncated = True
    return reward, terminated, truncated


def walker_spaces(observe_impact: bool, observe_time: bool, torque_limit: float | None,
                  period: float, action_mode: str, n_q: int = 2, n_u: int = 1
                  ) -> tuple[spaces.Box, spaces.Box]:
    """The observation and action spaces of a planar walker's state (both environments): the
    state [q (rad), dq (rad/s)] of ``n_q`` coordinates with the optional impact flag and time
    since the touchdown [s]; the ``n_u`` inputs u [N m] (``hold``) or u and their rates du
    [N m/s] (``ramp``: [u..., du...]) within ``torque_limit``."""
    inf, pi = math.inf, math.pi
    low, high = [-pi] * n_q + [-inf] * n_q, [pi] * n_q + [inf] * n_q
    if observe_impact:
        low, high = [*low, 0.0], [*high, 1.0]
    if observe_time:
        low, high = [*low, 0.0], [*high, inf]
    L = inf if torque_limit is None else torque_limit
    if action_mode == "hold":
        return _box(low, high), _box([-L] * n_u, [L] * n_u)
    return _box(low, high), _box([-L] * n_u + [-2 * L / period] * n_u,
                                 [L] * n_u + [2 * L / period] * n_u)


class Walk2DEnv(gym.Env):
    """The planar rimless wheel with a torso, one control period per step (module docstring).

    Parameters
    ----------
    preset, config, overrides
        The configuration: ``config``, or ``make_config(preset, overrides)`` (``--set`` names:
        ``{"steps": 20, "x0": [...], "substep": 1e-4, ...}``).
    sigma : float, optional
        Standard deviation of both disturbance torques [N m] (paper notes 13; calibrated:
        2.733, paper notes 27).  Default: the config's (0 for ``paper-2d``).
    torque_limit : float or None
        Bound on the hip torque [N m] (default 10, the 3D robot's actuator); None: unbounded.
    action_mode : {"hold", "ramp"}
        ``[u1]`` held, or ``[u1, du1]`` ramped (NMPC).
    observe_impact, observe_time_since_impact : bool
        Append the impact flag / the time since the last touchdown to the observation.
    reward : {"progress_energy", "progress"}
    energy_weight : float
        Weight of the work term in units of SR (1: the specific resistance itself).
    reward_scale : float, optional
        Divides the reward [m] (default the nominal step length).
    fall_penalty : float
        Subtracted from the reward of a step that ends in a fall or stall.
    max_episode_steps : int, optional
        Truncate after this many steps (control periods).
    control_period : float, optional
        One step [s]; default the config's controller period.
    roughness, terrain_seed : float, int, optional
        Rough ground (``ground.roughness`` [m], ``ground.terrain_seed``; docs/rough-ground.md):
        the footholds of :func:`rimless.sim.simulator.terrain_offsets`, the same terrain in
        every episode.  Default: the config's (flat for ``paper-2d``).
    """

    metadata = {"render_modes": []}
    #: the controller paths a controller policy of this environment needs
    controller_paths = ("env",)

    def __init__(self, *, preset: str = "paper-2d", config: Config | None = None,
                 overrides: dict[str, Any] | None = None, sigma: float | None = None,
                 torque_limit: float | None = 10.0, action_mode: str = "hold",
                 observe_impact: bool = False, observe_time_since_impact: bool = False,
                 reward: str = "progress_energy", energy_weight: float = 1.0,
                 reward_scale: float | None = None, fall_penalty: float = 0.0,
                 max_episode_steps: int | None = None, control_period: float | None = None,
                 render_mode: str | None = None, roughness: float | None = None,
                 terrain_seed: int | None = None) -> None:
        super().__init__()
        if render_mode is not None:
            raise ParameterError(f"render_mode: Walk2D renders nothing, got {render_mode!r}")
        if action_mode not in ACTION_MODES:
            raise ParameterError(f"action_mode: {action_mode!r} is not one of "
                                 f"{', '.join(map(repr, ACTION_MODES))}")
        if reward not in REWARDS:
            raise ParameterError(f"reward: {reward!r} is not one of "
                                 f"{', '.join(map(repr, REWARDS))}")
        if torque_limit is not None and not (math.isfinite(torque_limit) and torque_limit > 0):
            raise ParameterError(f"torque_limit: must be a positive number [N m] or None, got "
                                 f"{torque_limit}")
        overrides = dict(overrides or {})
        if roughness is not None:
            overrides["ground.roughness"] = roughness
        if terrain_seed is not None:
            overrides["ground.terrain_seed"] = terrain_seed
        cfg = env_config(preset, config, overrides, sigma)
        self.config = cfg
        self.period = _period = _control_period(cfg, control_period)
        self.plant = plant(cfg, _period)
        p = self.plant
        self.system = p.system
        #: the model a classical controller of this environment is built for
        self.controller_model = p.model
        self.torque_limit = None if torque_limit is None else float(torque_limit)
        self.action_mode = action_mode
        self.observe_impact = bool(observe_impact)
        self.observe_time = bool(observe_time_since_impact)
        self.reward_kind = reward
        self.energy_weight = float(energy_weight) if reward == "progress_energy" else 0.0
        self.reward_scale = float(p.step_length if reward_scale is None else reward_scale)
        if not self.reward_scale > 0:
            raise ParameterError(f"reward_scale: must be > 0, got {reward_scale}")
        self.fall_penalty = float(fall_penalty)
        self.max_episode_steps = max_episode_steps
        self.render_mode = None
        sim = cfg.sim
        self._sigma = (float(sim.disturbance_std_contact), float(sim.disturbance_std_hip))
        self._dt_d = float(sim.disturbance_dt)
        self._span = sim.duration if sim.duration is not None else sim.max_duration
        self._has_duration = sim.duration is not None
        self._steps_limit = sim.steps if (sim.steps is not None and not self._has_duration) \
            else None
        self._resync = sim.sample_clock == "impact"
        self._exact = sim.impact_detection == "exact"
        self._n_dist = disturbance_rows(self._span, self._dt_d, self._resync)
        self._mg = p.total_mass * p.g
        #: guard offsets of rough ground (empty: flat); touchdown k reads (k - 1) mod n
        self._offs = terrain_offsets(cfg.ground, sim.steps)

        self.observation_space, self.action_space = walker_spaces(
            self.observe_impact, self.observe_time, self.torque_limit, _period, action_mode,
            n_q=self.system.n_x // 2, n_u=self.system.n_u)

        # the one hybrid loop (cuts, touchdowns, clocks), on the plant's integration interval
        self._n_x = self.system.n_x
        self._loop = HybridLoop(self.system, p.stepper, dt_d=self._dt_d,
                                clock=SampleClock(0.0, _period), exact=self._exact,
                                resync=self._resync)
        self._xs = self._loop.xs
        self._ready = False

    # ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        if "disturbance_seed" in options:
            dseed = int(options.pop("disturbance_seed"))
        elif seed is not None:
            dseed = int(seed)
        else:
            dseed = int(self.np_random.integers(0, 2**31 - 1))
        x0 = options.pop("x0", None)
        if options:
            raise ParameterError(f"options: unknown key {next(iter(options))!r} (x0, "
                                 f"disturbance_seed)")
        x0 = self.config.initial_state() if x0 is None else np.array(x0, float).reshape(-1)
        if x0.shape != (self._n_x,):
            raise ParameterError(f"options.x0: expected {self._n_x} values, got {x0.shape}")
        self.disturbance_seed = dseed
        self.t0 = 0.0
        self._loop.start(x0, t0=self.t0, t_stop=self.t0 + self._span,
                         has_duration=self._has_duration, steps_limit=self._steps_limit,
                         disturbance=self._draw(min(self._n_dist, _FIRST_DRAW)),
                         n_dist=self._n_dist, extend=lambda: self._draw(self._n_dist),
                         terrain=self._offs)
        self.steps = 0  # touchdowns
        self.n_steps = 0  # environment steps
        self._impact_flag = False
        self._t_impact = self.t0
        self._stop: Stop | None = None
        self._hub_x = self._arrive()
        self.hub0 = self._hub_x
        self._ready = True
        return self._obs(), {"t": self.t, "impact": False, "disturbance_seed": dseed}

    def _draw(self, n: int) -> np.ndarray:
        d = disturbance_sequence(self.disturbance_seed, n, *self._sigma)
        return np.ascontiguousarray(d[:, :self.system.n_w])

    def _obs(self) -> np.ndarray:
        x = self._xs[:self._n_x]
        if not (self.observe_impact or self.observe_time):
            return x.copy()
        extra = []
        if self.observe_impact:
            extra.append(1.0 if self._impact_flag else 0.0)
        if self.observe_time:
            extra.append(self.t - self._t_impact)
        return np.concatenate([x, extra])

    @property
    def t(self) -> float:
        """The time now [s]."""
        return self._loop.t

    def _arrive(self) -> float:
        """The top of the simulator's loop at a new time: the disturbance redraw, then the
        terminal rules and the time rule (which do not depend on the input a sample sets).
        Returns the hub's x [m]; sets ``_stop`` when the walk ends here."""
        loop = self._loop
        loop.redraw()
        self._stop, base = loop.assess()
        return float(base[0])

    def _hub(self) -> float:
        loop = self._loop
        return float(self.system.base_position(loop.xs[:self._n_x], loop.foot)[0])

    def _action(self, action: Any) -> tuple[np.ndarray, np.ndarray]:
        a = np.asarray(action, dtype=float).reshape(-1)
        n_u = self.system.n_u
        n = n_u if self.action_mode == "hold" else 2 * n_u
        if a.size != n:
            raise ValueError(f"action: expected {n} values ({self.action_mode} mode), got "
                             f"{a.size}")
        u = a[:n_u].copy()
        du = a[n_u:].copy() if n == 2 * n_u else np.zeros(n_u)
        if not all(map(math.isfinite, a.tolist())):
            raise ValueError(f"action: must be finite, got {a.tolist()}")
        L = self.torque_limit
        if L is not None:  # clipped (the values are finite, L > 0, lo < hi)
            u = np.minimum(np.maximum(u, -L), L)
            if n == 2 * n_u:
                lo, hi = (-L - u) / self.period, (L - u) / self.period
                du = np.minimum(np.maximum(du, lo), hi)
        return u, du

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("Walk2DEnv.step: call reset() first (or after the episode end)")
        u, du = self._action(action)
        xs = self._xs
        hub_before, work_before = self._hub_x, float(xs[-1])
        impacts = 0
        if self._stop is None:
            # the control sample (ControlSampler.sample): u from the sample on, ramping by du
            self._loop.hold(u, du)
            self._impact_flag = False
            impacts = self._advance()
        self.n_steps += 1
        hub_x = self._hub_x
        dx, dw = hub_x - hub_before, float(xs[-1]) - work_before
        reward, terminated, truncated = step_outcome(self, dx, dw)
        info: dict[str, Any] = {"t": self.t, "impact": impacts > 0, "steps": self.steps}
        if terminated or truncated:
            self._ready = False
            info["walk"] = self.summary()
        return self._obs(), reward, terminated, truncated, info

    def _advance(self) -> int:
        """Integrate from the sample to the next sample (or the end of the walk), as
        :func:`rimless.sim.simulator.run` does.  Returns the number of touchdowns."""
        loop = self._loop
        impacts = 0
        while True:
            if loop.advance():
                loop.touchdown()
                impacts += 1
                self.steps += 1
                self._impact_flag = True
                self._t_impact = loop.t
                if loop.complete:
                    self._hub_x = self._hub()
                    self._stop = Stop(Status.OK)
                    return impacts
            self._hub_x = self._arrive()
            if self._stop is not None or loop.clock.due(loop.t):
                return impacts

    # ------------------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The walk so far as ``rimless walk --json`` reports it (:func:`walk_summary`)."""
        stop = self._stop
        return walk_summary(t=self.t, t0=self.t0, hub_x=self._hub_x, hub0=self.hub0,
                            work=float(self._xs[-1]), steps=self.steps,
                            status=None if stop is None else stop.status,
                            reason="" if stop is None else stop.reason, env_steps=self.n_steps,
                            total_mass=self.plant.total_mass, g=self.plant.g)

    @property
    def state(self) -> np.ndarray:
        """The state x = [theta1, theta2, dtheta1, dtheta2] now (a copy)."""
        return self._xs[:self._n_x].copy()

    @property
    def disturbance(self) -> np.ndarray:
        """The disturbance rows of the episode drawn so far [N m] (a view)."""
        return self._loop.disturbance

    @property
    def foot(self) -> np.ndarray:
        """The stance foot's position [m] now (a copy)."""
        return self._loop.foot.copy()

    @property
    def sample_time(self) -> float:
        """The time of the current sample [s] (the next action's)."""
        return self.t
