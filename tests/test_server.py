"""Contracts of ``rimless serve``: the remote walk is the in-process walk, many clients
are served at once, hostile input never stops the server, and the defaults are safe.

Every server here is a separate process (``python -m rimless.cli serve --port 0``) on 127.0.0.1,
killed by its fixture's finalizer.  Its stderr goes to a file that is checked for tracebacks.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from processes import Server
from rimless.control import RecordingController, make_controller
from rimless.model import build_model
from rimless.params import make_config
from rimless.server.client import ConnectError, ControllerClient, RemoteController, RemoteError
from rimless.server.protocol import ERROR_CODES, decode_reply, encode, parse_json
from rimless.sim import simulate
from rimless.sim.loop import diverged_detail
from rimless.status import DIVERGED_NON_FINITE, DIVERGED_RESIDUAL, Status

HAS_NMPC = importlib.util.find_spec("rimless.control.nmpc") is not None
PY = sys.executable
MAX_BYTES = 65536
TOKEN = "s3cret-token-0123456789abcdef"

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def tmp_module(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("server")


@pytest.fixture(scope="module")
def server(tmp_module, request) -> Server:
    srv = Server(tmp_module, "--max-connections", "60", "--idle-timeout", "60")
    request.addfinalizer(srv.kill)
    yield srv
    assert srv.stop() == 0
    assert "Traceback" not in srv.stderr


def raw(port: int, timeout: float = 10.0) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def read_all(sock: socket.socket, timeout: float = 10.0) -> list[bytes]:
    """Every line until the server closes the connection."""
    sock.settimeout(timeout)
    data = b""
    while True:
        chunk = sock.recv(1 << 20)
        if not chunk:
            break
        data += chunk
    return [line for line in data.split(b"\n") if line]


def recorded_walk(overrides: dict) -> tuple[object, RecordingController]:
    cfg = make_config("paper-2d", overrides)
    rec = RecordingController(make_controller(cfg, build_model(cfg.model, cfg.robot, cfg.ground)))
    simulate(cfg, controller=rec)
    return cfg, rec


def settings_of(cfg) -> dict:
    flat = cfg.flat()
    flat.pop("controller")
    return flat


# ---------------------------------------------------------------------------------------------
# The remote walk is the in-process walk.
WALKS = [
    pytest.param("ozc", {}, id="ozc"),
    pytest.param("ozc", {"ozc.kp": 4000.0, "ozc.kd": 80.0, "theta2d": 0.3,
                         "disturbance_std_contact": 0.2, "disturbance_std_hip": 0.2,
                         "sim.seed": 7, "sim.steps": 10}, id="ozc-set-disturbed"),
    pytest.param("nmpc", {}, id="nmpc", marks=pytest.mark.skipif(
        not HAS_NMPC, reason="rimless.control.nmpc not written yet")),
    pytest.param("nmpc-ipopt", {"sim.steps": 2}, id="nmpc-ipopt", marks=pytest.mark.skipif(
        importlib.util.find_spec("rimless.control.ipopt_nmpc") is None,
        reason="rimless.control.ipopt_nmpc not written yet")),
]


@pytest.mark.parametrize(("controller", "overrides"), WALKS)
def test_remote_walk_equals_in_process_walk(server, controller, overrides):
    cfg = make_config("paper-2d", {"controller": controller, **overrides})
    local = simulate(cfg)
    with RemoteController.connect(server.url, cfg) as remote:
        assert (remote.name, remote.period, remote.n_u) == (controller, cfg.ozc.dt if
                                                            controller == "ozc" else
                                                            cfg.nmpc.dt, 1)
        far = simulate(cfg, controller=remote)
        # A second walk on the same connection: reset restarts the same controller.
        again = simulate(cfg, controller=remote)
    assert np.array_equal(again.x, far.x) and np.array_equal(again.u, far.u)
    assert far.status == local.status == "ok"
    assert far.steps == local.steps == cfg.sim.steps
    assert far.t.shape == local.t.shape
    for name in ("t", "x", "u", "work", "hub", "sample_t"):
        assert np.max(np.abs(getattr(far, name) - getattr(local, name))) <= 1e-12, name
    assert [i.t for i in far.impacts] == pytest.approx([i.t for i in local.impacts], abs=1e-12)
    res_far, res_local = far.residual, local.residual
    assert np.array_equal(np.isnan(res_far), np.isnan(res_local))
    assert np.allclose(res_far, res_local, rtol=0, atol=1e-12, equal_nan=True)


def test_walk_cli_with_controller_url(server):
    args = [PY, "-m", "rimless.cli", "walk", "--steps", "4", "--json"]
    here = subprocess.run(args, capture_output=True, text=True, timeout=60)
    there = subprocess.run([*args, "--controller-url", server.url], capture_output=True,
                           text=True, timeout=60)
    assert here.returncode == there.returncode == 0, there.stderr
    a, b = json.loads(here.stdout), json.loads(there.stdout)
    a.pop("controller_update_us", None)
    b.pop("controller_update_us", None)
    assert a == b
    # No server there: one line, exit status 2.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    bad = subprocess.run([*args, "--controller-url", f"tcp://127.0.0.1:{free}"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "controller_url" in bad.stderr
    assert "Traceback" not in bad.stderr and bad.stdout == ""


# ---------------------------------------------------------------------------------------------
# A diverging controller ends the remote walk where it ends the in-process walk.
needs_nmpc = pytest.mark.skipif(not HAS_NMPC, reason="rimless.control.nmpc not written yet")
TRAJ_FIELDS = ("t", "x", "u", "w", "work", "hub", "foot", "sample_t", "residual")


def assert_same_walk(far, local) -> None:
    """Same end (status, reason, detail, steps), same arrays to the bit, same summary."""
    assert (far.status, far.reason, far.steps) == (local.status, local.reason, local.steps)
    assert far.metadata.get("detail") == local.metadata.get("detail")
    for name in TRAJ_FIELDS:
        a, b = getattr(far, name), getattr(local, name)
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), name
    a, b = far.summary(), local.summary()
    a.pop("controller_update_us", None)
    b.pop("controller_update_us", None)
    assert json.dumps(a) == json.dumps(b)


@needs_nmpc
@pytest.mark.parametrize("limit", [1e-6, 1.0], ids=["second-sample", "first-step"])
def test_remote_walk_diverges_where_the_in_process_walk_does(server, limit):
    cfg = make_config("paper-2d", {"controller": "nmpc", "sim.steps": 3,
                                   "nmpc.divergence_residual": limit})
    local = simulate(cfg)
    assert local.status == Status.SOLVER_DIVERGED and local.reason == DIVERGED_RESIDUAL
    assert local.steps < cfg.sim.steps
    with RemoteController.connect(server.url, cfg) as remote:
        assert remote.divergence_residual == limit
        far = simulate(cfg, controller=remote)
    assert_same_walk(far, local)
    assert far.metadata["detail"] == diverged_detail(far.residual[-1], limit)


@needs_nmpc
def test_step_reply_carries_the_sample_status(server):
    """Replayed sample by sample, every reply is "ok" up to the sample that ends the
    in-process walk; that one's reply says solver_diverged with the simulator's reason and
    detail (and still carries the input)."""
    limit = 1.0
    cfg = make_config("paper-2d", {"controller": "nmpc", "sim.steps": 2,
                                   "nmpc.divergence_residual": limit})
    rec = RecordingController(make_controller(cfg, build_model(cfg.model, cfg.robot,
                                                               cfg.ground)))
    rec.divergence_residual = limit  # the recorded walk stops where the walk does
    local = simulate(cfg, controller=rec)
    assert local.reason == DIVERGED_RESIDUAL and len(rec.samples) == len(local.sample_t) > 2
    with ControllerClient("127.0.0.1", server.port, timeout=60) as c:
        reset = c.reset("nmpc", settings=settings_of(cfg), t0=rec.t0, state=rec.x0,
                        timeout=300)
        assert reset["divergence_residual"] == limit
        replies = [c.step(t, x, impact=impact) for t, x, impact, _, _ in rec.samples]
    for reply, (_, _, _, u, du), res in zip(replies, rec.samples, local.residual, strict=True):
        assert (reply["u"], reply["du"], reply["residual"]) == (u, du, res)
    for reply in replies[:-1]:
        assert reply["status"] == "ok" and "reason" not in reply and "detail" not in reply
    last = replies[-1]
    assert last["status"] == "solver_diverged" == local.status
    assert last["reason"] == DIVERGED_RESIDUAL == local.reason
    assert last["detail"] == local.metadata["detail"] == diverged_detail(last["residual"], limit)


def test_ok_walk_replies_are_unchanged(server):
    """Without a limit (ozc) or below it (nmpc by default): the reset reply gives the limit,
    every step reply is "ok" with the fields it always had."""
    cfg, rec = recorded_walk({"controller": "ozc", "sim.steps": 1})
    with ControllerClient("127.0.0.1", server.port) as c:
        reset = c.reset("ozc", settings=settings_of(cfg), t0=rec.t0, state=rec.x0)
        assert "divergence_residual" in reset and reset["divergence_residual"] is None
        for t, x, impact, u, du in rec.samples[:20]:
            reply = c.step(t, x, impact=impact)
            assert set(reply) == {"ok", "op", "u", "du", "residual", "update_us", "status"}
            assert (reply["status"], reply["u"], reply["du"]) == ("ok", u, du)
    with RemoteController.connect(server.url, cfg) as remote:
        assert remote.divergence_residual is None
    if HAS_NMPC:
        nmpc = make_config("paper-2d", {"controller": "nmpc", "sim.steps": 1})
        with RemoteController.connect(server.url, nmpc) as remote:
            assert remote.divergence_residual == nmpc.nmpc.divergence_residual
            far = simulate(nmpc, controller=remote)
        assert far.status == "ok"
        assert_same_walk(far, simulate(nmpc))


@needs_nmpc
def test_walk_cli_with_controller_url_stops_as_solver_diverged(server):
    args = [PY, "-m", "rimless.cli", "walk", "--controller", "nmpc", "--steps", "3", "--json",
            "--set", "divergence_residual=1"]
    here = subprocess.run(args, capture_output=True, text=True, timeout=120)
    there = subprocess.run([*args, "--controller-url", server.url], capture_output=True,
                           text=True, timeout=120)
    assert here.returncode == there.returncode, there.stderr
    a, b = json.loads(here.stdout), json.loads(there.stdout)
    assert (a["status"], a["reason"]) == ("solver_diverged", DIVERGED_RESIDUAL)
    assert a["steps"] < 3
    a.pop("controller_update_us", None)
    b.pop("controller_update_us", None)
    assert a == b


class _Diverging:
    """Holds u = 0 and reports a residual of 0.5 under its limit 1.0, until the sample at
    ``t >= 0.02``: there it returns a non-finite input, or the residual inf (sent as null)."""

    name, period, n_u, divergence_residual = "test-diverging", 0.005, 1, 1.0

    def __init__(self, how: str) -> None:
        self.how = how

    def reset(self, t0, x0):
        pass

    def update(self, t, x, *, impact=False):
        from rimless.control.base import ControlAction

        late = t >= 0.02 - 1e-12
        u = np.array([math.nan if late and self.how == "nan-input" else 0.0])
        res = math.inf if late and self.how == "inf-residual" else 0.5
        return ControlAction(u=u, du=np.zeros(1), residual=res, update_s=1e-6)


@pytest.mark.parametrize(("how", "reason"), [("nan-input", DIVERGED_NON_FINITE),
                                             ("inf-residual", DIVERGED_RESIDUAL)])
def test_remote_walk_ends_as_in_process_when_json_cannot_carry_the_number(how, reason):
    """A non-finite input (an error reply with status and reason) and an infinite residual
    (null on the wire, status solver_diverged) end the remote walk as they end the local one
    (in-process server with a controller registered here)."""
    import asyncio

    from rimless.control import CONTROLLERS, register_controller
    from rimless.server.server import ControllerServer, ServerSettings

    name = f"test-diverging-{how}"
    register_controller(name)(lambda config, model: _Diverging(how))
    srv = ControllerServer(ServerSettings(port=0))
    try:
        asyncio.run(srv.start())
        cfg = make_config("paper-2d", {"controller": name, "sim.steps": 1})
        local = simulate(cfg, controller=_Diverging(how))
        assert (local.status, local.reason) == ("solver_diverged", reason)
        with ControllerClient("127.0.0.1", srv.address[1]) as c:
            c.reset(name, settings=settings_of(cfg), state=cfg.sim.x0)
            assert c.step(0.0, cfg.sim.x0)["status"] == "ok"
            if how == "nan-input":
                with pytest.raises(RemoteError) as err:
                    c.step(0.02, cfg.sim.x0)
                assert err.value.code == "controller_failed"
                assert (err.value.reply["status"], err.value.reply["reason"],
                        err.value.reply["residual"]) == ("solver_diverged", reason, 0.5)
            else:
                reply = c.step(0.02, cfg.sim.x0)
                assert (reply["status"], reply["reason"], reply["residual"]) == \
                    ("solver_diverged", reason, None)
                assert reply["detail"] == diverged_detail(math.inf, 1.0)
        with RemoteController.connect(srv.url, cfg) as remote:
            assert remote.divergence_residual == 1.0
            far = simulate(cfg, controller=remote)
        assert len(far.sample_t) == 5
        assert_same_walk(far, local)
    finally:
        srv.stop_sync()
        CONTROLLERS.pop(name, None)


# ---------------------------------------------------------------------------------------------
def test_fifty_concurrent_clients_each_walk_complete(server):
    """50 connections open at once, each replays a whole walk's samples; every reply is the
    in-process controller's input, bit for bit."""
    cfg, rec = recorded_walk({"controller": "ozc", "sim.steps": 3})
    n_clients = 50
    barrier = threading.Barrier(n_clients, timeout=60)
    correct = [0] * n_clients
    errors: list[str] = []

    def client(k: int) -> None:
        try:
            with ControllerClient("127.0.0.1", server.port, timeout=60) as c:
                c.hello()
                c.reset("ozc", settings=settings_of(cfg), t0=rec.t0, state=rec.x0, timeout=120)
                barrier.wait()  # every connection is open before any walks
                for t, x, impact, u, du in rec.samples:
                    reply = c.step(t, x, impact=impact)
                    if reply["u"] == u and reply["du"] == du:
                        correct[k] += 1
        except Exception as e:  # reported below, with the client's number
            errors.append(f"client {k}: {type(e).__name__}: {e}")

    threads = [threading.Thread(target=client, args=(k,)) for k in range(n_clients)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(90)
    assert not errors, errors[:3]
    assert correct == [len(rec.samples)] * n_clients
    assert len(rec.samples) > 100


# ---------------------------------------------------------------------------------------------
# Hostile input.
def _json_values():
    scalars = (st.none() | st.booleans() | st.integers(-10**20, 10**20)
               | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12))
    return st.recursive(scalars, lambda inner: st.lists(inner, max_size=5)
                        | st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=12)


