"""Python clients of ``rimless serve``.

:class:`ControllerClient` speaks the raw protocol (one request, one reply).
:class:`RemoteController` implements the :class:`rimless.control.base.Controller` protocol with
the controller living in the server, so that

    simulate(config, controller=RemoteController.connect("tcp://127.0.0.1:8765", config))

runs the walk with its controller behind a socket, like the paper's Unity <-> MATLAB link
(Fig. 12), and gives the in-process trajectory exactly (floats cross the wire unchanged).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

import numpy as np

from rimless.control.base import ControlAction
from rimless.params import ParameterError
from rimless.server.protocol import DEFAULT_MAX_MESSAGE_BYTES, ProtocolError, decode_reply, encode
from rimless.status import DIVERGED_NON_FINITE, DIVERGED_RESIDUAL

if TYPE_CHECKING:
    from rimless.params import Config

#: Environment variable read for the token when ``connect`` is not given one.
TOKEN_ENV = "RIMLESS_TOKEN"


class RemoteError(RuntimeError):
    """The server answered ``ok: false`` (``code``, ``message``, ``field`` from the reply) or
    the connection failed (``code`` ``"connection"``).  ``reply`` is the error reply (None when
    there is none), with its other fields (a failed ``step``: ``status``, ``reason``)."""

    def __init__(self, code: str, message: str, field: str | None = None, *,
                 reply: dict[str, Any] | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.field = field
        self.reply = reply


class ConnectError(ParameterError):
    """``RemoteController.connect`` failed: bad URL, no server, refused token or settings.
    A :class:`~rimless.params.ParameterError`, so the CLI reports it as one line, exit 2."""


def parse_url(url: str) -> tuple[str, int]:
    """``tcp://HOST:PORT`` -> ``(host, port)``."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        port = None
        parts = None
    if (parts is None or parts.scheme != "tcp" or not parts.hostname or port is None
            or parts.path not in ("", "/") or parts.query or parts.username):
        raise ConnectError(f"controller_url: expected tcp://HOST:PORT, got {url!r}")
    return parts.hostname, port


