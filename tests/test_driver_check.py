"""``eddy-gym driver-check``: the emulator conforms; a fake device with one broken rule fails that rule.

Every fake is the emulated device (its real plant, real sockets on 127.0.0.1) with one behaviour
changed, so each test shows the check finds that defect, names it, and passes every rule the defect
does not touch.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

pytest.importorskip("cv2")

from eddy_cli.main import main  # noqa: E402
from hardware_bridge.conformance import RULES, DriverCheck, check_driver  # noqa: E402
from hardware_bridge.device_emulator import DeviceServer, EmulatedDevice, LineHandler  # noqa: E402
from hardware_bridge.protocol import ProtocolError, Request, encode  # noqa: E402
from hardware_bridge.transport import DriverAddress, TcpTransport  # noqa: E402

NEEDS = {
    "hello": {"connect"},
    "status": {"hello"},
    "clock": {"status"},
    "malformed": {"status"},
    "overlong": {"status"},
    "arm": {"status"},
    "seq": {"arm"},
    "follow": {"seq", "clock"},
    "limit": {"seq", "clock"},
    "watchdog": {"follow"},
    "trip-zero": {"watchdog"},
    "rearm": {"watchdog"},
    "disarm-zero": {"rearm", "follow"},
    "reconnect": {"watchdog", "trip-zero", "rearm"},
}
"""What each rule needs to have passed (docs/hardware.md's table, in words)."""


def _skipped_after(broken: str) -> set[str]:
    """The rules skipped when ``broken`` fails: those that need it, directly or through another."""
    out: set[str] = set()
    while True:
        more = {r for r, needs in NEEDS.items() if needs & (out | {broken})} - out
        if not more:
            return out
        out |= more


@contextmanager
def _serve(device: EmulatedDevice, server_class: type[DeviceServer] = DeviceServer) -> Iterator[str]:
    device.start()
    server = server_class(device).start()
    try:
        yield f"tcp://127.0.0.1:{server.port}"
    finally:
        server.stop()
        device.stop()


@pytest.fixture()
def emulator() -> Iterator[str]:
    with _serve(EmulatedDevice("5coil")) as url:
        yield url


class _Recording(EmulatedDevice):
    """The emulator, keeping every set request's currents (accepted or refused)."""

    def __init__(self) -> None:
        super().__init__("5coil")
        self.sets: list[tuple[float, ...]] = []

    def _apply(self, req: Request, conn: Any, now: float) -> bytes:
        if req.op == "set" and req.currents is not None:
            self.sets.append(req.currents)
        return super()._apply(req, conn, now)


def _statuses(report: DriverCheck) -> dict[str, str]:
    return {r.rule: r.status for r in report.results}


def test_the_emulator_conforms(emulator: str) -> None:
    lines: list[str] = []
    report = check_driver(emulator, on_result=lambda r: lines.append(r.line()))
    assert [r.rule for r in report.results] == list(RULES)
    assert all(r.status == "PASS" for r in report.results), lines
    assert report.passed and report.ended_safe
    assert lines == [r.line() for r in report.results]  # reported as they ran
    measured = {r.rule: r.measured for r in report.results}
    assert "5 coils, limit 100 A, watchdog 0.25 s" in measured["hello"]
    assert "refused" in measured["limit"]
    waited = float(measured["watchdog"].split("tripped ")[1].split(" s")[0])
    assert 0.25 <= waited <= 0.30


# --------------------------------------------------------------------------- fake devices
class _NoWatchdogField(EmulatedDevice):
    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        if req.op == "hello":
            return self._reply(now, n_coils=self.n, current_limit=self.limit, current_convention="peak")
        return super()._answer(req, conn, now)


class _WrongStatus(EmulatedDevice):
    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        if req.op == "status":
            return self._reply(now, currents=[0.0] * (self.n - 1))
        return super()._answer(req, conn, now)


class _NoArm(EmulatedDevice):
    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        if req.op == "arm" and self.state == "disarmed":
            return self._reply(now)  # answers, but stays disarmed
        return super()._answer(req, conn, now)


class _WrongSeq(EmulatedDevice):
    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        reply = super()._answer(req, conn, now)
        if req.op == "set":
            return self._reply(now, seq=int(req.seq or 0) + 1)
        return reply


class _IgnoresSet(EmulatedDevice):
    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        reply = super()._answer(req, conn, now)
        self.commanded = np.zeros(self.n)
        return reply


class _NoLimit(EmulatedDevice):
    """Accepts a set over the limit and reports the current it was asked for."""

    over = 0.0

    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        if req.op == "set" and req.currents and abs(req.currents[0]) > self.limit and self.state == "armed":
            self.over = abs(req.currents[0])
            self.last_set = now
            return self._reply(now, seq=req.seq, currents=[self.over] + [0.0] * (self.n - 1))
        if req.op == "set":
            self.over = 0.0
        return super()._answer(req, conn, now)

    def _reply(self, now: float, **extra: Any) -> bytes:
        if self.over and "currents" not in extra:
            extra["currents"] = [self.over] + [0.0] * (self.n - 1)
        return super()._reply(now, **extra)


class _LateWatchdog(EmulatedDevice):
    """Announces a 0.25 s watchdog, trips after 0.6 s."""

    def __init__(self) -> None:
        super().__init__("5coil", watchdog_s=0.6)

    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        if req.op == "hello":
            return self._reply(now, n_coils=self.n, current_limit=self.limit, watchdog_s=0.25)
        return super()._answer(req, conn, now)


class _TripKeepsCurrent(EmulatedDevice):
    def _zero(self, state: str, fault: str | None = None) -> None:
        kept = self.commanded.copy()
        super()._zero(state, fault)
        if fault:
            self.commanded = kept


class _NoRearm(EmulatedDevice):
    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        if req.op == "arm" and self.state == "tripped":
            raise ProtocolError("arm refused: tripped")
        return super()._answer(req, conn, now)


class _DisarmKeepsCurrent(EmulatedDevice):
    def _zero(self, state: str, fault: str | None = None) -> None:
        kept = self.commanded.copy()
        super()._zero(state, fault)
        if state == "disarmed":
            self.commanded = kept


class _MinimalSetReply(EmulatedDevice):
    """Answers a set with ok and seq only: no state, currents or time."""

    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        reply = super()._answer(req, conn, now)
        if req.op == "set":
            return encode({"ok": True, "seq": req.seq})
        return reply


class _AnyRequestFeedsTheWatchdog(EmulatedDevice):
    """Resets its watchdog on every request, status polls included: it never trips while polled."""

    def _answer(self, req: Request, conn: Any, now: float) -> bytes:
        reply = super()._answer(req, conn, now)
        self.last_set = now
        return reply


class _FrozenClock(EmulatedDevice):
    """Reports the same device time t in every reply."""

    def _reply(self, now: float, **extra: Any) -> bytes:
        return super()._reply(self.t0 + 1.0, **extra)


class _ClosesOnMalformed(LineHandler):
    def reply_to(self, line: bytes, conn: Any) -> bytes | None:
        return None if not line.lstrip().startswith(b"{") else super().reply_to(line, conn)


class _ClosesOnOverlong(LineHandler):
    def reply_to_overlong(self) -> bytes | None:
        return None


class _MalformedServer(DeviceServer):
    handler_class = _ClosesOnMalformed


class _OverlongServer(DeviceServer):
    handler_class = _ClosesOnOverlong


class _OneClientServer(DeviceServer):
    """Serves its first connection only."""

    def verify_request(self, request: Any, client_address: Any) -> bool:
        first = not getattr(self, "served", False)
        self.served = True
        return first


FAKES: dict[str, tuple[Any, type[DeviceServer]]] = {
    "hello": (lambda: _NoWatchdogField("5coil"), DeviceServer),
    "clock": (lambda: _FrozenClock("5coil"), DeviceServer),
    "status": (lambda: _WrongStatus("5coil"), DeviceServer),
    "malformed": (lambda: EmulatedDevice("5coil"), _MalformedServer),
    "overlong": (lambda: EmulatedDevice("5coil"), _OverlongServer),
    "arm": (lambda: _NoArm("5coil"), DeviceServer),
    "seq": (lambda: _WrongSeq("5coil"), DeviceServer),
    "seq ": (lambda: _MinimalSetReply("5coil"), DeviceServer),  # the same rule, another defect
    "follow": (lambda: _IgnoresSet("5coil"), DeviceServer),
    "limit": (lambda: _NoLimit("5coil"), DeviceServer),
    "watchdog": (_LateWatchdog, DeviceServer),
    "watchdog ": (lambda: _AnyRequestFeedsTheWatchdog("5coil"), DeviceServer),
    "trip-zero": (lambda: _TripKeepsCurrent("5coil"), DeviceServer),
    "rearm": (lambda: _NoRearm("5coil"), DeviceServer),
    "disarm-zero": (lambda: _DisarmKeepsCurrent("5coil"), DeviceServer),
    "reconnect": (lambda: EmulatedDevice("5coil"), _OneClientServer),
}


@pytest.mark.parametrize("broken", list(FAKES))
def test_a_device_with_one_broken_rule_fails_that_rule(broken: str) -> None:
    make, server_class = FAKES[broken]
    broken = broken.strip()
    with _serve(make(), server_class) as url:
        report = check_driver(url)
    got = _statuses(report)
    assert got[broken] == "FAIL", [r.line() for r in report.results]
    needing = _skipped_after(broken)
    for rule, status in got.items():
        if rule != broken:
            assert status == ("SKIP" if rule in needing else "PASS"), (rule, [r.line() for r in report.results])
    assert not report.passed
    # the check still ends disarmed at zero, except where the device serves no second connection (the
    # end cannot be confirmed: the check says so); the device whose disarm keeps the current ends at
    # zero only because the reconnect rule's watchdog trip zeroed it
    assert report.ended_safe == (broken != "reconnect"), report.end


def test_the_fake_watchdog_is_measured_late() -> None:
    with _serve(_LateWatchdog()) as url:
        report = check_driver(url)
    line = next(r for r in report.results if r.rule == "watchdog")
    waited = float(line.measured.split("tripped by ")[1].split(" s")[0])
    assert 0.55 < waited < 0.7, line.line()


def test_limit_is_skipped_on_a_remote_device_unless_asked(emulator: str) -> None:
    port = int(emulator.rsplit(":", 1)[1])
    remote = DriverAddress("tcp", host="10.1.2.3", port=port)  # reached through the local emulator

    def connect(address: DriverAddress) -> TcpTransport:
        return TcpTransport("127.0.0.1", address.port)

    report = check_driver(remote, connect=connect)
    assert _statuses(report)["limit"] == "SKIP" and not report.passed
    assert all(s == "PASS" for rule, s in _statuses(report).items() if rule != "limit")
    report = check_driver(remote, connect=connect, test_limit=True)
    assert _statuses(report)["limit"] == "PASS" and report.passed


def test_commanded_currents_stay_within_current_but_for_one_over_limit_set() -> None:
    device = _Recording()
    with _serve(device) as url:
        report = check_driver(url, current=3.0)
    assert report.passed
    over = [c for c in device.sets if max(map(abs, c)) > 3.0]
    assert over == [(101.0, 0.0, 0.0, 0.0, 0.0)]  # the limit rule's one request, limit + 1 A on coil 0
    assert all(set(map(abs, c)) <= {0.0, 3.0} for c in device.sets if c not in over)
    device = _Recording()
    with _serve(device) as url:
        port = int(url.rsplit(":", 1)[1])
        remote = DriverAddress("tcp", host="10.1.2.3", port=port)
        check_driver(remote, current=3.0, connect=lambda a: TcpTransport("127.0.0.1", a.port))
    assert max(max(map(abs, c)) for c in device.sets) == 3.0  # no over-limit set reached a remote device


def test_an_unreachable_device_fails_connect_and_skips_the_rest() -> None:
    with _serve(EmulatedDevice("5coil")) as url:
        pass  # stopped at once: nothing listens on its port any more
    report = check_driver(url, timeout=0.2)
    got = _statuses(report)
    assert got["connect"] == "FAIL"
    assert all(got[r] == "SKIP" for r in RULES if r != "connect")
    assert not report.ended_safe


def test_cli_prints_one_line_per_rule_and_exits_by_outcome(emulator: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["driver-check", "--driver", emulator]) == 0
    out = capsys.readouterr().out.splitlines()
    rule_lines = [line for line in out if line.split(" ", 1)[0] in ("PASS", "FAIL", "SKIP")]
    assert [line.split(" ")[1].rstrip(":") for line in rule_lines] == list(RULES)
    assert out[-1].endswith("the driver conforms to protocol 1")
    with _serve(_NoRearm("5coil")) as url:
        assert main(["driver-check", "--driver", url]) == 1
    captured = capsys.readouterr()
    assert "FAIL rearm:" in captured.out and "failed: rearm" in captured.err


def test_cli_refuses_a_remote_driver_without_confirmation(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["driver-check", "--driver", "tcp://10.1.2.3:7000"]) == 2  # refused before any connection
    assert "--confirm-hardware" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["driver-check"])
    assert exc.value.code == 2 and "--driver" in capsys.readouterr().err
