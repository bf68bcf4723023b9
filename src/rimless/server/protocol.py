"""The controller-service wire protocol: newline-delimited JSON, validated field by field.

One message is one JSON object on one line (UTF-8, ended by ``\\n``).  Requests carry ``op``, one
of ``hello``, ``reset``, ``step``, ``close``; every reply carries ``ok`` (true or false) and the
``op`` it answers.  An error reply carries ``code`` (one of :data:`ERROR_CODES`), ``message`` (one
line that names the bad field and what is allowed) and, when one field is at fault, ``field``.
``docs/protocol.md`` is the reference with a transcript.

Versions: within one :data:`PROTOCOL_VERSION` replies may gain fields (a client ignores the
fields it does not know; a reply field added later is optional for a client to read); the
version changes when a request changes or a field's meaning does.

Input is data only: JSON is parsed with the standard library (flat messages such as ``step`` by
orjson under the same rules, :func:`parse_json`), numbers must be finite (``NaN``,
``Infinity`` and overflowing literals such as ``1e999`` are refused, integers must fit in 64
bits), duplicate keys are refused, and every op accepts only the fields it documents.  Floats
are written with ``repr`` (shortest round-trip form), so float64 values cross the wire exactly.
Nothing is ever deserialised into objects other than dicts, lists, strings, numbers, booleans
and null.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any

PROTOCOL_VERSION = 1
DEFAULT_MAX_MESSAGE_BYTES = 65536
OPS = ("hello", "reset", "step", "close")

#: Error codes and when they are sent.  The connection is closed after those marked (closed).
ERROR_CODES: dict[str, str] = {
    "bad_json": "the line is not one UTF-8 JSON value with finite numbers and unique keys",
    "bad_message": "the JSON value is not an object with a string 'op'",
    "unknown_op": "'op' is not hello, reset, step or close",
    "unknown_field": "the message has a field this op does not accept",
    "bad_field": "a field has the wrong type, length or value",
    "bad_parameter": "a controller setting in 'preset', 'controller' or 'set' is not allowed",
    "not_ready": "'step' before a 'reset' with a 'state'",
    "unauthorized": "the server needs a token: missing or wrong token in 'hello' (closed)",
    "controller_failed": "the controller raised or returned a non-finite input",
    "too_large": "the line is longer than the server's maximum message size (closed)",
    "truncated": "the connection ended inside a line (closed)",
    "timeout": "nothing received for the idle timeout (closed)",
    "busy": "the server has its maximum number of connections (closed)",
    "shutting_down": "the server is stopping (closed)",
    "server_error": "an unexpected error in the server; the message says what",
}

_INT64 = 2**63 - 1
_MAX_ID_CHARS = 128
_MAX_STR_CHARS = 256
_MAX_SET_ITEMS = 256
_MAX_LIST_ITEMS = 64


class ProtocolError(Exception):
    """A request the server refuses.  ``code`` is a key of :data:`ERROR_CODES`; ``extra``
    holds further fields of the error reply (a failed ``step``: the sample's ``status`` and
    ``reason``)."""

    def __init__(self, code: str, message: str, field: str | None = None, *,
                 extra: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.field = field
        self.extra = extra


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a finite number")


def _parse_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text[:40]} overflows a float64")
    return value


def _parse_int(text: str) -> int:
    value = int(text)  # raises beyond Python's digit limit (4300 digits)
    if abs(value) > _INT64:
        raise ValueError(f"integer {text[:40]}... does not fit in 64 bits")
    return value


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k[:40]!r}")
        out[k] = v
    return out


# Built once: json.loads/dumps with options build a new decoder/encoder per call.
_DECODER = json.JSONDecoder(parse_constant=_reject_constant, parse_float=_parse_float,
                            parse_int=_parse_int, object_pairs_hook=_unique_keys)
_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"))


try:  # a compiled codec for the messages of every control period (optional: same results)
    import orjson as _orjson
except ImportError:  # pragma: no cover - orjson is a dependency; stdlib json suffices
    _orjson = None

#: An integer literal of 19 digits or more (not a fraction's digits, not a float's integer part):
#: maybe beyond 64 bits, which orjson would read as a float
_LONG_DIGITS = re.compile(rb"(?<![0-9.])[0-9]{19,}(?![0-9.eE])")


def _fast_loads(line: bytes) -> dict[str, Any] | None:
    """A flat message (an object of numbers, booleans, nulls, plain strings and lists of
    numbers: every step request and reply) decoded by orjson, or None when this path cannot
    vouch for the strict rules and :func:`parse_json` must decide.

    orjson itself refuses invalid UTF-8, NaN, Infinity and numbers that overflow a float64;
    what it does not check is checked here: integers beyond 64 bits (an integer literal of 19
    digits or more sends the line to the strict parser), and duplicate keys (every quote of the
    line must be a delimiter of a key or of a string value of the decoded object: a duplicate
    key, an escaped quote or a string in a list leaves more quotes than that).
    """
    if _orjson is None or _LONG_DIGITS.search(line) is not None:
        return None
    try:
        msg = _orjson.loads(line)
    except _orjson.JSONDecodeError:
        return None
    if type(msg) is not dict:
        return None
    quotes = 0
    for v in msg.values():
        quotes += 2
        tv = type(v)
        if tv is float or tv is bool or v is None:
            continue
        if tv is int:
            if -_INT64 <= v <= _INT64:
                continue
            return None
        if tv is str:
            quotes += 2
            continue
        if tv is list:
            for item in v:
                ti = type(item)
                if not (ti is float or (ti is int and -_INT64 <= item <= _INT64)):
                    return None
            continue
        return None
    return msg if line.count(b'"') == quotes else None


def parse_json(line: bytes) -> Any:
    """One line (without its newline) as a JSON value: UTF-8, finite numbers, integers within
    64 bits, unique keys.

    Raises
    ------
    ProtocolError
        ``bad_json``.
    """
    msg = _fast_loads(line)
    if msg is not None:
        return msg
    try:
        return _DECODER.decode(line.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ProtocolError("bad_json", f"message is not UTF-8 (byte {e.start})") from None
    except RecursionError:
        raise ProtocolError("bad_json", "message is nested too deeply") from None
    except ValueError as e:  # JSONDecodeError is a ValueError, as are the hooks' refusals
        raise ProtocolError("bad_json", f"message is not valid JSON: {_one_line(e)}") from None


def decode_line(line: bytes) -> dict[str, Any]:
    """Parse one request line (without its newline) into a dict with a string ``op``.

    Raises
    ------
    ProtocolError
        ``bad_json`` or ``bad_message``.
    """
    msg = parse_json(line)
    if not isinstance(msg, dict):
        raise ProtocolError("bad_message", f"message must be a JSON object, got "
                                           f"{_json_type(msg)}")
    op = msg.get("op")
    if not isinstance(op, str):
        raise ProtocolError("bad_message", "op: required, a string (hello, reset, step or close)",
                            "op")
    return msg


def decode_reply(line: bytes) -> dict[str, Any]:
    """Parse one reply line: a JSON object with a boolean ``ok`` (client side)."""
    msg = parse_json(line)
    if not isinstance(msg, dict) or not isinstance(msg.get("ok"), bool):
        raise ProtocolError("bad_message", "reply must be a JSON object with a boolean 'ok'")
    return msg


def encode(msg: dict[str, Any]) -> bytes:
    """One message as a JSON line; non-finite floats are a bug and raise ``ValueError``.

    A flat message (numbers, booleans, nulls, strings, lists of those) of finite floats is
    written by orjson, any other by the standard library; both write a float in its shortest
    form that reads back to the same float64."""
    if _orjson is not None and _flat_finite(msg):
        try:
            return _orjson.dumps(msg) + b"\n"
        except (TypeError, _orjson.JSONEncodeError):  # an integer beyond 64 bits...
            pass
    return _ENCODER.encode(msg).encode() + b"\n"


def _flat_finite(msg: dict[str, Any]) -> bool:
    isfinite = math.isfinite
    for v in msg.values():
        tv = type(v)
        if tv is float:
            if not isfinite(v):
                return False
        elif tv is list:
            for item in v:
                ti = type(item)
                if ti is float:
                    if not isfinite(item):
                        return False
                elif not (ti is int or ti is str or ti is bool or item is None):
                    return False
        elif not (tv is str or tv is int or tv is bool or v is None):
            return False
    return True


def error_reply(err: ProtocolError, op: str | None = None,
                msg_id: Any = None) -> dict[str, Any]:
    out: dict[str, Any] = {"ok": False, "op": op, "code": err.code, "message": err.message}
    if err.field is not None:
        out["field"] = err.field
    if err.extra:
        out.update(err.extra)
    if msg_id is not None:
        out["id"] = msg_id
    return out


# ---------------------------------------------------------------------------------------------
# Requests
@dataclass(frozen=True, kw_only=True)
class Hello:
    token: str | None = None
    client: str | None = None
    id: Any = None


@dataclass(frozen=True, kw_only=True)
class Reset:
    controller: str
    preset: str = "paper-2d"
    set: dict[str, Any]
    t0: float = 0.0
    state: list[float] | None = None  # None: build and describe only, do not start
    id: Any = None


@dataclass(frozen=True, kw_only=True)
class Step:
    t: float
    state: list[float]
    impact: bool = False
    id: Any = None


@dataclass(frozen=True, kw_only=True)
class Close:
    id: Any = None


Request = Hello | Reset | Step | Close

_FIELDS = {
    "hello": {"op", "id", "token", "client"},
    "reset": {"op", "id", "controller", "preset", "set", "t0", "state"},
    "step": {"op", "id", "t", "state", "impact"},
    "close": {"op", "id"},
}


def message_id(msg: dict[str, Any]) -> Any:
    """The request's ``id`` if it is a short string or an integer (echoed in the reply)."""
    v = msg.get("id")
    if isinstance(v, bool):
        return None
    if isinstance(v, int) or (isinstance(v, str) and len(v) <= _MAX_ID_CHARS):
        return v
    return None


