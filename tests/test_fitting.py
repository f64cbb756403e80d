"""Dipole fitting recovers known systems from synthetic noisy measurements."""

from __future__ import annotations

import numpy as np
import pytest

import eddy_gym
from eddy_gym.calibration import Coil, CoilSystem, DipoleSource, Measurements, fit


def synthetic(system: CoilSystem, n: int, noise: float, rng: np.random.Generator) -> Measurements:
    """Random probe positions in a 5 cm box, random currents, Gaussian field noise (fraction of field std)."""
    ws = system.workspace if system.workspace is not None else np.array([[-0.025, 0.025]] * 3)
    p = rng.uniform(ws[:, 0], ws[:, 1], (n, 3))
    i = rng.uniform(-100, 100, (n, system.n_coils))
    b = system.field(p, i)
    return Measurements(p, i, b + rng.normal(scale=noise * b.std(), size=b.shape))


def two_source_system() -> CoilSystem:
    coils = []
    for k, angle in enumerate((0.0, 2.1, 4.2)):
        c = np.array([np.cos(angle), np.sin(angle), 0.3]) * 0.09
        d = -c / np.linalg.norm(c)
        sources = (
            DipoleSource("Src_0", c, d, 3e-9),
            DipoleSource("Src_1", 1.25 * c + [0, 0, 0.01], d, 1.2e-9),
        )
        coils.append(Coil(f"Coil_{k}", sources))
    return CoilSystem("two-source", tuple(coils))


def test_fit_recovers_one_source_per_coil_system(rng: np.random.Generator) -> None:
    truth = eddy_gym.load_system("5coil")
    result = fit(synthetic(truth, 300, 0.01, rng), sources_per_coil=1)
    assert result.success
    assert result.r_squared > 0.99
    err_mm = np.linalg.norm(result.system.source_positions - truth.source_positions, axis=1) * 1e3
    assert err_mm.max() < 1.0
    np.testing.assert_allclose(result.system.source_moments, truth.source_moments, rtol=0.03, atol=1e-3)
    # the fitted model predicts fresh measurements as well as the truth does
    fresh = synthetic(truth, 50, 0.0, rng)
    pred = result.system.field(fresh.positions, fresh.currents)
    assert np.abs(pred - fresh.fields).max() < 0.02 * np.abs(fresh.fields).max()


def test_multi_source_fit_reports_r2_and_beats_single_source(rng: np.random.Generator) -> None:
    truth = two_source_system()
    meas = synthetic(truth, 200, 0.002, rng)
    one = fit(meas, 1)
    two = fit(meas, 2)
    assert [len(c.sources) for c in two.system.coils] == [2, 2, 2]
    assert 0.99 < one.r_squared < two.r_squared <= 1.0
    noise = 0.002 * meas.fields.std()
    assert two.rmse < 1.2 * noise < one.rmse  # two sources reach the noise floor, one does not
    np.testing.assert_allclose(two.residuals, meas.fields - two.system.field(meas.positions, meas.currents), atol=1e-15)


def test_fit_accepts_rows_and_initial_positions(rng: np.random.Generator) -> None:
    truth = eddy_gym.load_system("4coil")
    meas = synthetic(truth, 120, 0.005, rng)
    rows = np.hstack([meas.positions, meas.currents, meas.fields])
    start = truth.source_positions + rng.normal(scale=0.005, size=(4, 3))
    result = fit(Measurements.from_rows(rows, 4), 1, initial_positions=start, workspace=truth.workspace)
    assert np.linalg.norm(result.system.source_positions - truth.source_positions, axis=1).max() < 1e-3
    np.testing.assert_array_equal(result.system.workspace, truth.workspace)


def test_fit_input_errors(rng: np.random.Generator) -> None:
    truth = eddy_gym.load_system("4coil")
    meas = synthetic(truth, 10, 0.0, rng)
    with pytest.raises(ValueError, match="fewer than the 48 unknowns"):
        fit(meas, 2)
    with pytest.raises(ValueError, match="sources_per_coil must be >= 1"):
        fit(meas, [1, 0, 1, 1])
    with pytest.raises(ValueError, match=r"initial_positions must have shape \(4, 3\)"):
        fit(meas, 1, initial_positions=np.zeros((3, 3)))
    bad = meas.fields.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"fields has non-finite values in rows \[3\]"):
        Measurements(meas.positions, meas.currents, bad)
    with pytest.raises(ValueError, match="rows must have 3 \\+ 4 \\+ 3 = 10 columns"):
        Measurements.from_rows(np.zeros((5, 9)), 4)
