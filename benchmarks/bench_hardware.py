"""Hardware-bridge benchmark: the camera path's cost, the control loop's latency, and the cube through the emulator.

1. Detection plus triangulation for one set of three frames (640 x 480, rendered by the
   emulator and passed through JPEG as it serves them), and the emulator's render-and-encode
   cost for the same three frames.
2. A baseline hold through the emulator at 30 Hz (``--hold S`` seconds): frame-to-command
   latency (a frame's arrival to the command that used it), the update's compute time, and
   late or missed updates.
3. ``--cube``: the paper's cube through the emulator with ``pid-sqp min-delta``, for
   ``--seeds`` emulator seeds; RMSE of the true position (read from the emulator's plant at
   every update) and of the measured one, beside ``eddy-gym evaluate``'s numbers in the sim.

Run: ``python -m benchmarks.bench_hardware [--hold 20] [--cube --seeds 3]``.  The emulator
and the bridge share this machine's cores, as they would not on the rig.
"""

from __future__ import annotations

import argparse
import csv
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

import eddy_gym
from baselines import PidSqpPolicy
from benchmarks.common import machine
from eddy_cli.policies import start_currents
from eddy_gym.envs.registration import CONTROL_HZ
from eddy_gym.evaluation.telemetry import read_telemetry
from eddy_gym.plant.sample import DEFAULT_RADIUS
from eddy_gym.policy import EnvSpec
from eddy_gym.sensing.cameras import rig_cameras
from eddy_gym.tasks.metrics import rmse_mm
from eddy_gym.tasks.trajectories import make_trajectory
from hardware_bridge.detection import BlobDetector
from hardware_bridge.emulator import Emulator
from hardware_bridge.localization import Localizer
from hardware_bridge.rendering import SphereRenderer
from hardware_bridge.runner import RigSystem, RolloutConfig
from hardware_bridge.session import run_rollout

SYSTEM = eddy_gym.load_system("5coil")
RIG = RigSystem.of(SYSTEM)
SPEC = EnvSpec.from_parts(SYSTEM.name, RIG.layout, CONTROL_HZ)


def _ms(values: list[float]) -> str:
    a = np.asarray(values) * 1e3
    return f"median {np.median(a):.2f} ms, p99 {np.percentile(a, 99):.2f} ms"


def bench_camera_path(n: int = 300) -> None:
    cams = rig_cameras(SYSTEM.workspace)
    rng = np.random.default_rng(0)
    renderers = [SphereRenderer(c, r) for c, r in zip(cams, rng.spawn(3))]
    detectors = [BlobDetector() for _ in cams]
    loc = Localizer(cams, SYSTEM.workspace)
    path = make_trajectory("cube", SYSTEM.workspace)
    render, detect, locate = [], [], []
    errors = []
    for k in range(n):
        p = path.sample(np.array([10.0 + 0.3 * k]))[0][0]
        t0 = time.perf_counter()
        frames = [
            cv2.imencode(".jpg", r.render(p, DEFAULT_RADIUS), [cv2.IMWRITE_JPEG_QUALITY, 90])[1] for r in renderers
        ]
        render.append(time.perf_counter() - t0)
        images = [cv2.imdecode(f, cv2.IMREAD_COLOR) for f in frames]  # what cv2.VideoCapture hands over
        t0 = time.perf_counter()
        dets = [d.detect(img) for d, img in zip(detectors, images)]
        t1 = time.perf_counter()
        px = np.array([[d.u, d.v] for d in dets])
        point, used, _ = loc.locate_pixels(px, np.array([d.found for d in dets]))
        t2 = time.perf_counter()
        detect.append(t1 - t0)
        locate.append(t2 - t1)
        if used.sum() >= 2:
            errors.append(np.linalg.norm(point - p))
    total = np.add(detect, locate).tolist()
    print(
        f"three 640x480 frames: detection {_ms(detect)}; triangulation with rejection {_ms(locate)}; both {_ms(total)}"
    )
    print(f"  emulator render + JPEG encode of the three: {_ms(render)}")
    print(
        f"  position error of the camera path alone: RMS {np.sqrt(np.mean(np.square(errors))) * 1e3:.4f} mm over {len(errors)} fixes"
    )


class _Recorder:
    """Wraps a policy; records the emulator's true position at every prediction."""

    def __init__(self, inner: Any, emu: Emulator) -> None:
        self.inner, self.emu, self.truth = inner, emu, []
        self.spec = getattr(inner, "spec", None)

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        self.truth.append(self.emu.device.truth()["position"])
        return self.inner.predict(obs, state, episode_start, deterministic)

    def reset(self, mask: Any = None) -> None:
        self.inner.reset(mask)

    def position_estimate(self) -> Any:
        return self.inner.position_estimate()


