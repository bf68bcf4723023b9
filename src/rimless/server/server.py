"""``rimless serve``: the controllers behind a TCP socket (the paper's Unity <-> MATLAB link).

In the paper Unity simulated the robot and sent its state to MATLAB, which returned the input every
control period (Fig. 12).  This server plays MATLAB's part for any simulator or robot that can
write a line of JSON to a socket (protocol: :mod:`rimless.server.protocol`, ``docs/protocol.md``).

Each connection owns one controller, built from ``make_config(preset, set)`` exactly as an
in-process walk builds it, so a walk through the server equals the in-process walk.  Each
connection is served by a thread of its own, blocked in ``recv`` until its next request: the
request wakes that thread directly (no event loop between the socket and the controller, no hop
to another thread), the controller runs inline and the reply goes out with ``sendall`` on a
TCP_NODELAY socket.  A slow controller (``nmpc-ipopt``) or a build (for NMPC the first C
compilation, cached on disk) delays only its own connection; CasADi construction is serialised
by a lock.  The compiled controllers release the GIL while they compute.  Requests of the step
op are parsed by a fast path (:func:`rimless.server.protocol.decode_line`) with the same rules.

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
import select
import signal
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from rimless.control import available_controllers as _registered_controllers
from rimless.control import make_controller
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

log = logging.getLogger("rimless.server")

MIN_TOKEN_CHARS = 16
_SEND_TIMEOUT_S = 10.0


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
    anticipate_us : float
        For a client that sends at a steady period (0.5 ms to 0.1 s), wake this long before
        its next request is due, warm the request path and poll for it [us] (0, the default:
        never; see :meth:`ControllerServer._anticipate`; the environment variable
        ``RIMLESS_SERVE_ANTICIPATE_US`` sets the default).  Measured on a loaded 2-core
        machine it halved the server's own share of a paced round trip but not the round trip
        (``benchmarks/RESULTS.md``), so it is off by default.
    """

    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None
    max_connections: int = 64
    idle_timeout: float = 300.0
    max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES
    anticipate_us: float = field(default_factory=lambda: _env_float(
        "RIMLESS_SERVE_ANTICIPATE_US", 0.0))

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
        if not (math.isfinite(self.anticipate_us) and 0 <= self.anticipate_us <= 2000):
            raise ServerConfigError(f"anticipate-us: {self.anticipate_us} is outside [0, 2000]")
        if self.token is not None and len(self.token) < MIN_TOKEN_CHARS:
            raise ServerConfigError(f"token-file: the token must have at least "
                                    f"{MIN_TOKEN_CHARS} characters")
        if self.token is None and not is_loopback(self.host):
            raise ServerConfigError(
                f"host {self.host!r}: binding a non-loopback address needs a shared token "
                f"(--token-file FILE); without one the server only binds 127.0.0.1")


def _env_float(name: str, default: float) -> float:
    """A number from the environment (``default`` when unset or not a number)."""
    try:
        return float(os.environ.get(name, default))
    except ValueError:
        return default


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
    try:
        return metadata.version("rimless")
    except metadata.PackageNotFoundError:
        return "unknown"


def available_controllers() -> list[str]:
    """Names in the controller registry (the built-in modules that exist are imported)."""
    return _registered_controllers()


def _field_of(message: str) -> str:
    """``ParameterError`` messages start with the field they name: ``'robot.m1: ...'``."""
    head = message.split(":", 1)[0].split()
    return head[0] if head else ""


