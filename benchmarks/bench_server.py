"""Round-trip latency of a ``step`` through ``rimless serve`` over loopback.

Starts ``python -m rimless.cli serve --port 0`` as a separate process, records the samples
(t, state, impact) of an in-process paper-2d walk for each controller, then replays them through
:class:`rimless.server.client.ControllerClient` (blocking socket, TCP_NODELAY), timing each
request from just before ``sendall`` to the parsed reply.  Reported per controller: the round trip
(median, p99), the controller's own update time measured in the server (``update_us``), and the
rest (transport, JSON, asyncio).  Every reply is also checked against the in-process input.

    .venv/bin/python benchmarks/bench_server.py [--repeats 3] [--json]

Target: median round trip under 200 us for NMPC (control period 5 ms).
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


def bench(url: str, controller: str, repeats: int) -> dict:
    cfg, rec, traj = record_walk(controller)
    settings = cfg.flat()
    settings.pop("controller")
    rtt, upd = [], []
    with ControllerClient(*parse_url(url), timeout=60) as client:
        for _ in range(repeats):
            client.reset(controller, settings=settings, t0=rec.t0, state=rec.x0,
                         timeout=600)
            for t, x, impact, u, du in rec.samples:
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
            "round_trip_us": {"median": float(np.median(rtt_us)),
                              "p99": float(np.percentile(rtt_us, 99))},
            "controller_update_us": {"median": float(np.median(upd_us)),
                                     "p99": float(np.percentile(upd_us, 99))},
            "transport_us": {"median": float(np.median(rest)),
                             "p99": float(np.percentile(rest, 99))}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="replays of each walk")
    ap.add_argument("--controllers", default="ozc,nmpc")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        proc, url = start_server(Path(tmp) / "server.log")
        try:
            results = []
            for name in args.controllers.split(","):
                try:
                    results.append(bench(url, name, args.repeats))
                except Exception as e:  # a controller that is not available
                    print(f"{name}: skipped ({type(e).__name__}: {e})", file=sys.stderr)
        finally:
            proc.terminate()
            rc = proc.wait(10)
        if rc != 0:
            print(f"server exit status {rc}", file=sys.stderr)
    out = {"benchmark": "server_step_round_trip", "cpus": os.cpu_count(),
           "load_avg_1min": os.getloadavg()[0], "results": results}
    if args.json:
        print(json.dumps(out))
        return
    print(f"step round trip over loopback (load average {out['load_avg_1min']:.2f}, "
          f"{out['cpus']} CPUs)")
    print(f"{'controller':<12}{'requests':>9}{'rtt median':>12}{'rtt p99':>10}"
          f"{'update med':>12}{'update p99':>12}{'rest med':>10}   [us]")
    for r in results:
        print(f"{r['controller']:<12}{r['requests']:>9}{r['round_trip_us']['median']:>12.1f}"
              f"{r['round_trip_us']['p99']:>10.1f}{r['controller_update_us']['median']:>12.1f}"
              f"{r['controller_update_us']['p99']:>12.1f}{r['transport_us']['median']:>10.1f}")


if __name__ == "__main__":
    main()
