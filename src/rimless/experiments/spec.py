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
    the name of a registered simulator (:mod:`rimless.simulators`): ``"2d"`` (default: the
    event-driven hybrid simulator, natively where it applies) or ``"3d"`` (MuJoCo), or one a
    user registered.  The spec keeps only the name; the simulator's entry gives the runs'
    default preset (``paper-2d``, ``paper-3d``), the config sections its runs hold, and to the
    engine its batch function and extra row columns.

Expansion builds and validates every run's :class:`~rimless.params.Config` before anything
runs, so an unknown field, a bad value, a setting of a section the simulator does not read
(``terrain`` in a 2D sweep) or an empty grid is one :class:`ParameterError` naming it.  A run's
settings are the flattened fields of the sections its simulator reads
(``Config.flat(sections=...)``: the 2D simulator's runs hold no ``mujoco.*``), plus ``model``
and ``controller``.  Its id is the first 16 hex digits of the sha256 of the canonical JSON of
those settings (which include ``sim.seed``), plus ``simulator`` when it is not ``"2d"`` (so a 3D
run never takes the id of a 2D run): the same settings always give the same id, whichever spec
produced them, and a changed default of a section a simulator does not read leaves its ids as
they were.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rimless.control import require_path
from rimless.params import SECTIONS, Config, ParameterError, field_names, make_config, read_toml
from rimless.simulators import Simulator, get_simulator

#: Spec-level shorthands expanded before :func:`make_config` sees the overrides.
ALIASES: dict[str, tuple[str, ...]] = {
    "disturbance_std": ("sim.disturbance_std_contact", "sim.disturbance_std_hip"),
    "seed": ("sim.seed",),
}
_TOP_KEYS = {"name", "base", "grid", "list", "seeds", "description", "simulator"}



@dataclass(frozen=True)
class Run:
    """One run of a sweep: its id, its flattened settings (``Config.flat(sections=...)`` of the
    sections its simulator reads) and the name of the simulator that runs it."""

    id: str
    settings: dict[str, Any]
    simulator: str = "2d"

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
    simulator: str = "2d"
    source: str = "spec"


def run_id(settings: dict[str, Any], simulator: str = "2d") -> str:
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
    get_simulator(simulator)  # a one-line error naming `simulator` and the registered names
    name = data.get("name", Path(source).stem if source != "spec" else "sweep")
    return SweepSpec(name=str(name), base=_flatten_table(base, "base"), grid=grid,
                     points=[_flatten_table(p, f"list[{i}]") for i, p in enumerate(points)],
                     seeds=seeds, simulator=simulator, source=source)


def load_spec(path: str | Path) -> SweepSpec:
    """Read a sweep spec TOML file (errors name the file)."""
    return parse_spec(read_toml(path, "spec"), str(path))


def _check_sections(over: dict[str, Any], simulator: str, sections: tuple[str, ...]) -> None:
    """Every override must set a field of a section the simulator reads (else it would vanish
    from the runs' settings without a trace)."""
    names = field_names()
    for key in over:
        if key in ("model", "controller", "preset"):
            continue
        secs = [key.split(".", 1)[0]] if "." in key else names.get(key, [])
        if secs and not set(secs) & set(sections):
            raise ParameterError(f"{key}: simulator {simulator!r} does not read section "
                                 f"{secs[0]} (it reads {', '.join(sections)})")


def _with_where(where: str, overrides: dict[str, Any], sim: Simulator) -> Config:
    try:
        cfg = make_config(sim.preset, overrides)
        require_path(cfg, sim.path, f"simulator {sim.name!r}")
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
    sim = get_simulator(spec.simulator)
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
                cfg = _with_where(where, over, sim)
                try:
                    _check_sections(over, sim.name, sim.sections)
                except ParameterError as e:
                    raise ParameterError(f"{e} (in {where})" if where else str(e)) from None
                settings = sim.settings(cfg)
                rid = run_id(settings, spec.simulator)
                if rid not in seen:
                    seen.add(rid)
                    runs.append(Run(id=rid, settings=settings, simulator=spec.simulator))
    return runs


def runs_from_overrides(points: list[dict[str, Any]], seeds: list[int] | None = None, *,
                        base: dict[str, Any] | None = None,
                        simulator: str = "2d") -> list[Run]:
    """Programmatic sweeps (reproductions, calibration): ``base`` plus each point, per seed."""
    return expand(SweepSpec(base=dict(base or {}), points=[dict(p) for p in points] or [],
                            seeds=seeds, simulator=simulator))


__all__ = ["ALIASES", "Run", "SweepSpec", "expand", "expand_aliases", "load_spec", "parse_spec",
           "run_id", "runs_from_overrides"]