_FIELDS = ["op", "id", "token", "client", "controller", "preset", "set", "t0", "state", "t",
           "impact", "bogus"]
_messages = st.builds(
    lambda op, fields: json.dumps({"op": op, **fields}).encode(),  # NaN/Infinity literals
    st.sampled_from(["hello", "reset", "step", "close", "steps", "", "HELLO"]) | _json_values(),
    st.dictionaries(st.sampled_from(_FIELDS), _json_values(), max_size=5))
_hostile_text = st.sampled_from([
    b'{"op":"step","t":0,"state":[NaN,0,0,0]}', b'{"op":"step","t":Infinity,"state":[0,0,0,0]}',
    b'{"op":"step","t":0,"state":[1e999,0,0,0]}', b'{"op":"step","t":0,"state":[' + b"9" * 5000
    + b',0,0,0]}', b'{"op":"step","t":0,"state":[' + b"9" * 30 + b',0,0,0]}',
    b'{"op":"step","op":"step"}', b"[" * 100000, b'{"op":"reset","controller":"ozc","set":'
    b'{"robot.m1":1e308,"nmpc.N":1e20}}', b'{"op":"reset","controller":"ozc","set":{"model":'
    b'"rimless"},"state":[0,0]}', b"\xff\xfe{}", b'"just a string"', b"{}", b"null"])
