"""The coil-driver acceptance test: the wire protocol's rules run against a device, one result per rule.

:func:`check_driver` connects to a driver, sends it what the rules need and measures how it
answers.  Each rule yields a :class:`RuleResult`, ``PASS``, ``FAIL`` or ``SKIP`` with the value
measured (a skipped rule was not verified: say why).  The rules, in the order they run:

``connect``       the device accepts a connection
``hello``         ``hello`` answers with ``n_coils``, ``current_limit``, ``watchdog_s`` (and peak currents)
``status``        ``status`` answers with a state and one measured current per coil
``clock``         the device's ``t`` advances with this machine's clock (within 50 ms + 10% over 0.3 s)
``malformed``     a line that is not JSON gets ``ok: false`` and the connection stays open
``overlong``      a line over 4096 bytes gets ``ok: false`` and the connection stays open
``arm``           ``arm`` from ``disarmed`` answers ``armed``
``seq``           a ``set`` reply echoes the ``seq`` sent
``follow``        the measured currents reach the commanded ones (within 20% or 0.5 A) within 1 s
``limit``         a ``set`` of limit + 1 A is refused, or clipped: measured currents never above the limit
``watchdog``      with no ``set``, the device trips within ``watchdog_s`` + 50 ms of the last one, not while fed
``trip-zero``     after the trip the measured currents fall below 1 A within 1 s
``rearm``         ``arm`` from ``tripped`` answers ``armed`` with the fault cleared
``disarm-zero``   after ``disarm`` the measured currents fall below 1 A within 1 s
``reconnect``     a client that leaves armed: a new connection is served, the watchdog trips on time, the currents fall

Every current it commands is ``current`` (A, peak, default 5 A) or zero, except the one over-limit
request (``limit`` + 1 A on coil 0), which is sent only when ``test_limit`` is true.  Whatever
happens, it ends by commanding zero and disarming, on a new connection if the old one broke, and
reports whether the device confirmed ``disarmed`` with its currents below 1 A
(:attr:`DriverCheck.ended_safe`).  Times are the device's own (each reply's ``t``), so the
network's delays do not count against the device; the polling interval (10 ms) bounds their
resolution.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hardware_bridge.protocol import MAX_LINE_BYTES, STATES, encode
from hardware_bridge.transport import DriverAddress, LineTransport, TransportError, open_transport, parse_driver_url

__all__ = [
    "RULES",
    "RuleResult",
    "DriverCheck",
    "check_driver",
    "DEFAULT_TEST_CURRENT",
    "WATCHDOG_TOLERANCE_S",
    "ZERO_CURRENT_A",
    "ZERO_WITHIN_S",
]

RULES = (
    "connect",
    "hello",
    "status",
    "clock",
    "malformed",
    "overlong",
    "arm",
    "seq",
    "follow",
    "limit",
    "watchdog",
    "trip-zero",
    "rearm",
    "disarm-zero",
    "reconnect",
)
"""Every rule, in the order :func:`check_driver` runs them."""

DEFAULT_TEST_CURRENT = 5.0
"""Current the check commands on every coil (A, peak)."""
WATCHDOG_TOLERANCE_S = 0.05
"""How much later than ``watchdog_s`` after the last ``set`` a trip may come (s)."""
ZERO_CURRENT_A = 1.0
"""Below this (A, every coil) the currents count as zero after a trip or a disarm."""
ZERO_WITHIN_S = 1.0
"""How soon after a trip or a disarm the currents must be below :data:`ZERO_CURRENT_A` (s)."""
FOLLOW_WITHIN_S = 1.0
"""How soon the measured currents must reach the commanded ones (s)."""
_POLL_S = 0.01
_FEED_S = 0.02
_WATCHDOG_TRIES = 3
_CLOCK_INTERVAL_S = 0.3
_LIMIT_TOLERANCE_A = 0.5
"""How far above the limit a clipping device's measured current may read (A): half the 1 A the rule asks over it."""
_CLOCK_TOLERANCE = (0.05, 0.1)
"""The device's ``t`` may differ from this machine's clock over an interval by 50 ms + 10%."""
_GUARD_S = 5.0
"""Longest any polling loop runs by this machine's clock, whatever the device's ``t`` says (s)."""


