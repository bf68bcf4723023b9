"""A Monte Carlo on a real Dask cluster: scaling from 1 to 2 workers, memory, a killed worker.

Starts ``dask scheduler`` and ``dask worker`` as separate processes (not a LocalCluster: the
same programs a multi-machine cluster runs), then runs N disturbed NMPC walks (paper-2d, sigma =
1 N m at contact and hip, 20 steps, seeds 0..N-1) through :func:`rimless.experiments.run_sweep`
with ``scheduler=`` that cluster:

1. with 1 worker, then with 2 workers (one single-threaded process each): wall time, walks per
   second, the ratio;
2. the resident memory (RSS) of this client, the scheduler and every worker, sampled every
   0.5 s during the runs (peak and the series);
3. with 2 workers again, one worker killed (SIGKILL) when a third of the walks are stored: the
   sweep must still end with every run stored exactly once (ids unique, all N present, none
   with status "error": the scheduler reruns the dead worker's tasks on the other).

    .venv/bin/python benchmarks/bench_cluster.py                    # N = 100,000 (long)
    .venv/bin/python benchmarks/bench_cluster.py --runs 5000 --json # a quick run

Multi-machine: start the scheduler on one machine and workers on the others (each with this
project installed in the same version, e.g. ``pip install -e .`` in the same checkout),

    machine A:   dask scheduler --port 8786
    machine B..: dask worker tcp://A:8786 --nthreads 1 --nworkers N   # N = its cores
    anywhere:    rimless sweep SPEC.toml --out DIR --scheduler tcp://A:8786
                 .venv/bin/python benchmarks/bench_cluster.py --scheduler tcp://A:8786

With ``--scheduler`` this benchmark starts no processes of its own: it measures the cluster
as it is (step 1 with all its workers, no kill).  The sweep directory must be on the machine
running the client (rows come back to it); ``--save-traj`` needs a shared file system.  Each
worker builds (or loads from its disk cache) the native program on its first task.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil
import pyarrow.parquet as pq

from rimless.experiments.engine import run_sweep
from rimless.experiments.spec import expand, parse_spec

BIN = Path(sys.executable).parent


def _spec_runs(n: int, sigma: float):
    spec = parse_spec({"base": {"preset": "paper-2d", "controller": "nmpc",
                                "disturbance_std": sigma},
                       "seeds": {"count": n, "start": 0}}, "cluster")
    return expand(spec)


class Cluster:
    """A ``dask scheduler`` process and ``dask worker`` processes (no nanny: a killed worker
    stays dead), all on this machine."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.file = tmp / "scheduler.json"
        self.log = (tmp / "scheduler.log").open("w")
        self.scheduler = subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--scheduler-file", str(self.file), "--port", "0",
             "--no-dashboard"], stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60
        while not self.file.exists():
            if self.scheduler.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("dask scheduler did not start")
            time.sleep(0.1)
        self.address = json.loads(self.file.read_text())["address"]
        self.workers: list[subprocess.Popen] = []

    def add_worker(self) -> subprocess.Popen:
        k = len(self.workers)
        log = (self.tmp / f"worker-{k}.log").open("w")
        proc = subprocess.Popen(
            [str(BIN / "dask"), "worker", self.address, "--nthreads", "1", "--no-nanny",
             "--no-dashboard", "--name", f"w{k}", "--memory-limit", "0"],
            stdout=log, stderr=subprocess.STDOUT)
        self.workers.append(proc)
        return proc

    def wait_for_workers(self, n: int, timeout: float = 120) -> None:
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(n, timeout=timeout)

    def stop_workers(self) -> None:
        for p in self.workers:
            if p.poll() is None:
                p.terminate()
        for p in self.workers:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        self.workers = []
        time.sleep(1.0)  # the scheduler notices the departures

    def close(self) -> None:
        self.stop_workers()
        self.scheduler.terminate()
        try:
            self.scheduler.wait(20)
        except subprocess.TimeoutExpired:
            self.scheduler.kill()


class MemorySampler:
    """RSS of named processes every ``every`` seconds, in a thread."""

    def __init__(self, procs: dict[str, int], every: float = 0.5) -> None:
        self.procs = {k: psutil.Process(pid) for k, pid in procs.items()}
        self.every = every
        self.series: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.t0 = time.perf_counter()

    def __enter__(self) -> MemorySampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.is_set():
            row = {"t_s": round(time.perf_counter() - self.t0, 2)}
            for name, p in self.procs.items():
                try:
                    row[name] = round(p.memory_info().rss / 2**20, 1)
                except psutil.Error:
                    row[name] = None
            self.series.append(row)
            self._stop.wait(self.every)

    def peaks(self) -> dict[str, float]:
        out = {}
        for name in self.procs:
            vals = [r[name] for r in self.series if r.get(name) is not None]
            out[name] = max(vals) if vals else None
        return out


