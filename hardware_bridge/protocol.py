"""The coil-driver wire protocol: newline-delimited JSON, one request and one reply per line.

Version 1.  Requests (client to device)::

    {"op": "hello", "protocol": 1}
    {"op": "arm"}
    {"op": "disarm"}
    {"op": "status"}
    {"op": "set", "seq": k, "currents": [A, ...]}     # seq increases per connection

Every reply (device to client) is one of::

    {"ok": true, "state": "disarmed" | "armed" | "tripped", "currents": [measured A, ...],
     "t": device seconds, "faults": ["...", ...]}      # hello adds n_coils, current_limit, watchdog_s
    {"ok": false, "error": "..."}

A ``set`` reply may echo ``"seq"``; the client then checks it is the one it sent.

Currents are signed **peak** amplitudes (A) of the in-phase AC drive.  Both sides parse with
the functions here, which never raise on bad input: a malformed line becomes a
:class:`ProtocolError` naming what is wrong (the device answers it with an error reply, the
client treats it as a faulty driver).  JSON's non-standard ``NaN``/``Infinity`` literals,
numbers that do not fit a float, booleans where numbers belong, deep nesting and lines over
:data:`MAX_LINE_BYTES` are all refused.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "PROTOCOL_VERSION",
    "MAX_LINE_BYTES",
    "OPS",
    "STATES",
    "ProtocolError",
    "Request",
    "Reply",
    "parse_request",
    "parse_reply",
    "encode",
    "error_reply",
    "request_line",
    "finite_number",
]

PROTOCOL_VERSION = 1
MAX_LINE_BYTES = 4096
"""Longest line either side accepts (bytes, newline excluded); a set for 100 coils fits easily."""
OPS = ("hello", "arm", "disarm", "status", "set")
STATES = ("disarmed", "armed", "tripped")
MAX_SEQ = 2**53
"""Largest sequence number (exactly representable as a JSON number everywhere)."""
_MAX_COILS = 64


class ProtocolError(ValueError):
    """A line that is not a valid request or reply; the message says what is wrong."""


@dataclass(frozen=True)
class Request:
    """A parsed request: ``op``, and for ``set`` its ``seq`` and ``currents`` (A, peak)."""

    op: str
    seq: int | None = None
    currents: tuple[float, ...] | None = None
    protocol: int | None = None


@dataclass(frozen=True)
class Reply:
    """A parsed successful reply (an error reply is raised as :class:`ProtocolError` by the client)."""

    state: str
    currents: tuple[float, ...]
    t: float
    faults: tuple[str, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)


def _reject_constant(name: str) -> float:
    raise ProtocolError(f"{name} is not a number JSON allows")


def _loads(line: bytes | str) -> Any:
    """JSON from one line, refusing NaN/Infinity, over-long lines and anything Python cannot parse."""
    raw = line.encode("utf-8", "replace") if isinstance(line, str) else bytes(line)
    raw = raw.rstrip(b"\r\n")
    if len(raw) > MAX_LINE_BYTES:
        raise ProtocolError(f"line of {len(raw)} bytes is longer than the {MAX_LINE_BYTES} allowed")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ProtocolError("line is not UTF-8") from None
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except ProtocolError:
        raise
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, int digit limits, nesting
        raise ProtocolError(f"not valid JSON ({exc.__class__.__name__}: {str(exc)[:80]})") from None


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def finite_number(x: Any, what: str) -> float:
    """``x`` as a finite float; :class:`ProtocolError` for booleans, strings, huge or non-finite numbers."""
    return _finite(x, what)


def _finite(x: Any, what: str) -> float:
    if not _is_number(x):
        raise ProtocolError(f"{what} must be a number, got {type(x).__name__}")
    try:
        v = float(x)
    except OverflowError:
        raise ProtocolError(f"{what} is too large") from None
    if not math.isfinite(v):
        raise ProtocolError(f"{what} must be finite, got {v!r}")
    return v


def _currents(value: Any, what: str = "currents") -> tuple[float, ...]:
    if not isinstance(value, list) or not 1 <= len(value) <= _MAX_COILS:
        raise ProtocolError(f"{what} must be a list of 1 to {_MAX_COILS} numbers (A)")
    return tuple(_finite(x, f"{what}[{k}]") for k, x in enumerate(value))


def parse_request(line: bytes | str) -> Request:
    """The request on one line; :class:`ProtocolError` if it is not one (never another exception)."""
    msg = _loads(line)
    if not isinstance(msg, dict):
        raise ProtocolError(f"a request must be a JSON object, got {type(msg).__name__}")
    op = msg.get("op")
    if not isinstance(op, str) or op not in OPS:
        shown = op if isinstance(op, str) and len(op) <= 20 else type(op).__name__
        raise ProtocolError(f"unknown op {shown!r}; allowed: {list(OPS)}")
    if op == "hello":
        version = msg.get("protocol", PROTOCOL_VERSION)
        if not (isinstance(version, int) and not isinstance(version, bool)) or version != PROTOCOL_VERSION:
            raise ProtocolError(f"protocol must be {PROTOCOL_VERSION}, got {str(version)[:20]}")
        return Request("hello", protocol=version)
    if op != "set":
        return Request(op)
    seq = msg.get("seq")
    if not (isinstance(seq, int) and not isinstance(seq, bool)) or not 0 <= seq <= MAX_SEQ:
        raise ProtocolError(f"set needs an integer seq in [0, {MAX_SEQ}], got {str(seq)[:20]}")
    if "currents" not in msg:
        raise ProtocolError("set needs currents (a list of A)")
    return Request("set", seq=seq, currents=_currents(msg["currents"]))


def parse_reply(line: bytes | str, n_coils: int | None = None) -> Reply:
    """The successful reply on one line.

    :param n_coils: the number of measured currents to expect (None: any)
    :raises ProtocolError: an error reply (its message), or a line that is not a valid reply
    """
    msg = _loads(line)
    if not isinstance(msg, dict):
        raise ProtocolError(f"a reply must be a JSON object, got {type(msg).__name__}")
    ok = msg.get("ok")
    if ok is False:
        err = msg.get("error")
        raise ProtocolError(f"driver error: {err[:200] if isinstance(err, str) else 'no message'}")
    if ok is not True:
        raise ProtocolError("a reply needs ok: true or false")
    state = msg.get("state")
    if state not in STATES:
        raise ProtocolError(f"reply state must be one of {list(STATES)}, got {str(state)[:20]!r}")
    currents = _currents(msg.get("currents"), "reply currents")
    if n_coils is not None and len(currents) != n_coils:
        raise ProtocolError(f"reply has {len(currents)} currents, expected {n_coils}")
    t = _finite(msg.get("t"), "reply t")
    faults = msg.get("faults", [])
    if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
        raise ProtocolError("reply faults must be a list of strings")
    extra = {k: v for k, v in msg.items() if k not in ("ok", "state", "currents", "t", "faults")}
    return Reply(state, currents, t, tuple(f[:200] for f in faults), extra)


def encode(message: dict[str, Any]) -> bytes:
    """One protocol line (JSON, no NaN, newline-terminated)."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode("utf-8") + b"\n"


def error_reply(message: str) -> bytes:
    """The line of an error reply."""
    return encode({"ok": False, "error": str(message)[:500]})


def request_line(op: str, seq: int | None = None, currents: Sequence[float] | None = None) -> bytes:
    """The line of a request (``set`` with ``seq`` and ``currents``)."""
    msg: dict[str, Any] = {"op": op}
    if op == "hello":
        msg["protocol"] = PROTOCOL_VERSION
    if op == "set":
        msg["seq"] = int(seq if seq is not None else 0)
        msg["currents"] = [float(c) for c in (currents or ())]
    return encode(msg)
