"""Round-trip latency of a ``step`` through ``rimless serve`` over loopback.

Starts ``python -m rimless.cli serve --port 0`` as a separate process, records the samples
(t, state, impact) of an in-process paper-2d walk for each controller, then replays them through
:class:`rimless.server.client.ControllerClient` (blocking socket, TCP_NODELAY), timing each
request from just before ``sendall`` to the parsed reply.  Reported per controller: the round trip
(median, p99), the controller's own update time measured in the server (``update_us``), and the
rest (transport, JSON, threads).  Every reply is also checked against the in-process input.

Two ways to send: back to back (the next request as soon as the reply is in), and paced at the
control period (``--pace-ms 5``: each request at t0 + k period, the client sleeping in between,
as a robot's control loop does).  ``--soak-clients 64 --soak-s 60``: that many clients at once,
each paced at the period with its own phase (client processes of 16 threads), every reply
checked; the round trips of all of them (median, p99, max) and the count of wrong or failed
replies.

    .venv/bin/python benchmarks/bench_server.py [--repeats 3] [--pace-ms 5] [--json]
    .venv/bin/python benchmarks/bench_server.py --controllers nmpc --soak-clients 64 --soak-s 60

Targets: NMPC paced at 5 ms, median <= 100 us, p99 <= 300 us; soak of 64 clients p99 <= 1 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rimless.control import RecordingController, make_controller
from rimless.model import build_model
from rimless.params import make_config
from rimless.server.client import ControllerClient, parse_url
from rimless.sim import simulate


def record_walk(controller: str):
    cfg = make_config("paper-2d", {"controller": controller})
    rec = RecordingController(make_controller(cfg, build_model(cfg.model, cfg.robot, cfg.ground)))
    traj = simulate(cfg, controller=rec)
    return cfg, rec, traj


def start_server(log: Path) -> tuple[subprocess.Popen, str]:
    err = log.open("w")
    proc = subprocess.Popen([sys.executable, "-m", "rimless.cli", "serve", "--port", "0"],
                            stdout=subprocess.DEVNULL, stderr=err)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        m = re.search(r"listening on (tcp://\S+)", log.read_text())
        if m:
            return proc, m.group(1)
        if proc.poll() is not None:
            raise SystemExit(f"server exited: {log.read_text()}")
        time.sleep(0.05)
    proc.kill()
    raise SystemExit("server did not start in 60 s")


def bench(url: str, controller: str, repeats: int, pace_s: float = 0.0) -> dict:
    cfg, rec, traj = record_walk(controller)
    settings = cfg.flat()
    settings.pop("controller")
    rtt, upd = [], []
    with ControllerClient(*parse_url(url), timeout=60) as client:
        for _ in range(repeats):
            client.reset(controller, settings=settings, t0=rec.t0, state=rec.x0,
                         timeout=600)
            due = time.perf_counter()
            for t, x, impact, u, du in rec.samples:
                if pace_s > 0:
                    due += pace_s
                    wait = due - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                t_start = time.perf_counter()
                reply = client.step(t, x, impact=impact)
                rtt.append(time.perf_counter() - t_start)
                upd.append(reply["update_us"])
                if reply["u"] != u or reply["du"] != du:
                    raise SystemExit(f"{controller}: reply at t={t} differs from in-process")
    rtt_us = np.array(rtt) * 1e6
    upd_us = np.array(upd)
    rest = rtt_us - upd_us
    return {"controller": controller, "requests": len(rtt), "walk_status": traj.status,
            "pace_ms": pace_s * 1e3,
            "round_trip_us": _stats(rtt_us), "controller_update_us": _stats(upd_us),
            "transport_us": _stats(rest)}


def _stats(us: np.ndarray) -> dict:
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
            "max": float(np.max(us))}


def _soak_worker(url: str, controller: str, settings: dict, t0: float, x0: list,
                 samples: list, phases: list[float], seconds: float, pace_s: float,
                 start_at: float) -> dict:
    """One client process: a thread per phase, each a client paced at ``pace_s`` that replays
    the recorded walk (a reset at each replay) until ``seconds`` have passed."""
    import threading

    results: list[dict] = []

    def client(phase: float) -> None:
        rtt, wrong, failed = [], 0, 0
        try:
            with ControllerClient(*parse_url(url), timeout=60) as c:
                c.reset(controller, settings=settings, t0=t0, state=x0, timeout=600)
                while time.time() < start_at:  # every client connected before any steps
                    time.sleep(0.01)
                due = time.perf_counter() + phase
                end = due + seconds
                k = 0
                while due < end:
                    if k == len(samples):
                        c.reset(controller, settings=settings, t0=t0, state=x0)
                        k = 0
                    t, x, impact, u, du = samples[k]
                    k += 1
                    due += pace_s
                    wait = due - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                    t_start = time.perf_counter()
                    try:
                        reply = c.step(t, x, impact=impact)
                    except Exception:
                        failed += 1
                        continue
                    rtt.append(time.perf_counter() - t_start)
                    if reply["u"] != u or reply["du"] != du:
                        wrong += 1
        except Exception:
            failed += 1
        results.append({"rtt": rtt, "wrong": wrong, "failed": failed})

    threads = [threading.Thread(target=client, args=(ph,)) for ph in phases]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    return {"rtt": [r for res in results for r in res["rtt"]],
            "wrong": sum(r["wrong"] for r in results),
            "failed": sum(r["failed"] for r in results)}


def soak(url: str, controller: str, clients: int, seconds: float, pace_s: float,
         threads_per_process: int = 16) -> dict:
    """``clients`` paced clients at once for ``seconds`` (see the module docstring)."""
    import multiprocessing as mp

    cfg, rec, _ = record_walk(controller)
    settings = cfg.flat()
    settings.pop("controller")
    samples = [(t, list(map(float, x)), bool(i), u, du) for t, x, i, u, du in rec.samples]
    phases = [pace_s * k / clients for k in range(clients)]
    groups = [phases[i:i + threads_per_process] for i in range(0, clients,
                                                               threads_per_process)]
    start_at = time.time() + 5.0 + 0.2 * clients
    load0 = os.getloadavg()[0]
    with mp.get_context("spawn").Pool(len(groups)) as pool:
        outs = pool.starmap(_soak_worker, [(url, controller, settings, rec.t0,
                                            list(map(float, rec.x0)), samples, g, seconds,
                                            pace_s, start_at) for g in groups])
    rtt_us = np.array([r for o in outs for r in o["rtt"]]) * 1e6
    return {"controller": controller, "clients": clients, "seconds": seconds,
            "pace_ms": pace_s * 1e3, "requests": int(rtt_us.size),
            "wrong": sum(o["wrong"] for o in outs), "failed": sum(o["failed"] for o in outs),
            "round_trip_us": _stats(rtt_us), "load_avg_1min_before": load0,
            "load_avg_1min_after": os.getloadavg()[0]}


C_CLIENT = Path(__file__).resolve().parents[1] / "examples" / "c_client" / "rimless_client.c"


def c_client_runs(url: str, tmp: Path, controller: str, clients: list[int], seconds: float,
                  pace_s: float) -> list[dict]:
    """The C client (``examples/c_client``, compiled here) as the load: for each count in
    ``clients``, that many paced clients for ``seconds`` (its JSON summary)."""
    from rimless.server.client import write_replay

    binary = tmp / "rimless_client"
    subprocess.run(["cc", "-O2", "-o", str(binary), str(C_CLIENT), "-lpthread"], check=True)
    cfg, rec, _ = record_walk(controller)
    walk = tmp / f"walk-{controller}.txt"
    write_replay(walk, cfg, rec)
    host, port = parse_url(url)
    out = []
    for n in clients:
        load0 = os.getloadavg()[0]
        r = subprocess.run([str(binary), host, str(port), str(walk), "--clients", str(n),
                            "--seconds", str(seconds), "--pace-us", str(pace_s * 1e6)],
                           capture_output=True, text=True, timeout=seconds + 120)
        res = json.loads(r.stdout)
        out.append({"client": "c", "controller": controller, **res,
                    "load_avg_1min_before": load0, "load_avg_1min_after": os.getloadavg()[0]})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="replays of each walk")
    ap.add_argument("--controllers", default="ozc,nmpc")
    ap.add_argument("--pace-ms", type=float, default=5.0,
                    help="control period of the paced replay [ms] (0: back to back only)")
    ap.add_argument("--soak-clients", type=int, default=0, help="clients of the soak (0: none)")
    ap.add_argument("--soak-s", type=float, default=60.0, help="duration of the soak [s]")
    ap.add_argument("--c-client", default="",
                    help="comma-separated client counts to run with the C client, paced "
                         "(e.g. 1,64; its soak uses --soak-s)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    results, soaks, c_runs = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = start_server(Path(tmp) / "server.log")
        try:
            for name in args.controllers.split(","):
                for pace in ([0.0, args.pace_ms * 1e-3] if args.pace_ms > 0 else [0.0]):
                    try:
                        results.append({**bench(url, name, args.repeats, pace),
                                        "load_avg_1min": os.getloadavg()[0]})
                    except Exception as e:  # a controller that is not available
                        print(f"{name}: skipped ({type(e).__name__}: {e})", file=sys.stderr)
                        break
                if args.soak_clients:
                    soaks.append(soak(url, name, args.soak_clients, args.soak_s,
                                      (args.pace_ms or 5.0) * 1e-3))
                if args.c_client:
                    c_runs += c_client_runs(url, Path(tmp), name,
                                            [int(v) for v in args.c_client.split(",")],
                                            args.soak_s, (args.pace_ms or 5.0) * 1e-3)
        finally:
            proc.terminate()
            rc = proc.wait(10)
        if rc != 0:
            print(f"server exit status {rc}", file=sys.stderr)
    out = {"benchmark": "server_step_round_trip", "cpus": os.cpu_count(),
           "load_avg_1min": os.getloadavg()[0], "results": results, "soak": soaks,
           "c_client": c_runs}
    if args.json:
        print(json.dumps(out))
        return
    print(f"step round trip over loopback ({out['cpus']} CPUs)")
    print(f"{'controller':<12}{'pace ms':>8}{'requests':>9}{'rtt median':>12}{'rtt p99':>10}"
          f"{'update med':>12}{'rest med':>10}{'load':>7}   [us]")
    for r in results:
        print(f"{r['controller']:<12}{r['pace_ms']:>8g}{r['requests']:>9}"
              f"{r['round_trip_us']['median']:>12.1f}{r['round_trip_us']['p99']:>10.1f}"
              f"{r['controller_update_us']['median']:>12.1f}{r['transport_us']['median']:>10.1f}"
              f"{r['load_avg_1min']:>7.2f}")
    for s in soaks:
        rt = s["round_trip_us"]
        print(f"soak: {s['clients']} clients x {s['seconds']:g} s paced at {s['pace_ms']:g} ms "
              f"({s['controller']}): {s['requests']} requests, {s['wrong']} wrong, "
              f"{s['failed']} failed; round trip median {rt['median']:.1f} us, p99 "
              f"{rt['p99']:.1f} us, max {rt['max']:.1f} us (load {s['load_avg_1min_before']:.2f}"
              f" -> {s['load_avg_1min_after']:.2f})")
    for c in c_runs:
        rt = c["rtt_us"]
        print(f"C client: {c['clients']} clients x {c['seconds']:g} s paced at "
              f"{c['pace_us'] / 1e3:g} ms ({c['controller']}): {c['requests']} requests, "
              f"{c['wrong']} wrong, {c['failed']} failed; round trip median {rt['median']:.1f} "
              f"us, p99 {rt['p99']:.1f} us, max {rt['max']:.1f} us (load "
              f"{c['load_avg_1min_before']:.2f} -> {c['load_avg_1min_after']:.2f})")


if __name__ == "__main__":
    main()
