"""Bundled 5-coil and 4-coil stand-ins: geometry as documented, load by name, save/load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import eddy_gym
from eddy_gym.calibration import BUNDLED_SYSTEMS, load_calibration, save_calibration


def test_unknown_system_lists_bundled_names() -> None:
    with pytest.raises(ValueError, match=r"unknown coil system '6coil'.*\['4coil', '5coil'\]"):
        eddy_gym.load_system("6coil")


def test_missing_file_is_a_clear_error() -> None:
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        eddy_gym.load_system("nope.yaml")


def test_five_coil_geometry_and_workspace() -> None:
    s = eddy_gym.load_system("5coil")
    assert s.n_coils == 5 and s.current_limit == 100.0 and s.frequency == 14.5e3
    np.testing.assert_allclose(s.workspace * 1e3, [[-25, 25], [-25, 25], [0, 50]])
    np.testing.assert_allclose(s.workspace_center * 1e3, [0, 0, 25])
    np.testing.assert_allclose(s.source_positions[4] * 1e3, [0, 0, -45])
    np.testing.assert_allclose(np.linalg.norm(s.source_moments, axis=1), 0.035, rtol=1e-12)
    # coils 1-4 aim at the workspace centre
    for k in range(4):
        to_centre = s.workspace_center - s.source_positions[k]
        np.testing.assert_allclose(s.source_moments[k] / 0.035, to_centre / np.linalg.norm(to_centre), atol=1e-12)


def test_four_coil_workspace_and_broken_symmetry() -> None:
    s = eddy_gym.load_system("4coil")
    assert s.n_coils == 4
    np.testing.assert_allclose(s.workspace_center * 1e3, [0, 0, 57])
    z = s.source_positions[:, 2] * 1e3
    assert z[0] == z[2] != z[1] == z[3]


def test_field_at_centre_is_of_the_papers_order(bundled: eddy_gym.CoilSystem, alpha: float) -> None:
    # Fractions of a mN at 100 A (paper, "Sample Preparation"); the 56 uN sample must be liftable.
    rng = np.random.default_rng(0)
    i = rng.uniform(-100, 100, (20000, bundled.n_coils))
    f = bundled.force(bundled.workspace_center, i, alpha)
    assert 56e-6 < f[:, 2].max() < 5e-3


def test_bundled_systems_round_trip_through_mpem_files(tmp_path: Path) -> None:
    for name, make in BUNDLED_SYSTEMS.items():
        s = make()
        again = load_calibration(save_calibration(s, tmp_path / f"{name}.yaml"))
        p = s.workspace_center
        np.testing.assert_array_equal(again.actuation(p), s.actuation(p))
        np.testing.assert_array_equal(again.workspace, s.workspace)
