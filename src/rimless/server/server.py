"""``rimless serve``: the controllers behind a TCP socket (the paper's Unity <-> MATLAB link).

In the paper Unity simulated the robot and sent its state to MATLAB, which returned the input every
control period (Fig. 12).  This server plays MATLAB's part for any simulator or robot that can
write a line of JSON to a socket (protocol: :mod:`rimless.server.protocol`, ``docs/protocol.md``).

Each connection owns one controller, built from ``make_config(preset, set)`` exactly as an
in-process walk builds it, so a walk through the server equals the in-process walk.  One I/O
thread waits in ``epoll`` on every socket (:class:`ControllerServer`): a request wakes it
directly (no asyncio machinery between the socket and the controller, no hop to another
thread), the controller runs inline and the reply goes out at once on a TCP_NODELAY socket;
one thread serves many clients without locks or GIL hand-offs.  ``reset`` (building a
controller; for NMPC the first C compilation, cached on disk) runs on a build thread (CasADi
construction one at a time), and the steps of a connection whose running mean step time
exceeds :data:`SLOW_UPDATE_S` on an update pool, so a slow controller (``nmpc-ipopt``) cannot
stall the others.  Flat messages (``step``) are parsed and written by orjson under the same
rules (:func:`rimless.server.protocol.parse_json`).

Safe by default: binds 127.0.0.1; any other address needs a shared token (checked in ``hello``
with a constant-time comparison, required before ``reset`` and ``step``); lines are limited in
size, connections in number and idle time; input is plain JSON checked field by field; a bad
message gets an error reply and affects nobody else; client errors are logged as one line, never
as a traceback; SIGINT and SIGTERM close every connection and exit with status 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import logging
import math
import os
import queue
import select
import signal
import socket
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rimless.control import available_controllers as _registered_controllers
from rimless.control import make_controller, require_path
from rimless.model import build_model
from rimless.params import PRESETS, Config, ParameterError, make_config
from rimless.server.protocol import (
    DEFAULT_MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    Close,
    Hello,
    ProtocolError,
    Request,
    Reset,
    Step,
    decode_line,
    encode,
    error_reply,
    message_id,
    parse_request,
)
from rimless.sim.loop import diverged_detail, divergence_limit
from rimless.status import DIVERGED_NON_FINITE, DIVERGED_RAISED, DIVERGED_RESIDUAL, Status

log = logging.getLogger("rimless.server")

#: When the running mean of a connection's step time exceeds this [s], its steps move off the
#: I/O loop to a worker pool (and come back below half of it).
SLOW_UPDATE_S = 0.002
MIN_TOKEN_CHARS = 16
#: After its last reply, a connection whose peer may still be sending is half-closed and its
#: input discarded until the peer ends its side or this many seconds pass [s]: closing with
#: unread input resets the connection, which can destroy the reply before the peer reads it.
LINGER_S = 2.0


class ServerConfigError(ValueError):
    """The server cannot start with these settings; the message is one line naming the option."""


@dataclass(frozen=True, kw_only=True)
class ServerSettings:
    """How ``rimless serve`` listens.

    Attributes
    ----------
    host : str
        Address to bind; anything but a loopback address needs ``token``.
    port : int
        TCP port (0: any free port, printed at start).
    token : str or None
        Shared secret a client must present in ``hello`` before ``reset`` and ``step``.
    max_connections : int
        Connections served at once; one more is told ``busy`` and closed.
    idle_timeout : float
        A connection that sends nothing for this long [s] is told ``timeout`` and closed.
    max_message_bytes : int
        Longest accepted line (without its newline) [bytes]; a longer one closes the connection.
    """

    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None
    max_connections: int = 64
    idle_timeout: float = 300.0
    max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ServerConfigError(f"port: {self.port} is outside [0, 65535]")
        if self.max_connections < 1:
            raise ServerConfigError(f"max-connections: {self.max_connections} must be >= 1")
        if not (math.isfinite(self.idle_timeout) and self.idle_timeout > 0):
            raise ServerConfigError(f"idle-timeout: {self.idle_timeout} must be a positive "
                                    f"number of seconds")
        if not 1024 <= self.max_message_bytes <= 64 * 2**20:
            raise ServerConfigError(f"max-message-bytes: {self.max_message_bytes} is outside "
                                    f"[1024, 67108864]")
        if self.token is not None and len(self.token) < MIN_TOKEN_CHARS:
            raise ServerConfigError(f"token-file: the token must have at least "
                                    f"{MIN_TOKEN_CHARS} characters")
        if self.token is None and not is_loopback(self.host):
            raise ServerConfigError(
                f"host {self.host!r}: binding a non-loopback address needs a shared token "
                f"(--token-file FILE); without one the server only binds 127.0.0.1")


def is_loopback(host: str) -> bool:
    """True when every address ``host`` names is a loopback address (``""`` is all interfaces)."""
    if not host:
        return False
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(info[4][0]).is_loopback for info in infos)


def load_token(path: str | Path) -> str:
    """The token in ``path`` (surrounding whitespace removed)."""
    p = Path(path)
    try:
        token = p.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as e:
        raise ServerConfigError(f"token-file {p}: cannot read ({getattr(e, 'strerror', e)})") \
            from None
    if not token:
        raise ServerConfigError(f"token-file {p}: the file is empty")
    if len(token) < MIN_TOKEN_CHARS:
        raise ServerConfigError(f"token-file {p}: the token must have at least "
                                f"{MIN_TOKEN_CHARS} characters")
    return token


def _version() -> str:
    from rimless import __version__

    return __version__


def available_controllers() -> list[str]:
    """Names in the controller registry (the built-in modules that exist are imported)."""
    return _registered_controllers()


def _field_of(message: str) -> str:
    """``ParameterError`` messages start with the field they name: ``'robot.m1: ...'``."""
    head = message.split(":", 1)[0].split()
    return head[0] if head else ""


def _build(config: Config) -> tuple[Any, Any]:
    """Model and controller of ``config``, as :func:`rimless.sim.simulate` builds them.  The
    model (its symbolic derivation, the costly part) is shared by the connections whose robot
    and ground are equal; each has its own controller."""
    key = (config.model, config.robot, config.ground)
    model = _MODELS.get(key)
    if model is None:
        model = build_model(config.model, config.robot, config.ground)
        if len(_MODELS) >= 16:
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = model
    return model, make_controller(config, model)


_MODELS: dict[tuple, Any] = {}


# ---------------------------------------------------------------------------------------------
class Session:
    """One connection's state: authentication and its own controller."""

    def __init__(self, server: ControllerServer, peer: str) -> None:
        self.server = server
        self.peer = peer
        self.authenticated = server.settings.token is None
        self.config: Config | None = None
        self.model: Any = None
        self.controller: Any = None
        self.started = False
        self.messages = 0
        self._n_u = 0
        self._limit = math.inf  # the controller's divergence_limit (inf: none)

    def handle_line(self, line: bytes) -> tuple[dict[str, Any], bool]:
        """Reply to one line; the flag says whether to close the connection after it."""
        self.messages += 1
        op = mid = None
        try:
            msg = decode_line(line)
            op, mid = msg["op"], message_id(msg)
            req = parse_request(msg)
            reply, close = self._dispatch(req)
        except ProtocolError as e:
            log.info("%s: %s: %s", self.peer, e.code, e.message)
            return error_reply(e, op if isinstance(op, str) else None, mid), \
                e.code == "unauthorized"
        if mid is not None:
            reply["id"] = mid
        return reply, close

    def _dispatch(self, req: Request) -> tuple[dict[str, Any], bool]:
        if isinstance(req, Step):
            if not self.authenticated:
                raise _unauthorized()
            return self._step(req), False
        if isinstance(req, Hello):
            return self._hello(req), False
        if isinstance(req, Close):
            return {"ok": True, "op": "close"}, True
        if not self.authenticated:
            raise _unauthorized()
        assert isinstance(req, Reset)
        return self._reset(req), False

    def _hello(self, req: Hello) -> dict[str, Any]:
        expected = self.server.settings.token
        if expected is not None:
            given = (req.token or "").encode("utf-8")
            if not hmac.compare_digest(given, expected.encode("utf-8")):
                raise ProtocolError("unauthorized", "token: missing or wrong", "token")
            self.authenticated = True
        return {"ok": True, "op": "hello", "server": "rimless", "version": _version(),
                "protocol": PROTOCOL_VERSION, "controllers": self.server.controllers,
                "presets": sorted(PRESETS), "auth": "token" if expected else "none",
                "max_message_bytes": self.server.settings.max_message_bytes}

    def _reset(self, req: Reset) -> dict[str, Any]:
        try:
            config = make_config(req.preset, {**req.set, "controller": req.controller})
            require_path(config, "service", "the controller service")
        except ParameterError as e:
            raise ProtocolError("bad_parameter", str(e), _field_of(str(e))) from None
        if config != self.config or self.controller is None:
            self.config = self.model = self.controller = None
            self.started = False
            try:
                with self.server.build_lock:  # CasADi construction, one at a time
                    model, controller = _build(config)
            except (ParameterError, ValueError) as e:
                raise ProtocolError("bad_parameter", " ".join(str(e).split()),
                                    _field_of(str(e))) from None
            except Exception as e:  # a bug, reported as one line
                log.warning("%s: building %s failed: %s: %s", self.peer, config.controller,
                            type(e).__name__, e)
                raise ProtocolError("server_error", f"building controller "
                                                    f"{config.controller!r} failed: "
                                                    f"{type(e).__name__}: {e}") from None
            self.config, self.model, self.controller = config, model, controller
            self._n_u = int(controller.n_u)
        model, controller = self.model, self.controller
        self.started = False
        if req.state is not None:
            x0 = self._state(req.state)
            try:
                controller.reset(req.t0, x0)
            except Exception as e:
                raise ProtocolError("controller_failed", f"reset: {type(e).__name__}: "
                                                         f"{' '.join(str(e).split())}") from None
            self.started = True
        # the rule of the simulator's ControlSampler: read when the walk starts
        self._limit = limit = divergence_limit(controller)
        return {"ok": True, "op": "reset", "controller": controller.name,
                "period": float(controller.period), "n_x": int(model.n_x),
                "n_u": int(controller.n_u), "state_names": list(model.state_names),
                "started": self.started,
                "divergence_residual": limit if math.isfinite(limit) else None,
                "config": config.to_dict()}

    def _state(self, state: list[float]) -> np.ndarray:
        n_x = self.model.n_x
        if len(state) != n_x:
            raise ProtocolError("bad_field", f"state: expected {n_x} numbers "
                                             f"[{', '.join(self.model.state_names)}], got "
                                             f"{len(state)}", "state")
        return np.array(state, float)

    def _step(self, req: Step) -> dict[str, Any]:
        if not self.started:
            raise ProtocolError("not_ready", "step: send a 'reset' with a 'state' first")
        x = self._state(req.state)
        controller = self.controller
        try:
            t_start = _clock()
            act = controller.update(req.t, x, impact=req.impact)
            wall = _clock() - t_start
            u, du = act.u, act.du
            n_u = self._n_u
            if not (type(u) is np.ndarray and u.shape == (n_u,)):
                u = np.asarray(u, float).reshape(n_u)
            if not (type(du) is np.ndarray and du.shape == (n_u,)):
                du = np.asarray(du, float).reshape(n_u)
            u = u.astype(float, copy=False).tolist()
            du = du.astype(float, copy=False).tolist()
        except Exception as e:
            text = f"{type(e).__name__}: {' '.join(str(e).split())}"  # one line
            raise ProtocolError("controller_failed", f"update at t={req.t!r}: {text}",
                                extra={"status": Status.SOLVER_DIVERGED.value,
                                       "reason": DIVERGED_RAISED, "detail": text}) from None
        # The sample's status by the simulator's rules (rimless.sim.loop.ControlSampler), in
        # its order: a non-finite input, then a residual above the divergence limit.
        res = math.nan if act.residual is None else float(act.residual)
        residual = res if math.isfinite(res) else None  # JSON has no NaN or inf
        update_us = float(act.update_s if act.update_s is not None else wall) * 1e6
        if not all(map(math.isfinite, u + du)):
            raise ProtocolError("controller_failed", f"update at t={req.t!r}: the controller "
                                                     f"returned a non-finite input",
                                extra={"status": Status.SOLVER_DIVERGED.value,
                                       "reason": DIVERGED_NON_FINITE, "residual": residual,
                                       "update_us": update_us})
        limit = self._limit
        if res > limit:
            return {"ok": True, "op": "step", "u": u, "du": du, "residual": residual,
                    "update_us": update_us, "status": Status.SOLVER_DIVERGED.value,
                    "reason": DIVERGED_RESIDUAL, "detail": diverged_detail(res, limit)}
        return {"ok": True, "op": "step", "u": u, "du": du, "residual": residual,
                "update_us": update_us, "status": Status.OK.value}


