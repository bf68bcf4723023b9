"""``rimless serve``: the controllers behind a TCP socket (the paper's Unity <-> MATLAB link).

In the paper Unity simulated the robot and sent its state to MATLAB, which returned the input every
control period (Fig. 12).  This server plays MATLAB's part for any simulator or robot that can
write a line of JSON to a socket (protocol: :mod:`rimless.server.protocol`, ``docs/protocol.md``).

Each connection owns one controller, built from ``make_config(preset, set)`` exactly as an
in-process walk builds it, so a walk through the server equals the in-process walk.  Building (and
for NMPC the first C compilation, cached on disk) runs on one worker thread, so the event loop keeps
serving the other connections; CasADi model construction is serialised on that thread.  A ``step``
runs inline on the event loop, which keeps the round trip short for controllers that update in
microseconds; when the running mean of a connection's update time exceeds :data:`SLOW_UPDATE_S`
its updates move to a worker pool, so a slow controller (``nmpc-ipopt``) cannot stall the others.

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
import signal
import socket
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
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

#: When the running mean of a connection's update time exceeds this [s], its updates move off the
#: event loop (and come back below half of it).
SLOW_UPDATE_S = 0.002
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
        self.slow = False
        self.update_mean = 0.0  # running mean of the update's wall time [s]
        self.messages = 0

    async def handle_line(self, line: bytes) -> tuple[dict[str, Any], bool]:
        """Reply to one line; the flag says whether to close the connection after it."""
        self.messages += 1
        op = mid = None
        try:
            msg = decode_line(line)
            op, mid = msg["op"], message_id(msg)
            req = parse_request(msg)
            reply, close = await self._dispatch(req)
        except ProtocolError as e:
            log.info("%s: %s: %s", self.peer, e.code, e.message)
            return error_reply(e, op if isinstance(op, str) else None, mid), \
                e.code == "unauthorized"
        if mid is not None:
            reply["id"] = mid
        return reply, close

    async def _dispatch(self, req: Request) -> tuple[dict[str, Any], bool]:
        if isinstance(req, Hello):
            return self._hello(req), False
        if isinstance(req, Close):
            return {"ok": True, "op": "close"}, True
        if not self.authenticated:
            raise ProtocolError("unauthorized", "this server needs a token: send "
                                                "{\"op\": \"hello\", \"token\": ...} first",
                                "token")
        if isinstance(req, Reset):
            return await self._reset(req), False
        assert isinstance(req, Step)
        return await self._step(req), False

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

    async def _reset(self, req: Reset) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        try:
            config = make_config(req.preset, {**req.set, "controller": req.controller})
        except ParameterError as e:
            raise ProtocolError("bad_parameter", str(e), _field_of(str(e))) from None
        if config != self.config or self.controller is None:
            self.config = self.model = self.controller = None
            self.started = self.slow = False
            self.update_mean = 0.0
            try:
                model, controller = await loop.run_in_executor(self.server.build_pool, _build,
                                                               config)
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
        model, controller = self.model, self.controller
        self.started = False
        if req.state is not None:
            x0 = self._state(req.state)
            try:
                await loop.run_in_executor(self.server.build_pool, controller.reset, req.t0, x0)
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

    async def _step(self, req: Step) -> dict[str, Any]:
        if not self.started:
            raise ProtocolError("not_ready", "step: send a 'reset' with a 'state' first")
        x = self._state(req.state)
        controller = self.controller
        try:
            t_start = time.perf_counter()
            if self.slow:
                act = await asyncio.get_running_loop().run_in_executor(
                    self.server.update_pool, _update, controller, req.t, x, req.impact)
            else:
                act = controller.update(req.t, x, impact=req.impact)
            wall = time.perf_counter() - t_start
            # A running mean, so that one late update (load, a page fault) does not move a
            # fast controller off the event loop; hysteresis so that it does not flap.
            self.update_mean += 0.1 * (wall - self.update_mean)
            if self.update_mean > SLOW_UPDATE_S:
                self.slow = True
            elif self.update_mean < 0.5 * SLOW_UPDATE_S:
                self.slow = False
            n_u = controller.n_u
            u = np.asarray(act.u, float).reshape(n_u).tolist()
            du = np.asarray(act.du, float).reshape(n_u).tolist()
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


def _update(controller: Any, t: float, x: np.ndarray, impact: bool) -> Any:
    return controller.update(t, x, impact=impact)


# ---------------------------------------------------------------------------------------------
class ControllerServer:
    """The asyncio server.  ``await start()``, then ``await stop()`` (or :func:`serve`)."""

    def __init__(self, settings: ServerSettings) -> None:
        self.settings = settings
        self.controllers = available_controllers()
        self.build_pool = ThreadPoolExecutor(1, thread_name_prefix="rimless-build")
        self.update_pool = ThreadPoolExecutor(2, thread_name_prefix="rimless-update")
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task] = set()
        self._closing = False
        self.address: tuple[str, int] | None = None

    @property
    def url(self) -> str:
        assert self.address is not None
        host, port = self.address
        return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"

    async def start(self) -> None:
        s = self.settings
        try:
            self._server = await asyncio.start_server(self._connection, s.host, s.port,
                                                      limit=s.max_message_bytes)
        except OSError as e:
            raise ServerConfigError(f"port {s.port}: cannot listen on {s.host!r} "
                                    f"({e.strerror or e})") from None
        sockname = self._server.sockets[0].getsockname()
        self.address = (sockname[0], sockname[1])

    async def stop(self) -> None:
        """Stop listening, tell every connection ``shutting_down``, close it, free the pools."""
        self._closing = True
        if self._server is not None:
            self._server.close()
        for task in list(self._tasks):
            task.cancel()
        if self._tasks:
            await asyncio.wait(list(self._tasks), timeout=5.0)
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 5.0)
        self.build_pool.shutdown(wait=False, cancel_futures=True)
        self.update_pool.shutdown(wait=False, cancel_futures=True)

    async def _send(self, writer: asyncio.StreamWriter, reply: dict[str, Any]) -> None:
        try:
            data = encode(reply)
        except (TypeError, ValueError) as e:  # a reply that is not plain JSON is a bug
            log.warning("reply to %s not encodable: %s", reply.get("op"), e)
            data = encode(error_reply(ProtocolError(
                "server_error", f"the reply could not be encoded: {type(e).__name__}: {e}"),
                reply.get("op")))
        writer.write(data)
        async with asyncio.timeout(_SEND_TIMEOUT_S):
            await writer.drain()

    async def _connection(self, reader: asyncio.StreamReader,
                          writer: asyncio.StreamWriter) -> None:
        # Every exit path returns normally: a task that ends in an exception (even a
        # cancellation) makes asyncio print a traceback.
        task = asyncio.current_task()
        peername = writer.get_extra_info("peername")
        peer = f"{peername[0]}:{peername[1]}" if isinstance(peername, tuple) else str(peername)
        sock = writer.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self._closing or len(self._tasks) >= self.settings.max_connections:
            code = "shutting_down" if self._closing else "busy"
            log.info("%s: refused (%s)", peer, code)
            err = ProtocolError(code, "the server is stopping" if self._closing else
                                f"the server already has {self.settings.max_connections} "
                                f"connections; try again later")
            with contextlib.suppress(Exception):
                await self._send(writer, error_reply(err))
            await self._close(writer)
            return
        assert task is not None
        self._tasks.add(task)
        session = Session(self, peer)
        reason = "closed by client"
        log.info("%s: connected", peer)
        try:
            reason = await self._serve_session(session, reader, writer)
        except asyncio.CancelledError:
            reason = "server shutting down"
            with contextlib.suppress(Exception):
                writer.write(encode(error_reply(ProtocolError("shutting_down",
                                                              "the server is stopping"))))
        except (ConnectionError, TimeoutError, OSError) as e:
            reason = f"connection lost ({type(e).__name__})"
        except Exception as e:  # a bug: one line, and the other connections go on
            reason = f"server error ({type(e).__name__}: {e})"
            log.warning("%s: %s", peer, reason)
        finally:
            self._tasks.discard(task)
            await self._close(writer)
        log.info("%s: disconnected after %d messages: %s", peer, session.messages, reason)

    async def _serve_session(self, session: Session, reader: asyncio.StreamReader,
                             writer: asyncio.StreamWriter) -> str:
        s = self.settings
        while True:
            try:
                async with asyncio.timeout(s.idle_timeout):
                    line = await reader.readline()
            except TimeoutError:
                err = ProtocolError("timeout", f"nothing received for {s.idle_timeout:g} s; "
                                               f"closing")
                await self._send(writer, error_reply(err))
                return "idle timeout"
            except ValueError:  # the line exceeds the stream limit
                err = ProtocolError("too_large", f"message longer than {s.max_message_bytes} "
                                                 f"bytes; closing")
                log.info("%s: too_large", session.peer)
                await self._send(writer, error_reply(err))
                return "message too large"
            if not line:
                return "closed by client"
            if not line.endswith(b"\n"):
                err = ProtocolError("truncated", "the connection ended inside a message "
                                                 "(every message ends with a newline)")
                with contextlib.suppress(Exception):
                    await self._send(writer, error_reply(err))
                return "truncated message"
            body = line[:-1]
            if body.endswith(b"\r"):
                body = body[:-1]
            if not body.strip():
                continue
            reply, close = await session.handle_line(body)
            await self._send(writer, reply)
            if close:
                return "close" if reply.get("ok") else f"closed after {reply.get('code')}"

    @staticmethod
    async def _close(writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(Exception):
            writer.close()
            async with asyncio.timeout(2.0):
                await writer.wait_closed()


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
        log.info("stopping: closing %d connections", len(server._tasks))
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
