"""Metrics (docs/evaluation.md): RMSE, mean power, the coil-switching detector."""

from __future__ import annotations

import numpy as np
import pytest

import eddy_gym
from eddy_gym.calibration import CoilSystem
from eddy_gym.tasks.metrics import count_switches, mean_power, rmse_mm, switch_flags, switch_times

DT = 1 / 30


def series(*segments: tuple[float, float, float]) -> np.ndarray:
    """Piecewise-linear current of coil 0 (others zero) from (duration s, start A, end A) segments."""
    parts = [np.linspace(a, b, int(round(d / DT)), endpoint=False) for d, a, b in segments]
    i = np.concatenate(parts)
    return np.stack([i, np.zeros_like(i)], axis=1)


def test_rmse_skips_the_settle_time_and_is_in_mm() -> None:
    t = np.arange(0, 20, 0.5)
    ref = np.zeros((len(t), 3))
    pos = np.where(t[:, None] < 10, 0.05, 0.0) + np.array([0.0, 0.003, 0.004]) * (t[:, None] >= 10)
    assert rmse_mm(t, pos, ref, settle=10.0) == pytest.approx(5.0)


def test_mean_power_is_the_papers_p_bar() -> None:
    i = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 1.0]])
    assert mean_power(i) == pytest.approx((25 + 0 + 2) / 3)


def test_a_fast_large_sign_change_is_one_event() -> None:
    i = series((2, 60, 60), (0.2, 60, -60), (3, -60, -60))
    assert count_switches(i, DT, 100.0) == 1
    assert switch_times(i, DT, 100.0)[0] == pytest.approx(2.1, abs=0.1)  # mid-swing


def test_small_or_slow_sign_changes_are_not_events() -> None:
    assert count_switches(series((1, 10, 10), (0.1, 10, -10), (1, -10, -10)), DT, 100.0) == 0  # 20 A < 40 A
    assert count_switches(series((1, 40, 40), (4, 40, -40), (1, -40, -40)), DT, 100.0) == 0  # 80 A over 4 s


def test_events_within_one_second_count_once() -> None:
    burst = series((1, 50, 50), (0.1, 50, -50), (0.4, -50, -50), (0.1, -50, 50), (2, 50, 50))
    assert count_switches(burst, DT, 100.0) == 1
    apart = series((1, 50, 50), (0.1, 50, -50), (2.0, -50, -50), (0.1, -50, 50), (2, 50, 50))
    assert count_switches(apart, DT, 100.0) == 2


def test_switch_flags_need_opposite_signs() -> None:
    i = series((1, 5, 5), (0.1, 5, 90), (1, 90, 90))  # big swing, same sign
    assert not switch_flags(i, DT, 100.0).any()


def test_env_coil_switch_flag_is_the_offline_detector() -> None:
    five = eddy_gym.load_system("5coil")
    tank = CoilSystem(five.name, five.coils, workspace=np.array([[-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0]]))
    env = eddy_gym.EddySphereEnv(tank, trajectory="hold", trajectory_kwargs={"point": [0, 0, 0.5]})
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    commanded, flags = [], []
    action = np.zeros(5)
    for k in range(300):
        if k % 13 == 0:
            action = rng.uniform(-1, 1, 5) * (rng.uniform(size=5) < 0.5)
        _, _, terminated, _, info = env.step(action.astype(np.float32))
        commanded.append(info["currents_commanded"])
        flags.append(info["coil_switch"])
        if terminated:
            break
    offline = switch_flags(np.array(commanded), DT, 100.0).any(axis=1)
    assert offline.sum() > 3
    np.testing.assert_array_equal(np.array(flags), offline)
