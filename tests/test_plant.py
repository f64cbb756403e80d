"""Plant physics: compiled force kernel, drag law, sinking, current lag, integration accuracy, open-loop stability."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

import eddy_gym
from eddy_gym.calibration import CoilSystem
from eddy_gym.envs import EddySimulation
from eddy_gym.plant.actuators import ActuatorParams, current_at, currents_at
from eddy_gym.plant.dynamics import magnetic_force
from eddy_gym.plant.randomization import TrialVariation
from eddy_gym.plant.sample import SphereSample, drag_coefficient, stokes_drag_coefficient
from eddy_gym.sensing.cameras import CameraNoise

from .helpers import stable_currents

QUIET = TrialVariation(weight_spread=0.0, weight_drift=0.0, start_radius=0.0)


def sim_for(system, **kw) -> tuple[EddySimulation, list[np.random.Generator]]:
    sim = EddySimulation(system, n_envs=1, **kw)
    return sim, [np.random.default_rng(0)]


def test_compiled_force_matches_coil_system(bundled: CoilSystem, alpha: float, rng: np.random.Generator) -> None:
    n = 40
    p = bundled.workspace_center + rng.uniform(-0.02, 0.02, (n, 3))
    i = rng.uniform(-100, 100, (n, bundled.n_coils))
    src_pos = np.broadcast_to(bundled.source_positions, (n,) + bundled.source_positions.shape).copy()
    src_mom = np.broadcast_to(bundled.source_moments, (n,) + bundled.source_moments.shape).copy()
    f = magnetic_force(p, src_pos, src_mom, bundled.source_coil.astype(np.int64), i, np.full(n, alpha))
    np.testing.assert_allclose(f, bundled.force(p, i, alpha), rtol=1e-10, atol=1e-16)


def test_drag_is_schiller_naumann_and_2_to_4_times_stokes_when_tracking() -> None:
    a = 0.01
    stokes = stokes_drag_coefficient(a)
    ratios = drag_coefficient(np.array([1e-3, 5e-3]), a) / stokes
    assert 2.0 < ratios[0] < 2.4 and 4.0 < ratios[1] < 4.8  # Re = 20 and 100
    assert drag_coefficient(0.0, a) == pytest.approx(stokes)


def big_tank(system: CoilSystem) -> CoilSystem:
    """The same coils in a 2 m tall tank, so the sphere can reach terminal velocity."""
    return CoilSystem(system.name, system.coils, workspace=np.array([[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0]]))


def test_terminal_velocity_matches_the_drag_law() -> None:
    sample = SphereSample()
    sim, rngs = sim_for(
        big_tank(eddy_gym.load_system("5coil")),
        trajectory="hold",
        trajectory_kwargs={"point": [0.5, 0.5, 0.9], "duration": 60.0},
        trial=QUIET,
    )
    sim.reset(np.ones(1, bool), rngs)
    for _ in range(int(25 * 30)):  # 25 s, ~9 time constants
        sim.step(np.zeros((1, 5)), rngs)
    v_expected = brentq(lambda v: drag_coefficient(v, sample.radius) * v - sample.weight, 1e-6, 1.0)
    assert sim.vel[0, 2] == pytest.approx(-v_expected, rel=1e-3)
    assert 0.020 < v_expected < 0.030  # ~25 mm/s terminal velocity of a falling sample (docs/env.md)
    assert abs(sim.vel[0, 0]) < 1e-12 and abs(sim.vel[0, 1]) < 1e-12


def test_released_with_zero_current_the_sphere_sinks_and_is_lost_at_the_floor() -> None:
    env = eddy_gym.EddySphereEnv("5coil")
    obs, info = env.reset(seed=3)
    z0 = info["position"][2]
    for _k in range(300):
        obs, reward, terminated, truncated, info = env.step(np.zeros(5, np.float32))
        if terminated:
            break
    assert terminated and not truncated and info["lost"]
    assert info["position"][2] == pytest.approx(0.010, abs=1e-9)  # resting on the floor (z = radius)
    fall_time = info["time"]
    assert 0.5 < fall_time < 3.0 and z0 > 0.02
    assert reward < -100  # the loss penalty


def lag_reference(i0: float, target: float, lag: float, slew: float, t: float) -> float:
    sol = solve_ivp(
        lambda _, i: [np.clip((target - i[0]) / lag, -slew, slew)], (0, t), [i0], rtol=1e-10, atol=1e-10, max_step=1e-3
    )
    return float(sol.y[0, -1])


@pytest.mark.parametrize(
    ("i0", "target", "slew"), [(0.0, 50.0, np.inf), (0.0, 100.0, 1000.0), (-100.0, 100.0, 1000.0), (80.0, -30.0, 400.0)]
)
def test_current_step_response_matches_lag_and_slew(i0: float, target: float, slew: float) -> None:
    lag = 0.1
    for t in (0.01, 0.05, 0.1, 0.2, 0.5):
        assert current_at(i0, target, lag, slew, t) == pytest.approx(lag_reference(i0, target, lag, slew, t), abs=1e-6)
    if np.isinf(slew):
        assert current_at(i0, target, lag, slew, lag) == pytest.approx(target * (1 - np.exp(-1)), rel=1e-12)


def test_env_currents_follow_the_lag_and_slew_limit() -> None:
    sim, rngs = sim_for("5coil", actuator=ActuatorParams(lag=0.1, slew=1000.0), trial=QUIET)
    sim.reset(np.ones(1, bool), rngs, {"currents": [0, 0, 0, 0, -100.0]})
    action = np.array([[0.5, 0, 0, 0, 1.0]])
    seen = []
    for _k in range(1, 16):
        sim.step(action, rngs)
        seen.append(sim.cur[0].copy())
    t = np.arange(1, 16) / 30.0
    expected = currents_at(np.array([0, 0, 0, 0, -100.0]), np.array([50.0, 0, 0, 0, 100.0]), 0.1, 1000.0, t[:, None])
    np.testing.assert_allclose(np.array(seen), expected, atol=1e-9)
    # the 200 A swing of coil 5 is slew-limited at first: exactly 1000 A/s
    assert seen[0][4] == pytest.approx(-100 + 1000 / 30.0, abs=1e-9)


def test_coupling_and_saturation() -> None:
    coupling = np.eye(5)
    coupling[4, :4] = 0.2
    sim, rngs = sim_for("5coil", actuator=ActuatorParams(lag=0.01, slew=np.inf, coupling=coupling), trial=QUIET)
    sim.reset(np.ones(1, bool), rngs)
    for _ in range(30):
        sim.step(np.array([[1.0, 1.0, 0, 0, 0.9]]), rngs)
    np.testing.assert_allclose(sim.cur[0], [100, 100, 0, 0, 100.0], atol=1e-6)  # 90 + 0.2*200 = 130 saturates at 100


def test_integration_converges_at_fourth_order_and_default_is_accurate(alpha: float) -> None:
    system = eddy_gym.load_system("5coil")
    centre = system.workspace_center
    currents = stable_currents(system, centre, 56e-6, alpha)

    def run(substeps: int) -> np.ndarray:
        sim, rngs = sim_for(
            system, substeps=substeps, actuator=ActuatorParams(slew=np.inf), trial=QUIET, trajectory="hold"
        )
        sim.reset(np.ones(1, bool), rngs, {"start": centre + [0.004, -0.003, 0.003], "currents": currents})
        action = (currents / 100.0)[None]
        for k in range(150):  # 5 s with a current change half-way
            sim.step(action * (0.9 if 60 <= k < 90 else 1.0), rngs)
        return sim.pos[0].copy()

    ref = run(64)
    errors = [np.linalg.norm(run(s) - ref) for s in (1, 2, 4)]
    assert errors[0] / errors[1] > 10 and errors[1] / errors[2] > 10  # ~16x per halving
    assert errors[1] < 1e-6  # default (2 substeps): below a micrometre after 5 s


def test_constant_stable_current_holds_the_sphere_open_loop(alpha: float) -> None:
    system = eddy_gym.load_system("5coil")
    centre = system.workspace_center
    currents = stable_currents(system, centre, 56e-6, alpha)
    for seed in range(3):  # trial variation on: weight +-10% and drifting, start within 3 mm
        env = eddy_gym.EddySphereEnv("5coil", trajectory="hold", trajectory_kwargs={"duration": 60.0})
        env.reset(seed=seed, options={"currents": currents})
        positions = []
        for _ in range(60 * 30):
            _, _, terminated, truncated, info = env.step((currents / 100).astype(np.float32))
            assert not terminated
            positions.append(info["position"])
        late = np.array(positions[-300:])
        assert np.linalg.norm(late - centre, axis=1).max() < 2e-3
        assert truncated  # the 60 s hold ran to its end


def test_camera_noise_does_not_move_the_sphere(alpha: float) -> None:
    """The plant does not depend on the sensors: two noise settings, same trajectory."""
    system = eddy_gym.load_system("5coil")
    runs = []
    for noise in (CameraNoise(pixel_std=0.1), CameraNoise(pixel_std=3.0)):
        sim, rngs = sim_for(system, camera_noise=noise, trial=QUIET)
        sim.reset(np.ones(1, bool), rngs)
        for _ in range(20):
            sim.step(np.full((1, 5), 0.3), rngs)
        runs.append(sim.pos[0].copy())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_the_vectorised_currents_equal_the_compiled_closed_form() -> None:
    rng = np.random.default_rng(3)
    i0, target = rng.uniform(-100, 100, 400), rng.uniform(-100, 100, 400)
    lag, t = rng.uniform(0.02, 0.3, 400), rng.uniform(0.0, 0.5, 400)
    for slew in (np.inf, 300.0, rng.uniform(100.0, 3000.0, 400)):
        s = np.broadcast_to(slew, (400,))
        expected = [current_at(a, b, c, d, e) for a, b, c, d, e in zip(i0, target, lag, s, t)]
        np.testing.assert_allclose(currents_at(i0, target, lag, slew, t), expected, rtol=1e-12, atol=1e-12)


_INTERPRET = """
import sys
import numpy as np
from eddy_gym.plant.dynamics import advance
d = np.load(sys.argv[1])
plant, episode, const, targets = (d[k] for k in ("plant", "episode", "const", "targets"))
plant, episode, const = (a.view(np.recarray) for a in (plant, episode, const))
work = np.zeros((4, targets.shape[2]))
for step in targets:
    plant["target"][:] = step
    for e in range(plant.shape[0]):
        advance(e, plant, episode, const, work)