def parse_request(msg: dict[str, Any]) -> Request:
    """Check a decoded message against its op's fields and build the request.

    ``state`` lengths are checked later, against the controller's model.

    Raises
    ------
    ProtocolError
        ``unknown_op``, ``unknown_field`` or ``bad_field``.
    """
    op = msg["op"]
    allowed = _FIELDS.get(op)
    if allowed is None:
        raise ProtocolError("unknown_op", f"op: {op[:40]!r} is not one of {', '.join(OPS)}",
                            "op")
    extra = sorted(set(msg) - allowed)
    if extra:
        raise ProtocolError("unknown_field", f"{extra[0][:40]}: not a field of '{op}' (allowed: "
                                             f"{', '.join(sorted(allowed))})", extra[0][:40])
    if "id" in msg and message_id(msg) is None:
        raise ProtocolError("bad_field", f"id: expected an integer or a string of at most "
                                         f"{_MAX_ID_CHARS} characters", "id")
    mid = msg.get("id")
    if op == "hello":
        return Hello(token=_opt_str(msg, "token"), client=_opt_str(msg, "client"), id=mid)
    if op == "close":
        return Close(id=mid)
    if op == "step":
        return Step(t=_number(msg, "t"), state=_numbers(msg, "state"),
                    impact=_bool(msg, "impact", False), id=mid)
    controller = _str(msg, "controller")
    preset = _str(msg, "preset") if "preset" in msg else "paper-2d"
    overrides = _settings(msg.get("set", {}))
    t0 = _number(msg, "t0") if "t0" in msg else 0.0
    state = _numbers(msg, "state") if "state" in msg else None
    return Reset(controller=controller, preset=preset, set=overrides, t0=t0, state=state,
                 id=mid)