_payloads = st.one_of(
    st.binary(max_size=200),
    st.lists(_messages | _hostile_text, min_size=1, max_size=4).map(lambda ms: b"\n".join(ms)
                                                                   + b"\n"),
    st.tuples(_messages, st.integers(0, 200)).map(lambda mc: mc[0][:mc[1]]),  # truncated
    st.integers(1, 3000).map(lambda k: b'{"op":"hello","x":"' + b"y" * (MAX_BYTES + k) + b'"}\n'),
)


@pytest.fixture(scope="module")
def fuzz_server(tmp_module, request) -> Server:
    srv = Server(tmp_module)
    request.addfinalizer(srv.kill)
    return srv


class HealthyClient(threading.Thread):
    """Steps a well-behaved connection without pause while the fuzzing runs, checking every
    reply against the in-process controller."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        cfg = make_config("paper-2d", {"controller": "ozc"})
        ref = make_controller(cfg, build_model(cfg.model, cfg.robot, cfg.ground))
        rng = np.random.default_rng(1)
        self.cases = [(x.tolist(), ref.update(0.0, x).u.tolist())
                      for x in rng.uniform(-1, 1, (64, 4))]
        self.client = ControllerClient("127.0.0.1", port, timeout=30)
        self.client.hello()
        self.client.reset("ozc", settings=settings_of(cfg), t0=0.0, state=cfg.sim.x0)
        self.halt = threading.Event()
        self.correct = 0
        self.failures: list[str] = []

    def run(self) -> None:
        k = 0
        while not self.halt.is_set():
            x, u = self.cases[k % len(self.cases)]
            k += 1
            try:
                reply = self.client.step(0.0, x)
            except Exception as e:  # reported by the test
                self.failures.append(f"{type(e).__name__}: {e}")
                return
            if reply["u"] == u:
                self.correct += 1
            else:
                self.failures.append(f"step {k}: {reply} != {u}")
            time.sleep(0.001)

    def stop(self) -> None:
        self.halt.set()
        self.join(30)
        self.client.close()


@pytest.fixture(scope="module")
def healthy(fuzz_server, request) -> HealthyClient:
    th = HealthyClient(fuzz_server.port)
    request.addfinalizer(th.stop)
    th.start()
    return th


_checks = {"n": 0}


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                 HealthCheck.data_too_large])
@given(payload=_payloads, after_reset=st.booleans())
def test_fuzzing_never_stops_the_server(fuzz_server, healthy, payload, after_reset):
    sock = raw(fuzz_server.port)
    with sock:
        if after_reset:  # reach the step checks with a live controller
            sock.sendall(b'{"op":"reset","controller":"ozc","state":[-0.2,0.35,1.5,0]}\n')
        sock.sendall(payload)
        sock.shutdown(socket.SHUT_WR)
        lines = read_all(sock)
    for line in lines:
        reply = decode_reply(line)
        if not reply["ok"]:
            assert reply["code"] in ERROR_CODES, reply
            assert isinstance(reply["message"], str) and "\n" not in reply["message"]
    if len(payload) > MAX_BYTES:
        assert json.loads(lines[-1])["code"] == "too_large"
    assert fuzz_server.proc.poll() is None
    assert not healthy.failures, healthy.failures[:3]
    _checks["n"] += 1


def test_fuzzed_server_kept_serving_and_logged_no_traceback(fuzz_server, healthy):
    assert _checks["n"] > 0, "run with the fuzz test"
    healthy.stop()
    assert not healthy.failures, healthy.failures[:3]
    assert healthy.correct > 100  # replies to the healthy client all through the fuzzing
    assert fuzz_server.stop(signal.SIGINT) == 0
    log = fuzz_server.stderr
    assert "Traceback" not in log and "bad_json" in log and "too_large" in log
    assert "stopped" in log


ERROR_CASES = [
    (b'{"op":"step","t":0,"state":[0,0,0,0]}', "not_ready", None),
    (b'{"op":"reset","controller":"ozc","state":[0,0,0]}', "bad_field", "state"),
    (b'{"op":"reset","controller":"ozc","set":{"robot.mass":1}}', "bad_parameter", "robot.mass"),
    (b'{"op":"reset","controller":"ozc","set":{"robot.m1":-1}}', "bad_parameter", "robot.m1"),
    (b'{"op":"reset","controller":"pid"}', "bad_parameter", "controller"),
    (b'{"op":"reset","controller":"ozc","preset":"paper-4d"}', "bad_parameter", "preset"),
    (b'{"op":"reset","controller":"ozc","set":{"preset":"paper-3d"}}', "bad_field",
     "set.preset"),
    (b'{"op":"reset","controller":"ozc","state":[0,0,0,0],"colour":1}', "unknown_field",
     "colour"),
    (b'{"op":"step","t":"now","state":[0,0,0,0]}', "bad_field", "t"),
    (b'{"op":"step","t":0,"state":[0,0,0,0],"impact":1}', "bad_field", "impact"),
    (b'{"op":"launch"}', "unknown_op", "op"),
    (b'{"op":"step","t":0,"state":[0,0,0,NaN]}', "bad_json", None),
    (b'{"t":0}', "bad_message", "op"),
]


def test_errors_name_the_field_and_keep_the_connection(server):
    with ControllerClient("127.0.0.1", server.port) as c:
        for line, code, field in ERROR_CASES:
            c.send_line(line + b"\n")
            reply = decode_reply(c.read_line())
            assert (reply["ok"], reply["code"], reply.get("field")) == (False, code, field), line
            if field is not None:
                assert reply["message"].startswith(field.split(".")[-1]) or \
                    field in reply["message"]
        assert c.request({"op": "hello", "id": 7})["id"] == 7  # still served


def test_message_size_limit_is_exact(server):
    with raw(server.port) as sock:
        hello = b'{"op":"hello"}'
        sock.sendall(hello + b" " * (MAX_BYTES - len(hello)) + b"\n")  # exactly the limit
        sock.sendall(hello + b" " * (MAX_BYTES + 1 - len(hello)) + b"\n")  # one byte over
        lines = read_all(sock)
    assert [json.loads(x)["ok"] for x in lines] == [True, False]
    assert json.loads(lines[1])["code"] == "too_large"


def test_a_closing_error_reaches_a_client_that_is_still_sending(server):
    """After a too-large line the server half-closes and drops what still comes: the client,
    sending on for a while and never ending its side, reads the reply and then the end of
    the connection (closing with unread input would reset it and could lose the reply)."""
    with raw(server.port) as sock:
        sock.sendall(b"x" * (MAX_BYTES + 10))
        time.sleep(0.2)  # the server has replied and half-closed by now
        for _ in range(4):  # more input than the server reads before its reply
            sock.sendall(b"y" * MAX_BYTES)
        lines = read_all(sock)
    assert [json.loads(x)["code"] for x in lines] == ["too_large"]


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=8))
def test_floats_cross_the_wire_exactly(xs):
    msg = parse_json(encode({"op": "step", "state": xs})[:-1])
    assert msg["state"] == xs and all(math.copysign(1, a) == math.copysign(1, b)
                                      for a, b in zip(msg["state"], xs, strict=True))


# ---------------------------------------------------------------------------------------------
# Safe defaults.
def test_non_loopback_bind_without_token_is_refused(tmp_path):
    out = subprocess.run([PY, "-m", "rimless.cli", "serve", "--host", "0.0.0.0", "--port", "0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "--token-file" in out.stderr
    assert "0.0.0.0" in out.stderr and "Traceback" not in out.stderr
    short = tmp_path / "short.token"
    short.write_text("abc\n")
    out = subprocess.run([PY, "-m", "rimless.cli", "serve", "--port", "0", "--token-file",
                          str(short)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "token" in out.stderr and out.stderr.count("\n") == 1


@pytest.fixture(scope="module")
def token_server(tmp_module, request) -> Server:
    token_file = tmp_module / "token"
    token_file.write_text(TOKEN + "\n")
    os.chmod(token_file, 0o600)
    srv = Server(tmp_module, "--token-file", str(token_file))
    request.addfinalizer(srv.kill)
    yield srv
    assert srv.stop() == 0 and "Traceback" not in srv.stderr


def test_token_is_required_and_checked(token_server):
    port = token_server.port
    with raw(port) as sock:  # no hello: refused and closed
        sock.sendall(b'{"op":"reset","controller":"ozc","state":[-0.2,0.35,1.5,0]}\n')
        sock.sendall(b'{"op":"hello","token":"' + TOKEN.encode() + b'"}\n')  # too late
        lines = read_all(sock)
    assert [json.loads(x)["code"] for x in lines] == ["unauthorized"]
    with raw(port) as sock:  # wrong token: refused and closed
        sock.sendall(b'{"op":"hello","token":"' + TOKEN[:-1].encode() + b'x"}\n')
        sock.sendall(b'{"op":"step","t":0,"state":[0,0,0,0]}\n')
        lines = read_all(sock)
    assert [json.loads(x)["code"] for x in lines] == ["unauthorized"]
    cfg = make_config("paper-2d", {"sim.steps": 2})
    with pytest.raises(ConnectError, match="unauthorized"):
        RemoteController.connect(token_server.url, cfg, token="wrong-token-wrong-token")
    with RemoteController.connect(token_server.url, cfg, token=TOKEN) as remote:
        assert simulate(cfg, controller=remote).status == "ok"


# ---------------------------------------------------------------------------------------------
def test_connection_limit_and_idle_timeout(tmp_path):
    srv = Server(tmp_path, "--max-connections", "2", "--idle-timeout", "0.5")
    try:
        a, b = raw(srv.port), raw(srv.port)
        for s in (a, b):
            s.sendall(b'{"op":"hello"}\n')
            assert json.loads(s.recv(4096))["ok"]
        with raw(srv.port) as c:
            assert [json.loads(x)["code"] for x in read_all(c)] == ["busy"]
        t0 = time.monotonic()
        for s in (a, b):  # say nothing: each is told 'timeout' and closed
            assert [json.loads(x)["code"] for x in read_all(s)] == ["timeout"]
            s.close()
        assert time.monotonic() - t0 < 5
        with raw(srv.port) as d:  # the slots are free again
            d.sendall(b'{"op":"hello"}\n{"op":"close"}\n')
            assert [json.loads(x)["ok"] for x in read_all(d)] == [True, True]
        assert srv.stop() == 0
        assert "Traceback" not in srv.stderr
    finally:
        srv.kill()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_closes_connections_and_exits_zero(tmp_path, sig):
    srv = Server(tmp_path)
    try:
        with raw(srv.port) as sock:
            sock.sendall(b'{"op":"reset","controller":"ozc","state":[-0.2,0.35,1.5,0]}\n')
            assert json.loads(sock.makefile("rb").readline())["ok"]
            t0 = time.monotonic()
            assert srv.stop(sig) == 0
            assert time.monotonic() - t0 < 10
            assert [json.loads(x)["code"] for x in read_all(sock)] == ["shutting_down"]
        assert "Traceback" not in srv.stderr and "stopped" in srv.stderr
    finally:
        srv.kill()


def test_broken_link_is_a_walk_status_not_a_crash(server):
    """The link breaking mid-walk ends the walk with a status and the reason; broken before
    the walk starts, it is a one-line ConnectError (the CLI's exit status 2)."""
    cfg = make_config("paper-2d", {"sim.steps": 3})

    class BreaksAfter10:
        def __init__(self, remote):
            self.remote, self.calls = remote, 0
            self.name, self.period, self.n_u = remote.name, remote.period, remote.n_u

        def reset(self, t0, x0):
            self.remote.reset(t0, x0)

        def update(self, t, x, *, impact=False):
            self.calls += 1
            if self.calls == 10:
                self.remote.client._sock.shutdown(socket.SHUT_RDWR)
            return self.remote.update(t, x, impact=impact)

    with RemoteController.connect(server.url, cfg) as remote:
        traj = simulate(cfg, controller=BreaksAfter10(remote))
    assert traj.status == "solver_diverged"
    assert traj.reason == "controller raised"
    assert "RemoteError" in traj.metadata["detail"] and len(traj.sample_t) == 10
    with RemoteController.connect(server.url, cfg) as remote:
        remote.client._sock.shutdown(socket.SHUT_RDWR)
        with pytest.raises(ConnectError, match="controller_url: reset: connection"):
            simulate(cfg, controller=remote)
        with pytest.raises(RemoteError):
            remote.update(0.0, np.zeros(4))


def test_slow_controller_does_not_stall_other_connections():
    """A controller that takes 20 ms per update is moved off the event loop: meanwhile another
    connection's steps still come back in a few milliseconds (in-process server)."""
    import asyncio

    from rimless.control import CONTROLLERS, register_controller
    from rimless.control.base import ControlAction
    from rimless.server.server import ControllerServer, ServerSettings

    class Slow:
        name, period, n_u = "test-slow", 0.005, 1

        def reset(self, t0, x0):
            pass

        def update(self, t, x, *, impact=False):
            time.sleep(0.02)
            return ControlAction(u=np.array([x[0]]), du=np.zeros(1))

    register_controller("test-slow")(lambda config, model: Slow())

    async def session(port: int, controller: str):
        reader, writer = await asyncio.open_connection("127.0.0.1", port)

        async def ask(msg: dict) -> dict:
            writer.write(encode(msg))
            return json.loads(await reader.readline())

        assert (await ask({"op": "reset", "controller": controller,
                           "state": [0.1, 0.2, 0.3, 0.4]}))["ok"]
        return ask, writer

    async def main() -> tuple[list[float], dict]:
        srv = ControllerServer(ServerSettings(port=0))
        await srv.start()
        try:
            slow_ask, slow_w = await session(srv.address[1], "test-slow")
            fast_ask, fast_w = await session(srv.address[1], "ozc")

            async def slow_walk() -> dict:
                for k in range(10):
                    reply = await slow_ask({"op": "step", "t": 0.0, "state": [k, 0, 0, 0]})
                    assert reply["u"] == [float(k)]
                return reply

            slow_task = asyncio.create_task(slow_walk())
            rtts = []
            while not slow_task.done():
                t0 = time.perf_counter()
                assert (await fast_ask({"op": "step", "t": 0.0, "state": [-0.2, 0.35, 1.5, 0]}
                                       ))["ok"]
                rtts.append(time.perf_counter() - t0)
            last = await slow_task
            for w in (slow_w, fast_w):
                w.close()
            return rtts, last
        finally:
            await srv.stop()

    try:
        rtts, last = asyncio.run(main())
    finally:
        CONTROLLERS.pop("test-slow", None)
    assert last["update_us"] > 15000
    # The first two slow updates run inline (the running mean has to cross 2 ms); after that
    # the fast connection is answered while the slow one computes.
    assert len(rtts) > 20
    assert sorted(rtts)[len(rtts) // 2] < 0.005
