"""Policies of the environments: the classical controllers, and small learned ones.

:class:`ControllerPolicy` puts any :class:`rimless.control.Controller` (OZC, C/GMRES NMPC, a
remote one...) behind the policy interface: ``reset(obs, info)`` at the episode start, then
``policy(obs, info) -> action`` at every step.  It tells the controller what
:class:`rimless.sim.loop.ControlSampler` tells it: the sample time (``info["t"]``, else the
policy's own count of periods, which is the same number on the free clock), the state (the
first four observation entries) and the impact flag (``info["impact"]``, else the observation's
flag when the environment appends it).  Its action is the controller's sample: ``[u]`` in the
environment's ``"hold"`` mode, ``[u, du]`` in ``"ramp"`` mode.

Why a ramped action: the NMPC treats u1 as an integrator state (paper notes 10), so its plant
input ramps within a period (du != 0).  A held action cannot express that, and the nearest
held input (the controller's ``input_mode="step"``: u1 + dt du1 held) is a different closed
loop.  The ``"ramp"`` action passes (u, du) to the integrator unchanged, so the walk is the
simulator's to the last bit; ``"hold"`` is the ramp mode with du = 0.

:class:`LinearPolicy` and :class:`MLPPolicy` are the learned baselines' policies: functions of
the state (and optionally the extra observation entries), batched over rows, saturated at the
torque limit, saved as JSON.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from rimless.control import make_controller, require_path
from rimless.params import ParameterError

__all__ = ["ControllerPolicy", "LinearPolicy", "MLPPolicy", "OZCBatchPolicy", "controller_policy",
           "load_policy"]


class ControllerPolicy:
    """A :class:`~rimless.control.Controller` as a policy of ``Walk2D`` / ``Walk3D``.

    Parameters
    ----------
    controller : Controller
    action_mode : {"hold", "ramp"}
        The environment's action mode.  In ``"hold"`` a sample with du != 0 raises.
    """

    def __init__(self, controller: Any, *, action_mode: str = "hold", n_x: int = 4) -> None:
        self.controller = controller
        self.period = float(controller.period)
        self.action_mode = action_mode
        self.n_x = int(n_x)  # the state's entries at the observation's start
        self._t0, self._k = 0.0, 0

    @property
    def name(self) -> str:
        return str(self.controller.name)

    def reset(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> None:
        """Reset the controller at the episode's first sample (``info["t"]``, default 0)."""
        self._t0 = float((info or {}).get("t", 0.0))
        self._k = 0
        self.controller.reset(self._t0, np.array(obs[:self.n_x], float))

    def __call__(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        info = info or {}
        t = float(info["t"]) if "t" in info else self._t0 + self._k * self.period
        impact = bool(info["impact"]) if "impact" in info else (
            len(obs) > self.n_x and bool(obs[self.n_x] > 0.5))
        act = self.controller.update(t, np.array(obs[:self.n_x], float), impact=impact)
        self._k += 1
        u = np.asarray(act.u, float).reshape(-1)
        du = np.asarray(act.du, float).reshape(-1)
        if self.action_mode == "ramp":
            return np.concatenate([u, du])
        if np.any(du != 0.0):
            raise ValueError(f"policy {self.name!r}: the controller ramps its input (du = "
                             f"{du[du != 0.0][0]:g} N m/s); use the environment's "
                             f"action_mode='ramp'")
        return u.copy()


def controller_policy(env: Any, name: str | None = None,
                      overrides: dict[str, Any] | None = None) -> ControllerPolicy:
    """The controller ``name`` (default the env config's) of the environment's config (with
    ``overrides``) as a policy; the controller's model is the environment's own 2D model (for
    Walk3D: the nominal 2D model on level ground, as :func:`rimless.sim3d.run_walk3d` uses).

    Raises ParameterError when the controller's period is not the environment's step, or when
    it ramps its input and the environment holds it.
    """
    env = getattr(env, "unwrapped", env)
    cfg = env.config if name is None else env.config.replace(controller=name)
    if overrides:
        cfg = cfg.replace(**overrides)
    for path in getattr(env, "controller_paths", ("env",)):
        info = require_path(cfg, path, f"{type(env).__name__} (path {path!r})")
    ctrl = make_controller(cfg, env.controller_model)
    if abs(float(ctrl.period) - float(env.period)) > 1e-15:
        raise ParameterError(f"controller {cfg.controller!r}: its period {ctrl.period:g} s is "
                             f"not the environment's step {env.period:g} s (control_period)")
    if info.input_ramps(cfg) and env.action_mode != "ramp":
        raise ParameterError(f"controller {cfg.controller!r}: its input ramps within a period "
                             f"(paper notes 10); make the environment with action_mode='ramp'")
    return ControllerPolicy(ctrl, action_mode=env.action_mode,
                            n_x=int(getattr(env.controller_model, "n_x", 4)))


# ---------------------------------------------------------------------------------------------
#: The reference the learned policies' features are taken from: the state of the paper-2d walk
#: near its mid-stance [theta1, theta2, dtheta1, dtheta2], and a scale per entry.
X_REF = np.array([0.0, 0.35, 1.9, 0.0])
X_SCALE = np.array([0.2, 0.1, 0.5, 1.0])


def features(obs: np.ndarray, n_obs: int) -> np.ndarray:
    """(n, n_obs) normalised features of observations (n, >= n_obs) or (>= n_obs,): the state
    as (x - X_REF) / X_SCALE, the further entries as they are."""
    o = np.atleast_2d(np.asarray(obs, float))[:, :n_obs]
    f = o.copy()
    f[:, :4] = (o[:, :4] - X_REF) / X_SCALE
    return f


class LinearPolicy:
    """u = clip(b + K f(obs), +-torque_limit), f the normalised :func:`features`.

    ``params`` = [b, K (n_obs)].
    """

    kind = "linear"

    def __init__(self, params: np.ndarray, *, n_obs: int = 4, torque_limit: float = 10.0) -> None:
        self.n_obs = int(n_obs)
        self.torque_limit = float(torque_limit)
        self.params = np.asarray(params, float).reshape(self.n_params(self.n_obs))

    @staticmethod
    def n_params(n_obs: int = 4, hidden: int = 0) -> int:
        return 1 + n_obs

    def action_batch(self, obs: np.ndarray) -> np.ndarray:
        f = features(obs, self.n_obs)
        u = self.params[0] + f @ self.params[1:]
        lim = self.torque_limit  # np.clip's values, without its overhead on a few entries
        return np.minimum(np.maximum(u, -lim), lim)[:, None]

    def reset(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> None:
        pass

    def __call__(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        return self.action_batch(obs)[0]

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "n_obs": self.n_obs, "torque_limit": self.torque_limit,
                "params": self.params.tolist(), "x_ref": X_REF.tolist(),
                "x_scale": X_SCALE.tolist()}

    def save(self, path: str | Path, **meta: Any) -> None:
        """JSON with the parameters (and ``meta``: how it was trained)."""
        Path(path).write_text(json.dumps({**self.to_dict(), **meta}, indent=1) + "\n")


class MLPPolicy(LinearPolicy):
    """u = torque_limit tanh(w2 . tanh(W1 f(obs) + b1) + b2), one hidden layer.

    ``params`` = [W1 (hidden x n_obs, row-major), b1 (hidden), w2 (hidden), b2].
    """

    kind = "mlp"

    def __init__(self, params: np.ndarray, *, n_obs: int = 4, hidden: int = 8,
                 torque_limit: float = 10.0) -> None:
        self.hidden = int(hidden)
        self.n_obs = int(n_obs)
        self.torque_limit = float(torque_limit)
        self.params = np.asarray(params, float).reshape(self.n_params(self.n_obs, self.hidden))
        h, n = self.hidden, self.n_obs
        p = self.params
        self.W1 = p[:h * n].reshape(h, n)
        self.b1 = p[h * n:h * n + h]
        self.w2 = p[h * n + h:h * n + 2 * h]
        self.b2 = p[-1]

    @staticmethod
    def n_params(n_obs: int = 4, hidden: int = 8) -> int:
        return hidden * n_obs + 2 * hidden + 1

    def action_batch(self, obs: np.ndarray) -> np.ndarray:
        f = features(obs, self.n_obs)
        z = np.tanh(f @ self.W1.T + self.b1) @ self.w2 + self.b2
        return (self.torque_limit * np.tanh(z))[:, None]

    def to_dict(self) -> dict[str, Any]:
        return {**super().to_dict(), "hidden": self.hidden}


def load_policy(path: str | Path) -> LinearPolicy:
    """A policy saved by :meth:`LinearPolicy.save` / :meth:`MLPPolicy.save`."""
    d = json.loads(Path(path).read_text())
    kind = d.get("kind")
    if kind == "linear":
        return LinearPolicy(d["params"], n_obs=d["n_obs"], torque_limit=d["torque_limit"])
    if kind == "mlp":
        return MLPPolicy(d["params"], n_obs=d["n_obs"], hidden=d["hidden"],
                         torque_limit=d["torque_limit"])
    raise ParameterError(f"{path}: unknown policy kind {kind!r} (linear, mlp)")


class OZCBatchPolicy:
    """Output-zeroing control (the controller's own law, eqs 27-32) for a batch of
    observations in one compiled call: the policy of ``n`` walks of the vector environment.
    Row ``i`` of its action is the action :class:`ControllerPolicy` gives for observation ``i``
    (the same generated law)."""

    def __init__(self, env: Any, n: int, overrides: dict[str, Any] | None = None) -> None:
        from rimless.codegen import CompiledFunction
        from rimless.control.ozc import ozc_law

        env = getattr(env, "unwrapped", env)
        cfg = env.config.replace(**(overrides or {}))
        if abs(cfg.ozc.dt - env.period) > 1e-15:
            raise ParameterError(f"controller 'ozc': its period {cfg.ozc.dt:g} s is not the "
                                 f"environment's step {env.period:g} s")
        model = env.controller_model
        law = ozc_law(model, cfg.ozc)
        self.n_x, self.n_u = int(model.n_x), int(model.n_u)
        x = ca.SX.sym("x", self.n_x, n)
        self._fn = CompiledFunction(ca.Function("ozc_batch", [x], [law.map(n)(x)]))
        self.n = n
        self.ramp = env.action_mode == "ramp"

    def reset(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> None:
        pass

    def __call__(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        x = np.ascontiguousarray(np.asarray(obs, float)[:, :self.n_x])
        u = self._fn.call_into((x.reshape(-1),))[0]  # column-major (n_x, n): row i is walk i
        out = np.zeros((self.n, 2 * self.n_u if self.ramp else self.n_u))
        out[:, :self.n_u] = np.asarray(u, float).reshape(self.n, self.n_u)
        return out