# ---------------------------------------------------------------------------------------------
def _json_type(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int | float):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "a list"
    return "an object"


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())[:200]


def _number(msg: dict[str, Any], name: str) -> float:
    if name not in msg:
        raise ProtocolError("bad_field", f"{name}: required, a finite number", name)
    v = msg[name]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ProtocolError("bad_field", f"{name}: expected a finite number, got {_json_type(v)}",
                            name)
    return float(v)  # ints are within 64 bits (decode_line), so this is finite


def _numbers(msg: dict[str, Any], name: str) -> list[float]:
    if name not in msg:
        raise ProtocolError("bad_field", f"{name}: required, a list of finite numbers", name)
    v = msg[name]
    if not isinstance(v, list) or len(v) > _MAX_LIST_ITEMS:
        raise ProtocolError("bad_field", f"{name}: expected a list of finite numbers, got "
                                         f"{_json_type(v)}", name)
    out = []
    for i, item in enumerate(v):
        if isinstance(item, bool) or not isinstance(item, int | float):
            raise ProtocolError("bad_field", f"{name}[{i}]: expected a finite number, got "
                                             f"{_json_type(item)}", name)
        out.append(float(item))
    return out


def _bool(msg: dict[str, Any], name: str, default: bool) -> bool:
    v = msg.get(name, default)
    if not isinstance(v, bool):
        raise ProtocolError("bad_field", f"{name}: expected true or false, got {_json_type(v)}",
                            name)
    return v


def _str(msg: dict[str, Any], name: str) -> str:
    if name not in msg:
        raise ProtocolError("bad_field", f"{name}: required, a string", name)
    v = msg[name]
    if not isinstance(v, str) or len(v) > _MAX_STR_CHARS:
        raise ProtocolError("bad_field", f"{name}: expected a string of at most "
                                         f"{_MAX_STR_CHARS} characters, got {_json_type(v)}",
                            name)
    return v


def _opt_str(msg: dict[str, Any], name: str) -> str | None:
    return _str(msg, name) if name in msg else None


def _settings(v: Any) -> dict[str, Any]:
    """``set``: {NAME: VALUE} with VALUE a number, string, boolean, null or a list of those."""
    if not isinstance(v, dict):
        raise ProtocolError("bad_field", f"set: expected an object of NAME: VALUE, got "
                                         f"{_json_type(v)}", "set")
    if len(v) > _MAX_SET_ITEMS:
        raise ProtocolError("bad_field", f"set: at most {_MAX_SET_ITEMS} settings", "set")
    for key, value in v.items():
        name = f"set.{key[:40]}"
        if key in ("controller", "preset"):
            raise ProtocolError("bad_field", f"{name}: give '{key}' as a field of 'reset', not "
                                             f"in 'set'", name)
        items = value if isinstance(value, list) else [value]
        if isinstance(value, list) and len(value) > _MAX_LIST_ITEMS:
            raise ProtocolError("bad_field", f"{name}: list too long", name)
        for item in items:
            if isinstance(item, dict | list) or (isinstance(item, str)
                                                 and len(item) > _MAX_STR_CHARS):
                raise ProtocolError("bad_field", f"{name}: expected a number, string, boolean, "
                                                 f"null or a list of those", name)
    return dict(v)
