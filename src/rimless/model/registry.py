"""The robot registry: a robot is one package, registered with one call.

:func:`register_robot` names a model, the function that builds it, its state names (the order
of ``sim.x0``) and its presets.  Every tool asks the registry; no list of robot names exists
anywhere else.  The built-in robots (``rimless.robots``) and those of installed packages (entry
point group ``rimless.robots``) register on first use (:func:`rimless.params.discover_robots`);
``--plugin MODULE`` imports one more.

What a built model gives the hybrid system, the loops and the gait tools (:class:`RobotModel`):
its sizes and state names, the stance flow and actuator power, the guard, the terminal checks
and their rules, the reset (impact, relabelling, foot shift, impulse) as one symbolic
function, the energies, the hub (the point whose progress is the speed) and the total mass.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from rimless.params import (
    MODEL_STATES,
    PRESETS,
    ROBOT_SECTIONS,
    Config,
    GroundParams,
    ParameterError,
    RobotParams,
    model_states,
)
from rimless.status import TerminalRule


@dataclass(frozen=True)
class Skeleton:
    """How a robot is drawn (plots and animations): ``points(q)`` the (2, n) positions of its
    n drawn points from the stance foot (world axes: horizontal, vertical), ``links`` the
    index pairs drawn as bars, ``masses`` the indices drawn as dots, ``size`` a length scale
    of the robot (the view's extent) and ``accent`` the links drawn in colour (a torso)."""

    points: ca.Function
    links: tuple[tuple[int, int], ...]
    masses: tuple[int, ...]
    size: float
    accent: tuple[tuple[int, int], ...] = ()

    def at(self, q: np.ndarray) -> np.ndarray:
        """The (2, n) points at ``q``."""
        return np.asarray(self.points(np.asarray(q, float)), float).reshape(2, -1)


def leg_skeleton(q: ca.SX, foot_to_hip: ca.SX, hip_to_swing_foot: ca.SX, size: float,
                 extra: tuple[ca.SX, ...] = ()) -> Skeleton:
    """The :class:`Skeleton` of a two-legged walker: stance foot, hip, swing foot, then the
    ``extra`` points hung from the hip (a torso: drawn in colour)."""
    zero = ca.SX.zeros(2)
    hip = foot_to_hip
    pts = [zero, hip, hip + hip_to_swing_foot] + [hip + e for e in extra]
    accent = tuple((1, 3 + k) for k in range(len(extra)))
    return Skeleton(ca.Function("skeleton", [q], [ca.horzcat(*pts)], ["q"], ["p"]),
                    links=((0, 1), (1, 2)) + accent, masses=(1,) + tuple(3 + k for k in
                                                                       range(len(extra))),
                    size=float(size), accent=accent)


@runtime_checkable
class RobotModel(Protocol):
    """A built robot (the symbolic model the loops use; every function a ``casadi.Function``).

    * ``flow(x, u, w) -> dx``, ``actuator_power(x, u) -> p >= 0``, ``energy(x) -> [T, V]``;
    * ``guard(x) -> g``: touchdown where g crosses zero from above (a scuffing rule is part of
      the guard);
    * ``checks(x) -> (rule, hub)``: the index into ``rules`` of the first geometric terminal
      rule that holds (-1: none; ``rules[0]`` is "state not finite", checked by the loops) and
      the hub's offset from the stance foot;
    * ``reset_map(x) -> (x_plus, impulse, foot_shift)``: the impact, the relabelling and the
      new stance foot's offset from the old one;
    * ``impact(x)``: the reset with numbers (an object with ``x_plus``, ``impulse``,
      ``foot_shift``);
    * ``ground_normal()``, ``total_mass`` and ``g`` (the specific resistance's M g), ``n_q``,
      ``n_u``, ``n_w``, ``n_x``, ``state_names``; for the Gymnasium environments (two
      coordinates, one input) also ``nominal_step_length`` [m], the reward's scale;
    * optional: ``skeleton`` (a :class:`Skeleton`: its drawing), ``ozc_outputs(q, theta_d) ->
      y`` (one output per input, for output-zeroing control; with ``symbols`` giving q, dq, M,
      h, B) and ``torso_index`` (the coordinate the torso target and metrics refer to).
    """

    name: str
    n_q: int
    n_u: int
    n_w: int
    n_x: int
    state_names: tuple[str, ...]
    flow: ca.Function
    actuator_power: ca.Function
    energy: ca.Function
    guard: ca.Function
    checks: ca.Function
    reset_map: ca.Function
    rules: tuple[TerminalRule, ...]
    total_mass: float
    g: float

    def ground_normal(self) -> np.ndarray: ...

    def impact(self, x: np.ndarray) -> Any: ...


@dataclass(frozen=True)
class RobotInfo:
    """A registered robot: ``build(robot_params, ground) -> RobotModel``, its state names, its
    presets (name -> function returning a :class:`~rimless.params.Config`), a one-line
    summary, whether it has a hip torque, the two states a basin slice spans by default
    (default: the first coordinate and its rate), and the class of its ``robot`` section (a
    :class:`rimless.params.Section`; default :class:`~rimless.params.RobotParams`, the
    rimless wheel's)."""

    name: str
    build: Callable[[RobotParams, GroundParams], Any]
    states: tuple[str, ...]
    summary: str
    presets: dict[str, Callable[[], Config]] = field(default_factory=dict)
    actuated: bool = False
    basin_axes: tuple[str, str] = ("", "")
    params: type = RobotParams


#: name -> RobotInfo, in registration order
ROBOTS: dict[str, RobotInfo] = {}
#: name -> how many times it was registered in this process: part of the key of every
#: per-process cache of generated code, so that a robot registered again under the same name
#: (an edited model reloaded in a notebook) is never served the first version's compiled walk
REGISTRATIONS: dict[str, int] = {}


def register_robot(name: str, *, build: Callable[[RobotParams, GroundParams], Any],
                   states: tuple[str, ...], summary: str,
                   presets: dict[str, Callable[[], Config]] | None = None,
                   actuated: bool = False,
                   basin_axes: tuple[str, str] | None = None,
                   params: type | None = None) -> RobotInfo:
    """Register the robot ``name`` (its config's ``model``); see :class:`RobotInfo`."""
    states = tuple(states)
    if len(states) % 2:
        raise ParameterError(f"states: a robot's state is [q, dq], an even number of names, "
                             f"got {list(states)}")
    axes = basin_axes or (states[0], states[len(states) // 2])
    if params is not None and not (isinstance(params, type) and dataclasses.is_dataclass(params)
                                   and getattr(params, "_section", None) == "robot"):
        raise ParameterError(f"params: a robot's section is a dataclass deriving from "
                             f"rimless.params.Section with _section = 'robot', got {params!r}")
    info = RobotInfo(name, build, states, summary, dict(presets or {}), actuated, tuple(axes),
                     params or RobotParams)
    ROBOTS[name] = info
    REGISTRATIONS[name] = REGISTRATIONS.get(name, 0) + 1
    MODEL_STATES[name] = info.states
    if params is not None:
        ROBOT_SECTIONS[name] = params
    PRESETS.update(info.presets)
    return info


def robot_info(name: str) -> RobotInfo:
    """The registered robot ``name`` (ParameterError naming the registered ones otherwise:
    :func:`rimless.params.model_states`, which discovers the robots on a miss)."""
    model_states(name)
    return ROBOTS[name]


def build_model(name: str, robot: Any = None, ground: GroundParams | None = None) -> Any:
    """The model of the registered robot ``name`` (``"rimless-torso"``: the paper's;
    ``"rimless"``: the passive rimless wheel; ``rimless models`` lists them all) with its
    ``robot`` section ``robot`` (default: the section's defaults)."""
    info = robot_info(name)
    if robot is None or (not isinstance(robot, info.params) and robot == RobotParams()):
        robot = info.params()  # the untouched default section: the robot's own defaults
    elif not isinstance(robot, info.params):
        raise ParameterError(f"robot: model {name!r} takes a {info.params.__name__} section, "
                             f"got {type(robot).__name__}")
    return info.build(robot, ground or GroundParams())


__all__ = ["ROBOTS", "RobotInfo", "RobotModel", "Skeleton", "build_model", "leg_skeleton",
           "register_robot", "robot_info"]
