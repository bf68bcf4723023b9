"""The simulator registry: what the sweep engine needs to know of a simulator, by name.

A :class:`Simulator` is

``batch``
    ``batch(list[(run_id, settings)], traj_dir=None) -> list[row]``: runs a batch of flattened
    settings in order and returns one row per run (:func:`rimless.rows.run_one` makes the row
    and never raises).  The engine ships it to Dask workers, so it must be a module-level
    function (pickled by reference).
``extra_columns``
    its row columns beyond :data:`rimless.rows.METRIC_COLUMNS`, name -> kind (``"float"``,
    ``"int"``, ``"str"``).
``sections``
    the config sections it reads.  A run's settings (and so its id and its row) hold only these
    (:meth:`rimless.params.Config.flat`), so a changed default of a section a simulator does not
    read leaves its run ids as they were.
``preset``
    the preset its runs start from when their overrides name none.
``path``
    the controller path it runs (:data:`rimless.control.PATHS`): a spec whose controller does
    not declare it is refused before any run starts.
``releases_gil``
    optional, ``releases_gil(list[settings]) -> bool``: True when ``batch`` runs all these
    settings in code that releases Python's GIL (compiled walks called through ctypes).  The
    engine then runs a parallel sweep on threads of one in-process Dask worker instead of
    worker processes: no process start-up, nothing pickled, the same rows.

Built in: ``"2d"`` (the event-driven hybrid simulator, natively where it applies,
:mod:`rimless.native.batch`) and ``"3d"`` (MuJoCo, :mod:`rimless.sim3d.batch`).  Register your
own with :func:`register_simulator`; a sweep spec names it as ``simulator = "NAME"``.

This module sits between the simulator packages (:mod:`rimless.native`, :mod:`rimless.sim3d`) and
:mod:`rimless.experiments`: the spec keeps the simulator's name, the engine asks here.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from rimless.control import CONTROLLER_SECTIONS, PATHS
from rimless.native.batch import releases_gil_2d, run_batch2d
from rimless.params import PRESETS, SECTIONS, ParameterError
from rimless.rows import COLUMN_KINDS, METRIC_COLUMNS
from rimless.sim3d.batch import EXTRA_COLUMNS as EXTRA_COLUMNS_3D
from rimless.sim3d.batch import run_batch3d

BatchFn = Callable[..., list[dict[str, Any]]]

#: The sections of the 2D model and its controllers.
SECTIONS_2D = ("robot", "ground", "sim", *CONTROLLER_SECTIONS)


@dataclass(frozen=True)
class Simulator:
    """One registered simulator (see the module docstring)."""

    name: str
    batch: BatchFn = field(compare=False)
    extra_columns: Mapping[str, str]
    sections: tuple[str, ...]
    preset: str
    path: str = "python"
    releases_gil: Callable[[list[dict[str, Any]]], bool] | None = field(default=None,
                                                                         compare=False)

    def settings(self, config: Any) -> dict[str, Any]:
        """The flattened settings of ``config`` this simulator reads (a run's settings)."""
        return config.flat(sections=self.sections)


SIMULATORS: dict[str, Simulator] = {}


def register_simulator(name: str, batch: BatchFn, *, sections: Iterable[str], preset: str,
                       extra_columns: Mapping[str, str] | None = None,
                       path: str = "python",
                       releases_gil: Callable[[list[dict[str, Any]]], bool] | None = None
                       ) -> Simulator:
    """Register (or replace) the simulator ``name``; return its entry.

    Raises :class:`ParameterError` for an unknown section or preset, an extra column of an
    unknown kind or one that clashes with a metric column.
    """
    if not isinstance(name, str) or not name:
        raise ParameterError(f"simulator: expected a non-empty name, got {name!r}")
    secs = tuple(sections)
    for s in secs:
        if s not in SECTIONS:
            raise ParameterError(f"simulator {name}: section {s!r} is not one of "
                                 f"{', '.join(map(repr, SECTIONS))}")
    if preset not in PRESETS:
        raise ParameterError(f"simulator {name}: preset {preset!r} is not one of "
                             f"{', '.join(map(repr, PRESETS))}")
    if path not in PATHS:
        raise ParameterError(f"simulator {name}: path {path!r} is not one of "
                             f"{', '.join(map(repr, PATHS))}")
    extra = dict(extra_columns or {})
    for col, kind in extra.items():
        if col in METRIC_COLUMNS or col in ("id", "seed") or "." in col:
            raise ParameterError(f"simulator {name}: extra column {col!r} clashes with the "
                                 f"engine's columns")
        if kind not in COLUMN_KINDS:
            raise ParameterError(f"simulator {name}: extra column {col}: kind {kind!r} is not "
                                 f"one of {', '.join(map(repr, COLUMN_KINDS))}")
    entry = Simulator(name=name, batch=batch, extra_columns=MappingProxyType(extra),
                      sections=tuple(s for s in SECTIONS if s in secs), preset=preset,
                      path=path, releases_gil=releases_gil)
    SIMULATORS[name] = entry
    return entry


def get_simulator(name: str) -> Simulator:
    """The registered simulator ``name``; else a one-line :class:`ParameterError` naming
    ``simulator`` and the allowed names."""
    try:
        return SIMULATORS[name]
    except (KeyError, TypeError):
        raise ParameterError(f"simulator: {name!r} is not one of "
                             f"{', '.join(map(repr, SIMULATORS))}") from None


def available_simulators() -> list[str]:
    """The registered names, in the order of registration."""
    return list(SIMULATORS)


register_simulator("2d", run_batch2d, sections=SECTIONS_2D, preset="paper-2d",
                   releases_gil=releases_gil_2d)
register_simulator("3d", run_batch3d, sections=(*SECTIONS_2D, "mujoco"), preset="paper-3d",
                   extra_columns=EXTRA_COLUMNS_3D, path="walk3d")

__all__ = ["SECTIONS_2D", "SIMULATORS", "Simulator", "available_simulators", "get_simulator",
           "register_simulator"]
