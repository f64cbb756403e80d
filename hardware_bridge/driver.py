"""The coil-driver client: hello, arm, disarm, status and set over a line transport.

Each request waits for its reply within ``timeout`` (s).  After a timeout, whatever arrives
late is discarded before the next request, so a late reply is never read as the answer to a
later one; a ``set`` reply that echoes ``seq`` must echo the one just sent.  Anything other than a valid
successful reply (a timeout, a closed connection, an error reply, a malformed line, a reply
for another number of coils, or a device that reports ``tripped`` or faults while we drive it)
raises :class:`DriverError`: the runner treats every one of them as a faulty driver and stops.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hardware_bridge.protocol import ProtocolError, Reply, finite_number, parse_reply, request_line
from hardware_bridge.transport import LineTransport, TransportError

__all__ = ["CoilDriver", "DriverError", "DeviceInfo"]


class DriverError(RuntimeError):
    """The driver failed or answered badly; the message is one line for the operator."""


@dataclass(frozen=True)
class DeviceInfo:
    """What ``hello`` told us: coils, current limit (A, peak), watchdog period (s) and any extra keys."""

    n_coils: int
    current_limit: float
    watchdog_s: float
    extra: dict[str, object]


class CoilDriver:
    """A client of one coil driver.

    :param transport: a connected :class:`~hardware_bridge.transport.LineTransport`
    :param n_coils: the coils the system has; a device reporting another number is refused
    :param timeout: longest wait for a reply (s)
    """

    def __init__(self, transport: LineTransport, n_coils: int, timeout: float = 0.25) -> None:
        self.transport = transport
        self.n_coils = int(n_coils)
        self.timeout = float(timeout)
        self.seq = 0
        self.last: Reply | None = None
        self.info: DeviceInfo | None = None
        self._stale = False

    def _call(self, line: bytes, what: str) -> Reply:
        try:
            if self._stale:  # a reply we gave up on may still arrive: drop it
                self.transport.drain()
                self._stale = False
            self.transport.write_line(line)
            raw = self.transport.read_line(self.timeout)
            reply = parse_reply(raw, self.n_coils)
        except TransportError as exc:
            self._stale = True
            raise DriverError(str(exc)) from None
        except ProtocolError as exc:
            raise DriverError(f"{what}: {exc}") from None
        self.last = reply
        return reply

    def hello(self) -> DeviceInfo:
        """Ask the device what it is; refuses one with another coil count or a bad description."""
        reply = self._call(request_line("hello"), "hello")
        ex = reply.extra
        if any(k not in ex for k in ("n_coils", "current_limit", "watchdog_s")):
            raise DriverError("hello: the reply lacks n_coils, current_limit or watchdog_s")
        n = ex["n_coils"]
        try:
            limit = finite_number(ex["current_limit"], "current_limit")
            watchdog = finite_number(ex["watchdog_s"], "watchdog_s")
        except ProtocolError as exc:
            raise DriverError(f"hello: {exc}") from None
        if isinstance(n, bool) or not isinstance(n, int) or n != self.n_coils:
            raise DriverError(f"hello: the device has {str(n)[:20]} coils, the system {self.n_coils}")
        if not (limit > 0 and watchdog > 0):
            raise DriverError(f"hello: current_limit {limit!r} and watchdog_s {watchdog!r} must be > 0")
        convention = ex.get("current_convention", "peak")
        if convention != "peak":
            raise DriverError(f"hello: the device takes {convention!r} currents; this bridge sends peak amplitudes")
        extra = {k: v for k, v in ex.items() if k not in ("n_coils", "current_limit", "watchdog_s")}
        self.info = DeviceInfo(n, limit, watchdog, extra)
        return self.info

    def status(self) -> Reply:
        return self._call(request_line("status"), "status")

    def arm(self) -> Reply:
        reply = self._call(request_line("arm"), "arm")
        if reply.state != "armed":
            raise DriverError(f"arm: the device stayed {reply.state} (faults: {', '.join(reply.faults) or 'none'})")
        return reply

    def disarm(self) -> Reply:
        return self._call(request_line("disarm"), "disarm")

    def set(self, currents: Sequence[float] | NDArray[np.float64], require_armed: bool = True) -> Reply:
        """Command currents (A, peak, already checked by the safety layer); returns the reply.

        :raises DriverError: also when ``require_armed`` and the device is not armed or reports faults
        """
        c = np.asarray(currents, dtype=float).reshape(-1)
        if c.shape != (self.n_coils,) or not np.all(np.isfinite(c)):
            raise DriverError(f"set: refusing to send currents {c.tolist()} (need {self.n_coils} finite values)")
        self.seq += 1
        reply = self._call(request_line("set", self.seq, c.tolist()), "set")
        echo = reply.extra.get("seq", self.seq)
        if echo != self.seq:
            raise DriverError(f"set: the reply is for seq {str(echo)[:20]}, not {self.seq}")
        if require_armed and (reply.state != "armed" or reply.faults):
            why = ", ".join(reply.faults) or "no fault given"
            raise DriverError(f"the driver is {reply.state} ({why})")
        return reply

    def close(self) -> None:
        self.transport.close()
