"""Gymnasium environments of the walker (importing this package registers them).

* ``rimless/Walk2D-v0``: :class:`rimless.envs.walk2d.Walk2DEnv`, the exact 2D hybrid model,
  one control period per step;
* ``rimless/Walk3D-v0``: :class:`rimless.envs.walk3d.Walk3DEnv`, the MuJoCo robot;
* :class:`rimless.envs.vec2d.Walk2DVectorEnv`: many 2D walks per native call.

Policies: :mod:`rimless.envs.policies` (OZC and NMPC as policies, the learned baselines).
Spaces, rewards and numbers: docs/environments.md.
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["register_envs"]


def register_envs() -> None:
    """Register ``rimless/Walk2D-v0`` and ``rimless/Walk3D-v0`` (idempotent)."""
    if "rimless/Walk2D-v0" not in gym.registry:
        gym.register(id="rimless/Walk2D-v0", entry_point="rimless.envs.walk2d:Walk2DEnv",
                     vector_entry_point="rimless.envs.vec2d:Walk2DVectorEnv")
    if "rimless/Walk3D-v0" not in gym.registry:
        gym.register(id="rimless/Walk3D-v0", entry_point="rimless.envs.walk3d:Walk3DEnv")


register_envs()