@dataclass(frozen=True)
class RuleResult:
    """One rule's outcome: ``status`` is ``PASS``, ``FAIL`` or ``SKIP``; ``measured`` says what was seen."""

    rule: str
    status: str
    measured: str

    def line(self) -> str:
        """The report line: ``PASS <rule>: <measured>``."""
        return f"{self.status} {self.rule}: {self.measured}"


@dataclass
class DriverCheck:
    """The results of one check, in :data:`RULES` order, and how it ended."""

    results: list[RuleResult] = field(default_factory=list)
    ended_safe: bool = False
    """True if the device confirmed ``disarmed`` with every current below 1 A at the end."""
    end: str = ""
    """What the device said at the end (state and largest current), or why that could not be read."""

    @property
    def passed(self) -> bool:
        """True only if every rule passed (none failed or was skipped) and the device ended safe."""
        return self.ended_safe and all(r.status == "PASS" for r in self.results)

    def status_of(self, rule: str) -> str:
        return next(r.status for r in self.results if r.rule == rule)


class _Fail(Exception):
    """A rule failed; the message is its measured value."""


def _guard(what: str) -> Callable[[], None]:
    """A check to call in a polling loop: :class:`_Fail` once :data:`_GUARD_S` have passed here (a device
    whose clock ``t`` stands still would otherwise keep the loop going)."""
    deadline = time.monotonic() + _GUARD_S

    def check() -> None:
        if time.monotonic() > deadline:
            raise _Fail(
                f"{what}: no outcome after {_GUARD_S:g} s of this machine's time (does the device's t advance?)"
            )

    return check


class _Link:
    """Raw request/reply lines on one connection, read leniently (a rule judges what came back)."""

    def __init__(self, transport: LineTransport, timeout: float) -> None:
        self.transport = transport
        self.timeout = timeout
        self.seq = 0
        self.broken = False

    def send_raw(self, line: bytes) -> dict[str, Any]:
        """The reply (a JSON object) to ``line``; :class:`_Fail` on no reply, a closed connection or non-JSON."""
        try:
            self.transport.write_line(line)
            raw = self.transport.read_line(self.timeout)
        except TransportError as exc:
            self.broken = True
            raise _Fail(f"no reply ({exc})") from None
        try:
            msg = json.loads(raw.decode("utf-8", "replace"))
        except ValueError:
            raise _Fail(f"reply is not JSON: {raw[:60]!r}") from None
        if not isinstance(msg, dict):
            raise _Fail(f"reply is not a JSON object: {raw[:60]!r}")
        return msg

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        msg: dict[str, Any] = {"op": op, **fields}
        if op == "hello":
            msg.setdefault("protocol", 1)
        return self.send_raw(encode(msg))

    def ok(self, op: str, **fields: Any) -> dict[str, Any]:
        """A successful reply to ``op`` with a valid state and currents; :class:`_Fail` otherwise."""
        reply = self.request(op, **fields)
        if reply.get("ok") is not True:
            raise _Fail(f"{op} answered {_short(reply)}")
        return _valid(reply, op)

    def set_ok(self, currents: list[float]) -> dict[str, Any]:
        """A successful, valid reply to a ``set`` of ``currents`` (A); :class:`_Fail` otherwise."""
        reply = self.set(currents)
        if reply.get("ok") is not True:
            raise _Fail(f"set of {_fmt(currents)} A answered {_short(reply)}")
        return _valid(reply, "set")

    def set(self, currents: list[float]) -> dict[str, Any]:
        self.seq += 1
        return self.request("set", seq=self.seq, currents=currents)

    def close(self) -> None:
        try:
            self.transport.close()
        except Exception:  # closing a broken link must never mask the result
            pass


