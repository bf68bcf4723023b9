"""Sweep specifications: a TOML file (or the same data built in code) expanded into runs.

A spec has

``[base]``
    overrides applied to every run: any name :func:`rimless.params.apply_overrides` accepts
    (``kp``, ``nmpc.R``, ``sim.steps``...), ``preset``, ``model``, ``controller``, and the
    shorthand ``disturbance_std`` (sets both ``sim.disturbance_std_contact`` and
    ``sim.disturbance_std_hip``, paper notes 13).  Sub-tables ``[base.nmpc]`` are the same as dotted
    names.
``[grid]``
    ``name = [v1, v2, ...]`` per field; the runs are the Cartesian product.
``[[list]]``
    explicit points, each a table of overrides.  With a grid as well, every list point is
    combined with every grid point (list entries win on a clash).
``seeds``
    ``[0, 1, 2]`` or ``{count = K, start = 0}``: every point is run once per seed
    (``sim.seed``).  Without ``seeds`` the base's ``sim.seed`` is used.
``simulator``
    ``"2d"`` (default: the event-driven hybrid simulator, :mod:`rimless.sim`) or ``"3d"``
    (MuJoCo, :mod:`rimless.sim3d`; the runs' default preset is then ``paper-3d``).  The
    engine's batch function and extra row columns follow it (:func:`simulator_batch`).

Expansion builds and validates every run's :class:`~rimless.params.Config` before anything
runs, so an unknown field, a bad value or an empty grid is one :class:`ParameterError` naming it.
A run's id is the first 16 hex digits of the sha256 of the canonical JSON of its flattened
settings (:meth:`Config.flat`, which includes ``sim.seed``), plus ``simulator`` when it is not
``"2d"`` (so a 3D run never takes the id of the 2D run of the same settings, and 2D ids are
those of the settings alone): the same settings always give the same id, whichever spec
produced them.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from rimless.params import SECTIONS, Config, ParameterError, make_config, read_toml

#: Spec-level shorthands expanded before :func:`make_config` sees the overrides.
ALIASES: dict[str, tuple[str, ...]] = {
    "disturbance_std": ("sim.disturbance_std_contact", "sim.disturbance_std_hip"),
    "seed": ("sim.seed",),
}
_TOP_KEYS = {"name", "base", "grid", "list", "seeds", "description", "simulator"}

Simulator = Literal["2d", "3d"]
SIMULATORS: tuple[str, ...] = get_args(Simulator)
#: The preset a run starts from when its overrides name none.
DEFAULT_PRESET: dict[str, str] = {"2d": "paper-2d", "3d": "paper-3d"}


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its id, its full flattened settings (``Config.flat()``) and the
    simulator that runs it."""

    id: str
    settings: dict[str, Any]
    simulator: Simulator = "2d"

    @property
    def seed(self) -> int:
        return int(self.settings["sim.seed"])


@dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """A sweep: base overrides, grid axes, list points and seeds (see the module docstring)."""

    name: str = "sweep"
    base: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    points: list[dict[str, Any]] = field(default_factory=list)
    seeds: list[int] | None = None
    simulator: Simulator = "2d"
    source: str = "spec"