np.save(sys.argv[2], np.asarray(plant).view(np.ndarray))
"""


def test_the_compiled_plant_step_equals_its_python_source_to_the_last_bit(tmp_path) -> None:
    """The compiled RK4 period and the same source run by the interpreter with numba off
    (``NUMBA_DISABLE_JIT=1``: every callee in Python too, IEEE doubles and the same libm) agree
    bit for bit over 60 periods of 8 wide-level trials, walls included: the kernels' arithmetic
    has no fast-math and no reordering."""
    import os
    import subprocess
    import sys

    from eddy_gym.plant.dynamics import advance

    n = 8
    sim = EddySimulation("5coil", n_envs=n, randomize="wide")
    sim.reset(np.ones(n, bool), [np.random.default_rng(k) for k in range(n)])
    targets = np.random.default_rng(1).uniform(-100, 100, (60, n, 5))
    np.savez(tmp_path / "in.npz", plant=sim.plant, episode=sim.episode, const=sim.const, targets=targets)
    compiled, work = sim.plant.copy(), np.zeros((4, 5))
    for step in targets:
        compiled["target"][:] = step
        for e in range(n):
            advance(e, compiled, sim.episode, sim.const, work)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    subprocess.run(
        [sys.executable, "-c", _INTERPRET, str(tmp_path / "in.npz"), str(tmp_path / "out.npy")],
        env=env, check=True, timeout=300,
    )  # fmt: skip
    interpreted = np.load(tmp_path / "out.npy")
    for name in compiled.dtype.names or ():
        np.testing.assert_array_equal(compiled[name], interpreted[name], err_msg=name)
    assert compiled["contact"].any() and not compiled["contact"].all()  # the walls were exercised
    assert np.ptp(compiled["pos"], axis=0).min() > 1e-3  # and the trials moved apart
