"""The coil-driver wire protocol: parsing both sides, and fuzzed input on both sides.

The device must answer every line with a valid reply (an error reply for bad input) and never
change its currents except on a valid ``set``; the client must turn every bad reply into a
``DriverError``, never another exception and never a silently accepted wrong value.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware_bridge.device_emulator import EmulatedDevice, _Connection
from hardware_bridge.driver import CoilDriver, DriverError
from hardware_bridge.protocol import (
    MAX_LINE_BYTES,
    ProtocolError,
    encode,
    parse_reply,
    parse_request,
    request_line,
)
from hardware_bridge.transport import TransportError


def test_requests_round_trip() -> None:
    r = parse_request(request_line("set", 7, [1.5, -2.0, 0, 0, 100]))
    assert (r.op, r.seq, r.currents) == ("set", 7, (1.5, -2.0, 0.0, 0.0, 100.0))
    assert parse_request(request_line("hello")).protocol == 1
    for op in ("arm", "disarm", "status"):
        assert parse_request(encode({"op": op})).op == op


@pytest.mark.parametrize(
    "line, words",
    [
        (b'{"op": "set", "seq": 1, "currents": [NaN, 0]}', "JSON allows"),
        (b'{"op": "set", "seq": 1, "currents": [Infinity]}', "JSON allows"),
        (b'{"op": "set", "seq": 1, "currents": [1e999]}', "finite"),
        (b'{"op": "set", "seq": 1, "currents": [true]}', "must be a number"),
        (b'{"op": "set", "seq": "1", "currents": [1]}', "integer seq"),
        (b'{"op": "set", "seq": true, "currents": [1]}', "integer seq"),
        (b'{"op": "set", "seq": 1}', "needs currents"),
        (b'{"op": "set", "seq": 1, "currents": "1,2"}', "list"),
        (b'{"op": "launch"}', "unknown op"),
        (b'{"op": 3}', "unknown op"),
        (b"[1, 2]", "JSON object"),
        (b'{"op": "hello", "protocol": 2}', "protocol must be 1"),
        (b"not json", "not valid JSON"),
        (b"\xff\xfe", "UTF-8"),
        (b"[" * 100000 + b"]" * 100000, "longer than"),
        (b'{"op": "set", "seq": 1, "currents": [' + b"9" * 5000 + b"]}", "longer than"),
    ],
)
def test_bad_requests_name_the_problem(line: bytes, words: str) -> None:
    with pytest.raises(ProtocolError, match=words):
        parse_request(line)


def test_deep_nesting_and_huge_integers_are_protocol_errors() -> None:
    with pytest.raises(ProtocolError):
        parse_request(b"[" * 3000 + b"]" * 3000)
    with pytest.raises(ProtocolError):
        parse_request(b'{"op": "set", "seq": 1, "currents": [' + b"9" * 4000 + b"]}")


def test_reply_parsing() -> None:
    line = encode({"ok": True, "state": "armed", "currents": [1.0, 2.0], "t": 0.5, "faults": [], "seq": 3})
    r = parse_reply(line, 2)
    assert r.state == "armed" and r.currents == (1.0, 2.0) and r.extra == {"seq": 3}
    with pytest.raises(ProtocolError, match="expected 3"):
        parse_reply(line, 3)
    with pytest.raises(ProtocolError, match="driver error: boom"):
        parse_reply(b'{"ok": false, "error": "boom"}')
    with pytest.raises(ProtocolError, match="state"):
        parse_reply(b'{"ok": true, "state": "on", "currents": [1], "t": 0, "faults": []}')


# ---------------------------------------------------------------- fuzzing
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=8), children, max_size=6),
    max_leaves=30,
)
op_like = st.fixed_dictionaries(
    {"op": st.sampled_from(["hello", "arm", "disarm", "status", "set", "SET", ""])},
    optional={
        "seq": st.one_of(st.integers(-5, 2**60), st.floats(), st.booleans(), st.text(max_size=4)),
        "currents": st.one_of(
            st.lists(st.one_of(st.floats(), st.integers(-(10**30), 10**30), st.booleans(), st.none()), max_size=8),
            json_values,
        ),
        "protocol": json_values,
    },
)


def _raw_lines() -> st.SearchStrategy[bytes]:
    as_json = st.one_of(json_values, op_like).map(lambda v: json.dumps(v, allow_nan=True).encode())
    return st.one_of(
        as_json,
        st.binary(max_size=300),
        st.text(max_size=200).map(str.encode),
        st.integers(1, 3).map(
            lambda k: b'{"op": "set", "seq": 5, "currents": [' + b"1," * (MAX_LINE_BYTES // k) + b"1]}"
        ),
    )


@pytest.fixture(scope="module")
def device() -> EmulatedDevice:
    return EmulatedDevice("5coil", "hold")


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(line=_raw_lines())
def test_device_answers_every_line_and_never_sets_a_bad_current(device: EmulatedDevice, line: bytes) -> None:
    conn = _Connection()
    device.handle(b'{"op": "arm"}', conn)
    before = device.commanded.copy()
    reply = json.loads(device.handle(line, conn))
    assert reply["ok"] in (True, False)
    if reply["ok"] is False:
        assert isinstance(reply["error"], str) and reply["error"]
        np.testing.assert_array_equal(device.commanded, before)  # an error never moves a current
    else:
        req = parse_request(line)  # only a valid request can be answered ok
        if req.op == "set":
            assert req.currents is not None
            np.testing.assert_array_equal(device.commanded, np.array(req.currents))
            assert np.all(np.abs(device.commanded) <= device.limit) and np.all(np.isfinite(device.commanded))
        elif req.op == "disarm":
            np.testing.assert_array_equal(device.commanded, 0.0)
        else:
            np.testing.assert_array_equal(device.commanded, before)


class _ScriptedTransport:
    """Answers every request with a given line."""

    description = "scripted"

    def __init__(self, reply: bytes) -> None:
        self.reply = reply

    def write_line(self, data: bytes) -> None:
        pass

    def read_line(self, timeout: float) -> bytes:
        if self.reply == b"<timeout>":
            raise TransportError("no reply")
        return self.reply

    def close(self) -> None:
        pass


reply_like = st.fixed_dictionaries(
    {"ok": st.one_of(st.just(True), json_values)},
    optional={
        "state": st.one_of(st.sampled_from(["armed", "disarmed", "tripped"]), json_values),
        "currents": st.one_of(st.lists(st.one_of(st.floats(), st.integers(), st.booleans()), max_size=7), json_values),
        "t": st.one_of(st.floats(), st.integers(), json_values),
        "faults": st.one_of(st.lists(st.text(max_size=5), max_size=3), json_values),
        "n_coils": st.one_of(st.just(5), json_values),
        "current_limit": st.one_of(st.just(100.0), st.integers(-(10**400), 10**400), st.text(max_size=4), json_values),
        "watchdog_s": st.one_of(st.just(0.25), st.booleans(), st.floats(), json_values),
        "seq": st.one_of(st.just(1), json_values),
    },
)


@settings(max_examples=400, deadline=None)
@given(
    reply=st.one_of(
        reply_like.map(lambda v: json.dumps(v, allow_nan=True).encode()),
        st.binary(max_size=200),
        json_values.map(lambda v: json.dumps(v, allow_nan=True).encode()),
    ),
    op=st.sampled_from(["hello", "status", "set", "arm"]),
)
def test_client_turns_every_bad_reply_into_a_driver_error(reply: bytes, op: str) -> None:
    driver = CoilDriver(_ScriptedTransport(reply), n_coils=5)
    try:
        if op == "hello":
            info = driver.hello()
            assert info.n_coils == 5 and math.isfinite(info.current_limit) and info.current_limit > 0
            assert isinstance(info.watchdog_s, float) and math.isfinite(info.watchdog_s) and info.watchdog_s > 0
        elif op == "set":
            r = driver.set(np.zeros(5))
            assert r.state == "armed" and not r.faults
        elif op == "arm":
            assert driver.arm().state == "armed"
        else:
            r = driver.status()
        if op != "hello":
            r = driver.last
            assert r is not None and len(r.currents) == 5 and all(math.isfinite(c) for c in r.currents)
    except DriverError as exc:
        assert str(exc)


def test_client_timeout_is_a_driver_error() -> None:
    with pytest.raises(DriverError, match="no reply"):
        CoilDriver(_ScriptedTransport(b"<timeout>"), 5).status()


def test_client_refuses_to_send_non_finite_currents() -> None:
    driver = CoilDriver(_ScriptedTransport(b""), 5)
    with pytest.raises(DriverError, match="refusing"):
        driver.set([0, 0, math.nan, 0, 0])
    with pytest.raises(DriverError, match="refusing"):
        driver.set([0, 0, 0])


def test_hello_refuses_strings_booleans_and_huge_numbers() -> None:
    base = {"ok": True, "state": "disarmed", "currents": [0.0] * 5, "t": 0.0, "faults": [], "n_coils": 5}
    for limit, watchdog in (("100", 0.25), (100.0, True), (10**400, 0.25), (100.0, -1.0)):
        reply = json.dumps({**base, "current_limit": limit, "watchdog_s": watchdog}).encode()
        with pytest.raises(DriverError, match="hello"):
            CoilDriver(_ScriptedTransport(reply), 5).hello()


def test_a_set_reply_for_another_seq_is_refused() -> None:
    reply = json.dumps({"ok": True, "state": "armed", "currents": [0.0] * 5, "t": 0.0, "faults": [], "seq": 7}).encode()
    with pytest.raises(DriverError, match="seq 7, not 1"):
        CoilDriver(_ScriptedTransport(reply), 5).set(np.zeros(5))


def test_a_late_reply_is_never_read_as_the_next_answer() -> None:
    """After a timeout the client drops what arrives late, so the reply it reads is the one it asked for."""
    import socket
    import threading

    from hardware_bridge.transport import TcpTransport

    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]

    def device() -> None:
        conn, _ = srv.accept()
        f = conn.makefile("rb")
        f.readline()  # status 1: answered too late
        time.sleep(0.3)
        conn.sendall(encode({"ok": True, "state": "tripped", "currents": [9.0] * 5, "t": 1.0, "faults": ["late"]}))
        f.readline()  # status 2: answered at once
        conn.sendall(encode({"ok": True, "state": "disarmed", "currents": [0.0] * 5, "t": 2.0, "faults": []}))
        time.sleep(0.5)
        conn.close()

    th = threading.Thread(target=device, daemon=True)
    th.start()
    d = CoilDriver(TcpTransport("127.0.0.1", port), 5, timeout=0.1)
    with pytest.raises(DriverError, match="did not reply"):
        d.status()
    time.sleep(0.4)  # the late reply is in the socket now
    r = d.status()
    assert r.state == "disarmed" and r.t == 2.0
    d.close()
    th.join(2)
    srv.close()