def _unauthorized() -> ProtocolError:
    return ProtocolError("unauthorized", "this server needs a token: send "
                                         "{\"op\": \"hello\", \"token\": ...} first", "token")


_clock = time.perf_counter


# ---------------------------------------------------------------------------------------------
class _Conn:
    """One connection of the I/O loop: its socket, buffers and session."""

    __slots__ = ("sock", "fd", "peer", "session", "inbuf", "outbuf", "busy", "eof",
                 "close_after", "reason", "last_active", "slow", "update_mean", "events",
                 "linger_until")

    def __init__(self, sock: socket.socket, peer: str, session: Session) -> None:
        self.sock = sock
        self.fd = sock.fileno()
        self.peer = peer
        self.session = session
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.busy = False  # a request of this connection is on a worker thread
        self.eof = False
        self.close_after = False  # close once the output is flushed
        self.reason = "closed by client"
        self.last_active = time.monotonic()
        self.slow = False
        self.update_mean = 0.0  # running mean of the step's wall time [s]
        self.events = 0
        self.linger_until = 0.0  # > 0: half-closed, discarding input until then (LINGER_S)


def _encode_reply(reply: dict[str, Any]) -> bytes:
    try:
        return encode(reply)
    except (TypeError, ValueError) as e:  # a reply that is not plain JSON is a bug
        log.warning("reply to %s not encodable: %s", reply.get("op"), e)
        return encode(error_reply(ProtocolError(
            "server_error", f"the reply could not be encoded: {type(e).__name__}: {e}"),
            reply.get("op")))


