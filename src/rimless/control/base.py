"""The Controller protocol and the controller registry.

A controller sees only the time, the measured state x = [theta1, theta2, dtheta1, dtheta2] and its
own settings.  It is sampled every ``period`` seconds.  At a sample it returns a
:class:`ControlAction`: the input at the sample, ``u``, and the rate ``du`` at which the plant's
input changes until the next sample (zero for a zero-order hold; the NMPC of eq 19 treats u1 as an
integrator state, so its plant input ramps, paper notes 10).
"""

from __future__ import annotations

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


def native_sample_function(name: str, x: ca.SX, u: ca.SX, p: ca.SX | None = None
                           ) -> ca.Function:
    """``sample(t, x, impact, mem, p) -> (u, 0, mem, NaN)`` for a static law u(x, p) (no
    memory; ``p`` the symbol of its run-time parameters, none by default)."""
    t, impact, mem = ca.SX.sym("t"), ca.SX.sym("impact"), ca.SX.sym("mem", 0)
    p = ca.SX.sym("p", 0) if p is None else p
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

#: The paths a walk can take, by name.  A controller declares the ones it supports
#: (:class:`ControllerInfo`); a path asks :func:`require_path` and refuses the others with a
#: one-line :class:`~rimless.params.ParameterError`, never a silent fallback.
#:
#: ``python``: :func:`rimless.sim.simulate` (and the sweep engine, serial or on Dask, for a run
#: that has no native walk); ``native``: the compiled whole walk (:mod:`rimless.native`: one
#: walk, a batch of seeds, the sweep engine's native rows); ``env``: the controller as the
#: policy of ``rimless/Walk2D-v0`` or ``rimless/Walk3D-v0``; ``vec-env``: one policy per walk of
#: the vector environment; ``service``: ``rimless serve`` and ``--controller-url``;
#: ``export-c``: dependency-free C (``rimless export-c``); ``walk3d``: the MuJoCo walk;
#: ``gait``: return maps, Floquet multipliers, basins and MFPT (needs the native sample).
PATHS = ("python", "native", "env", "vec-env", "service", "export-c", "walk3d", "gait")

#: The config sections a controller may read (its own settings).
CONTROLLER_SECTIONS = ("ozc", "nmpc")


@dataclass(frozen=True)
class ControllerInfo:
    """What a registered controller declares about itself, once, in its own module.

    ``sections``: the config sections it reads (its settings); every cache of built controllers
    keys on their values (:meth:`settings_key`), every cache of generated code on their
    code-shaping fields (:meth:`code_sections`), never on the name alone.  ``paths``: the
    entries of :data:`PATHS` it supports.  ``period``: its control period [s] from a config
    (default: the ``dt`` of its first section).  ``ramps``: whether its plant input ramps
    within a period (du != 0, paper notes 10) for a config (default never).  Its torso target
    is the ``theta2d`` of its first section (:func:`rimless.metrics.controller_target`).
    ``models``: the robots it is written for (empty: any robot that declares what it needs,
    e.g. the outputs of output-zeroing control).
    """

    name: str
    factory: ControllerFactory = field(compare=False)
    sections: tuple[str, ...]
    paths: frozenset[str]
    summary: str = ""
    period: Callable[[Config], float] | None = field(default=None, compare=False)
    ramps: Callable[[Config], bool] | None = field(default=None, compare=False)
    models: tuple[str, ...] = ()

    def control_period(self, config: Config) -> float:
        """The control period [s] of this controller under ``config``."""
        if self.period is not None:
            return float(self.period(config))
        return float(getattr(config, self.sections[0]).dt)

    def input_ramps(self, config: Config) -> bool:
        """True when the plant input ramps within a period under ``config``."""
        return bool(self.ramps(config)) if self.ramps is not None else False

    def settings_key(self, config: Config) -> tuple:
        """Hashable: the name and every value of the sections it reads (a built controller is
        reused only for equal settings)."""
        return (self.name, *((s, getattr(config, s)) for s in self.sections))

    def supports(self, path: str) -> bool:
        if path not in PATHS:
            raise ValueError(f"path: {path!r} is not one of {', '.join(PATHS)}")
        return path in self.paths


CONTROLLERS: dict[str, ControllerInfo] = {}


def register_controller(name: str, *, sections: tuple[str, ...] | None = None,
                        paths: tuple[str, ...] | frozenset[str] = ("python", "env", "service"),
                        summary: str = "", period: Callable[[Config], float] | None = None,
                        ramps: Callable[[Config], bool] | None = None,
                        models: tuple[str, ...] = (),
                        ) -> Callable[[ControllerFactory], ControllerFactory]:
    """Decorator: register ``factory(config, model) -> Controller`` under ``name`` with its
    declaration (:class:`ControllerInfo`).

    ``sections`` default: every controller section (:data:`CONTROLLER_SECTIONS`; a cache then
    keys on all of them, safe for a controller that does not say what it reads).  ``paths``
    default: the paths that need nothing but :meth:`Controller.update`.
    """
    secs = CONTROLLER_SECTIONS if sections is None else tuple(sections)
    for s in secs:
        if s not in CONTROLLER_SECTIONS:
            raise ParameterError(f"controller {name}: section {s!r} is not one of "
                                 f"{', '.join(CONTROLLER_SECTIONS)}")
    bad = sorted(set(paths) - set(PATHS))
    if bad:
        raise ParameterError(f"controller {name}: path {bad[0]!r} is not one of "
                             f"{', '.join(PATHS)}")
    if not secs and period is None:
        raise ParameterError(f"controller {name}: without a section it needs a period")

    def deco(factory: ControllerFactory) -> ControllerFactory:
        CONTROLLERS[name] = ControllerInfo(name=name, factory=factory, sections=secs,
                                           paths=frozenset(paths), summary=summary,
                                           period=period, ramps=ramps, models=tuple(models))
        return factory

    return deco


def controller_info(name: str) -> ControllerInfo:
    """The declaration of the registered controller ``name``; else a one-line
    :class:`ParameterError` naming ``controller`` and the registered names."""
    try:
        return CONTROLLERS[name]
    except (KeyError, TypeError):
        raise ParameterError(f"controller: {name!r} is not one of "
                             f"{', '.join(sorted(CONTROLLERS))}") from None


def require_path(config: Config, path: str, what: str | None = None) -> ControllerInfo:
    """The declaration of ``config.controller`` if it supports ``path``; else a one-line
    :class:`ParameterError` naming the controller, the path and the controllers that do."""
    info = controller_info(config.controller)
    if not info.supports(path):
        able = sorted(n for n, i in CONTROLLERS.items() if path in i.paths)
        raise ParameterError(f"controller: {config.controller!r} does not run on "
                             f"{what or 'the ' + path + ' path'} (it runs on: "
                             f"{', '.join(sorted(info.paths))}); controllers that do: "
                             f"{', '.join(able)}")
    return info


def make_controller(config: Config, model: Any) -> Controller:
    """Build the controller named by ``config.controller`` for ``model`` (a one-line
    :class:`ParameterError` when the controller is written for other robots)."""
    info = controller_info(config.controller)
    name = getattr(model, "name", config.model)
    if info.models and name not in info.models:
        raise ParameterError(f"controller: {info.name!r} is written for model "
                             f"{', '.join(repr(m) for m in info.models)} only, not {name!r}")
    return info.factory(config, model)


def available_controllers() -> list[str]:
    """Names in the registry (every built-in controller is registered by importing
    :mod:`rimless.control`)."""
    return sorted(CONTROLLERS)
