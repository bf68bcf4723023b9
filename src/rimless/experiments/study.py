"""A study: named groups of runs, stored in sweep directories, and the rows they give back.

A reproduction builds its runs as named groups (``"ozc"``, ``"nmpc_disturbed"``, ``"gains"``...):
each group maps the setting that varies within it (an input weight R, a gain pair, a terrain;
``None`` for a group of one setting) to its runs, one per seed or terrain, in order.  Groups are
stored in one or more :class:`Sweep` directories; :func:`run_study` runs each through the sweep
engine (:func:`~rimless.experiments.engine.sweep_rows`: serial or Dask, cached by run id, so a
rerun into the same directory simulates only what is missing) and returns the rows in the same
shape (:class:`StudyRows`), with the saved trajectory of every run of a sweep that keeps them.

Nothing here knows what the groups mean: that is the study's analysis.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rimless.experiments.engine import sweep_rows
from rimless.experiments.spec import Run

#: group name -> varying setting -> runs (seeds or terrains, in order)
Groups = dict[str, dict[Hashable, list[Run]]]
#: group name -> varying setting -> result rows, in the order of the runs
GroupRows = Mapping[str, Mapping[Hashable, Sequence[dict[str, Any]]]]


@dataclass(frozen=True)
class Sweep:
    """Groups of runs kept in one sweep directory ``OUT/dir``.

    ``save_traj``: also keep each run's trajectory (``OUT/dir/traj/ID.npz``).  ``batch_fn`` and
    ``extra_columns``: the engine's batch function and extra row columns (default: those of the
    runs' simulator, :mod:`rimless.simulators`).
    """

    dir: str
    groups: Groups
    label: str = "sweep"
    save_traj: bool = False
    batch_fn: Callable[..., list[dict[str, Any]]] | None = None
    extra_columns: dict[str, str] | None = None

    def runs(self) -> list[Run]:
        """Every run once (groups may share runs), in the order first met."""
        seen: dict[str, Run] = {}
        for by_key in self.groups.values():
            for runs in by_key.values():
                for r in runs:
                    seen.setdefault(r.id, r)
        return list(seen.values())


@dataclass(frozen=True)
class StudyRows:
    """The rows of a study's groups (same shape as the groups) and, for sweeps with
    ``save_traj``, the trajectory file of each run (None when it is missing)."""

    rows: dict[str, dict[Hashable, list[dict[str, Any]]]]
    traj: dict[str, dict[Hashable, list[Path | None]]]

    def __getitem__(self, group: str) -> dict[Hashable, list[dict[str, Any]]]:
        return self.rows[group]

    def __contains__(self, group: str) -> bool:
        return group in self.rows


def run_study(sweeps: Sequence[Sweep], out: str | Path, **sweep_kwargs: Any) -> StudyRows:
    """Run (or resume) every sweep into ``out/<sweep.dir>``; return the rows by group.

    ``sweep_kwargs`` go to the sweep engine (``workers``, ``scheduler``, ``client``,
    ``progress``...).
    """
    out = Path(out)
    rows: dict[str, dict[Hashable, list[dict[str, Any]]]] = {}
    traj: dict[str, dict[Hashable, list[Path | None]]] = {}
    for sw in sweeps:
        runs = sw.runs()
        if not runs:
            continue
        kw = dict(sweep_kwargs)
        if sw.batch_fn is not None:
            kw.update(batch_fn=sw.batch_fn, extra_columns=sw.extra_columns)
        if sw.save_traj:
            kw["save_traj"] = True
        stored = sweep_rows(runs, out / sw.dir, label=sw.label, **kw)
        by_id = {r.id: row for r, row in zip(runs, stored, strict=True)}
        for name, by_key in sw.groups.items():
            rows[name] = {k: [by_id[r.id] for r in rs] for k, rs in by_key.items()}
            if sw.save_traj:
                tdir = out / sw.dir / "traj"
                traj[name] = {k: [p if (p := tdir / f"{r.id}.npz").exists() else None
                                  for r in rs] for k, rs in by_key.items()}
    return StudyRows(rows=rows, traj=traj)


__all__ = ["GroupRows", "Groups", "StudyRows", "Sweep", "run_study"]
