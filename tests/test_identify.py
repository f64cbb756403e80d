"""``eddy-gym identify``: plant parameters fitted from a trial's rig columns alone.

Telemetry with known parameters comes from the paper's baseline in the simulator under a
degenerate domain randomization that fixes each parameter; the CSV is written, rewritten
without its ``true_*`` columns, and identified from that file.  The true weight is the
mean of the trial's ``true_weight_N`` (trial variation draws it within +-10% and drifts it).
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

from baselines import PidSqpPolicy
from eddy_cli.main import main
from eddy_gym.calibration import load_system
from eddy_gym.evaluation import evaluate
from eddy_gym.evaluation.telemetry import write_telemetry
from eddy_gym.identification import (
    PARAMETERS,
    fit_lag,
    identify,
    identify_file,
    identify_files,
    load_rig_telemetry,
    write_parameters,
)
from eddy_gym.plant.actuators import current_at
from eddy_gym.plant.randomization import DomainRandomization

DT = 1.0 / 30.0

# (weight N, force scale, lag s, drag scale, seed): far from nominal (56 uN, 1, 0.1 s, 1)
CASES = {
    "light-weak-fast": (40e-6, 0.6, 0.07, 1.0, 11),
    "heavy-strong-slow": (80e-6, 1.6, 0.18, 1.8, 12),
    "heavy-weak-slow": (80e-6, 0.6, 0.18, 1.4, 13),
    "light-strong-fast": (40e-6, 1.6, 0.07, 1.2, 14),
}


def _simulate(weight: float, scale: float, lag: float, drag: float, seed: int, trajectory: str = "cube") -> dict:
    dr = DomainRandomization(
        radius=(0.01, 0.01), weight=(weight, weight), drag_scale=(drag, drag), force_scale=(scale, scale),
        calibration_position=0.0, calibration_strength=0.0, calibration_direction=0.0, lag=(lag, lag),
        coupling=0.0, pixel_std=(0.5, 0.5), dropout=(0.01, 0.01), outlier=(0.002, 0.002), latency_frames=(1, 1),
    )  # fmt: skip
    ev = evaluate(
        PidSqpPolicy("5coil", strategy="min-delta"), "5coil", trajectory, trials=1, seed=seed,
        env_kwargs={"randomize": dr}, progress=False,
    )  # fmt: skip
    trial = ev.trials[0]
    assert not trial.lost, "the baseline lost the sample: pick another seed"
    return trial.telemetry


def _rewrite(src: Path, dst: Path, drop: tuple[str, ...] = ("true_",), edit=None) -> Path:
    """Copy a telemetry CSV leaving out columns whose names start with any of ``drop``;
    ``edit(header, rows)`` may change the rows (lists of strings) in place."""
    with src.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    cols = [k for k, name in enumerate(header) if not name.startswith(drop)]
    header = [header[k] for k in cols]
    rows = [[r[k] for k in cols] for r in rows]
    if edit is not None:
        edit(header, rows)
    with dst.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    return dst


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """Each case's truth and its CSVs: ``full`` (with true_*) and ``rig`` (without)."""
    root = tmp_path_factory.mktemp("identify")
    out = {}
    for name, (weight, scale, lag, drag, seed) in CASES.items():
        tel = _simulate(weight, scale, lag, drag, seed)
        full = write_telemetry(tel, root / f"{name}-full.csv")
        rig = _rewrite(full, root / f"{name}.csv")
        truth = {"force_scale": scale, "weight_N": float(np.mean(tel["weight"])), "lag_s": lag, "drag_scale": drag}
        out[name] = {"truth": truth, "full": full, "rig": rig, "root": root}
    return out


@pytest.fixture(scope="module")
def fits(trials: dict[str, dict]) -> dict[str, tuple]:
    """Each case identified from its rig-only CSV, with the wall time of the call (s)."""
    out = {}
    for name, case in trials.items():
        start = time.perf_counter()
        ident = identify_file(case["rig"], "5coil")
        out[name] = (ident, time.perf_counter() - start)
    return out


