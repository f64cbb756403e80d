"""An emulated coil driver: the wire protocol, its watchdog, and the simulator's plant in real time.

:class:`EmulatedDevice` is the device's state machine.  It speaks protocol version 1
(:mod:`hardware_bridge.protocol`) on any number of successive or simultaneous
connections, in any order (``hello`` is informational, not a handshake):

* ``arm`` from ``disarmed`` or ``tripped`` (re-arming clears the trip); the plant starts
  running in real time at the first ``arm`` and keeps running after that, also once the
  sample is lost;
* ``set`` only while armed, with ``seq`` increasing per connection and every current finite
  and within the limit; anything else is an error reply and leaves the currents unchanged
  (and does not feed the watchdog);
* while armed, no valid ``set`` for ``watchdog_s`` trips the device: the target currents go
  to zero (the coils ramp down with the plant's actuator lag, below 1 A within 1 s for lags
  up to 0.2 s) and the state is ``tripped`` until the next ``arm``; ``disarm`` does the same
  without the fault.

The plant is an :class:`eddy_gym.envs.simulation.EddySimulation` with one trial, stepped at
``plant_hz`` with the latest commanded currents (a zero-order hold), so its sphere, coil lag
and slew, trial variation and domain randomization are the environment's own.  The sample
starts at rest at the trajectory's start point.
"""

from __future__ import annotations

import socketserver
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eddy_gym.calibration import CoilSystem, load_system
from eddy_gym.envs.simulation import MAX_DURATION, EddySimulation
from eddy_gym.tasks.trajectories import Trajectory, hold, make_trajectory
from hardware_bridge.protocol import MAX_LINE_BYTES, ProtocolError, Request, encode, error_reply, parse_request

__all__ = ["EmulatedDevice", "DeviceServer", "LineHandler", "DEFAULT_WATCHDOG_S", "DEVICE_NAME"]

DEFAULT_WATCHDOG_S = 0.25
DEVICE_NAME = "eddy-gym emulator"
_MAX_CATCH_UP = 20  # plant steps per wake-up; further behind, the plant drops the time (counted)


@dataclass
class _Connection:
    last_seq: int = -1


@dataclass
class DeviceCounters:
    """What the device has seen (for tests and the emulator's log)."""

    requests: int = 0
    errors: int = 0
    sets: int = 0
    trips: int = 0
    dropped_plant_steps: int = 0
    connections: int = 0
    faults: list[str] = field(default_factory=list)