def _check_store(out: Path, runs) -> dict:
    t = pq.read_table(out / "runs.parquet", columns=["id", "status"])
    ids = t.column("id").to_pylist()
    statuses = t.column("status").to_pylist()
    counts: dict[str, int] = {}
    for s in statuses:
        counts[s] = counts.get(s, 0) + 1
    return {"stored": len(ids), "unique": len(set(ids)), "all_present":
            set(ids) == {r.id for r in runs}, "status": counts,
            "exactly_once": len(ids) == len(set(ids)) == len(runs)
            and set(ids) == {r.id for r in runs} and "error" not in counts}


def _sweep(runs, out: Path, scheduler: str, procs: dict[str, int],
           on_progress=None) -> dict:
    with MemorySampler({"client": os.getpid(), **procs}) as mem:
        t0 = time.perf_counter()
        res = run_sweep(runs, out, scheduler=scheduler, progress=False, on_progress=on_progress)
        wall = time.perf_counter() - t0
    step = max(1, len(mem.series) // 60)
    return {"runs": len(runs), "wall_s": wall, "runs_per_s": len(runs) / wall,
            "n_batches": res.n_batches, "largest_batch": res.batch_size,
            "workers": res.workers, "rss_mb_peak": mem.peaks(),
            "rss_mb_series": mem.series[::step], "load_avg_1min_after": os.getloadavg()[0],
            "store": _check_store(out, runs)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100_000, help="walks per sweep")
    ap.add_argument("--sigma", type=float, default=1.0, help="disturbance std [N m]")
    ap.add_argument("--kill-at", type=float, default=1 / 3,
                    help="fraction of stored walks at which a worker is killed (0: no kill run)")
    ap.add_argument("--scheduler", default=None,
                    help="tcp://HOST:PORT of an existing cluster (starts nothing, no kill)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    runs = _spec_runs(args.runs, args.sigma)
    out: dict = {"benchmark": "cluster_monte_carlo", "runs": args.runs, "cpus": os.cpu_count(),
                 "load_avg_1min_before": os.getloadavg()[0], "sweeps": {}}
    with tempfile.TemporaryDirectory(prefix="rimless-cluster-") as tmp_s:
        tmp = Path(tmp_s)
        if args.scheduler:
            out["sweeps"]["external"] = _sweep(runs, tmp / "external", args.scheduler, {})
        else:
            cluster = Cluster(tmp)
            try:
                base = {"scheduler": cluster.scheduler.pid}
                for n in (1, 2):
                    for _ in range(n):
                        cluster.add_worker()
                    cluster.wait_for_workers(n)
                    procs = {**base, **{f"worker{k}": p.pid
                                        for k, p in enumerate(cluster.workers)}}
                    out["sweeps"][f"{n}_workers"] = _sweep(runs, tmp / f"w{n}", cluster.address,
                                                           procs)
                    cluster.stop_workers()
                if args.kill_at > 0:
                    for _ in range(2):
                        cluster.add_worker()
                    cluster.wait_for_workers(2)
                    victim = cluster.workers[0]
                    killed: dict = {}

                    def kill(done: int, total: int, failed: int) -> None:
                        if not killed and done >= args.kill_at * total:
                            victim.send_signal(signal.SIGKILL)
                            killed.update(at_done=done, at_s=time.perf_counter())

                    procs = {**base, **{f"worker{k}": p.pid
                                        for k, p in enumerate(cluster.workers)}}
                    res = _sweep(runs, tmp / "kill", cluster.address, procs, on_progress=kill)
                    res["killed_worker_at_done"] = killed.get("at_done")
                    res["killed_worker_exit"] = victim.wait(10)
                    out["sweeps"]["2_workers_one_killed"] = res
            finally:
                cluster.close()
    sw = out["sweeps"]
    if "1_workers" in sw and "2_workers" in sw:
        out["scaling_2_over_1"] = sw["2_workers"]["runs_per_s"] / sw["1_workers"]["runs_per_s"]
    out["load_avg_1min_after"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(out))
        return
    print(f"{args.runs} walks per sweep, {out['cpus']} CPUs, load {out['load_avg_1min_before']:.2f}"
          f" -> {out['load_avg_1min_after']:.2f}")
    for name, r in sw.items():
        peak = ", ".join(f"{k} {v:.0f}" for k, v in r["rss_mb_peak"].items() if v is not None)
        st = r["store"]
        print(f"  {name:<22} {r['wall_s']:8.1f} s {r['runs_per_s']:8.1f} walks/s  batches "
              f"{r['n_batches']} (largest {r['largest_batch']})  stored {st['stored']}, unique "
              f"{st['unique']}, exactly once {st['exactly_once']} {st['status']}; RSS peak MB: "
              f"{peak}")
        if "killed_worker_at_done" in r:
            print(f"  {'':<22} worker killed (SIGKILL) when {r['killed_worker_at_done']} walks "
                  f"were stored (exit status {r['killed_worker_exit']})")
    if "scaling_2_over_1" in out:
        print(f"  2 workers / 1 worker: {out['scaling_2_over_1']:.2f}x")


if __name__ == "__main__":
    main()