_IN = select.EPOLLIN | select.EPOLLRDHUP
_OUT = select.EPOLLOUT


class ControllerServer:
    """The server.  ``await start()``, then ``await stop()`` (or :func:`serve`).

    One I/O thread waits in ``epoll`` on every socket: a request wakes it directly, it reads,
    runs the controller inline, and writes the reply (TCP_NODELAY) before it looks at the next
    ready socket, so one thread serves many clients without locks or thread switches.  Work
    that may take long goes to worker threads and its reply comes back to the loop: ``reset``
    (building a controller, for NMPC the first C compilation) on one build thread (CasADi
    construction one at a time), and the steps of a connection whose running mean step time
    exceeds :data:`SLOW_UPDATE_S` on an update pool, so they cannot stall the others.
    """

    def __init__(self, settings: ServerSettings) -> None:
        self.settings = settings
        self.controllers = available_controllers()
        self.build_pool = ThreadPoolExecutor(1, thread_name_prefix="rimless-build")
        self.update_pool = ThreadPoolExecutor(2, thread_name_prefix="rimless-update")
        self.build_lock = threading.Lock()  # CasADi construction, one at a time
        self._conns: dict[int, _Conn] = {}
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        self._listener: socket.socket | None = None
        self._epoll: Any = None
        self._wake_r = self._wake_w = -1
        self._thread: threading.Thread | None = None
        self._closing = False
        self._next_idle_check = 0.0
        self.address: tuple[str, int] | None = None

    @property
    def url(self) -> str:
        assert self.address is not None
        host, port = self.address
        return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"

    @property
    def n_connections(self) -> int:
        return len(self._conns)

    async def start(self) -> None:
        s = self.settings
        try:
            infos = socket.getaddrinfo(s.host or None, s.port, type=socket.SOCK_STREAM,
                                       flags=socket.AI_PASSIVE)
            family, _, _, _, addr = infos[0]
            lsock = socket.socket(family, socket.SOCK_STREAM)
            try:
                lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                lsock.bind(addr)
                lsock.listen(max(128, s.max_connections))
            except OSError:
                lsock.close()
                raise
        except OSError as e:
            raise ServerConfigError(f"port {s.port}: cannot listen on {s.host!r} "
                                    f"({e.strerror or e})") from None
        lsock.setblocking(False)
        self._listener = lsock
        sockname = lsock.getsockname()
        self.address = (sockname[0], sockname[1])
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._epoll = select.epoll()
        self._epoll.register(lsock.fileno(), select.EPOLLIN)
        self._epoll.register(self._wake_r, select.EPOLLIN)
        self._thread = threading.Thread(target=self._run, name="rimless-io", daemon=True)
        self._thread.start()

    async def stop(self) -> None:
        """Stop listening, tell every connection ``shutting_down``, close it, free the pools."""
        await asyncio.get_running_loop().run_in_executor(None, self.stop_sync)

    def stop_sync(self, timeout: float = 5.0) -> None:
        self._closing = True
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout)
        self.build_pool.shutdown(wait=False, cancel_futures=True)
        self.update_pool.shutdown(wait=False, cancel_futures=True)

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    # -- the I/O loop --------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._closing:
                try:
                    self._poll_once()
                except Exception as e:  # never the end of the server
                    log.warning("server loop: %s: %s", type(e).__name__, e)
        finally:
            self._shutdown_all()

    def _poll_once(self) -> None:
        ep = self._epoll
        events = ep.poll(self._poll_timeout())
        lfd = self._listener.fileno()  # type: ignore[union-attr]
        for fd, ev in events:
            if fd == lfd:
                self._accept_all()
            elif fd == self._wake_r:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 4096)
                self._finish_work()
            else:
                conn = self._conns.get(fd)
                if conn is None:
                    continue
                if ev & _OUT:
                    self._flush(conn)
                if ev & (select.EPOLLIN | select.EPOLLRDHUP | select.EPOLLHUP | select.EPOLLERR):
                    self._read(conn)
        if time.monotonic() >= self._next_idle_check:
            self._check_idle()

    def _poll_timeout(self) -> float:
        return max(0.0, self._next_idle_check - time.monotonic())

    def _accept_all(self) -> None:
        assert self._listener is not None
        while True:
            try:
                sock, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                log.warning("accept: %s", e)
                return
            peer = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self._closing or len(self._conns) >= self.settings.max_connections:
                code = "shutting_down" if self._closing else "busy"
                log.info("%s: refused (%s)", peer, code)
                err = ProtocolError(code, "the server is stopping" if self._closing else
                                    f"the server already has {self.settings.max_connections} "
                                    f"connections; try again later")
                with contextlib.suppress(OSError):
                    sock.settimeout(1.0)
                    sock.sendall(encode(error_reply(err)))
                _close_socket(sock)
                continue
            sock.setblocking(False)
            conn = _Conn(sock, peer, Session(self, peer))
            self._conns[conn.fd] = conn
            conn.events = _IN
            self._epoll.register(conn.fd, _IN)
            log.info("%s: connected", peer)

    def _read(self, conn: _Conn) -> None:
        if conn.linger_until:
            self._discard(conn)
            return
        while True:
            try:
                chunk = conn.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self._drop(conn, f"connection lost ({type(e).__name__})")
                return
            if not chunk:
                conn.eof = True
                break
            conn.inbuf += chunk
            conn.last_active = time.monotonic()
            if len(chunk) < 65536 or len(conn.inbuf) > 4 * self.settings.max_message_bytes:
                # drained (epoll reports the socket again if more comes), or the rest stays in
                # the kernel until these lines are handled
                break
        self._process(conn)

    def _process(self, conn: _Conn) -> None:
        """Handle the complete lines of ``conn`` in order (one at a time on a worker)."""
        limit = self.settings.max_message_bytes
        session = conn.session
        while not conn.busy and not conn.close_after:
            i = conn.inbuf.find(b"\n")
            if i < 0:
                if len(conn.inbuf) > limit:
                    self._too_large(conn)
                elif conn.eof:
                    if conn.inbuf:
                        self._send(conn, error_reply(ProtocolError(
                            "truncated", "the connection ended inside a message (every "
                                         "message ends with a newline)")))
                        self._close_after(conn, "truncated message")
                    else:
                        self._close_after(conn, "closed by client")
                break
            if i > limit:
                self._too_large(conn)
                break
            body = bytes(conn.inbuf[:i])
            del conn.inbuf[:i + 1]
            if body.endswith(b"\r"):
                body = body[:-1]
            if not body.strip():
                continue
            offload = _is_reset(body) or (conn.slow and _is_step(body))
            if offload:
                conn.busy = True
                pool = self.update_pool if conn.slow and not _is_reset(body) else \
                    self.build_pool
                pool.submit(self._work, conn, body)
                break
            t0 = _clock()
            reply, close = session.handle_line(body)
            self._observe(conn, reply, _clock() - t0)
            self._reply(conn, reply, close)

    def _work(self, conn: _Conn, body: bytes) -> None:
        """On a worker thread: one request; its reply goes back to the loop."""
        t0 = _clock()
        try:
            reply, close = conn.session.handle_line(body)
        except Exception as e:  # a bug: one line
            reply, close = error_reply(ProtocolError("server_error", f"{type(e).__name__}: "
                                                                     f"{e}")), False
        self._done.put((conn, reply, close, _clock() - t0))
        self._wake()

    def _finish_work(self) -> None:
        while True:
            try:
                conn, reply, close, wall = self._done.get_nowait()
            except queue.Empty:
                return
            conn.busy = False
            if conn.fd not in self._conns or self._conns[conn.fd] is not conn:
                continue  # dropped meanwhile
            self._observe(conn, reply, wall)
            self._reply(conn, reply, close)
            self._process(conn)

    def _observe(self, conn: _Conn, reply: dict[str, Any], wall: float) -> None:
        """A running mean of the step's wall time, so that one late update (load, a page
        fault) does not move a fast controller off the loop; hysteresis against flapping."""
        if reply.get("op") != "step" or not reply.get("ok"):
            return
        conn.update_mean += 0.1 * (wall - conn.update_mean)
        if conn.update_mean > SLOW_UPDATE_S:
            conn.slow = True
        elif conn.update_mean < 0.5 * SLOW_UPDATE_S:
            conn.slow = False

    def _reply(self, conn: _Conn, reply: dict[str, Any], close: bool) -> None:
        self._send(conn, reply)
        if close:
            self._close_after(conn, "close" if reply.get("ok") else
                              f"closed after {reply.get('code')}")

    def _too_large(self, conn: _Conn) -> None:
        log.info("%s: too_large", conn.peer)
        self._send(conn, error_reply(ProtocolError(
            "too_large", f"message longer than {self.settings.max_message_bytes} bytes; "
                         f"closing")))
        self._close_after(conn, "message too large")

    def _send(self, conn: _Conn, reply: dict[str, Any]) -> None:
        conn.outbuf += _encode_reply(reply)
        self._flush(conn)

    def _flush(self, conn: _Conn) -> None:
        while conn.outbuf:
            try:
                n = conn.sock.send(conn.outbuf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                self._drop(conn, f"connection lost ({type(e).__name__})")
                return
            del conn.outbuf[:n]
        want = _OUT if conn.outbuf else _IN  # a full send buffer: stop reading until it drains
        if conn.fd in self._conns and want != conn.events:
            conn.events = want
            self._epoll.modify(conn.fd, want)
        if not conn.outbuf and conn.close_after:
            self._finish(conn)

    def _close_after(self, conn: _Conn, reason: str) -> None:
        conn.close_after = True
        conn.reason = reason
        if not conn.outbuf:
            self._finish(conn)

    def _finish(self, conn: _Conn) -> None:
        """Close a connection whose last reply is sent: at once when the peer has ended its
        side (all its input read), else half-closed first (:data:`LINGER_S`)."""
        if conn.eof:
            self._drop(conn, conn.reason)
            return
        if conn.linger_until or conn.fd not in self._conns:
            return
        with contextlib.suppress(OSError):
            conn.sock.shutdown(socket.SHUT_WR)
        conn.inbuf.clear()
        conn.linger_until = time.monotonic() + LINGER_S
        self._next_idle_check = min(self._next_idle_check, conn.linger_until)
        self._discard(conn)

    def _discard(self, conn: _Conn) -> None:
        """Read and drop a half-closed connection's input; close it at the peer's end."""
        while True:
            try:
                chunk = conn.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                break
            if not chunk:
                break
        self._drop(conn, conn.reason)

    def _check_idle(self) -> None:
        """Close the connections idle for ``idle_timeout``; the next check is due when the
        first of the others would time out (at most 1 s on: new connections)."""
        idle = self.settings.idle_timeout
        now = time.monotonic()
        nxt = now + min(1.0, idle)
        for conn in list(self._conns.values()):
            if conn.linger_until:
                if now >= conn.linger_until:
                    self._drop(conn, conn.reason)
                else:
                    nxt = min(nxt, conn.linger_until)
                continue
            if conn.busy or conn.close_after:
                continue
            if now - conn.last_active > idle:
                self._send(conn, error_reply(ProtocolError(
                    "timeout", f"nothing received for {idle:g} s; closing")))
                self._close_after(conn, "idle timeout")
            else:
                nxt = min(nxt, conn.last_active + idle + 1e-3)
        self._next_idle_check = nxt

    def _drop(self, conn: _Conn, reason: str) -> None:
        if self._conns.get(conn.fd) is not conn:
            return
        del self._conns[conn.fd]
        with contextlib.suppress(OSError, ValueError):
            self._epoll.unregister(conn.fd)
        _close_socket(conn.sock)
        log.info("%s: disconnected after %d messages: %s", conn.peer, conn.session.messages,
                 reason)

    def _shutdown_all(self) -> None:
        down = encode(error_reply(ProtocolError("shutting_down", "the server is stopping")))
        for conn in list(self._conns.values()):
            with contextlib.suppress(OSError):
                conn.sock.setblocking(True)
                conn.sock.settimeout(1.0)
                conn.sock.sendall(bytes(conn.outbuf) + down)
            self._drop(conn, "server shutting down")
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.close()
        with contextlib.suppress(OSError):
            self._epoll.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)


