"""The emulated coil driver over real loopback sockets: protocol, watchdog, trips, re-arming, serial path."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from hardware_bridge.device_emulator import DeviceServer, EmulatedDevice
from hardware_bridge.driver import CoilDriver, DriverError
from hardware_bridge.protocol import parse_reply, request_line
from hardware_bridge.transport import SerialTransport, TcpTransport, parse_driver_url


@pytest.fixture()
def server():
    device = EmulatedDevice("5coil", "hold", watchdog_s=0.25).start()
    srv = DeviceServer(device).start()
    yield srv
    srv.stop()
    device.stop()


def _client(srv: DeviceServer) -> CoilDriver:
    return CoilDriver(TcpTransport("127.0.0.1", srv.port), 5, timeout=1.0)


def _drive(driver: CoilDriver, currents: list[float], seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        driver.set(currents)
        time.sleep(1 / 30)


def test_hello_reports_the_device(server: DeviceServer) -> None:
    info = _client(server).hello()
    assert (info.n_coils, info.current_limit, info.watchdog_s) == (5, 100.0, 0.25)
    assert info.extra["current_convention"] == "peak"


def test_set_needs_arm_and_increasing_seq(server: DeviceServer) -> None:
    t = TcpTransport("127.0.0.1", server.port)

    def call(line: bytes) -> dict:
        t.write_line(line)
        return json.loads(t.read_line(1.0))

    assert "disarmed" in call(request_line("set", 1, [1, 0, 0, 0, 0]))["error"]
    assert call(request_line("arm"))["state"] == "armed"
    assert call(request_line("set", 5, [1, 0, 0, 0, 0]))["ok"] is True
    r = call(request_line("set", 5, [2, 0, 0, 0, 0]))
    assert r["ok"] is False and "does not increase" in r["error"]
    r = call(request_line("set", 6, [101, 0, 0, 0, 0]))
    assert r["ok"] is False and "exceed" in r["error"]
    r = call(request_line("set", 7, [1, 0, 0]))
    assert r["ok"] is False and "5 coils" in r["error"]
    np.testing.assert_array_equal(server.device.commanded, [1, 0, 0, 0, 0])  # the bad sets changed nothing
    t.close()


def test_silent_armed_client_trips_and_the_currents_ramp_down(server: DeviceServer) -> None:
    d = _client(server)
    d.arm()
    _drive(d, [80.0, -60.0, 80.0, 80.0, -30.0], 0.6)
    assert np.max(np.abs(d.last.currents)) > 30.0
    t_quiet = time.monotonic()
    tripped_at = None
    while time.monotonic() - t_quiet < 2.0:
        r = d.status()  # status does not feed the watchdog
        if r.state == "tripped" and tripped_at is None:
            tripped_at = time.monotonic()
            assert any("watchdog" in f for f in r.faults)
        if tripped_at is not None and np.max(np.abs(r.currents)) < 1.0:
            break
        time.sleep(0.01)
    assert tripped_at is not None
    assert 0.2 <= tripped_at - t_quiet <= 0.4
    assert np.max(np.abs(r.currents)) < 1.0 and time.monotonic() - tripped_at < 1.0
    with pytest.raises(DriverError, match="tripped"):
        d.set([0, 0, 0, 0, 0])
    # re-arming from a new connection clears the trip; seq starts again per connection
    d2 = _client(server)
    assert d2.arm().faults == ()
    assert d2.set([10, 0, 0, 0, 0]).state == "armed" and d2.seq == 1


def test_disarm_brings_the_currents_below_1_A_within_1_s(server: DeviceServer) -> None:
    d = _client(server)
    d.arm()
    _drive(d, [100.0, 0.0, 100.0, 0.0, 0.0], 0.5)
    t0 = time.monotonic()
    assert d.disarm().state == "disarmed"
    while np.max(np.abs(d.status().currents)) >= 1.0:
        assert time.monotonic() - t0 < 1.0
        time.sleep(0.01)


def test_the_device_serves_successive_connections_and_survives_long_lines(server: DeviceServer) -> None:
    for _ in range(3):
        s = socket.create_connection(("127.0.0.1", server.port), timeout=2.0)
        s.sendall(b"x" * 100_000 + b"\n" + request_line("status"))
        f = s.makefile("rb")
        first, second = parse_reply_or_error(f.readline()), parse_reply(f.readline(), 5)
        assert "longer than" in first and second.state in ("disarmed", "armed", "tripped")
        s.close()
    assert server.device.counters.connections >= 3


def parse_reply_or_error(line: bytes) -> str:
    return json.loads(line)["error"]


def test_client_notices_a_closed_connection(server: DeviceServer) -> None:
    d = _client(server)
    d.hello()
    server.stop()
    with pytest.raises(DriverError):
        for _ in range(3):
            d.status()
            time.sleep(0.05)


def test_serial_path_reaches_the_device() -> None:
    """The serial transport (pyserial) against the emulator, through pyserial's socket:// port handler."""
    device = EmulatedDevice("5coil", "hold").start()
    srv = DeviceServer(device).start()
    try:
        address = parse_driver_url(f"serial://socket://127.0.0.1:{srv.port}?baud=115200")
        assert address.is_loopback
        d = CoilDriver(SerialTransport(address.serial_port, address.baud), 5, timeout=1.0)
        assert d.hello().n_coils == 5
        d.arm()
        assert d.set([5.0, 0, 0, 0, 0]).state == "armed"
        assert d.disarm().state == "disarmed"
        d.close()
    finally:
        srv.stop()
        device.stop()


def test_driver_urls() -> None:
    assert parse_driver_url("tcp://127.0.0.1:5000").is_loopback
    assert not parse_driver_url("tcp://192.168.1.20:5000").is_loopback
    assert not parse_driver_url("serial:///dev/ttyUSB0?baud=115200").is_loopback
    for bad in ("udp://x:1", "tcp://host", "serial://?baud=1", "serial:///dev/tty?baud=x", "serial:///dev/tty?speed=9"):
        with pytest.raises(ValueError, match="driver URL"):
            parse_driver_url(bad)
