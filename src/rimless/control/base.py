"""The Controller protocol and the controller registry.

A controller sees only the time, the measured state x = [theta1, theta2, dtheta1, dtheta2] and its
own settings.  It is sampled every ``period`` seconds.  At a sample it returns a
:class:`ControlAction`: the input at the sample, ``u``, and the rate ``du`` at which the plant's
input changes until the next sample (zero for a zero-order hold; the NMPC of eq 19 treats u1 as an
integrator state, so its plant input ramps, paper notes 10).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from rimless.params import ParameterError

if TYPE_CHECKING:
    from rimless.params import Config


@dataclass(frozen=True)
class ControlAction:
    """Input applied from one sample to the next: u(t) = u + du (t - t_k)."""

    u: np.ndarray
    du: np.ndarray
    residual: float | None = None  # optimality residual ||F|| (NMPC), None otherwise
    update_s: float | None = None  # wall time of the update [s], None if not measured
    info: dict[str, Any] = field(default_factory=dict)


#: Argument and result names of a controller's generated sample function (see NativeSpec).
SAMPLE_INPUTS = ["t", "x", "impact", "mem", "p"]
SAMPLE_OUTPUTS = ["u", "du", "mem_next", "residual"]


@dataclass(frozen=True)
class NativeSpec:
    """What a controller hands the native walk (and the C export): its per-sample rule as a
    generated function, and its state as a flat memory vector.

    ``sample(t, x, impact, mem, p) -> (u, du, mem_next, residual)``: ``t`` the time since the
    controller's reset [s], ``x`` the measured state (n_x,), ``impact`` 1.0 at the first sample
    after a leg switch (else 0.0), ``mem`` the controller's state
    (``memory.size``,), ``p`` its run-time parameters (``params.size``,); ``u``, ``du`` the
    plant input at the sample and its rate until the next one, ``residual`` the optimality
    residual (NaN for a controller without one).  A controller whose :meth:`update` evaluates
    this same function (compiled) gives the same walk on both paths to the last bit.

    ``memory`` and ``params`` are the values after :meth:`Controller.reset` (``t0`` its time).
    ``timed``: the native walk measures the sample's wall time (False for a controller that
    reports none, so that both paths agree).
    """

    sample: ca.Function
    memory: np.ndarray
    params: np.ndarray
    t0: float = 0.0
    timed: bool = True


@runtime_checkable
class Controller(Protocol):
    """What the simulator needs of a controller."""

    name: str
    period: float  # control period [s]
    n_u: int

    def reset(self, t0: float, x0: np.ndarray) -> None:
        """Start (or restart) at time ``t0`` in state ``x0``."""

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        """Input for the sample at ``t``.  ``impact`` is True at the first sample after a leg
        switch (theta1 relabelled) for controllers that care."""

    # Optional: ``native_spec(self) -> NativeSpec``, after reset().  Controllers that have it
    # run in the native walk; ``divergence_residual`` (float) makes a sample whose residual
    # exceeds it end the walk as "solver_diverged".  ``sample_into(self) -> (fn, u, du) | None``:
    # a fast path for the sampled loop, ``fn(t, x, impact) -> (residual, update_s)`` doing what
    # update() does but writing the input and its rate into the arrays ``u`` and ``du``.


def native_sample_function(name: str, x: ca.SX, u: ca.SX) -> ca.Function:
    """``sample(t, x, impact, mem, p) -> (u, 0, mem, NaN)`` for a static law u(x) (no
    memory, no parameters)."""
    t, impact, mem, p = ca.SX.sym("t"), ca.SX.sym("impact"), ca.SX.sym("mem", 0), ca.SX.sym("p", 0)
    n_u = u.numel()
    return ca.Function(name, [t, x, impact, mem, p], [u, ca.SX.zeros(n_u), mem, ca.SX(np.nan)],
                       SAMPLE_INPUTS, SAMPLE_OUTPUTS)


class Sample(NamedTuple):
    """One control sample as a controller saw it: (t, x, impact) -> (u, du)."""

    t: float
    x: list[float]
    impact: bool
    u: list[float]
    du: list[float]


class RecordingController:
    """Wraps a controller and records every sample (for replays, exports and comparisons)."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.name, self.period, self.n_u = inner.name, inner.period, inner.n_u
        self.samples: list[Sample] = []
        self.t0: float = 0.0
        self.x0: list[float] = []

    def reset(self, t0: float, x0: np.ndarray) -> None:
        self.t0, self.x0 = float(t0), np.asarray(x0, float).tolist()
        self.inner.reset(t0, x0)

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        act = self.inner.update(t, x, impact=impact)
        self.samples.append(Sample(float(t), np.asarray(x, float).tolist(), bool(impact),
                                   np.asarray(act.u, float).tolist(),
                                   np.asarray(act.du, float).tolist()))
        return act


ControllerFactory = Callable[["Config", Any], Controller]
CONTROLLERS: dict[str, ControllerFactory] = {}


def register_controller(name: str) -> Callable[[ControllerFactory], ControllerFactory]:
    """Decorator: register ``factory(config, model) -> Controller`` under ``name``."""

    def deco(factory: ControllerFactory) -> ControllerFactory:
        CONTROLLERS[name] = factory
        return factory

    return deco


def make_controller(config: Config, model: Any) -> Controller:
    """Build the controller named by ``config.controller`` for ``model``."""
    _load_builtin()
    try:
        factory = CONTROLLERS[config.controller]
    except KeyError:
        raise ParameterError(
            f"controller: {config.controller!r} is not one of "
            f"{', '.join(sorted(CONTROLLERS))}") from None
    return factory(config, model)


def available_controllers() -> list[str]:
    """Names in the registry, the built-in controllers included (their modules are imported)."""
    _load_builtin()
    return sorted(CONTROLLERS)


def _load_builtin() -> None:
    # Importing the modules registers their controllers.
    for mod in ("rimless.control.passive", "rimless.control.ozc", "rimless.control.nmpc",
                "rimless.control.ipopt_nmpc", "rimless.control.nmpc_hybrid"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise
