"""Hybrid systems: smooth flow, a guard that triggers a reset, and the reset map.

The simulator (:mod:`rimless.sim`) knows only the :class:`HybridSystem` protocol.  A walker is a
hybrid system with a continuous state x and a discrete state, the stance foot position ``foot``
(which the reset advances).  :class:`WalkerHybridSystem` makes one from any registered robot's
model (:class:`rimless.model.RobotModel`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from rimless.codegen import CompiledFunction
from rimless.status import Stop


@dataclass(frozen=True)
class Reset:
    """Outcome of a reset: new continuous state, new discrete state, and what happened."""

    x: np.ndarray
    foot: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class HybridSystem(Protocol):
    """What the simulator needs.

    ``flow``, ``guard`` and ``power`` are ``casadi.Function`` objects so the simulator can build a
    compiled integrator from them: ``flow(x, u, w) -> dx``, ``guard(x) -> g`` (the reset fires
    when g crosses zero from above), ``power(x, u) -> p >= 0`` (actuator power, integrated as a
    state).
    """

    n_x: int
    n_u: int
    n_w: int
    state_names: tuple[str, ...]
    flow: ca.Function
    guard: ca.Function
    power: ca.Function

    def reset(self, x: np.ndarray, foot: np.ndarray) -> Reset: ...

    def terminal(self, x: np.ndarray, foot: np.ndarray) -> Stop | None:
        """The :class:`~rimless.status.Stop` of the first terminal rule that holds, or
        None while the motion is admissible."""

    def base_position(self, x: np.ndarray, foot: np.ndarray) -> np.ndarray:
        """Position of the base (the hub) in the world [m]."""


class WalkerHybridSystem:
    """A registered robot's model (:class:`rimless.model.RobotModel`) as a hybrid system.

    * guard, terminal checks and reset: the model's functions (for the rimless wheel of Section
      2: the front foot's height above the ground line; the impact map of eqs 2-5 with leg
      relabelling and foot advance, paper notes 4).
    * terminal rules (the model's ``rules``, in order; for the walkers
      :data:`rimless.status.WALKER_RULES`): "fell" when the state is not finite (checked here),
      then the geometric rules of the model's generated ``checks``, which the native walk calls
      as well.
    """

    def __init__(self, model: Any) -> None:
        self.model = model
        self.n_x, self.n_u, self.n_w = model.n_x, model.n_u, model.n_w
        self.state_names = model.state_names
        self.flow = model.flow
        self.power = model.actuator_power
        self.guard = model.guard
        #: the index into ``rules`` of the first geometric terminal rule that holds (-1: none),
        #: and the hub offset from the stance foot: what terminal() and base_position() need,
        #: in one function that the Python loop and the native walk both call
        self.checks = model.checks
        self.rules = tuple(model.rules)
        # called at every recorded row: compiled, as a CasADi call from Python costs ~15 us
        self._checks = CompiledFunction(self.checks)

    def reset(self, x: np.ndarray, foot: np.ndarray) -> Reset:
        r = self.model.impact(x)
        return Reset(x=r.x_plus, foot=np.asarray(foot, float) + r.foot_shift,
                     info={"impulse": r.impulse, "dqa_minus": r.dqa_minus,
                           "dqa_plus": r.dqa_plus})

    def terminal(self, x: np.ndarray, foot: np.ndarray) -> Stop | None:
        return self.assess(x, foot)[0]

    def base_position(self, x: np.ndarray, foot: np.ndarray) -> np.ndarray:
        hub = self._checks.call_into((np.ascontiguousarray(x, float),))[1]
        return np.asarray(foot, float) + hub

    def assess(self, x: np.ndarray, foot: np.ndarray) -> tuple[Stop | None, np.ndarray]:
        """:meth:`terminal` and :meth:`base_position` from one call of ``checks``."""
        xa = np.ascontiguousarray(x, float)
        rule, hub = self._checks.call_into((xa,))
        base = np.asarray(foot, float) + hub
        if not all(map(math.isfinite, xa.tolist())):  # (np.all: 5 us on a few entries)
            return Stop.of(self.rules[0]), base
        k = int(rule[0])
        return (None if k < 0 else Stop.of(self.rules[k])), base