class EmulatedDevice:
    """The emulated driver and plant.

    :param system: coil system (name, path or :class:`CoilSystem`)
    :param trajectory: where the sample starts (the trajectory's start point)
    :param seed: seeds the plant's trial variation (weight, drift) and randomization
    :param randomize: domain randomization as in the env (False, "default", "wide")
    :param plant: ``"nominal"`` or ``"rig"`` (the rig-realistic plant; its camera errors do not apply:
        the emulated cameras render images); :param plant_set: fixed plant parameters, as in the env
    :param watchdog_s: the watchdog period (s)
    :param plant_hz: plant update rate (Hz)
    """

    def __init__(
        self,
        system: str | CoilSystem = "5coil",
        trajectory: str | Trajectory = "cube",
        seed: int = 0,
        randomize: bool | str = False,
        watchdog_s: float = DEFAULT_WATCHDOG_S,
        plant_hz: float = 240.0,
        clock: Any = time.monotonic,
        plant: str = "nominal",
        plant_set: dict[str, float] | None = None,
    ) -> None:
        self.system = load_system(system)
        if not (np.isfinite(watchdog_s) and 0.01 <= watchdog_s <= 10.0):
            raise ValueError(f"watchdog_s must be in [0.01, 10] s, got {watchdog_s!r}")
        ws = self.system.workspace
        if ws is None:
            raise ValueError(f"system {self.system.name!r} has no workspace; add Workspace_Dimensions to its file")
        traj = trajectory if isinstance(trajectory, Trajectory) else make_trajectory(trajectory, ws)
        self.start_point = traj.start
        self.sim = EddySimulation(
            self.system,
            1,
            trajectory=hold(ws, self.start_point, duration=MAX_DURATION),
            control_hz=plant_hz,
            substeps=1,
            randomize=randomize,
            plant=plant,
            plant_set={k: v for k, v in (plant_set or {}).items() if k != "latency_s"},
        )
        self._rngs = [np.random.default_rng(seed)]
        self.sim.reset(np.ones(1, dtype=bool), [np.random.default_rng(0)], options={"start": self.start_point})
        self.sim.step(np.zeros((1, self.system.n_coils)), [np.random.default_rng(0)])  # load the compiled step now
        self.sim.reset(np.ones(1, dtype=bool), self._rngs, options={"start": self.start_point})
        self.n = self.system.n_coils
        self.limit = float(self.system.current_limit)
        self.watchdog_s = float(watchdog_s)
        self.plant_dt = 1.0 / plant_hz
        self.clock = clock
        self.t0 = clock()
        self.state = "disarmed"
        self.commanded = np.zeros(self.n)
        self.faults: list[str] = []
        self.last_set = self.t0
        self.plant_started: float | None = None
        self.plant_steps = 0
        self.counters = DeviceCounters()
        self.history: deque[tuple[str, tuple[float, ...] | None]] = deque(maxlen=64)
        """The last accepted requests (op, currents of a set): what a test reads to see the order of commands."""
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ protocol
    def _reply(self, now: float, **extra: Any) -> bytes:
        msg = {
            "ok": True,
            "state": self.state,
            "currents": [round(float(c), 6) for c in self.sim.cur[0]],
            "t": round(now - self.t0, 6),
            "faults": list(self.faults),
        }
        msg.update(extra)
        return encode(msg)

    def handle(self, line: bytes, conn: _Connection) -> bytes:
        """The reply line to one request line (never raises on bad input)."""
        with self.lock:
            now = self.clock()
            self.counters.requests += 1
            self._check_watchdog(now)  # here too: a stalled plant thread must not make the trip late
            try:
                req = parse_request(line)
                return self._apply(req, conn, now)
            except ProtocolError as exc:
                self.counters.errors += 1
                return error_reply(str(exc))

    def _apply(self, req: Request, conn: _Connection, now: float) -> bytes:
        reply = self._answer(req, conn, now)
        self.history.append((req.op, req.currents))
        return reply

    def _answer(self, req: Request, conn: _Connection, now: float) -> bytes:
        if req.op == "hello":
            return self._reply(
                now,
                n_coils=self.n,
                current_limit=self.limit,
                watchdog_s=self.watchdog_s,
                current_convention="peak",
                device=DEVICE_NAME,
                system=self.system.name,
                protocol=1,
            )
        if req.op == "status":
            return self._reply(now)
        if req.op == "arm":
            self.state, self.faults = "armed", []
            self.last_set = now
            if self.plant_started is None:
                self.plant_started = now
            return self._reply(now)
        if req.op == "disarm":
            self._zero("disarmed")
            return self._reply(now)
        assert req.op == "set" and req.seq is not None and req.currents is not None
        if self.state != "armed":
            raise ProtocolError(f"set refused: the device is {self.state}; send arm first")
        if req.seq <= conn.last_seq:
            raise ProtocolError(
                f"set refused: seq {req.seq} does not increase (last {conn.last_seq} on this connection)"
            )
        if len(req.currents) != self.n:
            raise ProtocolError(f"set refused: {len(req.currents)} currents for {self.n} coils")
        c = np.array(req.currents)
        if np.any(np.abs(c) > self.limit):
            raise ProtocolError(f"set refused: currents {c.tolist()} exceed +-{self.limit:g} A")
        conn.last_seq = req.seq
        self.commanded = c
        self.last_set = now
        self.counters.sets += 1
        return self._reply(now, seq=req.seq)

    def _zero(self, state: str, fault: str | None = None) -> None:
        self.state = state
        self.commanded = np.zeros(self.n)
        if fault:
            self.faults = [fault]
            self.counters.trips += 1
            self.counters.faults.append(fault)

    def _check_watchdog(self, now: float) -> None:
        """Trip if armed and no valid set for ``watchdog_s`` (call with the lock held)."""
        if self.state == "armed" and now - self.last_set > self.watchdog_s:
            self._zero("tripped", f"watchdog: no set for {now - self.last_set:.3f} s (limit {self.watchdog_s:g} s)")

    # ------------------------------------------------------------------ plant
    def advance(self, now: float) -> None:
        """Check the watchdog, then step the plant up to ``now`` (s, the device clock)."""
        with self.lock:
            self._check_watchdog(now)
            if self.plant_started is None:
                return
            due = int((now - self.plant_started) / self.plant_dt) - self.plant_steps
            if due > _MAX_CATCH_UP:
                self.counters.dropped_plant_steps += due - _MAX_CATCH_UP
                self.plant_steps += due - _MAX_CATCH_UP
                due = _MAX_CATCH_UP
            action = (self.commanded / self.limit)[None, :]
            for _ in range(max(due, 0)):
                self.sim.step(action, self._rngs)
                self.plant_steps += 1

    def snapshot(self) -> tuple[NDArray[np.float64], float]:
        """The sample's true position (m) and radius (m) now."""
        with self.lock:
            return self.sim.pos[0].copy(), float(self.sim.radius[0])

    def truth(self) -> dict[str, Any]:
        """The plant's true state (for tests): position (m), currents (A), lost, state, and ``plant``,
        the trial's true plant parameters (:mod:`eddy_gym.envs.plant_info`, SI)."""
        with self.lock:
            return {
                "position": self.sim.pos[0].copy(),
                "currents": self.sim.cur[0].copy(),
                "lost": bool(self.sim.lost[0]),
                "state": self.state,
                "t": self.clock() - self.t0,
                "plant": self.sim.trial_info(0)["plant"],
            }

    def _run(self) -> None:
        while not self._stop.is_set():
            self.advance(self.clock())
            self._stop.wait(self.plant_dt)

    def start(self) -> EmulatedDevice:
        self._thread = threading.Thread(target=self._run, name="emulated-plant", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)


