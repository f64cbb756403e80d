"""Line transports to the coil driver: TCP (``tcp://host:port``) and serial (``serial:///dev/ttyUSB0?baud=115200``).

Both give :meth:`write_line` and :meth:`read_line` with a deadline; a timeout, a closed
connection or an over-long line raises :class:`TransportError` with one line saying which.
The serial port is any pyserial port name or URL (``serial://socket://127.0.0.1:5000`` reaches a
TCP device through pyserial's socket handler, which is how the tests exercise this path).
"""

from __future__ import annotations

import ipaddress
import socket
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from hardware_bridge.protocol import MAX_LINE_BYTES

__all__ = ["TransportError", "LineTransport", "DriverAddress", "parse_driver_url", "open_transport"]

DEFAULT_BAUD = 115200


class TransportError(ConnectionError):
    """The connection to the driver failed: timeout, closed, refused or garbled framing."""


class LineTransport(Protocol):
    """A bidirectional newline-delimited byte stream."""

    description: str

    def write_line(self, data: bytes) -> None: ...

    def read_line(self, timeout: float) -> bytes: ...

    def drain(self) -> int: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class DriverAddress:
    """A parsed driver URL: ``kind`` "tcp" (host, port) or "serial" (port name, baud)."""

    kind: str
    host: str = ""
    port: int = 0
    serial_port: str = ""
    baud: int = DEFAULT_BAUD

    @property
    def is_loopback(self) -> bool:
        """True for a TCP driver on this machine (127.0.0.0/8, ::1, localhost) or a pyserial loopback URL."""
        if self.kind == "serial":
            inner = self.serial_port
            if inner.startswith("loop://"):
                return True
            if inner.startswith("socket://"):
                return _loopback_host(urllib.parse.urlsplit(inner).hostname or "")
            return False
        return _loopback_host(self.host)

    def __str__(self) -> str:
        if self.kind == "tcp":
            return f"tcp://{self.host}:{self.port}"
        return f"serial://{self.serial_port}?baud={self.baud}"