def run_id(settings: dict[str, Any], simulator: Simulator = "2d") -> str:
    """sha256 (first 16 hex digits) of the canonical JSON of the flattened settings (with
    ``simulator`` added unless it is ``"2d"``)."""
    if simulator != "2d":
        settings = {**settings, "simulator": simulator}
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _flatten_table(table: dict[str, Any], where: str) -> dict[str, Any]:
    """``{"nmpc": {"R": 1}}`` -> ``{"nmpc.R": 1}``; plain keys pass through."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, dict):
            if k not in SECTIONS:
                raise ParameterError(f"{where}.{k}: unknown section (allowed: "
                                     f"{', '.join(SECTIONS)})")
            for kk, vv in v.items():
                out[f"{k}.{kk}"] = vv
        else:
            out[k] = v
    return out


def expand_aliases(overrides: dict[str, Any]) -> dict[str, Any]:
    """Replace spec shorthands (``disturbance_std``, ``seed``) by the fields they set."""
    out: dict[str, Any] = {}
    for k, v in overrides.items():
        for target in ALIASES.get(k, (k,)):
            out[target] = v
    return out


def _seeds(value: Any, where: str) -> list[int]:
    if isinstance(value, dict):
        unknown = set(value) - {"count", "start"}
        if unknown:
            raise ParameterError(f"{where}.{sorted(unknown)[0]}: unknown key (allowed: count, "
                                 f"start)")
        count, start = value.get("count"), value.get("start", 0)
        for name, v, lo in (("count", count, 1), ("start", start, 0)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ParameterError(f"{where}.{name}: expected an integer >= {lo}, got {v!r}")
        return list(range(start, start + count))
    if isinstance(value, list):
        if not value:
            raise ParameterError(f"{where}: empty list of seeds")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ParameterError(f"{where}: expected integers >= 0, got {v!r}")
        if len(set(value)) != len(value):
            raise ParameterError(f"{where}: repeated seed")
        return list(value)
    raise ParameterError(f"{where}: expected a list of integers or {{count = K, start = 0}}, "
                         f"got {value!r}")


def parse_spec(data: dict[str, Any], source: str = "spec") -> SweepSpec:
    """Build a :class:`SweepSpec` from parsed TOML data (no validation of the runs yet)."""
    for table in ("base", "grid"):
        if isinstance(data.get(table), dict) and "seeds" in data[table]:
            raise ParameterError(f"{table}.seeds: write `seeds = ...` before the first [table] "
                                 f"(TOML puts it inside [{table}] otherwise)")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ParameterError(f"{source}: unknown key {sorted(unknown)[0]!r} (allowed: "
                             f"{', '.join(sorted(_TOP_KEYS))})")
    base = data.get("base", {})
    if not isinstance(base, dict):
        raise ParameterError(f"{source}: base must be a table")
    grid_raw = data.get("grid", {})
    if not isinstance(grid_raw, dict):
        raise ParameterError(f"{source}: grid must be a table of name = [values]")
    if "grid" in data and not grid_raw:
        raise ParameterError(f"{source}: grid: empty grid (give name = [values...])")
    grid = _flatten_table(grid_raw, "grid")
    for k, v in grid.items():
        if not isinstance(v, list):
            raise ParameterError(f"grid.{k}: expected a list of values, got {v!r}")
        if not v:
            raise ParameterError(f"grid.{k}: empty list of values")
    points = data.get("list", [])
    if not isinstance(points, list) or not all(isinstance(p, dict) for p in points):
        raise ParameterError(f"{source}: list must be an array of tables ([[list]])")
    if "list" in data and not points:
        raise ParameterError(f"{source}: list: empty list of points")
    seeds = _seeds(data["seeds"], "seeds") if "seeds" in data else None
    simulator = data.get("simulator", "2d")
    if simulator not in SIMULATORS:
        raise ParameterError(f"simulator: {simulator!r} is not one of "
                             f"{', '.join(map(repr, SIMULATORS))}")
    name = data.get("name", Path(source).stem if source != "spec" else "sweep")
    return SweepSpec(name=str(name), base=_flatten_table(base, "base"), grid=grid,
                     points=[_flatten_table(p, f"list[{i}]") for i, p in enumerate(points)],
                     seeds=seeds, simulator=simulator, source=source)


def load_spec(path: str | Path) -> SweepSpec:
    """Read a sweep spec TOML file (errors name the file)."""
    return parse_spec(read_toml(path, "spec"), str(path))


def _known_controllers() -> set[str]:
    # make_controller loads the built-in controllers lazily; a sweep must know them before any
    # run starts, so load them the same way here.
    from rimless.control import available_controllers

    return set(available_controllers())


def _with_where(where: str, overrides: dict[str, Any], controllers: set[str],
                preset: str = "paper-2d") -> Config:
    try:
        cfg = make_config(preset, overrides)
        if cfg.controller not in controllers:
            raise ParameterError(f"controller: {cfg.controller!r} is not one of "
                                 f"{', '.join(map(repr, sorted(controllers)))}")
        return cfg
    except ParameterError as e:
        raise ParameterError(f"{e} (in {where})" if where else str(e)) from None


def expand(spec: SweepSpec) -> list[Run]:
    """All runs of ``spec``, each validated; duplicates (same settings) appear once.

    Order: list points (outer) x grid points (row-major in the order the axes are written) x
    seeds (inner).
    """
    axes = list(spec.grid.items())
    grid_points = [dict(zip([k for k, _ in axes], combo, strict=True))
                   for combo in itertools.product(*[v for _, v in axes])] if axes else [{}]
    list_points = spec.points or [{}]
    seed_axis = spec.seeds if spec.seeds is not None else [None]
    controllers = _known_controllers()
    runs: list[Run] = []
    seen: set[str] = set()
    for li, lp in enumerate(list_points):
        for gp in grid_points:
            where = ", ".join([f"list[{li}]"] * bool(spec.points)
                              + [f"grid {k}={v!r}" for k, v in gp.items()])
            for seed in seed_axis:
                over = expand_aliases(spec.base) | expand_aliases(gp) | expand_aliases(lp)
                if seed is not None:
                    if "sim.seed" in expand_aliases(gp) or "sim.seed" in expand_aliases(lp):
                        raise ParameterError("seeds: given both as `seeds` and as a grid/list "
                                             "field sim.seed")
                    over["sim.seed"] = seed
                cfg = _with_where(where, over, controllers, DEFAULT_PRESET[spec.simulator])
                settings = cfg.flat()
                rid = run_id(settings, spec.simulator)
                if rid not in seen:
                    seen.add(rid)
                    runs.append(Run(id=rid, settings=settings, simulator=spec.simulator))
    return runs


def runs_from_overrides(points: list[dict[str, Any]], seeds: list[int] | None = None, *,
                        base: dict[str, Any] | None = None,
                        simulator: Simulator = "2d") -> list[Run]:
    """Programmatic sweeps (reproductions, calibration): ``base`` plus each point, per seed."""
    return expand(SweepSpec(base=dict(base or {}), points=[dict(p) for p in points] or [],
                            seeds=seeds, simulator=simulator))


def simulator_batch(simulator: Simulator) -> tuple[Callable[..., list[dict[str, Any]]],
                                                   dict[str, str] | None]:
    """The engine's ``(batch_fn, extra_columns)`` for ``simulator`` (see
    :func:`rimless.experiments.engine.run_sweep`)."""
    if simulator == "3d":
        # imported here: sim3d builds on the experiments package, not the other way round
        from rimless.sim3d.reproduce3d import EXTRA_COLUMNS, run_batch3d

        return run_batch3d, EXTRA_COLUMNS
    from rimless.experiments.runner import run_batch

    return run_batch, None


__all__ = ["ALIASES", "SIMULATORS", "Run", "SweepSpec", "expand", "expand_aliases", "load_spec",
           "parse_spec", "run_id", "runs_from_overrides", "simulator_batch"]