class LineHandler(socketserver.StreamRequestHandler):
    """Serves one connection: a reply line to each request line, an error reply to an over-long one."""

    server: DeviceServer

    def handle(self) -> None:
        try:
            self.server.open_sockets.add(self.connection)
            self._serve()
        finally:
            self.server.open_sockets.discard(self.connection)

    def reply_to(self, line: bytes, conn: _Connection) -> bytes | None:
        """The reply to one request line (None: close the connection instead)."""
        return self.server.device.handle(line, conn)

    def reply_to_overlong(self) -> bytes | None:
        """The reply to a line over :data:`MAX_LINE_BYTES` (None: close the connection instead)."""
        return error_reply(f"line longer than {MAX_LINE_BYTES} bytes")

    def _serve(self) -> None:
        device = self.server.device
        conn = _Connection()
        with device.lock:
            device.counters.connections += 1
        while not self.server.stopping:
            try:
                line = self.rfile.readline(MAX_LINE_BYTES + 2)
            except OSError:
                return
            if not line:
                return
            reply: bytes | None
            if not line.endswith(b"\n") and len(line) > MAX_LINE_BYTES:
                reply = self.reply_to_overlong()
                while reply is not None and line and not line.endswith(b"\n"):  # discard the rest of the long line
                    try:
                        line = self.rfile.readline(MAX_LINE_BYTES + 2)
                    except OSError:
                        return
            elif not line.strip():
                continue
            else:
                reply = self.reply_to(line, conn)
            if reply is None:
                return
            try:
                self.wfile.write(reply)
                self.wfile.flush()
            except OSError:
                return


class DeviceServer(socketserver.ThreadingTCPServer):
    """Serves an :class:`EmulatedDevice` on 127.0.0.1 (port 0: any free port)."""

    daemon_threads = True
    allow_reuse_address = True
    handler_class: type[socketserver.StreamRequestHandler] = LineHandler
    """Serves each connection (a subclass may serve the lines otherwise, e.g. a faulty device in a test)."""

    def __init__(self, device: EmulatedDevice, port: int = 0) -> None:
        self.device = device
        self.stopping = False
        self.open_sockets: set[Any] = set()
        super().__init__(("127.0.0.1", port), self.handler_class)
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def start(self) -> DeviceServer:
        self._thread = threading.Thread(target=self.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.stopping = True
        if self._thread is not None:  # shutdown() waits for serve_forever: only if it runs
            self.shutdown()
            self._thread = None
        self.server_close()
        for sock in list(self.open_sockets):
            try:
                sock.shutdown(2)
                sock.close()
            except OSError:
                pass