class ControllerClient:
    """A blocking client of the raw protocol.

    Parameters
    ----------
    host, port : str, int
    timeout : float
        Seconds to wait for a reply (``reset`` may compile C the first time: give it more).
    """

    def __init__(self, host: str, port: int, *, timeout: float = 30.0,
                 max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES) -> None:
        self.timeout = timeout
        self.max_message_bytes = max_message_bytes
        self._sock = socket.create_connection((host, port), timeout=timeout)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = bytearray()
        self._timeout_set = timeout

    @classmethod
    def from_url(cls, url: str, **kwargs: Any) -> ControllerClient:
        host, port = parse_url(url)
        return cls(host, port, **kwargs)

    # -- raw ---------------------------------------------------------------------------------
    def send_line(self, data: bytes) -> None:
        self._sock.sendall(data)

    def read_line(self, timeout: float | None = None) -> bytes:
        """The next line from the server without its newline (``b""`` at end of stream)."""
        wanted = self.timeout if timeout is None else timeout
        if wanted != self._timeout_set:  # settimeout is a system call: only on change
            self._sock.settimeout(wanted)
            self._timeout_set = wanted
        while True:
            i = self._buf.find(b"\n")
            if i >= 0:
                line = bytes(self._buf[:i])
                del self._buf[:i + 1]
                return line
            if len(self._buf) > self.max_message_bytes:
                raise RemoteError("too_large", "reply longer than the message limit")
            chunk = self._sock.recv(65536)
            if not chunk:
                return b""
            self._buf += chunk

    def request(self, msg: dict[str, Any], *, timeout: float | None = None) -> dict[str, Any]:
        """Send one request and return its reply; ``ok: false`` raises :class:`RemoteError`."""
        try:
            self._sock.sendall(encode(msg))
            line = self.read_line(timeout)
        except OSError as e:  # includes socket.timeout
            raise RemoteError("connection", f"{type(e).__name__}: {e}") from None
        if not line:
            raise RemoteError("connection", "the server closed the connection")
        try:
            reply = decode_reply(line)
        except ProtocolError as e:
            raise RemoteError("bad_reply", e.message) from None
        if not reply["ok"]:
            raise RemoteError(str(reply.get("code")), str(reply.get("message")),
                              reply.get("field"), reply=reply)
        return reply

    # -- ops ---------------------------------------------------------------------------------
    def hello(self, token: str | None = None, client: str | None = None) -> dict[str, Any]:
        msg: dict[str, Any] = {"op": "hello"}
        if token is not None:
            msg["token"] = token
        if client is not None:
            msg["client"] = client
        return self.request(msg)

    def reset(self, controller: str, *, preset: str = "paper-2d",
              settings: dict[str, Any] | None = None, t0: float = 0.0,
              state: Any = None, timeout: float | None = None) -> dict[str, Any]:
        msg: dict[str, Any] = {"op": "reset", "controller": controller, "preset": preset,
                               "set": dict(settings or {}), "t0": float(t0)}
        if state is not None:
            msg["state"] = np.asarray(state, float).tolist()
        return self.request(msg, timeout=timeout)

    def step(self, t: float, state: Any, *, impact: bool = False) -> dict[str, Any]:
        return self.request({"op": "step", "t": float(t),
                             "state": np.asarray(state, float).tolist(), "impact": bool(impact)})

    def close(self) -> None:
        """Send ``close`` (best effort) and close the socket."""
        if self._sock.fileno() < 0:
            return
        try:
            self._sock.sendall(encode({"op": "close"}))
            self.read_line(timeout=1.0)
        except OSError:
            pass
        finally:
            self._sock.close()

    def __enter__(self) -> ControllerClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_replay(path: str | os.PathLike[str], config: Config, recording: Any) -> int:
    """Write a recorded walk for a client in another language (``examples/c_client``).

    ``recording`` is a :class:`rimless.control.RecordingController` after a walk of ``config``
    (its ``t0``, ``x0`` and ``samples``).  The file holds ``N_X n N_U m``, ``RESET`` and the
    reset request (one JSON line, every field of ``config``), and per sample
    ``S t x_1..x_n impact u_1..u_m du_1..du_m`` with the floats in C99 hex (exact).  Returns
    the number of samples."""
    samples = list(recording.samples)
    if not samples:
        raise ValueError("recording: no samples (run a walk with it first)")
    n_x, n_u = len(samples[0][1]), len(samples[0][3])
    reset = encode({"op": "reset", "controller": config.controller, "preset": "paper-2d",
                    "set": _config_settings(config), "t0": float(recording.t0),
                    "state": [float(v) for v in recording.x0]})
    lines = [f"N_X {n_x} N_U {n_u}", "RESET " + reset.decode().rstrip("\n")]
    for t, x, impact, u, du in samples:
        nums = [float(t), *map(float, x)]
        lines.append("S " + " ".join(v.hex() for v in nums) + f" {int(bool(impact))} "
                     + " ".join(float(v).hex() for v in (*u, *du)))
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return len(samples)


def _config_settings(config: Config) -> dict[str, Any]:
    """Every field of ``config`` as ``set`` overrides (the preset then does not matter)."""
    flat = config.flat()
    flat.pop("controller")
    return flat


def _limit_of(reply: dict[str, Any]) -> float | None:
    """The reset reply's ``divergence_residual`` (None: no limit, or a server without it)."""
    lim = reply.get("divergence_residual")
    return None if lim is None else float(lim)


def _first_difference(a: Any, b: Any, path: str = "") -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            d = _first_difference(a.get(k), b.get(k), f"{path}.{k}" if path else k)
            if d is not None:
                return d
        return None
    return None if a == b else path