def _is_reset(body: bytes) -> bool:
    return b'"reset"' in body


def _is_step(body: bytes) -> bool:
    return b'"step"' in body


def _close_socket(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        sock.close()


def _log_loop_exception(loop: asyncio.AbstractEventLoop, context: dict[str, Any]) -> None:
    exc = context.get("exception")
    text = context.get("message", "")
    if exc is not None:
        text = f"{text}: {type(exc).__name__}: {exc}"
    log.warning("event loop: %s", " ".join(text.split()))


async def _main(settings: ServerSettings) -> None:
    loop = asyncio.get_running_loop()
    loop.set_exception_handler(_log_loop_exception)
    server = ControllerServer(settings)
    await server.start()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    log.info("listening on %s (token %s, at most %d connections, idle timeout %g s, messages "
             "up to %d bytes)", server.url, "required" if settings.token else "not required",
             settings.max_connections, settings.idle_timeout, settings.max_message_bytes)
    try:
        await stop.wait()
    finally:
        log.info("stopping: closing %d connections", server.n_connections)
        await server.stop()
    log.info("stopped")


def serve(settings: ServerSettings) -> None:
    """Run the server until SIGINT or SIGTERM (then return normally).

    Logs one line per event on stderr; the first is ``listening on tcp://HOST:PORT ...``.

    Raises
    ------
    ServerConfigError
        The address cannot be bound.
    """
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("rimless serve: %(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False
    logging.getLogger("asyncio").setLevel(logging.CRITICAL)  # its transport warnings repeat ours
    asyncio.run(_main(settings))
