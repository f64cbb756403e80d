"""The real-time rollout: sense, observe, predict, limit, send, log, at a fixed rate, failing safe.

One :class:`Rollout` drives one run:

1. **Bind.**  The policy is checked against the rig's :class:`~eddy_gym.policy.EnvSpec`
   (:func:`~eddy_gym.policy.check_spec`); the driver's ``hello`` must report the system's
   coil count, and a watchdog longer than two control periods.
2. **Arm and hold.**  The driver is armed and the open-loop stable current for the start
   point (``hold_currents``, A) is sent every update until the sample has been triangulated in
   ``steady_updates`` consecutive updates within ``steady_tolerance`` (m) of each other.
3. **Hand over.**  The observer restarts at that fix, the policy is reset, and from then on
   each update builds the observation with :class:`eddy_gym.observation.Observer` (the
   simulator's own builder), asks the policy, converts its action to currents and passes
   them through the :class:`~hardware_bridge.safety.CurrentLimiter` before sending.
4. **Stop.**  At the duration, or on any fault, the driver is sent zero currents and
   disarmed, the telemetry is flushed and the reason is returned as one line.

Telemetry rows are written (and flushed) as they happen, from the first update after arming:
``t`` counts from the start of the loop, ``policy_t`` from the hand-over.

Faults that stop a run: a policy output that is not finite, not ``n_coils`` long, or outside
[-1, 1] (the env would clip it; the rig refuses it, so a policy that relies on clipping is
caught before it drives real coils at full current); no fix for
``lost_timeout`` s, or a fix closer than one sphere radius to a workspace face (the
simulator's "lost"); a camera that stops delivering; a driver that times out, disconnects,
answers badly, trips or reports faults; a stop request (SIGINT/SIGTERM); any exception.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.observation import ObservationLayout, Observer
from eddy_gym.plant.sample import DEFAULT_RADIUS
from eddy_gym.policy import EnvSpec, actions_to_currents, check_spec
from eddy_gym.tasks.metrics import SWING_WINDOW, switch_flags
from eddy_gym.tasks.trajectories import Trajectory
from hardware_bridge.cameras import CameraError, CameraStream
from hardware_bridge.driver import CoilDriver, DriverError
from hardware_bridge.localization import DEFAULT_SYNC_WINDOW, REJECTED_PREDICTION, Fix, Localizer
from hardware_bridge.safety import CurrentLimiter, SafetyLimits
from hardware_bridge.status_line import RolloutStatus
from hardware_bridge.telemetry_log import DetectionWriter, TelemetryWriter

__all__ = [
    "Rollout",
    "RolloutConfig",
    "RolloutResult",
    "RigSystem",
    "EXIT_FAULT",
    "ACTION_TOLERANCE",
    "gate_fix",
    "policy_update",
    "PolicyOutputError",
]

EXIT_FAULT = 1
"""Exit status of a run stopped by a fault (a signal gives 128 + its number)."""
ACTION_TOLERANCE = 1e-6
"""How far outside [-1, 1] an action may be (rounding) before it is refused."""


@dataclass(frozen=True)
class RigSystem:
    """What the runner needs of the coil system: name, coils, current limit (A, peak), workspace (3 x 2, m)."""

    name: str
    n_coils: int
    current_limit: float
    workspace: NDArray[np.float64]

    @classmethod
    def of(cls, system: Any) -> RigSystem:
        return cls(system.name, int(system.n_coils), float(system.current_limit), np.asarray(system.workspace, float))

    @property
    def workspace_center(self) -> NDArray[np.float64]:
        """Centre of the workspace box (m), as :class:`~eddy_gym.CoilSystem` gives it."""
        return self.workspace.mean(axis=1)

    @property
    def layout(self) -> ObservationLayout:
        """The core observation layout, built as the env builds it (:meth:`ObservationLayout.of`)."""
        return ObservationLayout.of(self)


@dataclass(frozen=True)
class RolloutConfig:
    """Settings of a run (SI units).

    :param control_hz: update rate (Hz); :param duration: policy time (s; None: the trajectory's)
    :param hold_currents: open-loop start currents (A); None holds zero (then hand-over needs a supported sample)
    :param steady_updates: consecutive fixes of three views (every view of a rig with fewer cameras) that start
        the policy (a failed fix breaks the run, an accepted two-view one neither counts nor breaks it);
        :param steady_tolerance: their spread (m)
    :param hold_timeout: longest wait for a steady fix after arming (s)
    :param lost_timeout: longest time without a fix once the policy runs (s)
    :param sample_radius: the sphere's radius (m), for the workspace-boundary check
    :param dry_run: never arm: cameras, detection and the policy run, no current flows
    :param safety: client-side current limits (None: the system's limit, the defaults)
    :param frame_lock: shift the loop's phase (never its rate) so each update runs
        ``frame_lock_margin`` s after the cameras' newest frame arrives, instead of at a random
        phase against the cameras' clock (up to a period of extra latency)
    :param sync_window: the frames of one fix arrived within this of each other (s; see
        :class:`~hardware_bridge.localization.Localizer`)
    :param prediction_gate: once the policy runs, a fix farther than this (m) from where the sample is
        predicted (the policy's estimate and velocity if it keeps one, else the measurement history)
        is rejected and counted
    """

    control_hz: float = CONTROL_HZ
    duration: float | None = None
    hold_currents: tuple[float, ...] | None = None
    steady_updates: int = 15
    steady_tolerance: float = 1e-3
    hold_timeout: float = 10.0
    lost_timeout: float = 0.5
    sample_radius: float = DEFAULT_RADIUS
    dry_run: bool = False
    safety: SafetyLimits | None = None
    frame_lock: bool = True
    frame_lock_margin: float = 0.004
    prediction_gate: float = 0.005
    sync_window: float = DEFAULT_SYNC_WINDOW

    def __post_init__(self) -> None:
        if not (math.isfinite(self.control_hz) and 0 < self.control_hz <= 1000):
            raise ValueError(f"control_hz must be in (0, 1000] Hz, got {self.control_hz!r}")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be finite and > 0 s, got {self.duration!r}")
        for name in (
            "steady_tolerance",
            "hold_timeout",
            "lost_timeout",
            "sample_radius",
            "prediction_gate",
            "sync_window",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if int(self.steady_updates) < 1:
            raise ValueError(f"steady_updates must be >= 1, got {self.steady_updates!r}")


@dataclass
class RolloutResult:
    """How a run ended: ``reason`` (one line), ``exit_code`` (0 completed, 1 fault, 128+N signal),
    rows written, and statistics (loop timing, RMSE of the measured position)."""

    reason: str
    exit_code: int
    rows: int
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.exit_code == 0


class _Stop(Exception):
    """Ends the loop with a reason and an exit status."""

    def __init__(self, reason: str, code: int = EXIT_FAULT) -> None:
        super().__init__(reason)
        self.code = code


def _percentiles(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _phase_step(waited: float, margin: float, dt: float, gain: float = 0.2, most: float = 0.002) -> float:
    """How far to move the schedule (s) when the newest frame ``waited`` s for this update.

    The error against ``margin`` is wrapped into half a period either way (a frame that just
    missed the update looks like one that waited a whole period) and corrected by ``gain``
    per update, at most ``most`` s at a time, so the rate stays steady for the watchdog.
    """
    err = (waited - margin + dt / 2) % dt - dt / 2
    return float(np.clip(-gain * err, -most, most))


def gate_fix(
    fix: Fix, policy: Any, observer: Observer, gate: float, handover_at: float, last_policy_t: float | None
) -> tuple[Fix, float]:
    """``fix`` and 0.0, or no fix and the miss (m) if it lies farther than ``gate`` (m) from the
    prediction at its time: the policy's estimate and velocity (``state_estimate``) after its last
    update at policy time ``last_policy_t``, else the observer's last measured position and velocity.

    :param handover_at: the hand-over's time on the fix's clock (s): policy time is the fix's time minus it
    """
    if not fix.ok or last_policy_t is None:
        return fix, 0.0
    at = fix.t - handover_at
    state = getattr(policy, "state_estimate", None)
    x = np.asarray(state(), dtype=float).reshape(-1)[:6] if callable(state) else np.empty(0)
    if x.size == 6 and np.all(np.isfinite(x)):
        predicted = x[:3] + x[3:] * (at - last_policy_t)
    else:
        predicted = observer.measured_position + observer.measured_velocity * (at - observer.measured_at)
    miss = float(np.linalg.norm(fix.position - predicted))
    if miss <= gate:
        return fix, 0.0
    n = fix.used.size
    rejected = replace(
        fix, position=np.full(3, np.nan), ok=False, used=np.zeros(n, dtype=bool), t=math.nan,
        frame_times=np.full(n, np.nan), rejected=REJECTED_PREDICTION,
    )  # fmt: skip
    return rejected, miss


class PolicyOutputError(ValueError):
    """The policy returned actions outside the action space; the message names them."""


def policy_update(
    policy: Any,
    observer: Observer,
    trajectory: Trajectory,
    system: RigSystem,
    t: float,
    fix: Fix,
    handover_at: float,
    sent: NDArray[np.float64],
    first: bool,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One policy update at policy time ``t`` (s since the hand-over, at ``handover_at`` on the fix's
    clock) with this update's ``fix`` and the last ``sent`` currents (A): the reference (m), the
    requested currents (A) and the policy's position estimate (m; NaN if it has none).  The rollout
    and :mod:`~hardware_bridge.replay` both run it.

    :raises PolicyOutputError: actions that are not ``n_coils`` finite values in [-1, 1]
    """
    n = system.n_coils
    pos, vel = trajectory.sample(np.array([t]))
    ref = pos[0]
    meas = fix.position if fix.ok else np.full(3, np.nan)
    measured_at = min(fix.t - handover_at, t) if fix.ok else None
    obs = observer.observe(t, meas, ref, vel[0], sent, measured_at=measured_at)
    action, _ = policy.predict(obs, episode_start=np.array([first]), deterministic=True)
    a = np.asarray(action, dtype=float)
    if a.size != n or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0 + ACTION_TOLERANCE):
        raise PolicyOutputError(f"the policy returned {np.round(a, 4).tolist()}: need {n} finite actions in [-1, 1]")
    requested = actions_to_currents(a.reshape(n), system.current_limit)
    estimate = getattr(policy, "position_estimate", None)
    e = estimate() if callable(estimate) else None
    est = np.asarray(e, dtype=float).reshape(-1)[:3] if e is not None else np.full(3, np.nan)
    return ref, requested, est


class Rollout:
    """One run of ``policy`` on the rig.

    :param policy: any :class:`eddy_gym.policy.Policy` (resolved by the CLI)
    :param spec: the rig's spec the policy must match
    :param system: the rig's coils and workspace
    :param trajectory: the reference, timed from the hand-over
    :param driver: a connected (not yet armed) :class:`CoilDriver`
    :param streams: started camera streams, in camera-file order
    :param localizer: triangulation over the same cameras
    :param telemetry: the log
    :param detections: optional log of every frame's detection (all frames, not only those used)
    :param stop_requested: polled every update; returns the signal number to stop with, or None
    :param on_update: called after every update with a :class:`RolloutStatus` (a live status line)
    """

    def __init__(
        self,
        policy: Any,
        spec: EnvSpec,
        system: RigSystem,
        trajectory: Trajectory,
        driver: CoilDriver,
        streams: Sequence[CameraStream],
        localizer: Localizer,
        telemetry: TelemetryWriter,
        config: RolloutConfig | None = None,
        stop_requested: Callable[[], int | None] | None = None,
        detections: DetectionWriter | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_update: Callable[[RolloutStatus], object] | None = None,
    ) -> None:
        self.policy = policy
        self.spec = spec
        self.system = system
        self.trajectory = trajectory
        self.driver = driver
        self.streams = list(streams)
        self.localizer = localizer
        self.telemetry = telemetry
        self.detections = detections
        self.config = config or RolloutConfig(control_hz=spec.control_hz)
        self.stop_requested = stop_requested or (lambda: None)
        self.clock = clock
        self.on_update = on_update
        n = system.n_coils
        hold = self.config.hold_currents
        self.hold = np.zeros(n) if hold is None else np.asarray(hold, dtype=float)
        if (
            self.hold.shape != (n,)
            or not np.all(np.isfinite(self.hold))
            or np.any(np.abs(self.hold) > system.current_limit)
        ):
            raise ValueError(
                f"hold currents must be {n} finite values within +-{system.current_limit:g} A, got {hold!r}"
            )
        self.limiter = CurrentLimiter(self.config.safety or SafetyLimits(system.current_limit), n)
        self.observer = Observer(system.layout)
        self.duration = float(self.config.duration if self.config.duration is not None else trajectory.duration)
        self._window: deque[NDArray[np.float64]] = deque(
            maxlen=max(2, int(round(SWING_WINDOW * self.config.control_hz)) + 1)
        )
        self.stats: dict[str, Any] = {}
        self.device: dict[str, Any] = {}
        self._t0 = 0.0
        self._timing: dict[str, Any] = {}
        self._handover_at = 0.0  # the hand-over's time on the loop clock (s)
        self._last_policy_t: float | None = None  # policy time of the last policy update (s)
        self._gated = 0
        self._gate_miss = 0.0

    # ------------------------------------------------------------------ checks
    def _bind(self) -> None:
        try:
            check_spec(self.policy, self.spec, "the policy")
        except ValueError as exc:
            raise _Stop(f"refused: {exc}") from None
        if not math.isclose(self.spec.control_hz, self.config.control_hz, rel_tol=1e-9):
            raise _Stop(f"the policy runs at {self.spec.control_hz:g} Hz, the rollout at {self.config.control_hz:g} Hz")
        self._warm_up()
        info = self.driver.hello()
        self.device = {
            "n_coils": info.n_coils,
            "current_limit": info.current_limit,
            "watchdog_s": info.watchdog_s,
            **info.extra,
        }
        if info.current_limit + 1e-9 < self.system.current_limit:
            raise _Stop(
                f"the driver's current limit {info.current_limit:g} A is below the system's {self.system.current_limit:g} A: "
                "use a calibration with the driver's limit"
            )
        if info.watchdog_s < 2.0 / self.config.control_hz:
            raise _Stop(
                f"the driver's watchdog {info.watchdog_s:g} s is shorter than two control periods at {self.config.control_hz:g} Hz"
            )

    def _warm_up(self) -> None:
        """One prediction on a synthetic observation at the start point, then a reset: the
        policy's first call (loading compiled code, planning) must not stall the armed loop."""
        t0 = time.perf_counter()
        obs = Observer(self.system.layout)
        start = self.trajectory.start
        obs.reset(0.0, start)
        o = obs.observe(0.0, start, start, np.zeros(3), self.hold)
        self.policy.predict(o, episode_start=np.array([True]), deterministic=True)
        self.policy.reset()
        self.stats["warm_up_s"] = time.perf_counter() - t0

    def _check_stop(self) -> None:
        signum = self.stop_requested()
        if signum is not None:
            raise _Stop(f"stopped by signal {signum}" if signum else "stopped", 128 + int(signum or 2))

    def _check_fix(self, fix: Fix) -> None:
        if not fix.ok:
            return
        ws, r = self.system.workspace, self.config.sample_radius
        if np.any(fix.position - r <= ws[:, 0]) or np.any(fix.position + r >= ws[:, 1]):
            at = np.round(fix.position * 1e3, 1).tolist()
            raise _Stop(f"sample lost: measured at {at} mm, within one radius of the workspace boundary")

    def _gate(self, fix: Fix) -> Fix:
        gated, rejected = gate_fix(
            fix, self.policy, self.observer, self.config.prediction_gate, self._handover_at, self._last_policy_t
        )
        if rejected:
            self.localizer.revoke(fix)  # a rejected three-view fix must not anchor two-view ones
            self._gated += 1
            self._gate_miss = max(self._gate_miss, rejected)
        return gated

    # ------------------------------------------------------------------ the run
    def run(self) -> RolloutResult:
        """Run to the duration or the first fault; always ends with zero currents and the driver disarmed."""
        reason, code = "completed", 0
        armed = False
        try:
            self._bind()
            self._check_stop()  # a signal during start-up: do not arm at all
            if not self.config.dry_run:
                armed = True  # from here on, zero before disarming, even if the arm reply is lost
                self.driver.arm()
            self._loop()
            reason = f"completed {self.duration:g} s of {self.trajectory.name}" + (
                " (dry run)" if self.config.dry_run else ""
            )
        except _Stop as stop:
            reason, code = str(stop), stop.code
        except DriverError as exc:
            reason, code = f"driver fault: {exc}", EXIT_FAULT
        except CameraError as exc:
            reason, code = str(exc), EXIT_FAULT
        except KeyboardInterrupt:
            reason, code = "interrupted", 130
        except Exception as exc:  # fail safe on anything: the currents go to zero below
            reason, code = f"{type(exc).__name__}: {exc}", EXIT_FAULT
        finally:
            safe_state = self._make_safe(armed)  # first: nothing below may stand between a fault and zero
            for close in (self.telemetry.close, *((self.detections.close,) if self.detections else ())):
                try:
                    close()
                except OSError as exc:
                    safe_state += f"; telemetry not closed: {exc}"
            self._summarise()
        reason = " ".join(reason.split())
        self.stats["safe_state"] = safe_state
        return RolloutResult(reason, code, self.telemetry.rows, self.stats)

    def _make_safe(self, armed: bool) -> str:
        """Zero, then disarm; returns what the driver last reported (or why it could not)."""
        notes = []
        if armed:
            try:
                self.driver.set(np.zeros(self.system.n_coils), require_armed=False)
            except DriverError as exc:
                notes.append(f"zero command failed: {exc}")
        try:
            reply = self.driver.disarm()
            notes.append(f"driver {reply.state}, measured {np.round(reply.currents, 2).tolist()} A")
        except DriverError as exc:
            notes.append(f"disarm failed: {exc}")
        return "; ".join(notes)

    def _summarise(self) -> None:
        """Loop statistics into :attr:`stats`: timing percentiles (s), counts, RMSE of the measured position."""
        t = self._timing
        for key in ("loop_s", "late_s", "frame_to_command_s"):
            self.stats[key] = _percentiles(t.get(key, []))
        self.stats["missed_updates"] = t.get("missed_updates", 0)
        self.stats["late_updates"] = t.get("late_updates", 0)
        self.stats["policy_updates"] = t.get("policy_updates", 0)
        self.stats["rejected_fixes"] = self.localizer.rejected
        self.stats["rejected_two_view_fixes"] = self.localizer.rejected_two_view
        self.stats["rejected_by_prediction"] = self._gated
        self.stats["stale_frame_updates"] = self.localizer.stale
        self.stats["largest_prediction_miss_mm"] = round(self._gate_miss * 1e3, 3) if self._gated else None
        self.stats["slew_limited_updates"] = self.limiter.slew_limited_updates
        self.stats["thermally_derated_updates"] = self.limiter.derated_updates
        errors = t.get("errors", [])
        if errors:
            self.stats["rmse_measured_mm"] = float(np.sqrt(np.mean(np.square(errors))) * 1e3)
            self.stats["rmse_from_s"] = t.get("settle", 0.0)

    # ------------------------------------------------------------------ one update
    def _policy_step(
        self, t: float, fix: Fix, sent: NDArray[np.float64], first: bool
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """One policy update at ``t`` (s since the hand-over): see :func:`policy_update`."""
        try:
            return policy_update(
                self.policy, self.observer, self.trajectory, self.system, t, fix, self._handover_at, sent, first
            )
        except PolicyOutputError as exc:
            raise _Stop(str(exc)) from None

    def _send(self, currents: NDArray[np.float64]) -> Any:
        """Send (or, in a dry run, only check the driver is still disarmed) and return the reply."""
        if not self.config.dry_run:
            return self.driver.set(currents)
        reply = self.driver.status()
        if reply.state != "disarmed":
            raise _Stop(f"dry run: the driver is {reply.state}, not disarmed")
        return reply

    def _loop(self) -> None:
        cfg = self.config
        dt = 1.0 / cfg.control_hz
        steady: deque[NDArray[np.float64]] = deque(maxlen=cfg.steady_updates)
        loop_s: list[float] = []
        late_s: list[float] = []
        frame_to_cmd: list[float] = []
        errors: list[float] = []
        settle = self.trajectory.settle if self.duration > self.trajectory.settle else 0.0
        self._timing = {"loop_s": loop_s, "late_s": late_s, "frame_to_command_s": frame_to_cmd, "errors": errors}
        self._timing["settle"] = settle
        t0 = self._t0 = self.clock()
        handover: float | None = None
        last_fix_t = t0
        last_meas, last_meas_t = np.full(3, np.nan), math.nan
        sent = self.limiter.last.copy()
        last_sent_t = t0 - dt  # the first command may move one period's slew
        first = True
        tick = missed = policy_updates = late_updates = 0
        shift = 0.0  # the schedule's phase offset (s), moved by the frame lock
        fixes: deque[bool] = deque(maxlen=max(1, int(round(cfg.control_hz))))  # the last second's updates
        squared = 0.0  # running sum of the squared errors (m^2), for the status's RMSE
        while True:
            due = t0 + tick * dt + shift
            now = self.clock()
            if due > now:
                time.sleep(due - now)
                now = self.clock()
            late = now - due
            late_updates += int(late > 0.5 * dt)
            if late > dt:  # fell behind by whole periods: skip them, keep the schedule
                skip = int(late // dt)
                missed += skip
                tick += skip
                late -= skip * dt
            tick += 1
            self._check_stop()
            for s in self.streams:
                s.check(now)
            arrived = [s.drain() for s in self.streams]
            if self.detections is not None:
                for k, frames in enumerate(arrived):
                    self.detections.write(k, frames, t0)
            results = [s.latest() for s in self.streams]
            fix = self.localizer.update(arrived, now)
            self._check_fix(fix)  # on the raw fix: a real fall toward a wall stops the run, gated or not
            if handover is not None:
                fix = self._gate(fix)
            if fix.ok:
                last_fix_t = now
                last_meas, last_meas_t = fix.position, fix.t
            if handover is None:
                if now - t0 > cfg.hold_timeout:
                    loc = self.localizer
                    raise _Stop(
                        f"the sample was not detected steadily within {cfg.hold_timeout:g} s of the start "
                        f"(the hand-over needs {cfg.steady_updates} consecutive fixes of {loc.full_views} views; "
                        f"rejected: {loc.rejected} inconsistent, {loc.rejected_two_view} two-view)"
                    )
                if fix.ok and fix.views >= self.localizer.full_views:  # two views alone never hand over
                    steady.append(fix.position)
                elif (
                    fix.new and not fix.ok
                ):  # an accepted two-view fix (a frame late) neither counts nor breaks the run
                    steady.clear()
                if len(steady) == cfg.steady_updates:
                    spread = np.linalg.norm(np.array(steady) - np.mean(steady, axis=0), axis=1).max()
                    if spread <= cfg.steady_tolerance:
                        handover = self._handover_at = now
                        self.observer.reset(0.0, fix.position)
                        self.policy.reset()
                        self.stats["handover_after_s"] = now - t0
                        self.stats["handover_position_mm"] = np.round(fix.position * 1e3, 3).tolist()
            if handover is None:
                requested, ref, est, policy_t = self.hold, self.trajectory.start, np.full(3, np.nan), math.nan
            else:
                policy_t = now - handover
                if now - last_fix_t > cfg.lost_timeout:
                    raise _Stop(
                        f"sample lost: no position for {now - last_fix_t:.2f} s (limit {cfg.lost_timeout:g} s; "
                        f"{self._gated} fixes rejected as inconsistent with the prediction)"
                    )
                ref, requested, est = self._policy_step(policy_t, fix, sent, first)
                self._last_policy_t = policy_t
                first = False
                policy_updates += 1
                if np.all(np.isfinite(last_meas)) and policy_t >= settle:
                    errors.append(float(np.linalg.norm(last_meas - ref)))
                    squared += errors[-1] ** 2
            sent = self.limiter.apply(requested, now - last_sent_t)
            reply = self._send(sent)
            t_cmd = self.clock()
            last_sent_t = now
            used = [r for r in fix.frames if r is not None] if fix.frames else []
            newest = max((r.t for r in used), default=max((r.t for r in results if r is not None), default=math.nan))
            if fix.new and math.isfinite(newest):
                frame_to_cmd.append(t_cmd - newest)
                if cfg.frame_lock:
                    shift += _phase_step(now - newest, cfg.frame_lock_margin, dt)
            loop_s.append(t_cmd - now)
            late_s.append(late)
            self._window.append(sent.copy())
            switch = bool(switch_flags(np.array(self._window), dt, self.system.current_limit)[-1].any())
            row: list[Any] = [now - t0, *ref, *last_meas, *est, *sent, *reply.currents]
            row += [t_cmd - last_meas_t if math.isfinite(last_meas_t) else math.nan, float(switch)]
            row += [policy_t, 0 if handover is None else 1, t_cmd - now, late]
            for k, r in enumerate(results):
                r = fix.frames[k] if fix.frames and fix.frames[k] is not None else r
                row += [math.nan] * 4 if r is None else [r.raw_u, r.raw_v, r.t - t0, r.index]
            row += [fix.t - t0 if fix.ok else math.nan, fix.views, fix.rejected]
            self.telemetry.write(row)
            self._timing.update(missed_updates=missed, policy_updates=policy_updates, late_updates=late_updates)
            fixes.append(bool(fix.new))
            if self.on_update is not None:
                self.on_update(
                    RolloutStatus(
                        t_s=now - t0,
                        phase="hold" if handover is None else "policy",
                        policy_t_s=policy_t,
                        duration_s=self.duration,
                        rmse_m=math.sqrt(squared / len(errors)) if errors else None,
                        late_updates=late_updates,
                        missed_updates=missed,
                        fix_rate=sum(fixes) / len(fixes),
                        rejected_fixes=self.localizer.rejected + self.localizer.rejected_two_view + self._gated,
                    )
                )
            if handover is not None and policy_t >= self.duration - 1e-9:
                return