class RemoteController:
    """A :class:`~rimless.control.base.Controller` whose updates run in ``rimless serve``.

    Build it with :meth:`connect`.  ``name``, ``period`` and ``n_u`` come from the server's reset
    reply.  ``update`` returns the server's ``u`` and ``du`` exactly; ``update_s`` is the
    controller's own update time measured in the server, and ``info["round_trip_s"]`` the wall
    time of the request seen from here.  A failing request raises :class:`RemoteError`, which
    the simulator reports as status ``solver_diverged``, reason "controller raised", with the
    error in ``metadata["detail"]``.

    ``divergence_residual`` is the server's controller's (from the reset reply; None: none), so
    the simulator's sampler ends the walk where the in-process walk ends: a residual above it is
    ``solver_diverged``, reason "optimality residual above the divergence limit", with the
    same detail.  A step the server refuses because its controller returned a non-finite input
    is handed to the sampler as a non-finite input (reason "non-finite input"), as in-process.
    """

    def __init__(self, client: ControllerClient, config: Config, reply: dict[str, Any]) -> None:
        self.client = client
        self.config = config
        self.name: str = reply["controller"]
        self.period = float(reply["period"])
        self.n_u = int(reply["n_u"])
        self.n_x = int(reply["n_x"])
        self.server_config: dict[str, Any] = reply["config"]
        self._settings = _config_settings(config)
        self.divergence_residual = _limit_of(reply)

    @classmethod
    def connect(cls, url: str, config: Config, *, token: str | None = None,
                timeout: float = 30.0, reset_timeout: float = 600.0) -> RemoteController:
        """Connect to ``url`` (``tcp://HOST:PORT``) and build ``config``'s controller there.

        Parameters
        ----------
        url : str
        config : Config
            Every field is sent, so the server's controller is the in-process one.
        token : str, optional
            The server's token; default: the environment variable ``RIMLESS_TOKEN``, if set.
        timeout : float
            Seconds to wait for each ``step`` reply.
        reset_timeout : float
            Seconds to wait for ``reset`` (the first NMPC build compiles C).

        Raises
        ------
        ConnectError
            Bad URL, no server, token refused, or settings refused (the message names them).
        """
        host, port = parse_url(url)
        if token is None:
            token = os.environ.get(TOKEN_ENV) or None
        try:
            client = ControllerClient(host, port, timeout=timeout)
        except OSError as e:
            raise ConnectError(f"controller_url {url}: cannot connect "
                               f"({e.strerror or type(e).__name__})") from None
        try:
            client.hello(token=token, client="rimless.RemoteController")
            reply = client.reset(config.controller, settings=_config_settings(config),
                                 timeout=reset_timeout)
        except RemoteError as e:
            client.close()
            raise ConnectError(f"controller_url {url}: {e.code}: {e.message}") from None
        # The server must run exactly these settings (JSON turns tuples into lists).
        local = json.loads(json.dumps(config.to_dict()))
        diff = _first_difference(local, reply["config"])
        if diff is not None:
            client.close()
            raise ConnectError(f"controller_url {url}: the server's {diff} differs from ours")
        return cls(client, config, reply)

    def reset(self, t0: float, x0: np.ndarray) -> None:
        """Restart the server's controller at ``t0`` in ``x0`` (same settings: not rebuilt).

        Raises
        ------
        ConnectError
            The server refused or the link is down (the walk cannot start).
        """
        try:
            reply = self.client.reset(self.config.controller, settings=self._settings,
                                      t0=float(t0), state=x0)
        except RemoteError as e:
            raise ConnectError(f"controller_url: reset: {e.code}: {e.message}") from None
        self.divergence_residual = _limit_of(reply)

    def update(self, t: float, x: np.ndarray, *, impact: bool = False) -> ControlAction:
        t_start = time.perf_counter()
        try:
            reply = self.client.step(t, x, impact=impact)
        except RemoteError as e:
            if e.reply is None or e.reply.get("reason") != DIVERGED_NON_FINITE:
                raise
            # JSON cannot carry the non-finite input: hand the sampler a non-finite one, and
            # it ends the walk with the in-process status and reason
            nan = [math.nan] * self.n_u
            reply = {"update_us": math.nan, **e.reply, "u": nan, "du": nan}
        round_trip = time.perf_counter() - t_start
        residual = reply.get("residual")
        if residual is None and reply.get("reason") == DIVERGED_RESIDUAL:
            residual = math.inf  # above the limit but not finite: sent as null
        return ControlAction(
            u=np.array(reply["u"], float), du=np.array(reply["du"], float),
            residual=None if residual is None else float(residual),
            update_s=float(reply["update_us"]) * 1e-6 if math.isfinite(reply["update_us"])
            else None,
            info={"round_trip_s": round_trip})

    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> RemoteController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