def _column(path: Path, name: str) -> np.ndarray:
    """One column of a telemetry CSV (empty cells NaN)."""
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    k = rows[0].index(name)
    return np.array([float(r[k]) if r[k] else np.nan for r in rows[1:] if r])


def rollout_through_emulator(trajectory: str, duration: float | None, seed: int, out: Path) -> dict[str, Any]:
    traj = make_trajectory(trajectory, SYSTEM.workspace)
    policy = PidSqpPolicy(SYSTEM, strategy="min-delta", trajectory=traj)
    hold = tuple(start_currents(SYSTEM, traj.start))
    with Emulator(SYSTEM, trajectory=traj, seed=seed) as emu:
        cams = emu.served_cameras()
        rec = _Recorder(policy, emu)
        rec.truth.clear()
        log = out / f"{trajectory}-seed{seed}.csv"
        result, _ = run_rollout(
            rec, SPEC, RIG, traj, emu.driver_url, cams, log, RolloutConfig(duration=duration, hold_currents=hold)
        )
        dropped = emu.device.counters.dropped_plant_steps
        render = emu.camera_server.render_s
    tel = read_telemetry(log)
    policy_t = _column(log, "policy_t")
    rows = np.isfinite(policy_t)
    truth = np.array(rec.truth[1:])  # the warm-up prediction comes first
    n = min(len(truth), int(rows.sum()))
    settle = traj.settle if (duration or traj.duration) > traj.settle else 0.0
    t = policy_t[rows]
    return {
        "result": result,
        "rmse_true_mm": rmse_mm(t[:n], truth[:n], tel["ref"][rows][:n], settle),
        "rmse_meas_mm": rmse_mm(t, tel["meas"][rows], tel["ref"][rows], settle),
        "latency_s": tel["latency"][rows],
        "dropped_plant_steps": dropped,
        "render_s": render,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hold", type=float, default=20.0, help="seconds of the hold run (0: skip)")
    parser.add_argument("--cube", action="store_true", help="also run the cube through the emulator")
    parser.add_argument("--seeds", type=int, default=3, help="emulator seeds of the cube runs")
    args = parser.parse_args()
    print(f"machine: {machine()}")
    bench_camera_path()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        if args.hold > 0:
            r = rollout_through_emulator("hold", args.hold, 0, out)
            st = r["result"].stats
            f2c, loop = st["frame_to_command_s"], st["loop_s"]
            print(
                f"hold {args.hold:g} s at {CONTROL_HZ:g} Hz ({r['result'].reason}): frame to command median {f2c['median'] * 1e3:.1f} ms, "
                f"p99 {f2c['p99'] * 1e3:.1f} ms; update compute median {loop['median'] * 1e3:.2f} ms, p99 {loop['p99'] * 1e3:.2f} ms; "
                f"late p99 {st['late_s']['p99'] * 1e3:.2f} ms; missed updates {st['missed_updates']}; "
                f"measurement age at the command median {np.median(r['latency_s']) * 1e3:.1f} ms"
            )
            print(
                f"  RMSE true {r['rmse_true_mm']:.3f} mm, measured {r['rmse_meas_mm']:.3f} mm; emulator plant steps dropped {r['dropped_plant_steps']}"
            )
        if args.cube:
            rows = []
            for seed in range(args.seeds):
                r = rollout_through_emulator("cube", None, seed, out)
                rows.append((r["rmse_true_mm"], r["rmse_meas_mm"]))
                st = r["result"].stats
                print(
                    f"cube seed {seed} ({r['result'].reason}): RMSE true {r['rmse_true_mm']:.3f} mm, measured "
                    f"{r['rmse_meas_mm']:.3f} mm; frame to command p99 {st['frame_to_command_s']['p99'] * 1e3:.1f} ms; "
                    f"missed updates {st['missed_updates']}; plant steps dropped {r['dropped_plant_steps']}",
                    flush=True,
                )
            a = np.array(rows)
            print(
                f"cube through the emulator, {len(rows)} seeds: RMSE true {a[:, 0].mean():.3f} +- {a[:, 0].std(ddof=1) if len(a) > 1 else 0:.3f} mm, "
                f"measured {a[:, 1].mean():.3f} mm"
            )


if __name__ == "__main__":
    main()
