"""``rimless env check``: gymnasium's environment checker on both environments, and their
spaces."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import rimless.envs  # noqa: F401  (registers the environments)

#: What each space entry is, with its unit (the order of the default observation and action).
DESCRIPTIONS = {
    "rimless/Walk2D-v0": {
        "observation": ["theta1 [rad]", "theta2 [rad]", "dtheta1 [rad/s]", "dtheta2 [rad/s]"],
        "action": ["u1, hip torque held over the step [N m]"]},
    "rimless/Walk3D-v0": {
        "observation": ["theta1 [rad]", "theta2 [rad]", "dtheta1 [rad/s]", "dtheta2 [rad/s]"],
        "action": ["u1, hip torque held over the step [N m]"]},
}


def _space(space: gym.spaces.Box, names: list[str]) -> list[dict[str, Any]]:
    return [{"name": n, "low": float(lo), "high": float(hi)}
            for n, lo, hi in zip(names, np.ravel(space.low), np.ravel(space.high), strict=True)]


def check_environments(ids: tuple[str, ...] = tuple(DESCRIPTIONS)) -> list[dict[str, Any]]:
    """Run ``check_env`` on each environment (a failed check raises); returns per environment
    its step [s], spaces (entry names with units and bounds) and the checker's warnings."""
    out = []
    for env_id in ids:
        kwargs: dict[str, Any] = {}
        if env_id == "rimless/Walk3D-v0":
            kwargs["overrides"] = {"sim.duration": 0.5}  # the checker steps a few periods
        env = gym.make(env_id, **kwargs)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped, skip_render_check=True)
        d = DESCRIPTIONS[env_id]
        out.append({"id": env_id, "step_s": env.unwrapped.period,
                    "observation_space": str(env.observation_space),
                    "action_space": str(env.action_space),
                    "observation": _space(env.observation_space, d["observation"]),
                    "action": _space(env.action_space, d["action"]),
                    "checker": "passed",
                    "warnings": sorted({str(w.message).replace("\x1b[33m", "")
                                       .replace("\x1b[0m", "") for w in caught})})
        env.close()
    return out


def format_report(results: list[dict[str, Any]]) -> str:
    """The check as text: per environment its step, spaces and warnings."""
    lines = []
    for r in results:
        lines.append(f"{r['id']}: check_env passed; one step = {r['step_s'] * 1e3:g} ms")
        for kind in ("observation", "action"):
            lines.append(f"  {kind}: {r[kind + '_space']}")
            for e in r[kind]:
                lines.append(f"    {e['name']}: [{e['low']:g}, {e['high']:g}]")
        for w in r["warnings"]:
            lines.append(f"  warning: {w}")
    return "\n".join(lines)
