"""A client in another language: the C client of examples/c_client against a real server."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rimless.control import RecordingController, make_controller
from rimless.model import build_model
from rimless.params import make_config
from rimless.server.client import write_replay
from rimless.sim import simulate

SOURCE = Path(__file__).resolve().parents[1] / "examples" / "c_client" / "rimless_client.c"
CC = shutil.which("cc")

pytestmark = [pytest.mark.skipif(CC is None, reason="no C compiler"), pytest.mark.timeout(180)]


@pytest.fixture(scope="module")
def client_binary(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("c_client") / "rimless_client"
    r = subprocess.run([CC, "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(out), str(SOURCE),
                        "-lpthread"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    log = tmp_path_factory.mktemp("c_server") / "server.log"
    err = log.open("w")
    proc = subprocess.Popen([sys.executable, "-m", "rimless.cli", "serve", "--port", "0"],
                            stdout=subprocess.DEVNULL, stderr=err)
    deadline = time.monotonic() + 60
    port = None
    while port is None:
        m = re.search(r"listening on tcp://127\.0\.0\.1:(\d+)", log.read_text())
        if m:
            port = int(m.group(1))
        elif proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"server did not start: {log.read_text()}")
        else:
            time.sleep(0.05)
    yield port
    proc.terminate()
    assert proc.wait(15) == 0
    err.close()
    assert "Traceback" not in log.read_text()


def _recorded(controller: str, **overrides):
    cfg = make_config("paper-2d", {"controller": controller, **overrides})
    rec = RecordingController(make_controller(cfg, build_model(cfg.model, cfg.robot, cfg.ground)))
    traj = simulate(cfg, controller=rec)
    return cfg, rec, traj


@pytest.mark.parametrize(("controller", "overrides"), [
    ("nmpc", {"sim.steps": 4, "disturbance_std_contact": 1.0, "disturbance_std_hip": 1.0,
              "sim.seed": 3}),
    ("ozc", {"sim.steps": 3}),
])
def test_c_client_replays_a_walk_with_the_in_process_inputs_to_the_bit(
        client_binary, server, tmp_path, controller, overrides):
    cfg, rec, traj = _recorded(controller, **overrides)
    assert traj.status == "ok"
    walk = tmp_path / "walk.txt"
    n = write_replay(walk, cfg, rec)
    r = subprocess.run([str(client_binary), "127.0.0.1", str(server), str(walk)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == n > 50
    for line, (_, _, _, u, du) in zip(lines, rec.samples, strict=True):
        got = [float.fromhex(v) for v in line.split()]
        assert got == [*u, *du]  # bit for bit (hex floats), signs of zeros included
        assert [str(v) for v in got] == [str(v) for v in (*u, *du)]


def test_c_client_many_paced_clients_check_every_reply(client_binary, server, tmp_path):
    cfg, rec, _ = _recorded("ozc", **{"sim.steps": 2})
    walk = tmp_path / "walk.txt"
    write_replay(walk, cfg, rec)
    r = subprocess.run([str(client_binary), "127.0.0.1", str(server), str(walk), "--clients",
                        "4", "--seconds", "1", "--pace-us", "5000"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    out = json.loads(r.stdout)
    assert out["wrong"] == 0 and out["failed"] == 0
    assert out["requests"] >= 4 * 150  # about 200 per client in a second at 5 ms
    assert 0 < out["rtt_us"]["median"] <= out["rtt_us"]["p99"] <= out["rtt_us"]["max"]


def test_a_wrong_input_is_detected(client_binary, server, tmp_path):
    """The check can fail: a walk file whose recorded input is off by one ulp is reported."""
    cfg, rec, _ = _recorded("ozc", **{"sim.steps": 2})
    walk = tmp_path / "walk.txt"
    write_replay(walk, cfg, rec)
    lines = walk.read_text().splitlines()
    for i, line in enumerate(lines):
        if line.startswith("S "):
            parts = line.split()
            u = float.fromhex(parts[-2])
            if u != 0.0:
                parts[-2] = math.nextafter(u, math.inf).hex()
                lines[i] = " ".join(parts)
                break
    walk.write_text("\n".join(lines) + "\n")
    r = subprocess.run([str(client_binary), "127.0.0.1", str(server), str(walk), "--clients",
                        "1", "--seconds", "0.5"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert json.loads(r.stdout)["wrong"] >= 1
