"""Hybrid systems: smooth flow, a guard that triggers a reset, and the reset map.

The simulator (:mod:`rimless.sim`) knows only the :class:`HybridSystem` protocol.  A walker is a
hybrid system with a continuous state x and a discrete state, the stance foot position ``foot``
(which the reset advances).  :class:`WalkerHybridSystem` makes one from a
:class:`~rimless.model.WalkerModel`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from rimless.codegen import CompiledFunction
from rimless.model import WalkerModel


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

    def terminal_status(self, x: np.ndarray, foot: np.ndarray) -> str | None:
        """``"fell"``, ``"stalled"`` or None while the motion is admissible."""

    def base_position(self, x: np.ndarray, foot: np.ndarray) -> np.ndarray:
        """Position of the base (the hub) in the world [m]."""


class WalkerHybridSystem:
    """A rimless wheel as a hybrid system (Section 2).

    * guard: height of the front foot above the ground line through the stance foot, measured
      along the ground normal; positive before touchdown.
    * reset: impact map (eqs 2-5) with leg relabelling and foot advance (paper notes 4).
    * terminal status: "fell" when the torso is at or below horizontal or the hub reaches the
      ground; "stalled" when the wheel rolls back onto its rear leg.
    """

    def __init__(self, model: WalkerModel) -> None:
        self.model = model
        self.n_x, self.n_u, self.n_w = model.n_x, model.n_u, model.n_w
        self.state_names = model.state_names
        self.flow = model.flow
        self.power = model.actuator_power
        x = ca.SX.sym("x", model.n_x)
        q = x[: model.n_q]
        n = ca.DM(model.ground_normal())
        self.guard = ca.Function("guard", [x], [ca.dot(n, model.front_foot(q))], ["x"], ["g"])
        #: heights of the hub and of the rear foot above the ground line, and the hub offset from
        #: the stance foot: what terminal_status and base_position need, in one function
        self.checks = ca.Function("checks", [x], [ca.dot(n, model.hub(q)),
                                                  ca.dot(n, model.back_foot(q)), model.hub(q)],
                                  ["x"], ["hub_height", "back_height", "hub"])
        # called at every recorded row: compiled, as a CasADi call from Python costs ~15 us
        self._checks = CompiledFunction(self.checks)

    def reset(self, x: np.ndarray, foot: np.ndarray) -> Reset:
        r = self.model.impact(x)
        return Reset(x=r.x_plus, foot=np.asarray(foot, float) + r.foot_shift,
                     info={"impulse": r.impulse, "dqa_minus": r.dqa_minus,
                           "dqa_plus": r.dqa_plus})

    def terminal_status(self, x: np.ndarray, foot: np.ndarray) -> str | None:
        nq = self.model.n_q
        if not np.all(np.isfinite(x)):
            return "fell"
        # torso at or below horizontal (its centre of mass no higher than the hub)
        if self.model.has_torso and abs(x[1]) >= 0.5 * np.pi:
            return "fell"
        hub_height, back_height, _ = self._checks.call_into((np.ascontiguousarray(x, float),))
        if hub_height[0] <= 0.0:
            return "fell"
        if x[nq] < 0.0 and back_height[0] <= 0.0:
            return "stalled"
        return None

    def base_position(self, x: np.ndarray, foot: np.ndarray) -> np.ndarray:
        hub = self._checks.call_into((np.ascontiguousarray(x, float),))[2]
        return np.asarray(foot, float) + hub
