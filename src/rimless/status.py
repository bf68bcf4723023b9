"""How a walk ended: the :class:`Status` of every simulator, and the terminal rules.

One table for the 2D simulator, the MuJoCo loop and the native C walk: the C code gets the
status codes and the rule table from here (:func:`c_defines`), so the two languages cannot
disagree.  A :class:`Stop` pairs the status with one ``reason``, the text of the rule that
fired; the reasons are a fixed vocabulary (numbers go to the trajectory's metadata), so failures
can be grouped by ``reason`` without parsing prose.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple


class Status(enum.StrEnum):
    """The outcome of a walk (a ``str``: ``Status.OK == "ok"``, JSON and tables hold the text).

    ``code`` is the integer the native walk returns.
    """

    OK = "ok"
    FELL = "fell"
    STALLED = "stalled"
    SOLVER_DIVERGED = "solver_diverged"
    TIME_LIMIT = "time_limit"

    @property
    def code(self) -> int:
        return _CODES[self]

    @classmethod
    def from_code(cls, code: int) -> Status:
        return _BY_CODE[code]


_CODES = {s: i for i, s in enumerate(Status)}
_BY_CODE = dict(enumerate(Status))


class TerminalRule(NamedTuple):
    """A rule that ends a walk: its status and the reason reported."""

    status: Status
    reason: str


# The rules of the planar walker, in the order they are checked.  Index 0 is checked by the
# loops themselves (NaN is not a geometric condition); indices 1-3 are computed by the
# walker's generated ``checks`` function, which both the Python and the native path call.
NOT_FINITE = TerminalRule(Status.FELL, "state not finite")
TORSO_DOWN = TerminalRule(Status.FELL, "torso at or below horizontal")
HUB_DOWN = TerminalRule(Status.FELL, "hub reached the ground")
ROLLED_BACK = TerminalRule(Status.STALLED, "rolled back onto the spoke behind")
WALKER_RULES: tuple[TerminalRule, ...] = (NOT_FINITE, TORSO_DOWN, HUB_DOWN, ROLLED_BACK)

# Why a controller sample ends a walk (all with status solver_diverged).
DIVERGED_RAISED = "controller raised"
DIVERGED_NON_FINITE = "non-finite input"
DIVERGED_RESIDUAL = "optimality residual above the divergence limit"
DIVERGENCE_REASONS: tuple[str, ...] = (DIVERGED_RAISED, DIVERGED_NON_FINITE, DIVERGED_RESIDUAL)

# Stop rules on time and steps.
COMPLETED = TerminalRule(Status.OK, "")
#: A gait-analysis walk that came within tolerance of the fixed point after a touchdown.
CONVERGED = TerminalRule(Status.OK, "reached the fixed point")
OUT_OF_TIME = TerminalRule(Status.TIME_LIMIT, "sim.max_duration reached before sim.steps impacts")


class LoopTolerances(NamedTuple):
    """The tolerances of the hybrid loop (:class:`rimless.sim.hybrid_loop.HybridLoop` and its C
    twin ``rimless/native/loop.c``): the one place they are written."""

    #: a time within this of a sample's (or the end's) time is that time [s]
    time: float = 1e-12
    #: |guard| at Brent's root above this: the bracket's end is the better root
    guard: float = 1e-10
    #: Brent's method (scipy's ``brentq``): absolute and relative tolerance on the crossing
    #: time [s], and the iteration limit
    brent_xtol: float = 1e-15
    brent_rtol: float = 4 * 2.220446049250313e-16  # 4 machine epsilons, scipy's floor
    brent_maxiter: int = 200


#: The hybrid loop's tolerances (:class:`LoopTolerances`).
LOOP = LoopTolerances()


@dataclass(frozen=True)
class Stop:
    """Why the loop stopped: a status, one reason, and optional details (numbers)."""

    status: Status
    reason: str = ""
    detail: str = ""

    @classmethod
    def of(cls, rule: TerminalRule, detail: str = "") -> Stop:
        return cls(rule.status, rule.reason, detail)


def torso_beyond_horizontal(theta2: float) -> bool:
    """The torso's centre of mass is no higher than the hub: |theta2| >= pi/2."""
    return abs(theta2) >= 0.5 * math.pi


def time_stop(t: float, t_stop: float, has_duration: bool) -> Stop | None:
    """The stop rule on time: ``ok`` at the end of a fixed duration, ``time_limit`` when a walk
    of ``sim.steps`` impacts reaches ``sim.max_duration`` first."""
    if t >= t_stop - LOOP.time:
        return Stop.of(COMPLETED if has_duration else OUT_OF_TIME)
    return None


def c_defines(rules: tuple[TerminalRule, ...] = WALKER_RULES) -> dict[str, int | str]:
    """The status codes, a model's rule table (default the walkers') and the loop's tolerances
    as C macros (for the native loop)."""
    out: dict[str, int | str] = {f"NW_{s.name}": s.code for s in Status}
    for name, value in LOOP._asdict().items():
        out[f"NW_{name.upper()}_TOL" if name in ("time", "guard") else f"NW_{name.upper()}"] = \
            repr(value)
    out["NW_N_RULES"] = len(rules)
    out["NW_RULE_STATUS_TABLE"] = "{" + ", ".join(str(r.status.code) for r in rules) + "}"
    for i, _ in enumerate(DIVERGENCE_REASONS):
        out[f"NW_DIVERGED_{i}"] = i
    return out


__all__ = ["CONVERGED", "DIVERGENCE_REASONS", "LOOP", "WALKER_RULES", "LoopTolerances",
           "Status", "Stop", "TerminalRule", "c_defines", "time_stop", "torso_beyond_horizontal"]