def _loopback_host(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_driver_url(url: str) -> DriverAddress:
    """``tcp://host:port`` or ``serial://PORT[?baud=N]``; ``ValueError`` naming the problem otherwise."""
    if url.startswith("tcp://"):
        parts = urllib.parse.urlsplit(url)
        try:
            port = parts.port
        except ValueError:
            port = None
        if not parts.hostname or port is None or not 0 < port < 65536:
            raise ValueError(f"driver URL {url!r}: expected tcp://host:port with a port in 1-65535")
        return DriverAddress("tcp", host=parts.hostname, port=port)
    if url.startswith("serial://"):
        rest = url[len("serial://") :]
        name, _, query = rest.partition("?")
        params = urllib.parse.parse_qs(query)
        unknown = sorted(set(params) - {"baud"})
        if not name or unknown:
            raise ValueError(f"driver URL {url!r}: expected serial://PORT?baud=N (unknown parameters {unknown})")
        try:
            baud = int(params.get("baud", [DEFAULT_BAUD])[0])
        except ValueError:
            baud = -1
        if baud <= 0:
            raise ValueError(f"driver URL {url!r}: baud must be a positive integer")
        return DriverAddress("serial", serial_port=name, baud=baud)
    raise ValueError(f"driver URL {url!r}: use tcp://host:port or serial:///dev/ttyUSB0?baud=115200")


class _Lines:
    """Splits received bytes into lines, refusing lines over :data:`MAX_LINE_BYTES`."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def pop(self) -> bytes | None:
        k = self.buf.find(b"\n")
        if k < 0:
            if len(self.buf) > MAX_LINE_BYTES + 2:
                self.buf.clear()
                raise TransportError(f"the driver sent a line longer than {MAX_LINE_BYTES} bytes")
            return None
        line = bytes(self.buf[:k])
        del self.buf[: k + 1]
        return line

    def read(self, timeout: float, receive: Callable[[float], bytes], description: str) -> bytes:
        """The next line, calling ``receive(seconds_left)`` for more bytes (``b""``: none yet) until ``timeout`` (s)."""
        deadline = time.monotonic() + timeout
        while True:
            line = self.pop()
            if line is not None:
                return line
            left = deadline - time.monotonic()
            if left <= 0:
                raise TransportError(f"the driver at {description} did not reply within {timeout:g} s")
            self.buf += receive(left)


class TcpTransport:
    """A TCP connection to the driver (Nagle off: each short request leaves at once)."""

    def __init__(self, host: str, port: int, connect_timeout: float = 2.0) -> None:
        self.description = f"tcp://{host}:{port}"
        try:
            self.sock = socket.create_connection((host, port), timeout=connect_timeout)
        except OSError as exc:
            raise TransportError(f"cannot connect to the driver at {self.description}: {exc.strerror or exc}") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.lines = _Lines()

    def write_line(self, data: bytes) -> None:
        try:
            self.sock.settimeout(1.0)
            self.sock.sendall(data)
        except OSError as exc:
            raise TransportError(f"lost the driver at {self.description}: {exc.strerror or exc}") from None

    def read_line(self, timeout: float) -> bytes:
        return self.lines.read(timeout, self._receive, self.description)

    def _receive(self, left: float) -> bytes:
        try:
            self.sock.settimeout(left)
            chunk = self.sock.recv(65536)
        except TimeoutError:
            return b""
        except OSError as exc:
            raise TransportError(f"lost the driver at {self.description}: {exc.strerror or exc}") from None
        if not chunk:
            raise TransportError(f"the driver at {self.description} closed the connection")
        return chunk

    def drain(self) -> int:
        """Discard whatever has arrived but not been read (late replies); returns the bytes dropped."""
        dropped = len(self.lines.buf)
        self.lines.buf.clear()
        try:
            self.sock.setblocking(False)
            while True:
                chunk = self.sock.recv(65536)
                if not chunk:
                    break
                dropped += len(chunk)
        except (BlockingIOError, InterruptedError):
            pass
        except OSError as exc:
            raise TransportError(f"lost the driver at {self.description}: {exc.strerror or exc}") from None
        return dropped

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


class SerialTransport:
    """A serial line to the driver through pyserial (any port name or pyserial URL)."""

    def __init__(self, port: str, baud: int = DEFAULT_BAUD) -> None:
        try:
            import serial  # the 'hardware' extra
        except ImportError:
            raise TransportError("a serial driver needs pyserial: pip install 'eddy-gym[hardware]'") from None

        self.description = f"serial://{port}?baud={baud}"
        try:
            self.ser: Any = serial.serial_for_url(port, baudrate=baud, timeout=0.05, write_timeout=1.0)
        except (serial.SerialException, ValueError) as exc:
            raise TransportError(f"cannot open the driver at {self.description}: {exc}") from None
        self._errors: tuple[type[BaseException], ...] = (serial.SerialException, OSError)
        self.lines = _Lines()

    def write_line(self, data: bytes) -> None:
        try:
            self.ser.write(data)
            self.ser.flush()
        except self._errors as exc:
            raise TransportError(f"lost the driver at {self.description}: {exc}") from None

    def read_line(self, timeout: float) -> bytes:
        return self.lines.read(timeout, self._receive, self.description)

    def _receive(self, left: float) -> bytes:
        try:
            return bytes(self.ser.read(max(1, self.ser.in_waiting)))  # returns within the port's 50 ms timeout
        except self._errors as exc:
            raise TransportError(f"lost the driver at {self.description}: {exc}") from None

    def drain(self) -> int:
        """Discard whatever has arrived but not been read (late replies); returns the bytes dropped."""
        dropped = len(self.lines.buf)
        self.lines.buf.clear()
        try:
            waiting = self.ser.in_waiting
            if waiting:
                dropped += len(self.ser.read(waiting))
        except self._errors as exc:
            raise TransportError(f"lost the driver at {self.description}: {exc}") from None
        return dropped

    def close(self) -> None:
        try:
            self.ser.close()
        except self._errors:
            pass


def open_transport(address: DriverAddress | str, connect_timeout: float = 2.0) -> LineTransport:
    """A connected transport for a driver URL or address."""
    a = parse_driver_url(address) if isinstance(address, str) else address
    if a.kind == "tcp":
        return TcpTransport(a.host, a.port, connect_timeout)
    return SerialTransport(a.serial_port, a.baud)
