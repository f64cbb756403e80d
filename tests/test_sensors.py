"""Cameras: projection, DLT triangulation and its error statistics, the camera file, the compiled twin."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

import eddy_gym
from eddy_gym.envs.stages import triangulate_one
from eddy_gym.sensing.cameras import (
    CameraArrays,
    PinholeCamera,
    load_cameras,
    rig_cameras,
    save_cameras,
    simulate_detections,
    triangulate,
)


@pytest.fixture(scope="module")
def rig() -> CameraArrays:
    return CameraArrays.of(rig_cameras(eddy_gym.load_system("5coil").workspace))


def test_look_at_puts_the_target_at_the_image_centre_and_recovers_the_camera_centre() -> None:
    cam = PinholeCamera.look_at("c", [0.2, 0.1, 0.15], [0, 0, 0.025], focal_px=650, width=800, height=600)
    uv, inside = cam.project(np.array([0, 0, 0.025]))
    np.testing.assert_allclose(uv, [400, 300], atol=1e-9)
    assert inside
    np.testing.assert_allclose(cam.center, [0.2, 0.1, 0.15], atol=1e-12)
    # a point above the target appears above the image centre (v decreases upward)
    assert cam.project(np.array([0, 0, 0.035]))[0][1] < 300


def test_the_rig_sees_the_whole_workspace(rig: CameraArrays) -> None:
    ws = eddy_gym.load_system("5coil").workspace
    corners = np.array(np.meshgrid(*ws)).reshape(3, -1).T
    for cam in rig_cameras(ws):
        _, inside = cam.project(corners)
        assert inside.all()


def test_triangulation_is_exact_without_noise(rig: CameraArrays, rng: np.random.Generator) -> None:
    pts = rng.uniform([-0.02, -0.02, 0.005], [0.02, 0.02, 0.045], (200, 3))
    px = np.stack([p[0] for p in (PinholeCamera("x", P, 640, 480).project(pts) for P in rig.projections)], axis=1)
    est, ok = triangulate(rig.projections, px)
    assert ok.all()
    np.testing.assert_allclose(est, pts, atol=1e-12)


def linearised_covariance(projections: np.ndarray, point: np.ndarray, sigma: float) -> np.ndarray:
    """sigma^2 (J^T J)^-1, J the Jacobian of all pixel coordinates w.r.t. the point (finite differences)."""

    def pix(x):
        h = np.einsum("cij,j->ci", projections[:, :, :3], x) + projections[:, :, 3]
        return (h[:, :2] / h[:, 2:]).ravel()

    jac = np.stack([(pix(point + e * 1e-7) - pix(point - e * 1e-7)) / 2e-7 for e in np.eye(3)], axis=1)
    return sigma**2 * np.linalg.inv(jac.T @ jac)


def test_triangulation_error_matches_the_pixel_noise(rig: CameraArrays) -> None:
    rng = np.random.default_rng(7)
    point = np.array([0.004, -0.006, 0.028])
    sigma = 0.8
    n = 20000
    h = np.einsum("cij,j->ci", rig.projections[:, :, :3], point) + rig.projections[:, :, 3]
    clean = h[:, :2] / h[:, 2:]
    px = clean + rng.normal(scale=sigma, size=(n, len(clean), 2))
    est, ok = triangulate(rig.projections, px)
    err = est - point
    expected = linearised_covariance(rig.projections, point, sigma)
    np.testing.assert_allclose(np.cov(err.T), expected, rtol=0.05, atol=0.05 * np.abs(expected).max())
    assert np.abs(err.mean(axis=0)).max() < 4 * np.sqrt(np.diag(expected).max() / n)
    # about 0.1 mm per 0.8 px: well below the paper's sub-mm tracking errors
    assert 3e-5 < np.sqrt(np.trace(expected)) < 3e-4


def test_two_views_suffice_and_one_does_not(rig: CameraArrays) -> None:
    point = np.array([0.0, 0.01, 0.02])
    h = np.einsum("cij,j->ci", rig.projections[:, :, :3], point) + rig.projections[:, :, 3]
    px = h[:, :2] / h[:, 2:]
    est, ok = triangulate(rig.projections, px, [True, False, True])
    assert ok and np.allclose(est, point, atol=1e-12)
    est, ok = triangulate(rig.projections, px, [False, False, True])
    assert not ok and np.all(np.isnan(est))


def test_compiled_triangulation_equals_numpy(rig: CameraArrays, rng: np.random.Generator) -> None:
    out = np.empty(3)
    for _ in range(50):
        px = rng.uniform(100, 500, (3, 2))
        seen = rng.uniform(size=3) > 0.2
        ref, ok = triangulate(rig.projections, px, seen)
        got = triangulate_one(rig.projections, px, seen, out)
        assert got == ok
        if ok:
            np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-12)


def test_simulated_dropouts_and_outliers_have_the_configured_rates(rig: CameraArrays) -> None:
    rng = np.random.default_rng(3)
    n = 40000
    pts = np.tile([0.0, 0.0, 0.025], (n, 1))
    ones = np.ones(n)
    uni = rng.uniform(size=(n, 3, 2))
    nor = rng.normal(size=(n, 3, 2))
    px, seen = simulate_detections(
        rig.projections, rig.sizes, pts, 0.5 * ones, 0.1 * ones, 0.05 * ones, 40.0 * ones, uni, nor
    )
    assert seen.mean() == pytest.approx(0.9, abs=0.01)
    h = np.einsum("cij,j->ci", rig.projections[:, :, :3], pts[0]) + rig.projections[:, :, 3]
    dev = np.linalg.norm(px - h[:, :2] / h[:, 2:], axis=-1)
    assert (dev > 10).mean() == pytest.approx(0.05 * 0.96, abs=0.006)  # outliers beyond 10 px
    assert np.median(dev[dev < 5]) == pytest.approx(0.5 * np.sqrt(2 * np.log(2)), rel=0.05)  # Rayleigh median


def test_camera_file_round_trips(tmp_path: Path) -> None:
    cams = rig_cameras(eddy_gym.load_system("4coil").workspace)
    again = load_cameras(save_cameras(cams, tmp_path / "cams.yaml"))
    assert [c.name for c in again] == [c.name for c in cams] and [c.source for c in again] == [0, 1, 2]
    for a, b in zip(cams, again):
        np.testing.assert_array_equal(a.projection, b.projection)
        assert (a.width, a.height) == (b.width, b.height)


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"cams": []}, "cameras: expected a non-empty list"),
        ({"cameras": [{"name": "a", "width": 640, "height": 480}]}, r"cameras\[0\]: missing keys \['projection'\]"),
        (
            {"cameras": [{"name": "a", "width": 640, "height": 480, "projection": [[1, 2, 3]]}]},
            r"cameras\[0\]\.projection: expected a finite 3 x 4",
        ),
        (
            {"cameras": [{"name": "a", "width": 0, "height": 480, "projection": np.eye(3, 4).tolist()}]},
            "width and height must be > 0",
        ),
    ],
)
def test_bad_camera_files_name_the_key(tmp_path: Path, doc: dict, message: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ValueError, match=message):
        load_cameras(path)