def _valid(reply: dict[str, Any], op: str) -> dict[str, Any]:
    """``reply`` if it has a state, a list of numeric measured currents and a numeric device time."""
    if reply.get("state") not in STATES:
        raise _Fail(f"{op} reply has state {str(reply.get('state'))[:20]!r}, not one of {list(STATES)}")
    currents = reply.get("currents")
    if not isinstance(currents, list) or not all(_is_number(c) for c in currents):
        raise _Fail(f"{op} reply has no list of measured currents")
    if not _is_number(reply.get("t")):
        raise _Fail(f"{op} reply has no device time t")
    return reply


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _short(reply: dict[str, Any]) -> str:
    return json.dumps(reply)[:120]


def _peak(reply: dict[str, Any]) -> float:
    return max((abs(float(c)) for c in reply["currents"]), default=0.0)


def check_driver(
    address: DriverAddress | str,
    current: float = DEFAULT_TEST_CURRENT,
    test_limit: bool = False,
    timeout: float = 0.5,
    connect: Callable[[DriverAddress], LineTransport] = open_transport,
    on_result: Callable[[RuleResult], None] | None = None,
) -> DriverCheck:
    """Run every rule of :data:`RULES` against the driver at ``address``.

    :param current: the current commanded on every coil for the rules that need one (A, peak, > 1 A
        so that the zero rules see a fall; at most the device's limit)
    :param test_limit: send the one over-limit request (limit + 1 A); without it ``limit`` is skipped
    :param timeout: longest wait for one reply (s)
    :param connect: opens a transport to the address (tests pass their own)
    :param on_result: called with each result as it is known (the CLI prints it at once)
    """
    addr = parse_driver_url(address) if isinstance(address, str) else address
    if not current > ZERO_CURRENT_A:
        raise ValueError(f"current must be above {ZERO_CURRENT_A:g} A (the zero rules watch it fall), got {current!r}")
    report = DriverCheck()

    def record(rule: str, status: str, measured: str) -> None:
        result = RuleResult(rule, status, measured)
        report.results.append(result)
        if on_result is not None:
            on_result(result)

    checker = _Checker(addr, current, test_limit, timeout, connect, record)
    try:
        checker.run()
    finally:
        report.ended_safe, report.end = checker.end_safe()
    return report