def _build(config: Config) -> tuple[Any, Any]:
    """Model and controller of ``config``, as :func:`rimless.sim.simulate` builds them."""
    model = build_model(config.model, config.robot, config.ground)
    return model, make_controller(config, model)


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
        # arrival times of the requests (a periodic client's next one is anticipated)
        self.last_arrival: float | None = None
        self.interval: float | None = None

    def arrived(self, t: float) -> None:
        """A request began to arrive at ``t``: update the estimate of the client's period
        (None while the client is not periodic: back-to-back or irregular requests)."""
        if self.last_arrival is not None:
            dt = t - self.last_arrival
            if _MIN_PERIOD_S <= dt <= _MAX_PERIOD_S:
                if self.interval is None or abs(dt - self.interval) > 0.5 * self.interval:
                    self.interval = dt
                else:
                    self.interval += 0.2 * (dt - self.interval)
            else:
                self.interval = None
        self.last_arrival = t

    def warm(self) -> None:
        """Bring this connection's request path into the caches (nothing is sent, nothing
        changes): the controller's ``warm()`` if it has one, and the protocol's parsing and
        writing of a step on canned messages."""
        warm = getattr(self.controller, "warm", None)
        if self.started and callable(warm):
            warm()
        parse_request(decode_line(_WARM_LINE))
        encode(_WARM_REPLY)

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
        return {"ok": True, "op": "reset", "controller": controller.name,
                "period": float(controller.period), "n_x": int(model.n_x),
                "n_u": int(controller.n_u), "state_names": list(model.state_names),
                "started": self.started, "config": config.to_dict()}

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
            raise ProtocolError("controller_failed", f"update at t={req.t!r}: "
                                                     f"{type(e).__name__}: "
                                                     f"{' '.join(str(e).split())}") from None
        if not all(map(math.isfinite, u + du)):
            raise ProtocolError("controller_failed", f"update at t={req.t!r}: the controller "
                                                     f"returned a non-finite input")
        residual = None if act.residual is None else float(act.residual)
        if residual is not None and not math.isfinite(residual):
            residual = None
        update_s = act.update_s if act.update_s is not None else wall
        return {"ok": True, "op": "step", "u": u, "du": du,
                "residual": residual, "update_us": float(update_s) * 1e6}


def _unauthorized() -> ProtocolError:
    return ProtocolError("unauthorized", "this server needs a token: send "
                                         "{\"op\": \"hello\", \"token\": ...} first", "token")


_clock = time.perf_counter
#: A periodic client's requests are anticipated when they come every 0.5 ms to 0.1 s.
_MIN_PERIOD_S, _MAX_PERIOD_S = 0.0005, 0.1
_WARM_LINE = b'{"op":"step","t":0.5,"state":[-0.2,0.35,1.5,0.0],"impact":false}'
_WARM_REPLY = {"ok": True, "op": "step", "u": [1.5], "du": [0.25], "residual": 1e-9,
               "update_us": 1.0}


# ---------------------------------------------------------------------------------------------
class _Connection:
    """A connected socket and the lock that keeps its replies whole."""

    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self.lock = threading.Lock()
        self.closed = False  # set by the server's stop(): nothing more is sent

    def send(self, reply: dict[str, Any]) -> None:
        data = _encode_reply(reply)
        with self.lock:
            if not self.closed:
                self.sock.sendall(data)

    def close_with(self, reply: dict[str, Any]) -> None:
        """Send ``reply`` (best effort), then shut the socket down (wakes its thread)."""
        with self.lock:
            if self.closed:
                return
            self.closed = True
            with contextlib.suppress(OSError):
                self.sock.sendall(_encode_reply(reply))
            with contextlib.suppress(OSError):
                self.sock.shutdown(socket.SHUT_RDWR)


def _encode_reply(reply: dict[str, Any]) -> bytes:
    try:
        return encode(reply)
    except (TypeError, ValueError) as e:  # a reply that is not plain JSON is a bug
        log.warning("reply to %s not encodable: %s", reply.get("op"), e)
        return encode(error_reply(ProtocolError(
            "server_error", f"the reply could not be encoded: {type(e).__name__}: {e}"),
            reply.get("op")))


def _set_timeout(sock: socket.socket, option: int, seconds: float) -> None:
    """A kernel-side receive or send timeout (the socket stays blocking: one system call per
    receive, no poll before it)."""
    sec = int(seconds)
    usec = max(int(round((seconds - sec) * 1e6)), 1 if sec == 0 else 0)
    sock.setsockopt(socket.SOL_SOCKET, option, struct.pack("ll", sec, usec))