# ---------------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("name", list(CASES))
def test_identifies_force_scale_weight_and_lag_from_the_rig_columns(name: str, trials: dict, fits: dict) -> None:
    truth = trials[name]["truth"]
    ident, wall = fits[name]
    header = trials[name]["rig"].read_text().splitlines()[0]
    assert "true_" not in header
    s, w, lag = ident.force_scale, ident.weight_N, ident.lag_s
    assert s.value == pytest.approx(truth["force_scale"], rel=0.15)
    assert w.value == pytest.approx(truth["weight_N"], rel=0.15)
    assert lag.value == pytest.approx(truth["lag_s"], rel=0.20)
    # the uncertainties are honest: the error is within a few standard deviations, and not vanishing; the
    # data's part is small, the calibration prior's (what a calibration error could move) comes on top
    for est, key in ((s, "force_scale"), (w, "weight_N")):
        data = math.sqrt(est.std**2 - est.prior_std**2)
        assert 0.003 * abs(est.value) < data < 0.15 * abs(est.value)
        assert est.prior_std > 0
        assert abs(est.value - truth[key]) < 5.0 * est.std
    assert math.isfinite(ident.drag_scale.value) and ident.drag_scale.std > 0
    # latency from the latency_s column: one camera frame at 30 Hz
    assert ident.latency_s.value == pytest.approx(DT, abs=1e-6)
    assert ident.fit["latency_source"].startswith("latency_s column")
    assert ident.fit["estimator"].startswith("instrumental variables")
    assert wall < 10.0


def test_true_columns_are_never_read(trials: dict, tmp_path: Path) -> None:
    """Garbage in every true_* column changes nothing."""
    case = trials["heavy-strong-slow"]

    def scramble(header: list[str], rows: list[list[str]]) -> None:
        idx = [k for k, n in enumerate(header) if n.startswith("true_")]
        assert len(idx) == 4
        for r in rows:
            for k in idx:
                r[k] = "-12345.0"

    scrambled = _rewrite(case["full"], tmp_path / "scrambled.csv", drop=(), edit=scramble)
    a = identify_file(case["rig"], "5coil").as_dict()
    b = identify_file(scrambled, "5coil").as_dict()
    for key in PARAMETERS:
        assert a[key] == b[key]


def test_latency_from_the_data_without_a_latency_column(trials: dict, tmp_path: Path) -> None:
    case = trials["light-strong-fast"]
    csv_path = _rewrite(case["rig"], tmp_path / "no-latency.csv", drop=("latency_s",))
    tel = load_rig_telemetry(csv_path)
    assert not bool(tel["has_latency"])
    ident = identify(tel, "5coil", source=str(csv_path))
    assert ident.fit["latency_source"].startswith("data")
    frames = ident.latency_s.value / DT
    assert frames == pytest.approx(round(frames), abs=1e-6) and 0 <= round(frames) <= 4
    assert ident.latency_s.std >= DT / math.sqrt(12.0) * (1 - 1e-6)  # at least the quantisation
    truth = case["truth"]
    assert ident.force_scale.value == pytest.approx(truth["force_scale"], rel=0.15)
    assert ident.weight_N.value == pytest.approx(truth["weight_N"], rel=0.15)


def test_a_still_reference_falls_back_to_least_squares() -> None:
    """``hold`` gives the instruments nothing to work with: the fit says so rather than failing."""
    tel = _simulate(56e-6, 1.0, 0.1, 1.0, seed=21, trajectory="hold")
    rig = {k: v for k, v in tel.items() if k not in ("pos", "weight")}
    ident = identify(rig, "5coil")
    assert ident.fit["estimator"].startswith("least squares")
    assert all(math.isfinite(getattr(ident, k).value) and getattr(ident, k).std > 0 for k in PARAMETERS)
    assert ident.force_scale.value == pytest.approx(1.0, rel=0.5)


