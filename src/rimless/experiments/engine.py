"""The sweep engine: run a list of :class:`~rimless.experiments.spec.Run` serially or on Dask.

Executors
    ``workers=1`` and no scheduler: in this process, one batch after another.
    ``workers=N > 1``: a ``distributed.LocalCluster`` of N single-threaded worker processes,
    started and closed by the engine; or, when the runs' simulator says its batch function
    releases the GIL for all of them (:mod:`rimless.simulators`: the 2D simulator's batched
    native walks), one in-process worker with N threads (``executor="dask-local-threads"``:
    no worker processes to start, the same rows).  ``scheduler="tcp://HOST:PORT"``: a
    ``distributed.Client`` on an existing cluster (the engine closes only its client).  Short
    runs are grouped into batches (one task each), submitted with ``retries`` and collected
    with ``distributed.as_completed``; at most a few batches per worker thread are in flight,
    so memory stays bounded and a dead worker's batches are rescheduled by the scheduler.
    Batches are sized to about a second of measured work each (:class:`Batcher`).

Storage (crash safety)
    Every finished batch is written at once as its own Parquet part file
    ``DIR/parts/*.parquet`` (temporary name, then ``os.replace``: a part is whole or absent).
    Every ``consolidate_every_s`` seconds and at the end the parts are merged with
    ``DIR/runs.parquet`` into a new table, de-duplicated by id, sorted by id, written to a
    temporary file and renamed over ``runs.parquet``; only then are the merged parts deleted.
    A crash at any point leaves ``runs.parquet`` (possibly older) and whole parts, never a
    corrupt file; a killed sweep loses only the batches in flight.  ``resume=True`` reads the
    ids of both and skips them, except ids whose row has status "error": those runs are run
    again and their new row replaces the old one.  Where an id has several rows, the newest
    wins (``runs.parquet`` first, then the parts in the order they were written), so a merged
    ``runs.parquet`` holds each id exactly once.  A run whose simulation raises is a row with
    status "error" (see :func:`rimless.rows.run_one`); a batch lost for good (a worker killed
    more often than the scheduler allows) gives error rows too, so the sweep always ends.

Simulators
    The engine knows none: it asks the registry (:func:`rimless.simulators.get_simulator`) for
    the runs' simulator's batch function, extra row columns and config sections.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import time
import uuid
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import pyarrow as pa
import pyarrow.parquet as pq

from rimless.experiments.spec import Run
from rimless.experiments.spec import run_id as _run_id
from rimless.outputs import atomic_path, prepare_output_dir, write_json
from rimless.params import ROBOT_SECTIONS, SECTIONS, ParameterError
from rimless.rows import METRIC_COLUMNS, error_row
from rimless.simulators import Simulator, get_simulator

RUNS_FILE = "runs.parquet"
PARTS_DIR = "parts"

ProgressCallback = Callable[[int, int, int], None]  # (done now, to do now, failed now)


@dataclass(frozen=True)
class SweepResult:
    """What a sweep did.  ``runs_per_s`` counts runs executed now over the wall time."""

    path: Path
    n_runs: int
    n_skipped: int
    n_done: int
    n_failed: int
    wall_s: float
    runs_per_s: float
    workers: int
    executor: str
    batch_size: int  # the largest batch
    n_batches: int


# ------------------------------------------------------------------------------ schema
_KIND = {"str": pa.string(), "int": pa.int64(), "float": pa.float64()}


def _setting_type(key: str) -> pa.DataType:
    if key in ("model", "controller"):
        return pa.string()
    sec, _, name = key.partition(".")
    cls = SECTIONS.get(sec)
    if sec == "robot":  # the section of the robot that has the field (robots bring their own)
        cls = next((c for c in (cls, *ROBOT_SECTIONS.values())
                    if name in {f.name for f in fields(c)}), cls)
    if cls is None:
        return pa.string()
    hints = get_type_hints(cls)
    if name not in hints:
        return pa.string()
    tp = hints[name]
    if tp is float or tp == (float | None):
        return pa.float64()
    if tp is int or tp == (int | None):
        return pa.int64()
    if tp is bool:
        return pa.bool_()
    if get_origin(tp) is tuple:  # stored as a JSON string (rows.settings_to_columns)
        return pa.string()
    if get_origin(tp) is not None and all(isinstance(a, str) for a in get_args(tp)):
        return pa.string()  # Literal[...]
    return pa.string()


def row_schema(setting_keys: Sequence[str], extra_columns: dict[str, str] | None = None
               ) -> pa.Schema:
    """Column order and types of a row: id, settings, seed, metrics, extra columns."""
    cols = [pa.field("id", pa.string())]
    cols += [pa.field(k, _setting_type(k)) for k in setting_keys]
    cols.append(pa.field("seed", pa.int64()))
    cols += [pa.field(k, _KIND[kind]) for k, kind in METRIC_COLUMNS.items()]
    cols += [pa.field(k, _KIND[kind]) for k, kind in (extra_columns or {}).items()]
    return pa.schema(cols)


def setting_keys(sections: Sequence[str]) -> list[str]:
    """The setting columns of a run that holds ``sections`` (``model``, ``controller`` and
    every ``section.field``, in the order of :meth:`Config.flat`)."""
    keys = ["model", "controller"]
    for sec, cls in SECTIONS.items():
        if sec in sections:
            keys += [f"{sec}.{f.name}" for f in fields(cls)]
    return keys


def _simulator_of(runs: Sequence[Run]) -> Simulator:
    names = sorted({r.simulator for r in runs}) or ["2d"]
    if len(names) > 1:
        raise ParameterError(f"simulator: one sweep runs one simulator, got "
                             f"{', '.join(map(repr, names))}")
    return get_simulator(names[0])


# ------------------------------------------------------------------------------ storage
def _atomic_write_table(table: pa.Table, path: Path) -> None:
    with atomic_path(path, fsync=True) as tmp:
        pq.write_table(table, tmp)


class ResultStore:
    """``DIR/runs.parquet`` plus the part files of batches finished since the last merge."""

    def __init__(self, out: Path, schema: pa.Schema) -> None:
        self.out = Path(out)
        self.schema = schema
        self.runs_path = self.out / RUNS_FILE
        self.parts_dir = self.out / PARTS_DIR
        self._counter = 0

    def part_files(self) -> list[Path]:
        if not self.parts_dir.is_dir():
            return []
        return sorted(p for p in self.parts_dir.glob("*.parquet") if not p.name.startswith("."))

    def has_results(self) -> bool:
        return self.runs_path.exists() or bool(self.part_files())

    def sources(self) -> list[Path]:
        """``runs.parquet`` and the parts, oldest first (the order in which rows supersede)."""
        return ([self.runs_path] if self.runs_path.exists() else []) + self.part_files()

    def existing_ids(self) -> set[str]:
        return set(self.latest_status())

    def latest_status(self) -> dict[str, str | None]:
        """id -> status of its newest stored row."""
        status: dict[str, str | None] = {}
        for p in self.sources():
            with contextlib.suppress(FileNotFoundError):
                t = pq.read_table(p, columns=["id", "status"])
                status.update(zip(t.column("id").to_pylist(), t.column("status").to_pylist(),
                                  strict=True))
        return status

    def add(self, rows: list[dict[str, Any]]) -> None:
        """Write ``rows`` as one part file (atomically)."""
        if not rows:
            return
        self.parts_dir.mkdir(parents=True, exist_ok=True)
        self._counter += 1
        name = f"{time.time_ns():020d}-{os.getpid()}-{self._counter:06d}.parquet"
        _atomic_write_table(pa.Table.from_pylist(rows, schema=self.schema), self.parts_dir / name)

    def consolidate(self) -> int:
        """Merge the parts into ``runs.parquet`` (dedup by id, sorted by id); return its rows."""
        parts = self.part_files()
        sources = self.sources()
        if not sources:
            return 0
        if not parts:
            return pq.read_metadata(self.runs_path).num_rows
        tables = _read_tables(sources)
        if not tables:
            return 0
        table = _newest_per_id(pa.concat_tables(tables, promote_options="permissive"))
        _atomic_write_table(table, self.runs_path)
        for p in parts:  # deleted only once runs.parquet holds their rows
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
        with contextlib.suppress(OSError):
            self.parts_dir.rmdir()
        return table.num_rows


def _newest_per_id(table: pa.Table) -> pa.Table:
    """The last row of each id (rows are in the order they were stored), sorted by id."""
    last = {rid: i for i, rid in enumerate(table.column("id").to_pylist())}
    return table.take(pa.array([last[r] for r in sorted(last, key=str)], pa.int64()))


def _read_tables(paths: list[Path]) -> list[pa.Table]:
    tables = []
    for p in paths:
        with contextlib.suppress(FileNotFoundError):  # a part merged by another process
            tables.append(pq.read_table(p))
    return tables


def read_runs(out: str | Path) -> list[dict[str, Any]]:
    """All rows of a sweep directory (``runs.parquet`` and unmerged parts), one per id (its
    newest row), sorted by id."""
    store = ResultStore(Path(out), pa.schema([]))
    tables = _read_tables(store.sources())
    if not tables:
        return []
    return _newest_per_id(pa.concat_tables(tables, promote_options="permissive")).to_pylist()


# ------------------------------------------------------------------------------ helpers
class Batcher:
    """Cut the pending runs into batches of about ``target_s`` seconds of work each.

    A run's cost is unknown before it runs (a native 20-step walk takes ~10 ms, a Python one
    ~0.3 s, a 3D one seconds), so the first batches hold one run each and later ones are sized
    from a moving average of the measured ``wall_s`` of finished runs.  A batch never holds
    more than ``1 / (2 workers)`` of the runs left, so the last batches still spread over the
    workers.  ``fixed`` (``--batch-size``) turns this off.
    """

    def __init__(self, runs: Sequence[Run], *, workers: int, fixed: int | None = None,
                 target_s: float = 1.0, max_size: int = 256) -> None:
        self._queue = list(reversed(runs))
        self.workers, self.fixed, self.target_s, self.max_size = workers, fixed, target_s, \
            max_size
        self.per_run_s: float | None = None
        self.sizes: list[int] = []

    def __len__(self) -> int:
        return len(self._queue)

    def next(self) -> list[tuple[str, dict[str, Any]]] | None:
        if not self._queue:
            return None
        if self.fixed is not None:
            n = self.fixed
        else:
            n = 1 if self.per_run_s is None else round(self.target_s / max(self.per_run_s,
                                                                            1e-6))
            n = max(1, min(n, self.max_size,
                           math.ceil(len(self._queue) / (2 * max(self.workers, 1)))))
        batch = [self._queue.pop() for _ in range(min(n, len(self._queue)))]
        self.sizes.append(len(batch))
        return [(r.id, r.settings) for r in batch]

    def observe(self, rows: list[dict[str, Any]]) -> None:
        walls = [r.get("wall_s") for r in rows if isinstance(r.get("wall_s"), int | float)]
        if not walls:
            return
        w = float(sorted(walls)[len(walls) // 2])
        self.per_run_s = w if self.per_run_s is None else 0.7 * self.per_run_s + 0.3 * w


def _error_rows(batch: list[tuple[str, dict[str, Any]]], message: str,
                extra_columns: Sequence[str] = ()) -> list[dict[str, Any]]:
    return [error_row(s, rid, message, extra_columns) for rid, s in batch]


class _Progress:
    """Rich progress bar on stderr: runs done, failed (status "error"), runs per second."""

    def __init__(self, total: int, enabled: bool, label: str) -> None:
        self.total, self.done, self.failed, self.not_ok = total, 0, 0, 0
        self.t0 = time.perf_counter()
        self._bar = None
        if enabled and total > 0:
            # rich only for a progress bar (workers and progress=False never import it)
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
            )

            self._bar = Progress(TextColumn("{task.description}"), BarColumn(),
                                 MofNCompleteColumn(), TextColumn("failed {task.fields[failed]}"),
                                 TextColumn("not ok {task.fields[not_ok]}"),
                                 TextColumn("{task.fields[rate]} runs/s"), TimeElapsedColumn(),
                                 console=Console(stderr=True), transient=False)
            self._bar.start()
            self._task = self._bar.add_task(label, total=total, failed=0, not_ok=0, rate="-")

    def update(self, rows: list[dict[str, Any]]) -> None:
        self.done += len(rows)
        self.failed += sum(r["status"] == "error" for r in rows)
        self.not_ok += sum(r["status"] not in ("ok", "error") for r in rows)
        if self._bar is not None:
            rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
            self._bar.update(self._task, completed=self.done, failed=self.failed,
                             not_ok=self.not_ok, rate=f"{rate:.2f}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None, *, threads: bool = False):
    """A ``distributed.Client``: on ``scheduler`` if given, else on a LocalCluster we own (of
    ``workers`` single-threaded processes, or with ``threads`` of one in-process worker with
    ``workers`` threads, for tasks that release the GIL)."""
    # distributed (~0.4 s to import) only for parallel sweeps: a serial one never needs it
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if not scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
            raise ParameterError(f"--scheduler {scheduler}: expected an address like "
                                 f"tcp://HOST:PORT")
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as e:
            raise ParameterError(f"--scheduler {scheduler}: cannot connect ({e})") from None
        try:
            yield client
        finally:
            client.close()
        return
    with warnings.catch_warnings():
        # the scheduler's HTTP endpoints move off port 8787 when another cluster holds it
        warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
        if threads:
            cluster = LocalCluster(n_workers=1, threads_per_worker=workers, processes=False,
                                   dashboard_address=None, silence_logs=logging.CRITICAL)
        else:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.CRITICAL)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


# ------------------------------------------------------------------------------ engine
def run_sweep(runs: Sequence[Run], out: str | Path, *, workers: int = 1,
              scheduler: str | None = None, resume: bool = False, batch_size: int | None = None,
              task_s: float = 1.0,
              save_traj: bool = False, progress: bool = True, retries: int = 2,
              consolidate_every_s: float = 10.0, label: str = "sweep",
              on_progress: ProgressCallback | None = None, client: Any = None,
              batch_fn: Callable[..., list[dict[str, Any]]] | None = None,
              extra_columns: dict[str, str] | None = None,
              threads: bool | None = None) -> SweepResult:
    """Run ``runs`` and stream their rows to ``out/runs.parquet``.

    Parameters
    ----------
    runs : sequence of Run
        From :func:`rimless.experiments.spec.expand` (ids unique), all of one simulator.
    out : path
        Sweep directory (created).  Holding results already is an error unless ``resume``.
    workers : int
        1: serial in this process; N > 1: a LocalCluster of N processes, or of one in-process
        worker with N threads when the simulator's batch function releases the GIL for every
        pending run (ignored with ``scheduler``).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of an existing Dask scheduler.
    resume : bool
        Skip runs whose id is already stored, unless its row has status "error" (a run that
        raised, or a batch lost with its worker): those are run again.
    batch_size : int, optional
        Runs per task (default: sized to about ``task_s`` seconds of work, see
        :class:`Batcher`).
    task_s : float
        Target work per task [s] for the automatic batch size.
    save_traj : bool
        Also save each trajectory to ``out/traj/ID.npz`` (a path the workers must be able to
        write: local, or a shared file system for a remote cluster).
    on_progress : callable, optional
        Called as ``on_progress(done, total, failed)`` after every write of rows (every batch,
        or every FLUSH_S seconds of a parallel sweep with automatic batch sizes; tests use it
        to kill a worker mid-sweep).
    client : distributed.Client, optional
        Use this client (not closed here) instead of ``workers``/``scheduler``: a pipeline of
        several sweeps (reproductions, calibration) then starts its cluster once.
    batch_fn : callable, optional
        ``batch_fn(batch)`` (or ``batch_fn(batch, traj_dir)`` with ``save_traj``) runs a list
        of ``(id, settings)`` and returns their rows; default: the batch function of the runs'
        simulator (:mod:`rimless.simulators`).  For a one-off simulator nobody registered.
    extra_columns : dict, optional
        Row columns beyond :data:`~rimless.rows.METRIC_COLUMNS`, name -> kind (``"float"``,
        ``"int"``, ``"str"``), that ``batch_fn`` adds; default: the simulator's.
    threads : bool, optional
        The LocalCluster's kind for ``workers > 1``: threads (True) or processes (False);
        default: threads when the simulator says its batch function releases the GIL for every
        pending run (never with a ``batch_fn`` of the caller's, unless asked for).
    """
    if workers < 1:
        raise ParameterError(f"--workers: must be >= 1, got {workers}")
    if batch_size is not None and batch_size < 1:
        raise ParameterError(f"--batch-size: must be >= 1, got {batch_size}")
    sim = _simulator_of(runs)
    own_batch = batch_fn is None
    if batch_fn is None:
        batch_fn = sim.batch
        if extra_columns is None:
            extra_columns = dict(sim.extra_columns)
    extra_columns = dict(extra_columns or {})
    out = prepare_output_dir(out)
    keys = list(runs[0].settings) if runs else setting_keys(sim.sections)
    schema = row_schema(keys, extra_columns)
    store = ResultStore(out, schema)
    if store.has_results() and not resume:
        raise ParameterError(f"--out {out}: already holds {RUNS_FILE}; pass --resume to "
                             f"continue it or choose another directory")
    done_ids = ({rid for rid, st in store.latest_status().items() if st != "error"}
                if resume else set())
    pending = [r for r in runs if r.id not in done_ids]
    n_skipped = len(runs) - len(pending)
    traj_dir = str(out / "traj") if save_traj else None

    if client is not None:
        executor = "dask-client"
    else:
        executor = "serial" if scheduler is None and workers == 1 else (
            "dask-scheduler" if scheduler is not None else "dask-local")
    if executor == "dask-local" and pending:
        if threads is None:
            threads = (own_batch and sim.releases_gil is not None
                       and sim.releases_gil([r.settings for r in pending]))
        if threads:
            executor = "dask-local-threads"

    bar = _Progress(len(pending), progress, label)
    t0 = time.perf_counter()
    last_merge = t0
    n_workers = 1
    batcher = Batcher(pending, workers=1, fixed=batch_size, target_s=task_s)

    # Rows from a cluster arrive in many small batches; each part file costs an atomic write
    # with fsync on the client, which shares the cores with the workers.  So with automatic
    # batch sizes they are stored together at most every FLUSH_S seconds (a batch's rows are
    # "done" once written: a crash loses at most that much work, which a resume runs again);
    # serial sweeps and a fixed --batch-size store every batch as it comes.
    buffered: list[dict[str, Any]] = []
    last_flush = t0

    def flush() -> None:
        nonlocal last_merge, last_flush
        last_flush = time.perf_counter()
        if not buffered:
            return
        rows = buffered.copy()
        buffered.clear()
        store.add(rows)
        bar.update(rows)
        if on_progress is not None:
            on_progress(bar.done, bar.total, bar.failed)
        if time.perf_counter() - last_merge > consolidate_every_s:
            store.consolidate()
            last_merge = time.perf_counter()

    def store_rows(rows: list[dict[str, Any]]) -> None:
        buffered.extend(rows)
        if (executor == "serial" or batch_size is not None or len(buffered) >= FLUSH_ROWS
                or time.perf_counter() - last_flush >= FLUSH_S):
            flush()

    try:
        if executor == "serial" or not pending:
            while (b := batcher.next()) is not None:
                rows = batch_fn(b) if traj_dir is None else batch_fn(b, traj_dir)
                batcher.observe(rows)
                store_rows(rows)
        else:
            with (contextlib.nullcontext(client) if client is not None
                  else dask_client(workers, scheduler,
                                   threads=executor == "dask-local-threads")) as cl:
                # every worker thread runs a task at a time
                n_workers = sum(int(w.get("nthreads", 1)) for w in
                                cl.scheduler_info().get("workers", {}).values()) or workers
                batcher.workers = n_workers
                _run_dask(cl, batch_fn, batcher, traj_dir, retries, 3 * n_workers,
                          store_rows, tuple(extra_columns))
    finally:
        flush()
        bar.close()
        store.consolidate()
    wall = time.perf_counter() - t0
    result = SweepResult(path=store.runs_path, n_runs=len(runs), n_skipped=n_skipped,
                         n_done=bar.done, n_failed=bar.failed, wall_s=wall,
                         runs_per_s=bar.done / wall if wall > 0 else float("nan"),
                         workers=n_workers, executor=executor,
                         batch_size=max(batcher.sizes, default=0),
                         n_batches=len(batcher.sizes))
    _write_json({**asdict(result), "path": str(result.path)}, out / "sweep.json")
    return result


#: a parallel sweep stores the rows it received at most this often [s] or every this many rows
FLUSH_S = 0.5
FLUSH_ROWS = 4096


class _Opaque:
    """A task's batch as Dask passes it: one object (Dask would otherwise walk every run's
    settings dict looking for futures, a third of the client's CPU in a native sweep), sent
    compactly: the settings the batch's runs share once, and per run only what differs (a
    seed batch of 256 runs pickles to ~8 KB instead of ~300 KB)."""

    __slots__ = ("base", "runs", "rest")

    def __init__(self, batch: list[tuple[str, dict[str, Any]]], rest: tuple[Any, ...] = ()
                 ) -> None:
        first = batch[0][1] if batch else {}
        self.base = {k: v for k, v in first.items()
                     if all(k in st and st[k] == v for _, st in batch)}
        self.runs = [(rid, {k: v for k, v in st.items()
                            if k not in self.base or st[k] != self.base[k]})
                     for rid, st in batch]
        self.rest = rest

    def __reduce__(self) -> tuple[Any, ...]:
        return (_unpack, (self.base, self.runs, self.rest))

    def args(self) -> tuple[Any, ...]:
        return ([(rid, {**self.base, **diff}) for rid, diff in self.runs], *self.rest)


def _unpack(base: dict[str, Any], runs: list[tuple[str, dict[str, Any]]],
            rest: tuple[Any, ...]) -> _Opaque:
    obj = _Opaque.__new__(_Opaque)
    obj.base, obj.runs, obj.rest = base, runs, rest
    return obj


def _call_batch(batch_fn: Callable[..., list[dict[str, Any]]], packed: _Opaque
                ) -> list[dict[str, Any]]:
    return batch_fn(*packed.args())


def _run_dask(client, batch_fn, batcher: Batcher, traj_dir, retries: int, max_in_flight: int,
              store_rows: Callable[[list[dict[str, Any]]], None],
              extra_columns: Sequence[str] = ()) -> None:
    from distributed import as_completed  # parallel sweeps only (see dask_client)

    tag = uuid.uuid4().hex[:8]
    in_flight: dict[str, tuple[Any, list]] = {}
    ac = as_completed()

    def submit_next() -> bool:
        b = batcher.next()
        if b is None:
            return False
        packed = _Opaque(b, () if traj_dir is None else (traj_dir,))
        fut = client.submit(_call_batch, batch_fn, packed,
                            key=f"rimless-batch-{tag}-{len(batcher.sizes)}", pure=False,
                            retries=retries)
        in_flight[fut.key] = (fut, b)
        ac.add(fut)
        return True

    for _ in range(max_in_flight):
        if not submit_next():
            break
    try:
        for fut in ac:
            _, batch = in_flight.pop(fut.key)
            try:
                # If the worker holding a finished result dies before we fetch it, the future
                # turns "lost" and the scheduler recomputes it: result() waits for that.
                rows = fut.result()
            except (Exception, asyncio.CancelledError) as exc:  # lost for good: KilledWorker
                rows = _error_rows(batch, f"{type(exc).__name__}: {exc}", extra_columns)
            fut.release()
            batcher.observe([r for r in rows if r.get("status") != "error"])
            store_rows(rows)
            submit_next()
    finally:
        if in_flight:  # interrupted: do not leave tasks running on a cluster we do not own
            with contextlib.suppress(Exception):
                client.cancel([f for f, _ in in_flight.values()])


def _write_json(obj: dict[str, Any], path: Path) -> None:
    write_json(path, obj)



def run_one(settings: dict[str, Any], *, simulator: str = "2d", run_id: str | None = None,
            traj_dir: str | None = None) -> dict[str, Any]:
    """One run of the registered ``simulator`` in this process: its row (never raises).

    ``settings`` are flattened (``Config.flat(sections=...)``); the id defaults to
    :func:`rimless.experiments.spec.run_id` of them."""
    sim = get_simulator(simulator)
    rid = run_id if run_id is not None else _run_id(settings, sim.name)
    return sim.batch([(rid, settings)], traj_dir)[0]


def sweep_rows(runs: Sequence[Run], out: str | Path, **kwargs: Any) -> list[dict[str, Any]]:
    """Run (or resume) ``runs`` in ``out`` and return their rows in the order of ``runs``.

    For pipelines (calibration, reproductions): rows already stored are reused, so a
    re-run after an interruption only simulates what is missing.
    """
    kwargs.setdefault("resume", True)
    run_sweep(runs, out, **kwargs)
    by_id = {r["id"]: r for r in read_runs(out)}
    return [by_id[r.id] for r in runs]


__all__ = ["RUNS_FILE", "Batcher", "ResultStore", "SweepResult", "dask_client",
           "read_runs", "row_schema", "run_one", "run_sweep", "setting_keys", "sweep_rows"]