class ControllerServer:
    """The server.  ``await start()``, then ``await stop()`` (or :func:`serve`).

    An accept thread takes connections; each connection is served by a thread of its own that
    blocks in ``recv`` (the request wakes it directly: no event loop, no thread hop), runs the
    controller inline and replies with ``sendall`` (TCP_NODELAY).  A slow controller only
    delays its own connection.
    """

    def __init__(self, settings: ServerSettings) -> None:
        self.settings = settings
        self.controllers = available_controllers()
        self.build_lock = threading.Lock()
        self._lock = threading.Lock()
        self._connections: dict[int, _Connection] = {}
        self._threads: set[threading.Thread] = set()
        self._listener: socket.socket | None = None
        self._accept_thread: threading.Thread | None = None
        self._closing = False
        self.address: tuple[str, int] | None = None
        # connections that may poll for their next request at once (each polls for at most
        # 2 anticipate_us per period): leave a CPU to everything else
        self._spin_slots = threading.BoundedSemaphore(max(1, (os.cpu_count() or 1) - 1))

    @property
    def url(self) -> str:
        assert self.address is not None
        host, port = self.address
        return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"

    @property
    def n_connections(self) -> int:
        return len(self._connections)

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
        lsock.settimeout(0.2)  # the accept loop looks at the closing flag this often
        self._listener = lsock
        sockname = lsock.getsockname()
        self.address = (sockname[0], sockname[1])
        self._accept_thread = threading.Thread(target=self._accept_loop, name="rimless-accept",
                                               daemon=True)
        self._accept_thread.start()

    async def stop(self) -> None:
        """Stop listening, tell every connection ``shutting_down``, close it, join threads."""
        await asyncio.get_running_loop().run_in_executor(None, self.stop_sync)

    def stop_sync(self, timeout: float = 5.0) -> None:
        self._closing = True
        if self._accept_thread is not None:
            self._accept_thread.join(timeout)
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.close()
        with self._lock:
            conns = list(self._connections.values())
            threads = list(self._threads)
        down = error_reply(ProtocolError("shutting_down", "the server is stopping"))
        for conn in conns:
            conn.close_with(down)
        deadline = time.monotonic() + timeout
        for th in threads:
            th.join(max(0.0, deadline - time.monotonic()))

    # -- connections ---------------------------------------------------------------------
    def _accept_loop(self) -> None:
        assert self._listener is not None
        while not self._closing:
            try:
                sock, addr = self._listener.accept()
            except TimeoutError:
                continue
            except OSError as e:
                if self._closing:
                    return
                log.warning("accept: %s", e)
                time.sleep(0.05)
                continue
            try:
                self._admit(sock, addr)
            except Exception as e:  # never the end of the accept loop
                log.warning("accept: %s: %s", type(e).__name__, e)
                with contextlib.suppress(OSError):
                    sock.close()

    def _admit(self, sock: socket.socket, addr: Any) -> None:
        sock.settimeout(None)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
        conn = _Connection(sock, peer)
        with self._lock:
            refused = self._closing or len(self._connections) >= self.settings.max_connections
            if not refused:
                self._connections[id(conn)] = conn
                th = threading.Thread(target=self._serve, args=(conn,), daemon=True,
                                      name=f"rimless-conn-{peer}")
                self._threads.add(th)
        if refused:
            code = "shutting_down" if self._closing else "busy"
            log.info("%s: refused (%s)", peer, code)
            err = ProtocolError(code, "the server is stopping" if self._closing else
                                f"the server already has {self.settings.max_connections} "
                                f"connections; try again later")
            with contextlib.suppress(OSError):
                _set_timeout(sock, socket.SO_SNDTIMEO, _SEND_TIMEOUT_S)
                sock.sendall(encode(error_reply(err)))
            _close_socket(sock)
            return
        th.start()

    def _serve(self, conn: _Connection) -> None:
        # Every exit path returns normally and logs one line.
        session = Session(self, conn.peer)
        reason = "closed by client"
        log.info("%s: connected", conn.peer)
        try:
            reason = self._serve_session(session, conn)
        except (ConnectionError, TimeoutError, OSError) as e:
            reason = f"connection lost ({type(e).__name__})"
        except Exception as e:  # a bug: one line, and the other connections go on
            reason = f"server error ({type(e).__name__}: {e})"
            log.warning("%s: %s", conn.peer, reason)
        finally:
            if conn.closed:
                reason = "server shutting down"
            with self._lock:
                self._connections.pop(id(conn), None)
                self._threads.discard(threading.current_thread())
            _close_socket(conn.sock)
        log.info("%s: disconnected after %d messages: %s", conn.peer, session.messages, reason)

    def _serve_session(self, session: Session, conn: _Connection) -> str:
        s = self.settings
        sock = conn.sock
        _set_timeout(sock, socket.SO_RCVTIMEO, s.idle_timeout)
        _set_timeout(sock, socket.SO_SNDTIMEO, _SEND_TIMEOUT_S)
        limit = s.max_message_bytes
        lead = s.anticipate_us * 1e-6
        buf = bytearray()
        recv = sock.recv
        while True:
            i = buf.find(b"\n")
            if i < 0:
                if len(buf) > limit:
                    return self._too_large(session, conn)
                if lead > 0 and not buf and session.interval is not None:
                    self._anticipate(session, sock, lead)
                try:
                    chunk = recv(65536)
                except BlockingIOError:  # SO_RCVTIMEO: nothing for the idle timeout
                    if conn.closed:
                        return "server shutting down"
                    conn.send(error_reply(ProtocolError(
                        "timeout", f"nothing received for {s.idle_timeout:g} s; closing")))
                    return "idle timeout"
                if not chunk:
                    if conn.closed:
                        return "server shutting down"
                    if buf:
                        with contextlib.suppress(OSError):
                            conn.send(error_reply(ProtocolError(
                                "truncated", "the connection ended inside a message (every "
                                             "message ends with a newline)")))
                        return "truncated message"
                    return "closed by client"
                if not buf:
                    session.arrived(_clock())
                buf += chunk
                continue
            if i > limit:
                return self._too_large(session, conn)
            body = bytes(buf[:i])
            del buf[:i + 1]
            if body.endswith(b"\r"):
                body = body[:-1]
            if not body.strip():
                continue
            reply, close = session.handle_line(body)
            conn.send(reply)
            if close:
                return "close" if reply.get("ok") else f"closed after {reply.get('code')}"

    def _anticipate(self, session: Session, sock: socket.socket, lead: float) -> None:
        """A periodic client's next request is due at ``last_arrival + interval``: sleep until
        ``lead`` before it, warm the request path (:meth:`Session.warm`), and, if a spin slot
        is free, poll the socket until the request arrives (at most ``2 lead``), so that it
        finds this thread on a CPU with its code and data in the caches.  Any data arriving
        earlier ends the wait at once."""
        assert session.last_arrival is not None and session.interval is not None
        due = session.last_arrival + session.interval
        wait = due - lead - _clock()
        if wait <= 0 or select.select([sock], [], [], wait)[0]:
            return
        with contextlib.suppress(Exception):  # warming is an optimisation, never an error
            session.warm()
        if not self._spin_slots.acquire(blocking=False):
            return
        try:
            end = due + lead
            peek = socket.MSG_PEEK | socket.MSG_DONTWAIT
            while _clock() < end:
                try:
                    sock.recv(1, peek)
                    return  # data (or the end of the stream): the caller's recv takes it
                except BlockingIOError:
                    continue
        except OSError:
            return
        finally:
            self._spin_slots.release()

    def _too_large(self, session: Session, conn: _Connection) -> str:
        log.info("%s: too_large", session.peer)
        conn.send(error_reply(ProtocolError(
            "too_large", f"message longer than {self.settings.max_message_bytes} bytes; "
                         f"closing")))
        return "message too large"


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