def test_fit_lag_recovers_a_slew_limited_lag() -> None:
    rng = np.random.default_rng(3)
    n, lag, slew = 600, 0.12, 400.0
    t = np.arange(n) * DT
    cmd = np.repeat(rng.uniform(-100, 100, (n // 15, 3)), 15, axis=0)
    cur = np.zeros((n, 3))
    for k in range(1, n):
        cur[k] = [current_at(cur[k - 1, j], cmd[k, j], lag, slew, DT) for j in range(3)]
    drivers = fit_lag(t, cmd, cur, 100.0)
    assert drivers["lag"] == pytest.approx(lag, rel=1e-4)
    assert drivers["slew_fitted"] and drivers["slew"] == pytest.approx(slew, rel=1e-3)
    assert 0 < drivers["lag_std"] < 1e-3
    assert drivers["coupling"] is None  # uncoupled drivers: the plain model is kept


def test_fit_lag_recovers_the_drivers_coupling() -> None:
    """Each coil follows clip(C i_cmd) through the lag (as the rig plant's drivers do)."""
    rng = np.random.default_rng(4)
    n, lag = 900, 0.15
    coupling = np.eye(4) + rng.uniform(-0.08, 0.08, (4, 4)) * (1 - np.eye(4))
    t = np.arange(n) * DT
    cmd = np.repeat(rng.uniform(-70, 70, (n // 12, 4)), 12, axis=0)
    target = np.clip(cmd @ coupling.T, -100, 100)
    cur = np.zeros((n, 4))
    for k in range(1, n):
        cur[k] = [current_at(cur[k - 1, j], target[k, j], lag, 1e6, DT) for j in range(4)]
    cur += rng.normal(0.0, 0.05, cur.shape)  # current sensor noise (A)
    drivers = fit_lag(t, cmd, cur, 100.0)
    assert drivers["coupling"] is not None
    np.testing.assert_allclose(drivers["coupling"], coupling, atol=5e-3)
    assert drivers["lag"] == pytest.approx(lag, rel=0.01)


def test_identify_fits_the_lag_and_coupling_on_the_rig_plant() -> None:
    """The rig plant's drivers mix the commands (1%, 3x for coil 5 pairs): without the coupling the
    lag fit reads a lag far from the true one (0.36 s for a true 0.18 s at 2%)."""
    import gymnasium as gym

    env = gym.make("EddySphere-5coil-v0", plant="rig")
    env.reset(seed=0)
    truth = env.unwrapped.sim.episode_record(0)
    ev = evaluate(PidSqpPolicy("5coil"), "5coil", "cube", trials=1, seed=0, env_kwargs={"plant": "rig"}, progress=False)
    tel = {k: v for k, v in ev.trials[0].telemetry.items() if not k.startswith("true")}
    ident = identify(tel, "5coil")
    assert ident.lag_s.value == pytest.approx(truth["lag"], rel=0.05)
    np.testing.assert_allclose(ident.fit["coupling"], truth["coupling"], atol=0.02)
    assert np.abs(truth["coupling"] - np.eye(5)).max() > 0.03  # the coupling was there to be found


# ---------------------------------------------------------------------------------- output


def test_the_parameter_file_round_trips(trials: dict, capsys: pytest.CaptureFixture[str]) -> None:
    case = trials["light-weak-fast"]
    out = case["root"] / "params.json"
    assert main(["identify", str(case["rig"]), "--system", "5coil", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "force scale" in printed and str(out) in printed
    doc = json.loads(out.read_text())
    assert set(doc) == {*PARAMETERS, "fit"}
    for key in PARAMETERS:
        assert set(doc[key]) == {"value", "std"}
        assert math.isfinite(doc[key]["value"]) and math.isfinite(doc[key]["std"]) and doc[key]["std"] > 0
    assert doc["fit"]["system"] == "5coil" and doc["fit"]["rows"] == 3270
    assert doc["fit"]["residual_rms_m"] < 1e-3
    again = identify_file(case["rig"], "5coil").as_dict()
    assert {k: again[k] for k in PARAMETERS} == {k: doc[k] for k in PARAMETERS}
    assert [p.name for p in out.parent.iterdir() if p.name.endswith(".part")] == []
    # the file is replaced only when asked
    assert main(["identify", str(case["rig"]), "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    write_parameters(identify_file(case["rig"], "5coil"), out)
    rewritten = json.loads(out.read_text())
    assert {k: rewritten[k] for k in PARAMETERS} == {k: doc[k] for k in PARAMETERS}


# ---------------------------------------------------------------------------------- bad input


def _first_rows(seconds: float):
    def edit(header: list[str], rows: list[list[str]]) -> None:
        t = header.index("t")
        rows[:] = [r for r in rows if float(r[t]) <= seconds]

    return edit


def _set_cell(column: str, value: str, row: int = 100):
    def edit(header: list[str], rows: list[list[str]]) -> None:
        rows[row][header.index(column)] = value

    return edit


def _blank_measurements(fraction: float):
    def edit(header: list[str], rows: list[list[str]]) -> None:
        cols = [header.index(f"meas_{a}") for a in "xyz"]
        for r in rows[: int(fraction * len(rows))]:
            for k in cols:
                r[k] = ""

    return edit


BAD = {
    "missing-column": (dict(drop=("true_", "i_meas_2")), "i_meas_2"),
    "not-numbers": (dict(edit=_set_cell("meas_x", "abc")), "abc"),
    "nan-current": (dict(edit=_set_cell("i_cmd_1", "nan")), "i_cmd_1"),
    "inf-current": (dict(edit=_set_cell("i_meas_4", "inf", row=7)), "i_meas_4"),
    "too-short": (dict(edit=_first_rows(12.0)), "at least 20 s"),
    "few-measurements": (dict(edit=_blank_measurements(0.7)), "valid measurement"),
    "no-rows": (dict(edit=lambda header, rows: rows.clear()), "no rows"),
}


@pytest.fixture(scope="module")
def bad_files(trials: dict) -> dict[str, tuple[Path, str]]:
    case = trials["light-weak-fast"]
    out = {}
    for name, (kwargs, needle) in BAD.items():
        out[name] = (_rewrite(case["full"], case["root"] / f"bad-{name}.csv", **kwargs), needle)
    empty = case["root"] / "bad-empty.csv"
    empty.write_text("")
    out["empty"] = (empty, "empty")
    return out


@pytest.mark.parametrize("name", [*BAD, "empty"])
def test_bad_telemetry_is_refused_in_one_line(name: str, bad_files: dict) -> None:
    path, needle = bad_files[name]
    with pytest.raises(ValueError) as info:
        identify_file(path, "5coil")
    message = str(info.value)
    assert "\n" not in message
    assert needle in message and "allowed" in message


def test_wrong_coil_count_for_the_system_is_refused(trials: dict) -> None:
    with pytest.raises(ValueError, match=r"5 coils .* has 4; allowed"):
        identify_file(trials["light-weak-fast"]["rig"], "4coil")


@pytest.mark.parametrize("name", ["missing-column", "nan-current", "too-short", "few-measurements", "empty"])
def test_the_cli_exits_2_with_one_line(name: str, bad_files: dict, capsys: pytest.CaptureFixture[str]) -> None:
    path, needle = bad_files[name]
    out = path.with_suffix(".json")
    assert main(["identify", str(path), "--system", "5coil", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("eddy-gym identify: error: ") and needle in lines[0]
    assert captured.out == "" and not out.exists()


def test_the_cli_refuses_a_system_that_does_not_match(trials: dict, capsys: pytest.CaptureFixture[str]) -> None:
    case = trials["light-weak-fast"]
    out = case["root"] / "wrong-system.json"
    assert main(["identify", str(case["rig"]), "--system", "4coil", "--out", str(out)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "has 4" in lines[0] and not out.exists()


# ---------------------------------------------------------------------------------- calibration error


def test_the_calibration_columns_are_the_forces_derivatives_in_the_dipoles_parameters() -> None:
    """A small error of coil 5's dipole (0.3 mm, 0.5 deg, 2%) changes the force as the columns predict."""
    from eddy_gym.identification.calibration_error import (
        PRIOR_DIRECTION_RAD,
        PRIOR_POSITION_M,
        PRIOR_STRENGTH,
        calibration_columns,
        source_force,
    )
    from eddy_gym.plant.sample import SphereSample

    system = load_system("5coil")
    alpha = SphereSample().alpha(system.frequency)
    rng = np.random.default_rng(0)
    points = np.array([0.0, 0.0, 0.025]) + 0.008 * rng.uniform(-1, 1, (50, 3))
    currents = 80.0 * rng.uniform(-1, 1, (50, 5))
    pos, mom = system.source_positions, system.source_moments
    np.testing.assert_allclose(
        source_force(points, currents, pos, mom, system.source_coil, alpha), system.force(points, currents, alpha),
        rtol=1e-12, atol=1e-18,
    )  # fmt: skip
    d = mom[4] / np.linalg.norm(mom[4])  # coil 5 points up: a tilt about x is one of its tilt axes, up to sign
    shift, tilt, gain = np.array([0.0, 0.3e-3, -0.2e-3]), math.radians(0.5), 0.02
    true_pos, true_mom = pos.copy(), mom.copy()
    true_pos[4] += shift
    true_mom[4] *= 1.0 + gain
    cols = calibration_columns(system, points, currents, alpha)[24:30]  # coil 5's six
    err = source_force(points, currents, true_pos, true_mom, system.source_coil, alpha) - system.force(
        points, currents, alpha
    )
    coef = np.concatenate([shift / PRIOR_POSITION_M, [0.0, 0.0], [gain / PRIOR_STRENGTH]])
    predicted = np.einsum("k,kpi->pi", coef, cols)
    assert np.linalg.norm(err - predicted) < 0.03 * np.linalg.norm(err)  # linear to second order
    # a tilt: the two tilt columns span the moment's perpendicular plane
    true_mom = mom.copy()
    axis = np.cross(d, [1.0, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    true_mom[4] = np.linalg.norm(mom[4]) * (math.cos(tilt) * d + math.sin(tilt) * axis)
    err = source_force(points, currents, pos, true_mom, system.source_coil, alpha) - system.force(
        points, currents, alpha
    )
    basis = cols[3:5].reshape(2, -1).T
    c, *_ = np.linalg.lstsq(basis, err.reshape(-1), rcond=None)
    assert np.linalg.norm(basis @ c - err.reshape(-1)) < 0.03 * np.linalg.norm(err)
    assert math.hypot(*c) * PRIOR_DIRECTION_RAD == pytest.approx(tilt, rel=0.03)


def test_identify_on_rig_plant_telemetry_fits_the_calibration_error_and_recovers_the_weight() -> None:
    """On the rig plant the calibration is off (R^2 ~ 0.988): with the calibration error fitted the force
    scale and the weight come back within 15% on this cube trial (docs: over 20 cube trials both did in
    18 with min-power, 8 with min-delta, on seeds 5000-5019)."""
    tel, scale, weight = _rig_trial(5003, "cube")
    fitted, trusted = identify(tel, "5coil"), identify(tel, "5coil", calibration="trust")
    assert fitted.fit["calibration_error"]["parameters"] == 33  # 6 per dipole and the near field's 3
    assert trusted.fit["calibration_error"] is None
    assert fitted.weight_N.value == pytest.approx(weight, rel=0.15)
    assert fitted.force_scale.value == pytest.approx(scale, rel=0.15)


def _rig_trial(
    seed: int, trajectory: str, strategy: str = "min-power", plant_set: dict | None = None
) -> tuple[dict, float, float]:
    """A rig-plant trial of the paper's controller: its rig columns, its true force scale and its
    true weight (the trial's mean: it drifts)."""
    from eddy_gym.envs.simulation import EddySimulation

    sim = EddySimulation("5coil", n_envs=1, plant="rig", trajectory=trajectory, plant_set=plant_set)
    sim.reset(np.ones(1, bool), [np.random.default_rng(seed)])
    scale = sim.trial_info(0)["plant"]["force_scale"]
    ev = evaluate(
        PidSqpPolicy("5coil", strategy=strategy), "5coil", trajectory, trials=1, seed=seed,
        env_kwargs={"plant": "rig", "plant_set": plant_set}, progress=False,
    )  # fmt: skip
    trial = ev.trials[0]
    assert not trial.lost
    tel = {k: v for k, v in trial.telemetry.items() if not k.startswith("true")}
    return tel, scale, float(np.mean(trial.telemetry["weight"]))


def test_an_excited_rig_trial_gives_the_force_scale_and_weight_within_15_percent_with_honest_stds() -> None:
    """The identification trial (``excite``: the cube plus a 0.3 mm dither) on the rig plant, calibration
    error fitted: force scale and weight within 15% (docs: 19 of 20 validation and 20 of 20 test seeds),
    the force scale's truth within 2 standard deviations, which now carry the calibration prior's
    spread (trusting the calibration claims a far smaller one). The true force scale is set to 1.4: the
    rig plant's own 1 +- 5% would pass the check for any estimate near 1."""
    tel, scale, weight = _rig_trial(1000, "excite", plant_set={"force_scale": 1.4})
    assert scale == 1.4
    fitted, trusted = identify(tel, "5coil"), identify(tel, "5coil", calibration="trust")
    assert fitted.force_scale.value == pytest.approx(scale, rel=0.15)
    assert fitted.weight_N.value == pytest.approx(weight, rel=0.15)
    assert abs(fitted.force_scale.value - scale) <= 2.0 * fitted.force_scale.std
    prior = fitted.fit["calibration_error"]["std_from_the_prior"]["force_scale"]
    assert 0.0 < prior <= fitted.force_scale.std
    assert fitted.force_scale.std > 2.0 * trusted.force_scale.std


def test_a_weak_instrument_still_uses_the_reference_and_says_so() -> None:
    """A moving reference whose first-stage partial R^2 is low (0.19 on this rig trial) keeps the
    instrumental-variable fit, labelled weak (least squares took the force scale 50-85% low on such
    trials)."""
    tel, scale, weight = _rig_trial(1019, "excite")
    ident = identify(tel, "5coil")
    assert ident.fit["instrument_partial_r2"]["force_scale"] < 0.2
    assert ident.fit["estimator"].startswith("instrumental variables (reference; weak: partial R^2 0.1")
    assert ident.fit["calibration_error"]["parameters"] == 33
    assert ident.force_scale.value == pytest.approx(scale, rel=0.15)
    assert ident.weight_N.value == pytest.approx(weight, rel=0.15)


def test_the_cli_warns_where_a_trial_leaves_the_force_scale_open() -> None:
    from eddy_cli.commands.identify import undetermined_force_scale

    assert undetermined_force_scale({"force_scale": {"value": 1.0, "std": 0.09}}) is None
    for value, std in ((-15.8, 26.0), (0.8, 0.45), (0.0, 0.01)):
        warning = undetermined_force_scale({"force_scale": {"value": value, "std": std}})
        assert warning is not None and f"({value:.3g} +- {std:.2g})" in warning and "--trajectory excite" in warning


def test_several_files_are_fitted_one_by_one_and_pooled(trials: dict, tmp_path: Path, capsys) -> None:
    weight, scale, lag, drag, _ = CASES["heavy-strong-slow"]
    again = write_telemetry(_simulate(weight, scale, lag, drag, seed=31), tmp_path / "again-full.csv")
    files = [trials["heavy-strong-slow"]["rig"], _rewrite(again, tmp_path / "again.csv")]
    ident = identify_files(files, "5coil")
    single = [identify_file(f, "5coil") for f in files]
    assert [f["source"] for f in ident.fit["files"]] == [str(f) for f in files]
    for key in PARAMETERS:
        values = [getattr(s, key).value for s in single]
        assert min(values) - 1e-12 <= getattr(ident, key).value <= max(values) + 1e-12, key
    assert ident.force_scale.value == pytest.approx(scale, rel=0.07)
    assert ident.lag_s.value == pytest.approx(lag, rel=0.05)
    out = tmp_path / "pooled.json"
    assert main(["identify", *map(str, files), "--system", "5coil", "--out", str(out)]) == 0
    assert "pooled over 2 files" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert {k: doc[k]["value"] for k in PARAMETERS} == {k: getattr(ident, k).value for k in PARAMETERS}
    assert identify_files(files[:1], "5coil").as_dict() == single[0].as_dict()


def test_a_corrected_calibration_applies_the_fitted_coefficients_in_full() -> None:
    """``corrected_system`` with zero coefficients is the calibration; with small ones its force moves as
    the columns predict (to second order); it keeps the name, and takes an identified coupling."""
    from eddy_gym.identification.calibration_error import calibration_columns, corrected_system
    from eddy_gym.plant.sample import SphereSample

    system = load_system("5coil")
    alpha = SphereSample().alpha(system.frequency)
    rng = np.random.default_rng(0)
    points = np.array([0.0, 0.0, 0.025]) + 0.008 * rng.uniform(-1, 1, (50, 3))
    currents = 80.0 * rng.uniform(-1, 1, (50, 5))
    same = corrected_system(system, np.zeros(30))
    np.testing.assert_array_equal(same.force(points, currents, alpha), system.force(points, currents, alpha))
    c = 0.3 * rng.standard_normal(30)
    moved = corrected_system(system, c, coupling=np.eye(5) * 1.01)
    err = moved.force(points, currents, alpha) - system.force(points, currents, alpha)
    predicted = np.einsum("k,kpi->pi", c, calibration_columns(system, points, currents, alpha))
    assert np.linalg.norm(err - predicted) < 0.05 * np.linalg.norm(err)
    assert moved.name == system.name and np.allclose(moved.coupling, np.eye(5) * 1.01)
    # with the near-field source: a sixth dipole, under the floor, whose force the last 3 columns predict
    c = 0.3 * rng.standard_normal(33)
    moved = corrected_system(system, c)
    assert len(moved.source_positions) == 6 and moved.source_positions[-1][2] < system.workspace[2, 0]
    err = moved.force(points, currents, alpha) - system.force(points, currents, alpha)
    predicted = np.einsum("k,kpi->pi", c, calibration_columns(system, points, currents, alpha, near_field=True))
    assert np.linalg.norm(err - predicted) < 0.05 * np.linalg.norm(err)
    with pytest.raises(ValueError, match="30 finite values"):
        corrected_system(system, np.zeros(29))


def test_pooling_weights_by_inverse_variance_and_widens_by_the_scatter() -> None:
    from eddy_gym.identification import Estimate, Identification, pool

    def ident(v: float, s: float) -> Identification:
        e = Estimate(v, s)
        return Identification(force_scale=e, weight_N=e, drag_scale=e, lag_s=e, latency_s=e)

    agree = pool([ident(1.0, 0.1), ident(1.1, 0.2)], ["a", "b"])
    w = np.array([1 / 0.1**2, 1 / 0.2**2])
    assert agree.force_scale.value == pytest.approx((w @ [1.0, 1.1]) / w.sum())
    assert agree.force_scale.std == pytest.approx(1 / math.sqrt(w.sum()))  # chi^2/dof < 1: not widened
    apart = pool([ident(1.0, 0.01), ident(2.0, 0.01)], ["a", "b"])
    chi2 = 2 * (0.5 / 0.01) ** 2
    assert apart.force_scale.value == pytest.approx(1.5)
    assert apart.force_scale.std == pytest.approx(math.sqrt(chi2 / 2e4))  # widened by the scatter
    assert [f["source"] for f in apart.fit["files"]] == ["a", "b"]
    with pytest.raises(ValueError, match="at least one"):
        pool([], [])

    # the calibration prior's part is shared by the trials: averaged, not shrunk; all-prior stds stay finite
    def priored(v: float, s: float, p: float) -> Identification:
        e = Estimate(v, s, p)
        return Identification(force_scale=e, weight_N=e, drag_scale=e, lag_s=e, latency_s=e)

    many = pool([priored(1.0 + 0.001 * k, 0.1, 0.08) for k in range(9)], [str(k) for k in range(9)])
    assert many.force_scale.prior_std == pytest.approx(0.08)
    assert many.force_scale.std == pytest.approx(math.hypot(0.06 / 3, 0.08))  # data part 0.06 / sqrt(9)
    flat = pool([priored(1.0, 0.1, 0.1), priored(1.2, 0.1, 0.1)], ["a", "b"])
    assert flat.force_scale.value == pytest.approx(1.1) and flat.force_scale.std == pytest.approx(0.1)


def test_the_same_file_twice_is_refused(trials: dict) -> None:
    path = trials["light-weak-fast"]["rig"]
    with pytest.raises(ValueError, match="more than once"):
        identify_files([path, path], "5coil")


def test_the_twin_of_a_rig_trial_runs_from_the_command_line(tmp_path: Path, capsys) -> None:
    """identify --calibration-out writes the corrected calibration; evaluate --plant-calibration runs the
    plant on it while the controller keeps the bundled one: the same trial as the Python twin, and closer to
    the rig trial's estimate RMSE than the five parameters alone (--plant-file)."""
    from eddy_gym.identification.calibration_error import corrected_system

    seed = 6001
    ev = evaluate(
        PidSqpPolicy("5coil"), "5coil", "cube", trials=1, seed=seed, env_kwargs={"plant": "rig"}, progress=False
    )
    full = write_telemetry(ev.trials[0].telemetry, tmp_path / "rig-full.csv")
    rig = _rewrite(full, tmp_path / "rig.csv")
    params, calib = tmp_path / "params.json", tmp_path / "corrected.yaml"
    assert main(["identify", str(rig), "--out", str(params), "--calibration-out", str(calib)]) == 0
    assert "corrected calibration" in capsys.readouterr().out
    runs = {}
    for name, extra in {"twin": ["--plant-calibration", str(calib)], "parameters": []}.items():
        out = tmp_path / name
        argv = ["evaluate", "--trials", "1", "--seed", str(seed), "--plant-file", str(params), "--out", str(out)]
        assert main([*argv, *extra, "--no-figures", "--no-progress"]) == 0
        runs[name] = json.loads((out / "summary.json").read_text())
    assert runs["twin"]["config"]["plant_calibration"] == str(calib)
    ident = identify_file(rig, "5coil")
    fitted = corrected_system(
        load_system("5coil"), ident.fit["calibration_error"]["coefficients_in_prior_std"], ident.fit["coupling"]
    )
    plant_set = {k: getattr(ident, k).value for k in ("force_scale", "weight_N", "drag_scale", "lag_s")}
    plant_set["latency_s"] = round(ident.latency_s.value * 30) / 30
    py = evaluate(
        PidSqpPolicy("5coil"), fitted, "cube", trials=1, seed=seed, env_kwargs={"plant_set": plant_set},
        progress=False, system_name="5coil",
    )  # fmt: skip
    twin_est = runs["twin"]["trials"][0]["rmse_est_mm"]
    assert twin_est == pytest.approx(py.trials[0].rmse_est_mm, rel=1e-9)
    rig_est = ev.trials[0].rmse_est_mm
    assert abs(twin_est - rig_est) < abs(runs["parameters"]["trials"][0]["rmse_est_mm"] - rig_est)
    # refused: a calibration for other coils, and a corrected calibration from several files
    four = tmp_path / "four.yaml"
    from eddy_gym.calibration import save_calibration

    save_calibration(load_system("4coil"), four)
    assert main(["evaluate", "--trials", "1", "--plant-calibration", str(four), "--out", str(tmp_path / "x")]) == 2
    assert "--plant-calibration" in capsys.readouterr().err
    assert (
        main(
            [
                "identify",
                str(rig),
                str(full),
                "--out",
                str(tmp_path / "p2.json"),
                "--calibration-out",
                str(tmp_path / "c2.yaml"),
            ]
        )
        == 2
    )
    assert "one telemetry file" in capsys.readouterr().err