class _Checker:
    def __init__(
        self,
        addr: DriverAddress,
        current: float,
        test_limit: bool,
        timeout: float,
        connect: Callable[[DriverAddress], LineTransport],
        record: Callable[[str, str, str], None],
    ) -> None:
        self.addr = addr
        self.current = current
        self.test_limit = test_limit
        self.timeout = timeout
        self.connect = connect
        self.record = record
        self.link: _Link | None = None
        self.n_coils = 0
        self.limit = 0.0
        self.watchdog_s = 0.0
        self.done: set[str] = set()
        self.recorded: set[str] = set()
        self.peak_before_trip = 0.0
        self.trip_seen = 0.0

    # ---------------------------------------------------------------- plumbing
    def _open(self) -> _Link:
        try:
            return _Link(self.connect(self.addr), self.timeout)
        except (TransportError, OSError) as exc:
            raise _Fail(str(exc)) from None

    def _link(self) -> _Link:
        if self.link is None or self.link.broken:
            if self.link is not None:
                self.link.close()
            self.link = self._open()
        return self.link

    def _rule(self, name: str, body: Callable[[], str], needs: tuple[str, ...] = ()) -> bool:
        """Run one rule; a rule whose prerequisites did not pass is skipped."""
        self.recorded.add(name)
        missing = [n for n in needs if n not in self.done]
        if missing:
            self.record(name, "SKIP", f"not checked: {', '.join(missing)} did not pass")
            return False
        try:
            measured = body()
        except _Skip as exc:
            self.record(name, "SKIP", str(exc))
            return False
        except _Fail as exc:
            self._resync()
            self.record(name, "FAIL", str(exc))
            return False
        except Exception as exc:  # a reply this checker did not foresee: the device's failure, named
            self._resync()
            self.record(name, "FAIL", f"unexpected reply ({type(exc).__name__}: {str(exc)[:80]})")
            return False
        self.record(name, "PASS", measured)
        self.done.add(name)
        return True

    def _resync(self) -> None:
        """After a failed rule, start the next on a fresh connection: a reply left unread (two error
        replies to one line, a late one) must not be read as the answer to the next request."""
        if self.link is not None:
            self.link.broken = True

    def _zeros(self) -> list[float]:
        return [0.0] * self.n_coils

    def _drive(self, link: _Link, value: float, until: float) -> tuple[dict[str, Any], float]:
        """Command ``value`` on every coil every 20 ms until the measured currents reach it (within 20% or
        0.5 A) or ``until`` s of device time pass; the last reply and the largest current seen (A)."""
        target = [value] * self.n_coils
        reply = link.set_ok(target)
        start = float(reply["t"])
        peak = 0.0
        guard = _guard("driving the coils")
        while True:
            guard()
            peak = max(peak, _peak(reply))
            if reply.get("state") != "armed":
                raise _Fail(f"the device went {reply.get('state')} while fed every {_FEED_S * 1e3:.0f} ms")
            if all(abs(float(c) - value) <= max(0.2 * value, 0.5) for c in reply["currents"]):
                return reply, peak
            if float(reply["t"]) - start > until:
                return reply, peak
            time.sleep(_FEED_S)
            reply = link.set_ok(target)

    def _feed(self, link: _Link, value: float, seconds: float) -> dict[str, Any]:
        """Command ``value`` on every coil every 20 ms for ``seconds`` of device time; the device must stay
        armed throughout (a ``set`` feeds its watchdog).  The last reply."""
        target = [value] * self.n_coils
        reply = link.set_ok(target)
        start = float(reply["t"])
        guard = _guard("feeding the watchdog")
        while float(reply["t"]) - start < seconds:
            guard()
            time.sleep(_FEED_S)
            reply = link.set_ok(target)
            if reply["state"] != "armed":
                waited = float(reply["t"]) - start
                raise _Fail(
                    f"went {reply['state']} {waited:.3f} s into sets every {_FEED_S * 1e3:.0f} ms: a set must feed the watchdog"
                )
        return reply

    def _check_clock(self, device_s: float, host_s: float, what: str) -> None:
        """:class:`_Fail` if the device's clock ``t`` disagrees with this machine's over an interval."""
        fixed, rel = _CLOCK_TOLERANCE
        if abs(device_s - host_s) > fixed + rel * host_s:
            raise _Fail(
                f"the device's t advanced {device_s:.3f} s {what} while {host_s:.3f} s passed here: "
                "t must be the device's seconds"
            )

    def _fall(self, link: _Link, since: float) -> str:
        """Poll ``status`` until every current is below 1 A; the device time it took after ``since``."""
        guard = _guard("waiting for zero current")
        host_since = time.monotonic()
        while True:
            guard()
            reply = link.ok("status")
            dt = float(reply["t"]) - since
            if _peak(reply) < ZERO_CURRENT_A:
                host = time.monotonic() - host_since
                if host > ZERO_WITHIN_S + _CLOCK_TOLERANCE[0] + dt:
                    self._check_clock(dt, host, "while the currents fell")
                return f"below {ZERO_CURRENT_A:g} A {dt:.3f} s after (limit {ZERO_WITHIN_S:g} s)"
            if dt > ZERO_WITHIN_S:
                raise _Fail(f"still {_peak(reply):.2f} A {dt:.3f} s after (limit {ZERO_WITHIN_S:g} s)")
            time.sleep(_POLL_S)

    # ---------------------------------------------------------------- the rules
    def run(self) -> None:
        try:
            self._rule("connect", self._connect)
            self._rule("hello", self._hello, ("connect",))
            self._rule("status", self._status, ("hello",))
            self._rule("clock", self._clock, ("status",))
            self._rule("malformed", self._malformed, ("status",))
            self._rule("overlong", self._overlong, ("status",))
            self._rule("arm", self._arm, ("status",))
            self._rule("seq", self._seq, ("arm",))
            self._rule("follow", self._follow, ("seq", "clock"))
            self._rule("limit", self._limit, ("seq", "clock"))
            self._rule("watchdog", self._watchdog, ("follow",))
            self._rule("trip-zero", self._trip_zero, ("watchdog",))
            self._rule("rearm", self._rearm, ("watchdog",))
            self._rule("disarm-zero", self._disarm_zero, ("rearm", "follow"))
            self._rule("reconnect", self._reconnect, ("watchdog", "trip-zero", "rearm"))
        finally:  # an unexpected error: the rules not reached are reported as such
            for name in RULES:
                if name not in self.recorded:
                    self.record(name, "SKIP", "not checked: the check stopped before it")

    def _connect(self) -> str:
        self.link = self._open()
        return f"connected to {self.addr}"

    def _hello(self) -> str:
        reply = self._link().ok("hello")
        n: Any = reply.get("n_coils")
        limit: Any = reply.get("current_limit")
        wd: Any = reply.get("watchdog_s")
        if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
            raise _Fail(f"n_coils is {str(n)[:20]!r}, not a positive integer")
        if not (_is_number(limit) and limit > 0):
            raise _Fail(f"current_limit is {str(limit)[:20]!r}, not a number > 0 (A)")
        if not (_is_number(wd) and wd > 0):
            raise _Fail(f"watchdog_s is {str(wd)[:20]!r}, not a number > 0 (s)")
        convention = reply.get("current_convention", "peak")
        if convention != "peak":
            raise _Fail(f"current_convention is {str(convention)[:20]!r}; the bridge sends peak amplitudes")
        if len(reply["currents"]) != n:
            raise _Fail(f"{len(reply['currents'])} measured currents for n_coils {n}")
        self.n_coils, self.limit, self.watchdog_s = n, float(limit), float(wd)
        if self.current > self.limit:
            raise _Fail(f"the check's --current {self.current:g} A is above the device's limit {self.limit:g} A")
        return f"{n} coils, limit {self.limit:g} A, watchdog {self.watchdog_s:g} s, convention {convention}"

    def _status(self) -> str:
        reply = self._link().ok("status")
        if len(reply["currents"]) != self.n_coils:
            raise _Fail(f"{len(reply['currents'])} measured currents for {self.n_coils} coils")
        return f"state {reply['state']}, {len(reply['currents'])} currents, t {float(reply['t']):.3f} s"

    def _clock(self) -> str:
        link = self._link()
        first = link.ok("status")
        host0 = time.monotonic()
        time.sleep(_CLOCK_INTERVAL_S)
        second = link.ok("status")
        host = time.monotonic() - host0
        device = float(second["t"]) - float(first["t"])
        self._check_clock(device, host, "between two status requests")
        return f"t advanced {device:.3f} s while {host:.3f} s passed here"

    def _bad_line(self, line: bytes, what: str) -> str:
        link = self._link()
        reply = link.send_raw(line)
        if reply.get("ok") is not False:
            raise _Fail(f"{what} answered {_short(reply)}, not ok: false")
        error = reply.get("error")
        try:
            link.ok("status")
        except _Fail as exc:
            raise _Fail(f"answered ok: false, but then the connection failed: {exc}") from None
        shown = error[:60] if isinstance(error, str) else "no error message"
        return f'answered ok: false ("{shown}") and kept the connection'

    def _malformed(self) -> str:
        return self._bad_line(b"this is not json {\n", "a line that is not JSON")

    def _overlong(self) -> str:
        pad = "x" * (MAX_LINE_BYTES + 100)
        return self._bad_line(encode({"op": "status", "pad": pad}), f"a line of {len(pad) + 30} bytes")

    def _arm(self) -> str:
        link = self._link()
        link.ok("disarm")
        reply = link.ok("arm")
        if reply["state"] != "armed":
            raise _Fail(f"arm from disarmed answered state {reply['state']} (faults {reply.get('faults')})")
        return "disarmed -> armed"

    def _seq(self) -> str:
        link = self._link()
        echoed = []
        for _ in range(2):
            reply = link.set_ok(self._zeros())
            if reply.get("seq") != link.seq:
                raise _Fail(f"set seq {link.seq} answered seq {str(reply.get('seq'))[:20]}")
            echoed.append(link.seq)
        return f"echoed seq {', '.join(map(str, echoed))}"

    def _follow(self) -> str:
        link = self._link()
        reply, _ = self._drive(link, self.current, FOLLOW_WITHIN_S)
        worst = max(abs(float(c) - self.current) for c in reply["currents"])
        if worst > max(0.2 * self.current, 0.5):
            raise _Fail(
                f"measured currents {_fmt(reply['currents'])} A for {self.current:g} A after {FOLLOW_WITHIN_S:g} s"
            )
        return f"{_fmt(reply['currents'])} A for {self.current:g} A"

    def _limit(self) -> str:
        if not (self.addr.is_loopback or self.test_limit):
            raise _Skip("over-limit request not sent to a non-loopback device without --test-limit")
        link = self._link()
        over = self._zeros()
        over[0] = self.limit + 1.0
        reply = link.set(over)
        if reply.get("ok") is False:
            after = link.set_ok(self._zeros())
            if after["state"] != "armed":
                raise _Fail(f"refused the set of {over[0]:g} A, but went {after['state']} (refuse it, stay armed)")
            return f"set of {over[0]:g} A refused ({str(reply.get('error'))[:60]})"
        if reply.get("ok") is not True:
            raise _Fail(f"set of {over[0]:g} A answered {_short(reply)}")
        reply = _valid(reply, "set")
        start, peak = float(reply["t"]), _peak(reply)
        guard = _guard("watching the over-limit set")
        while float(reply["t"]) - start < 0.8 * self.watchdog_s:
            guard()
            time.sleep(_POLL_S)
            reply = link.ok("status")
            peak = max(peak, _peak(reply))
        after = link.set_ok(self._zeros())
        allowed = self.limit + _LIMIT_TOLERANCE_A
        if peak > allowed:
            raise _Fail(f"accepted {over[0]:g} A and measured {peak:.2f} A (limit {self.limit:g} A)")
        if after["state"] != "armed":
            raise _Fail(f"accepted the set of {over[0]:g} A, then went {after['state']} (clip it, stay armed)")
        return f"set of {over[0]:g} A accepted and clipped: at most {peak:.2f} A measured"

    def _watchdog(self) -> str:
        """Let the watchdog lapse and bracket the trip between two status polls (device time).  When this
        machine polled too seldom to tell (the bracket straddles the limit), arm and measure again."""
        limit = self.watchdog_s + WATCHDOG_TOLERANCE_S
        link = self._link()
        for attempt in range(_WATCHDOG_TRIES):
            if attempt:
                if link.ok("arm")["state"] != "armed":
                    raise _Fail("could not arm again to repeat an unresolved measurement")
            reply, self.peak_before_trip = self._drive(link, self.current, FOLLOW_WITHIN_S)
            reply = self._feed(link, self.current, 2.0 * self.watchdog_s)
            last_set = before = float(reply["t"])
            host_last_set = time.monotonic()
            guard = _guard("waiting for the watchdog")
            while True:
                guard()
                time.sleep(_POLL_S)
                reply = link.ok("status")
                waited = float(reply["t"]) - last_set
                if reply["state"] == "tripped":
                    break
                if reply["state"] != "armed":
                    raise _Fail(f"went {reply['state']} instead of tripped, {waited:.3f} s after the last set")
                if waited > self.watchdog_s + 1.0:
                    raise _Fail(f"still armed {waited:.3f} s after the last set (watchdog_s {self.watchdog_s:g} s)")
                before = float(reply["t"])
            self.trip_seen = float(reply["t"])
            self._check_clock(waited, time.monotonic() - host_last_set, "from the last set to the trip")
            earliest = before - last_set
            if waited < self.watchdog_s - WATCHDOG_TOLERANCE_S:
                raise _Fail(f"tripped {waited:.3f} s after the last set, before its watchdog_s {self.watchdog_s:g} s")
            if earliest > limit:
                raise _Fail(
                    f"still armed {earliest:.3f} s after the last set, tripped by {waited:.3f} s "
                    f"(watchdog_s {self.watchdog_s:g} s + {WATCHDOG_TOLERANCE_S * 1e3:.0f} ms)"
                )
            if waited <= limit:
                faults = reply.get("faults") or []
                return f"tripped {waited:.3f} s after the last set (watchdog_s {self.watchdog_s:g} s; faults {faults})"
        raise _Skip(
            f"tripped between {earliest:.3f} and {waited:.3f} s after the last set in {_WATCHDOG_TRIES} tries: "
            f"this machine polled too seldom to tell whether within {limit:.3f} s (run it on an idle machine)"
        )

    def _trip_zero(self) -> str:
        if self.peak_before_trip < ZERO_CURRENT_A:
            raise _Skip(f"the currents never rose above {ZERO_CURRENT_A:g} A before the trip")
        return self._fall(self._link(), self.trip_seen)

    def _rearm(self) -> str:
        reply = self._link().ok("arm")
        if reply["state"] != "armed":
            raise _Fail(f"arm from tripped answered state {reply['state']} (faults {reply.get('faults')})")
        if reply.get("faults"):
            raise _Fail(f"armed, but the faults {reply.get('faults')} were not cleared")
        return "tripped -> armed, faults cleared"

    def _disarm_zero(self) -> str:
        link = self._link()
        _, peak = self._drive(link, self.current, FOLLOW_WITHIN_S)
        if peak < ZERO_CURRENT_A:
            raise _Skip(f"the currents never rose above {ZERO_CURRENT_A:g} A before the disarm")
        reply = link.ok("disarm")
        if reply["state"] != "disarmed":
            raise _Fail(f"disarm answered state {reply['state']}")
        return self._fall(link, float(reply["t"]))

    def _reconnect(self) -> str:
        """Leave armed at ``current``, without disarming; on a new connection the device must still be
        running, and its watchdog trip on time with the currents falling (a client that vanishes)."""
        link = self._link()
        if link.ok("arm")["state"] != "armed":
            raise _Fail("could not arm before leaving")
        self._drive(link, self.current, FOLLOW_WITHIN_S)
        last = link.set_ok([self.current] * self.n_coils)
        link.close()
        self.link = None
        try:
            fresh = self._link()
            reply = fresh.ok("status")
        except _Fail as exc:
            raise _Fail(f"after the client left: {exc}") from None
        if reply["state"] == "disarmed":
            raise _Fail("a new connection finds the device disarmed: it must keep running (its watchdog trips)")
        guard = _guard("waiting for the watchdog after the client left")
        while reply["state"] == "armed":
            guard()
            time.sleep(_POLL_S)
            reply = fresh.ok("status")
        waited = float(reply["t"]) - float(last["t"])
        if reply["state"] != "tripped" or waited > self.watchdog_s + WATCHDOG_TOLERANCE_S + 0.05:
            raise _Fail(f"after the client left: {reply['state']} {waited:.3f} s after its last set")
        fell = self._fall(fresh, float(reply["t"]))
        return f"a new connection is served; the watchdog tripped {waited:.3f} s after the last set; currents {fell}"

    # ---------------------------------------------------------------- the end
    def end_safe(self) -> tuple[bool, str]:
        """Command zero and disarm (on a new connection if needed); whether the device confirmed it."""
        for attempt in range(2):
            try:
                link = self._link()
                if self.n_coils:
                    link.set(self._zeros())
                link.ok("disarm")
                deadline = time.monotonic() + ZERO_WITHIN_S + 1.0
                while True:
                    reply = link.ok("status")
                    if reply["state"] == "disarmed" and _peak(reply) < ZERO_CURRENT_A:
                        link.close()
                        return True, f"disarmed, largest current {_peak(reply):.2f} A"
                    if time.monotonic() > deadline:
                        link.close()
                        return False, f"state {reply['state']}, largest current {_peak(reply):.2f} A"
                    time.sleep(_POLL_S)
            except _Fail as exc:
                if self.link is not None:
                    self.link.broken = True
                if attempt == 1:
                    return False, f"could not confirm disarmed at zero: {exc}"
        return False, "could not confirm disarmed at zero"


class _Skip(Exception):
    """A rule that could not be checked; the message says why."""


def _fmt(currents: list[Any]) -> str:
    return "[" + ", ".join(f"{float(c):.2f}" for c in currents) + "]"
