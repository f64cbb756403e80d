"""The rig-realistic plant and fixed plant parameters: each error source does what its docs say."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from eddy_cli.main import main
from eddy_cli.plant_options import PLANT_CHOICES
from eddy_gym.envs.simulation import EddySimulation
from eddy_gym.kernels.fastfield import actuation_at
from eddy_gym.plant.rig import PLANTS, RigPlant, calibration_r2
from eddy_gym.plant.settings import PLANT_PARAMETERS, load_plant_file, parse_plant_set

HOLD = {"trajectory": "hold", "trajectory_kwargs": {"duration": 20.0}}


def _rngs(n: int, seed: int = 0) -> list[np.random.Generator]:
    return [np.random.default_rng(seed + k) for k in range(n)]


def _run(sim: EddySimulation, steps: int, rngs: list[np.random.Generator], currents: np.ndarray | None = None):
    """Step every trial with fixed currents (default: none); yields after each step."""
    a = np.zeros((sim.n, sim.system.n_coils)) if currents is None else currents / sim.limit
    for _ in range(steps):
        sim.step(a, rngs)
        yield


def test_the_cli_plant_choices_are_the_library_ones() -> None:
    assert PLANT_CHOICES == PLANTS


def test_the_nominal_plant_is_the_default_and_draws_the_same_streams() -> None:
    a = EddySimulation("5coil", n_envs=2, **HOLD)
    b = EddySimulation("5coil", n_envs=2, plant="nominal", **HOLD)
    ra, rb = _rngs(2), _rngs(2)
    a.reset(np.ones(2, bool), ra)
    b.reset(np.ones(2, bool), rb)
    for _ in zip(_run(a, 50, ra), _run(b, 50, rb)):
        pass
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.sensors["last"], b.sensors["last"])
    assert not a.const["rig"][0] and np.all(a.plant["flow"] == 0) and np.all(a.sensors["bias"] == 0)


def _field_error(sim: EddySimulation, k: int, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """|B_true - B_nominal| (T) of trial ``k`` at ``points`` (P, 3), each with random currents."""
    s = sim.system
    coil = sim.const["src_coil"][0]
    nominal_pos = np.vstack([s.source_positions, sim.episode["src_pos"][k, -1:]])
    nominal_mom = np.vstack([s.source_moments, np.zeros((1, 3))])
    out = np.empty(len(points))
    for j, p in enumerate(points):
        cur = s.current_limit * (2.0 * rng.random(s.n_coils) - 1.0)
        true = actuation_at(p, sim.episode["src_pos"][k], sim.episode["src_mom"][k], coil, s.n_coils)[:3] @ cur
        nominal = actuation_at(p, nominal_pos, nominal_mom, coil, s.n_coils)[:3] @ cur
        out[j] = math.hypot(*(true - nominal))
    return out


def test_rig_calibration_error_matches_the_papers_fit_quality_and_sits_near_coil_5() -> None:
    """R^2 ~ 0.988 as the paper's fit, with most of the error near coil 5 (under the workspace floor):
    the near-field source carries most of the R^2 loss, and the field error falls with height."""
    sim = EddySimulation("5coil", n_envs=40, plant="rig", **HOLD)
    sim.reset(np.ones(40, bool), _rngs(40))
    s = sim.system
    coil = sim.const["src_coil"][0]
    nominal_pos = np.broadcast_to(np.vstack([s.source_positions, sim.episode["src_pos"][0, -1:]]), (40, 6, 3))
    nominal_mom = np.vstack([s.source_moments, np.zeros((1, 3))])

    def r2(k: int, moments: np.ndarray) -> float:
        return calibration_r2(
            nominal_pos[k], nominal_mom, sim.episode["src_pos"][k], moments, coil, s.workspace, s.current_limit,
            np.random.default_rng(k),
        )  # fmt: skip

    full = [r2(k, sim.episode["src_mom"][k]) for k in range(40)]
    dipoles_only = [r2(k, np.vstack([sim.episode["src_mom"][k, :-1], np.zeros((1, 3))])) for k in range(40)]
    assert 0.980 <= float(np.median(full)) <= 0.993  # the paper's calibration: R^2 = 0.988
    loss, dipole_loss = 1.0 - float(np.median(full)), 1.0 - float(np.median(dipoles_only))
    assert dipole_loss < 0.35 * loss  # most of the error is the near-field source's
    # the near-field source sits between coil 5 and the workspace floor, 8 mm under it
    np.testing.assert_allclose(sim.episode["src_pos"][:, -1], np.broadcast_to([0.0, 0.0, -8e-3], (40, 3)))
    assert np.all(coil[-1] == s.n_coils - 1)
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.015, 0.015, (60, 2))
    low = np.column_stack([xy, np.full(60, 0.010)])  # the lowest the sphere's centre can go
    high = np.column_stack([xy, np.full(60, 0.040)])
    ratio = [
        np.sqrt(np.mean(_field_error(sim, k, low, rng) ** 2) / np.mean(_field_error(sim, k, high, rng) ** 2))
        for k in range(10)
    ]
    assert np.median(ratio) > 3.0
    off = sim.episode["coupling"] - np.eye(s.n_coils)
    assert np.abs(off[:, -1, :-1]).mean() > 2.0 * np.abs(off[:, :-2, :-2][:, ~np.eye(3, dtype=bool)]).mean()


def test_the_nominal_plant_has_no_near_field_source() -> None:
    """Its slot has zero moment on a calibration dipole, and the plant's force with it is the force
    without it, bit for bit, at every state a trial visits."""
    from eddy_gym.kernels.fastfield import force_into

    sim = EddySimulation("5coil", n_envs=2, randomize="wide", **HOLD)
    rngs = _rngs(2)
    sim.reset(np.ones(2, bool), rngs)
    assert np.all(sim.episode["src_mom"][:, -1] == 0.0)
    np.testing.assert_array_equal(
        sim.episode["src_pos"][:, -1], np.broadcast_to(sim.system.source_positions[-1], (2, 3))
    )
    coil = sim.const["src_coil"][0]
    with_slot, without = np.empty(3), np.empty(3)
    for _ in _run(sim, 60, rngs, currents=np.tile([20.0, -95.0, -96.0, -95.0, 30.0], (2, 1))):
        for k in range(2):
            ep, p, cur = sim.episode[k], sim.pos[k], sim.cur[k]
            force_into(p, ep["src_pos"], ep["src_mom"], coil, cur, ep["scale"], with_slot)
            force_into(p, ep["src_pos"][:-1], ep["src_mom"][:-1], coil[:-1], cur, ep["scale"], without)
            assert np.array_equal(with_slot, without)
    four = EddySimulation("4coil", n_envs=2, plant="rig", **HOLD)
    four.reset(np.ones(2, bool), _rngs(2))
    assert np.all(four.episode["src_mom"][:, -1] == 0.0)


def test_rig_ranges_hold_per_trial() -> None:
    rig = RigPlant()
    sim = EddySimulation("5coil", n_envs=200, plant="rig", **HOLD)
    sim.reset(np.ones(200, bool), _rngs(200))
    ep = sim.episode
    assert np.all((ep["lag"] >= rig.lag[0]) & (ep["lag"] <= rig.lag[1]))
    assert np.all((ep["slew"] >= rig.slew[0]) & (ep["slew"] <= rig.slew[1]))
    assert np.all((ep["drag_scale"] >= rig.drag_scale[0]) & (ep["drag_scale"] <= rig.drag_scale[1]))
    assert set(np.unique(ep["latency_frames"]).tolist()) == {2, 3}
    nominal = 56e-6
    assert np.all(np.abs(ep["weight_nominal"] / nominal - 1.0) <= rig.weight_spread + 1e-12)
    assert np.abs(ep["weight_nominal"] / nominal - 1.0).max() > 0.15
    assert np.all(np.abs(ep["weight_ramp"]) <= rig.weight_ramp) and np.abs(ep["weight_ramp"]).max() > 0
    assert np.all(ep["outlier"] == 0) and np.all(ep["burst_p"] > 0)


def test_the_camera_bias_and_the_flow_have_their_stationary_spread_and_bursts_their_fraction() -> None:
    rig = RigPlant(bias_std=(0.8, 0.8), outlier_fraction=(0.05, 0.05))
    n = 64
    sim = EddySimulation("5coil", n_envs=n, plant=rig, **HOLD)
    rngs = _rngs(n)
    sim.reset(np.ones(n, bool), rngs)
    bias, flow, burst = [], [], []
    for k, _ in enumerate(_run(sim, 590, rngs)):
        if k % 30 == 0:
            bias.append(sim.sensors["bias"].copy())
            flow.append(sim.plant["flow"].copy())
        burst.append(sim.sensors["burst_left"] > 0)
    assert np.std(np.array(bias)) == pytest.approx(0.8, rel=0.12)
    assert np.std(np.array(flow)) == pytest.approx(rig.flow_std, rel=0.2)
    # a burst counter > 0 marks the frames after its start; each burst of L frames gives L outliers
    assert np.mean(burst) == pytest.approx(0.05, rel=0.25)


def test_bias_and_bursts_displace_the_detections() -> None:
    rig = RigPlant(pixel_std=0.0, bias_std=(0, 0), outlier_fraction=(0, 0), dropout=0.0)
    sim = EddySimulation("5coil", n_envs=1, plant=rig, **HOLD)
    rngs = _rngs(1)
    sim.reset(np.ones(1, bool), rngs)
    next(_run(sim, 1, rngs))
    err_clean = np.linalg.norm(sim.sensors["meas_buf"][0, 0] - sim.pos[0])
    sim.sensors["bias"][0] = 3.0  # px on every camera and axis
    next(_run(sim, 1, rngs))
    err_bias = np.linalg.norm(sim.sensors["meas_buf"][0, 0] - sim.pos[0])
    sim.sensors["bias"][0] = 0.0
    sim.sensors["burst_left"][0], sim.sensors["burst_off"][0] = 5, 10.0  # a burst under way
    next(_run(sim, 1, rngs))
    err_burst = np.linalg.norm(sim.sensors["meas_buf"][0, 0] - sim.pos[0])
    assert err_clean < 1e-6 and err_bias > 0.3e-3 and err_burst > 1e-3  # 1 px is about 0.3 mm per camera here


def test_the_flow_drags_the_sample_along() -> None:
    rig = RigPlant(flow_std=0.0, weight_drift=0.0, weight_spread=0.0, weight_ramp=0.0)
    sim = EddySimulation("5coil", n_envs=1, plant=rig, plant_set={"weight_N": 0.0}, **HOLD)
    rngs = _rngs(1)
    sim.reset(np.ones(1, bool), rngs)
    start = sim.pos[0].copy()
    sim.plant["flow"][0] = [1e-3, 0.0, 0.0]
    for _ in _run(sim, 300, rngs):
        pass
    moved = sim.pos[0] - start
    assert moved[0] > 1e-3 and abs(moved[1]) < 0.2 * moved[0]  # 10 s behind a 1 mm/s flow, along +x
    assert 0 < sim.vel[0, 0] < 1e-3


def test_the_weight_ramps_linearly_on_the_rig() -> None:
    rig = RigPlant(weight_drift=0.0, weight_ramp=0.05e-6)
    sim = EddySimulation("5coil", n_envs=8, plant=rig, **HOLD)
    rngs = _rngs(8)
    sim.reset(np.ones(8, bool), rngs)
    w0 = sim.plant["weight"].copy()
    for _ in _run(sim, 150, rngs, currents=None):
        pass
    expected = w0 + sim.episode["weight_ramp"] * sim.t
    np.testing.assert_allclose(sim.plant["weight"], expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("plant", ["nominal", "rig"])
def test_plant_set_fixes_each_parameter_exactly_with_its_variation_off(plant: str) -> None:
    fixed = {
        "force_scale": 1.7,
        "weight_N": 80e-6,
        "drag_scale": 1.4,
        "lag_s": 0.15,
        "latency_s": 2 / 30,
        "slew_A_per_s": 700.0,
        "pixel_std_px": 0.3,
    }
    n = 6
    sim = EddySimulation("5coil", n_envs=n, plant=plant, plant_set=fixed, **HOLD)
    rngs = _rngs(n)
    sim.reset(np.ones(n, bool), rngs)
    ep = sim.episode
    alpha = sim._alpha_nominal
    np.testing.assert_allclose(ep["scale"], alpha * 1.7, rtol=1e-12)
    assert np.all(ep["weight_nominal"] == 80e-6) and np.all(ep["drift_std"] == 0) and np.all(ep["weight_ramp"] == 0)
    assert np.all(ep["drag_scale"] == 1.4) and np.all(ep["lag"] == 0.15) and np.all(ep["slew"] == 700.0)
    assert np.all(ep["latency_frames"] == 2) and np.all(ep["pixel_std"] == 0.3)
    for _ in _run(sim, 60, rngs):
        pass
    assert np.all(sim.plant["weight"] == 80e-6)


def test_bad_plant_settings_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown plant parameter 'mass'"):
        EddySimulation("5coil", plant_set={"mass": 1.0})
    with pytest.raises(ValueError, match="finite number"):
        EddySimulation("5coil", plant_set={"force_scale": math.nan})
    with pytest.raises(ValueError, match="whole number of control periods"):
        EddySimulation("5coil", plant_set={"latency_s": 0.05})
    with pytest.raises(ValueError, match="does not combine with randomize"):
        EddySimulation("5coil", plant="rig", randomize="wide")
    with pytest.raises(ValueError, match="unknown plant 'lab'"):
        EddySimulation("5coil", plant="lab")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_plant_set(["force_scale"])
    bad = tmp_path / "bad.json"
    bad.write_text('{"force_scale": NaN}')
    with pytest.raises(ValueError, match="bad.json"):
        load_plant_file(bad)
    bad.write_text('{"force_scale": {"std": 0.1}}')
    with pytest.raises(ValueError, match="value"):
        load_plant_file(bad)
    bad.write_text('{"fit": {}}')
    with pytest.raises(ValueError, match="no plant parameter"):
        load_plant_file(bad)


def test_a_plant_file_in_the_identify_format_loads(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    doc = {k: {"value": v, "std": 0.1 * v} for k, v in {"force_scale": 1.3, "weight_N": 60e-6, "lag_s": 0.12}.items()}
    path.write_text(json.dumps({**doc, "drag_scale": 1.5, "fit": {"rows": 3270}}))
    assert load_plant_file(path) == {"force_scale": 1.3, "weight_N": 60e-6, "lag_s": 0.12, "drag_scale": 1.5}
    assert set(PLANT_PARAMETERS) >= set(load_plant_file(path))


def test_the_cli_runs_the_rig_plant_with_a_plant_file_and_overrides(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"force_scale": {"value": 1.2, "std": 0.01}, "lag_s": {"value": 0.12, "std": 0.01}}))
    out = tmp_path / "run"
    argv = ["evaluate", "--plant", "rig", "--plant-file", str(params), "--plant-set", "lag_s=0.18"]
    argv += ["--trajectory", "hold", "--trials", "1", "--no-progress", "--no-figures", "--out", str(out)]
    assert main(argv) == 0
    doc = json.loads((out / "summary.json").read_text())
    kw = doc["config"]["env_kwargs"]
    assert kw["plant"] == "'rig'" and "'lag_s': 0.18" in kw["plant_set"] and "'force_scale': 1.2" in kw["plant_set"]
    assert doc["trials"][0]["rmse_est_mm"] is not None and "switches_actual" in doc["trials"][0]
    capsys.readouterr()
    assert main(["evaluate", "--plant-file", str(tmp_path / "missing.json"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "missing.json" in err
