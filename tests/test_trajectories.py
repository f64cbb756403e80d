"""Trajectories (docs/env.md): the paper's cube, hold, random smooth paths, the excited cube."""

from __future__ import annotations

import numpy as np
import pytest

import eddy_gym
from eddy_gym.tasks.trajectories import (
    CUBE_DURATION,
    EXCITE_AMPLITUDE,
    EXCITE_PERIODS,
    cube,
    excite,
    hold,
    make_trajectory,
    random_path,
)


@pytest.mark.parametrize(("system", "levels"), [("5coil", (20.0, 30.0)), ("4coil", (52.0, 62.0))])
def test_cube_is_the_papers(system: str, levels: tuple[float, float]) -> None:
    ws = eddy_gym.load_system(system).workspace
    c = cube(ws)
    assert c.duration == CUBE_DURATION == 109.0 and c.settle == 10.0
    centre = ws.mean(axis=1)
    p, v = c.sample(np.linspace(0, 10, 50))
    np.testing.assert_allclose(p, np.tile(centre, (50, 1)))  # settles at the centre
    z = c.waypoints[:, 2] * 1e3
    assert set(np.round(z[2:], 6)) == set(levels)
    xy = c.waypoints[2:, :2] * 1e3
    assert np.abs(xy).max() == pytest.approx(5.0)  # the 10 mm square
    np.testing.assert_allclose(c.waypoints[2] * 1e3, [-5, -5, levels[0]])
    speeds = np.linalg.norm(c.sample(np.linspace(10.01, 108.99, 500))[1], axis=1) * 1e3
    np.testing.assert_allclose(speeds, speeds[0])
    assert speeds[0] == pytest.approx(1.0, abs=0.01)  # about 1 mm/s


def test_hold_and_bad_points() -> None:
    ws = eddy_gym.load_system("5coil").workspace
    h = hold(ws, [0.01, 0, 0.03], duration=30)
    np.testing.assert_allclose(h.position([0, 15, 30, 40]), np.tile([0.01, 0, 0.03], (4, 1)))
    with pytest.raises(ValueError, match="must lie inside the workspace"):
        hold(ws, [0.0, 0.0, 0.2])


def test_random_paths_are_smooth_seeded_and_inside() -> None:
    ws = eddy_gym.load_system("5coil").workspace
    a = random_path(ws, np.random.default_rng(1), duration=80.0)
    b = random_path(ws, np.random.default_rng(1), duration=80.0)
    c = random_path(ws, np.random.default_rng(2), duration=80.0)
    np.testing.assert_array_equal(a.waypoints, b.waypoints)
    assert not np.array_equal(a.waypoints, c.waypoints)
    assert a.duration == 80.0
    t = np.linspace(0, 80, 8001)
    p, v = a.sample(t)
    assert np.all(p >= ws[:, 0] + 0.015 - 1e-12) and np.all(p <= ws[:, 1] - 0.015 + 1e-12)
    # velocity is continuous: legs last >= 1 s at <= 3 mm/s, so |a| <= (pi^2/2) * 3 mm/s^2
    assert np.abs(np.diff(v, axis=0)).max() / 0.01 < np.pi**2 / 2 * 3e-3 + 1e-6
    assert np.linalg.norm(v, axis=1).max() < 3e-3 * np.pi / 2 + 1e-9
    # the position is the integral of the velocity
    np.testing.assert_allclose(np.cumsum(v[:-1] * 0.01, axis=0)[-1] + p[0], p[-1], atol=2e-5)


def test_unknown_trajectory_lists_the_choices() -> None:
    with pytest.raises(
        ValueError, match=r"unknown trajectory 'spiral'; choose one of \['cube', 'excite', 'hold', 'random'\]"
    ):
        make_trajectory("spiral", eddy_gym.load_system("5coil").workspace)


def test_excite_is_the_cube_plus_a_sinusoid_per_axis() -> None:
    """After its 5 s ramp the dither is 0.3 mm at periods 3, 4 and 5 s on x, y, z, to within the
    straight segments' chord error (under 1 um); before the settle ends it is the cube's."""
    ws = eddy_gym.load_system("5coil").workspace
    c, e = cube(ws), excite(ws)
    assert e.duration == c.duration and e.settle == c.settle and e.name == "excite"
    t = np.linspace(15.0, 108.0, 4001)
    want = EXCITE_AMPLITUDE * np.sin(2 * np.pi * t[:, None] / np.asarray(EXCITE_PERIODS))
    np.testing.assert_allclose(e.position(t) - c.position(t), want, atol=1e-6)
    early = np.linspace(0.0, 10.0, 101)
    np.testing.assert_allclose(e.position(early), c.position(early), atol=1e-12)
    peak = np.abs(e.position(t) - c.position(t)).max(axis=0)
    assert np.all(peak > 0.99 * EXCITE_AMPLITUDE)
    np.testing.assert_allclose(make_trajectory("excite", ws).waypoints, e.waypoints)
    with pytest.raises(ValueError, match=r"excite amplitude must be a number in \[0, 2e-3\] m, got 0.01"):
        excite(ws, amplitude=0.01)
    with pytest.raises(ValueError, match=r"excite amplitude must be a number .* got '0.3'"):
        excite(ws, amplitude="0.3")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="three periods of at least 0.5 s, got 3.0"):
        excite(ws, periods=3.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="three periods of at least 0.5 s"):
        excite(ws, periods=(3.0, 0.1, 5.0))
