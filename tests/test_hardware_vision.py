"""The camera path: rendered images, blob detection, undistortion, triangulation with rejection, DLT calibration.

References are independent of the code under test: pixel positions from the projection
matrix (the renderer draws there), lens distortion from OpenCV's ``projectPoints``.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import eddy_gym
from eddy_gym.sensing.cameras import PinholeCamera, load_cameras, project, rig_cameras, save_cameras
from hardware_bridge.camera_calibration import fit_projection
from hardware_bridge.cameras import FrameResult
from hardware_bridge.detection import BlobDetector, Detection, intrinsics_of, undistort_pixels
from hardware_bridge.image_effects import ImageEffects
from hardware_bridge.localization import REJECTED_TWO_VIEW, Localizer
from hardware_bridge.rendering import SphereRenderer

WS = eddy_gym.load_system("5coil").workspace
CAMS = rig_cameras(WS)


def _jpeg(img: np.ndarray) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


def test_rendered_sphere_is_detected_within_a_fifth_of_a_pixel() -> None:
    rng = np.random.default_rng(0)
    renderer = SphereRenderer(CAMS[0], rng)
    det = BlobDetector()
    errors = []
    for p in rng.uniform(WS[:, 0] + 0.012, WS[:, 1] - 0.012, (40, 3)):
        frame = _jpeg(renderer.render(p, 0.01))  # through JPEG, as the emulator serves it
        d = det.detect(frame)
        uv, _ = project(CAMS[0].projection, p)
        assert d.found
        errors.append(np.hypot(d.u - uv[0], d.v - uv[1]))
    assert np.max(errors) < 0.2, np.max(errors)


def test_static_sphere_does_not_fade_into_the_background() -> None:
    renderer = SphereRenderer(CAMS[1], np.random.default_rng(1))
    det = BlobDetector()
    p = WS.mean(axis=1)
    for _ in range(300):
        d = det.detect(renderer.render(p, 0.01))
    assert d.found and d.area > 0.8 * np.pi * renderer.sphere_circle(p, 0.01)[1] ** 2


def test_moving_window_falls_back_to_the_whole_frame() -> None:
    renderer = SphereRenderer(CAMS[2], np.random.default_rng(2))
    det = BlobDetector()
    a, b = np.array([-0.012, -0.012, 0.014]), np.array([0.012, 0.012, 0.036])
    det.detect(renderer.render(a, 0.01))
    d = det.detect(renderer.render(b, 0.01))  # jumped beyond the window
    uv, _ = project(CAMS[2].projection, b)
    assert d.found and np.hypot(d.u - uv[0], d.v - uv[1]) < 0.5


def test_no_sphere_no_detection() -> None:
    renderer = SphereRenderer(CAMS[0], np.random.default_rng(3))
    det = BlobDetector()
    assert not det.detect(renderer.render(np.array([5.0, 5.0, 5.0]), 0.01)).found  # far out of view


def test_undistortion_inverts_opencv_lens_model() -> None:
    cam = CAMS[0]
    k = intrinsics_of(cam.projection)
    dist = np.array([-0.3, 0.1, 0.001, -0.0005, 0.0])
    centre = WS.mean(axis=1)
    pts = centre + np.random.default_rng(4).uniform(-0.06, 0.06, (30, 3))  # out to the image corners
    ideal, _ = project(cam.projection, pts)
    # OpenCV's own forward model from the decomposed pose
    _, r, t, *_ = cv2.decomposeProjectionMatrix(cam.projection)
    c = (t[:3] / t[3]).ravel()
    rvec, _ = cv2.Rodrigues(r)
    distorted, _ = cv2.projectPoints(pts, rvec, -r @ c, k, dist)
    back = undistort_pixels(distorted.reshape(-1, 2), k, dist)
    np.testing.assert_allclose(back, ideal, atol=0.02)
    assert np.max(np.abs(distorted.reshape(-1, 2) - ideal)) > 1.0  # the test distortion is not negligible


def _results(pixels: np.ndarray, t: float, index: int) -> list[FrameResult]:
    return [
        FrameResult(index, t, Detection(float(u), float(v), 3000.0, True), float(u), float(v), 0.0) for u, v in pixels
    ]


def test_triangulation_rejects_one_inconsistent_view() -> None:
    loc = Localizer(CAMS, WS)
    p = np.array([0.004, -0.006, 0.027])
    px = np.stack([project(c.projection, p)[0] for c in CAMS])
    fix = loc.update(_results(px, 1.0, 1), now=1.0)
    assert fix.ok and fix.used.all() and np.linalg.norm(fix.position - p) < 1e-6
    bad = px.copy()
    bad[1] += [40.0, -25.0]  # a reflection in camera 1
    fix = loc.update(_results(bad, 1.03, 2), now=1.03)
    assert fix.ok and fix.used.tolist() == [True, False, True]
    assert np.linalg.norm(fix.position - p) < 1e-6
    fix = loc.update(_results(bad, 1.06, 2), now=1.06)  # nothing new since
    assert not fix.new and not fix.ok
    stale = loc.update(_results(px, 1.0, 3), now=1.5)  # frames older than max_age are not used
    assert stale.new and not stale.ok


def test_two_views_that_disagree_give_no_fix() -> None:
    loc = Localizer(CAMS[:2], WS)
    p = WS.mean(axis=1)
    px = np.stack([project(c.projection, p)[0] for c in CAMS[:2]])
    px[0, 1] += 30.0
    assert not loc.update(_results(px, 0.0, 1), now=0.0).ok
    assert loc.rejected == 1


def test_dlt_calibration_recovers_the_camera() -> None:
    rng = np.random.default_rng(5)
    cam = CAMS[1]
    pts = rng.uniform(WS[:, 0], WS[:, 1], (20, 3))
    px = project(cam.projection, pts)[0] + rng.normal(0, 0.3, (20, 2))
    fit = fit_projection(pts, px)
    assert 0.15 < fit.rms_px < 0.45  # the noise, not a worse fit
    test = rng.uniform(WS[:, 0], WS[:, 1], (50, 3))
    err = np.linalg.norm(project(fit.projection, test)[0] - project(cam.projection, test)[0], axis=1)
    assert err.max() < 1.0
    with pytest.raises(ValueError, match="one plane"):
        fit_projection(np.c_[pts[:, :2], np.zeros(20)], px)
    with pytest.raises(ValueError, match="at least 6"):
        fit_projection(pts[:5], px[:5])


def test_camera_file_keeps_distortion(tmp_path) -> None:
    cam = PinholeCamera("c", CAMS[0].projection, 640, 480, "http://127.0.0.1:1/c.mjpg", (-0.2, 0.05, 0.0, 0.0, 0.0))
    path = save_cameras([cam], tmp_path / "cams.yaml", extra={"driver": "tcp://127.0.0.1:1"})
    back = load_cameras(path)[0]
    assert back.distortion == cam.distortion and back.source == cam.source
    (tmp_path / "bad.yaml").write_text(path.read_text().replace("- -0.2", "- nope"))
    with pytest.raises(ValueError, match="distortion"):
        load_cameras(tmp_path / "bad.yaml")


def test_a_video_file_is_paced_at_its_frame_rate(tmp_path) -> None:
    """A recorded camera replays as a camera delivers (20 Hz here), not as fast as it decodes; a
    live source (an index or a URL) is not paced."""
    import time

    from hardware_bridge.cameras import CameraStream, is_video_file

    path = tmp_path / "cam0.avi"
    rng = np.random.default_rng(0)
    renderer = SphereRenderer(CAMS[0], rng)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (CAMS[0].width, CAMS[0].height))
    assert writer.isOpened()
    for _ in range(12):
        writer.write(cv2.cvtColor(renderer.render(np.array([0.0, 0.0, 0.025]), 0.01), cv2.COLOR_GRAY2BGR))
    writer.release()
    assert is_video_file(str(path)) and not is_video_file("0") and not is_video_file("http://127.0.0.1:1/c.mjpg")
    cam = PinholeCamera("c", CAMS[0].projection, CAMS[0].width, CAMS[0].height, str(path))
    stream = CameraStream(cam, timeout=5.0).start()
    try:
        assert stream.fps == pytest.approx(20.0)
        time.sleep(0.3)
        early = stream.frames
        deadline = time.monotonic() + 5.0
        while stream.frames < 12 and time.monotonic() < deadline:
            time.sleep(0.05)
        frames = stream.drain()
    finally:
        stream.stop()
    assert 3 <= early <= 9, early  # about 0.3 s x 20 Hz (+1 for the first frame), far from all 12
    assert len(frames) == 12 and all(f.detection.found for f in frames)
    gaps = np.diff([f.t for f in frames])
    assert abs(np.median(gaps) - 0.05) < 0.01, gaps  # 1 / 20 Hz


def _frame(index: int, t: float, uv: np.ndarray) -> FrameResult:
    return FrameResult(index, t, Detection(float(uv[0]), float(uv[1]), 3000.0, True), float(uv[0]), float(uv[1]), 0.0)


def test_frames_are_grouped_by_arrival_time_not_taken_newest_per_camera() -> None:
    """Unsynchronised cameras: camera 2's newest frame is 25 ms younger than the others'. The moving
    sample is triangulated from the three frames within the sync window (the older frame of camera 2),
    and the fix carries their arrival times and their mean."""
    loc = Localizer(CAMS, WS, sync_window=0.01)
    v = np.array([0.02, 0.0, 0.0])  # 20 mm/s
    p0 = np.array([0.0, 0.0, 0.025])

    def px(k: int, t: float) -> np.ndarray:
        return project(CAMS[k].projection, (p0 + v * t)[None, :])[0][0]

    frames = [
        [_frame(1, 0.100, px(0, 0.100))],
        [_frame(1, 0.103, px(1, 0.103))],
        [_frame(1, 0.105, px(2, 0.105)), _frame(2, 0.130, px(2, 0.130))],
    ]
    fix = loc.update(frames, now=0.135)
    assert fix.ok and fix.views == 3
    np.testing.assert_allclose(fix.frame_times, [0.100, 0.103, 0.105])
    assert fix.t == pytest.approx(np.mean([0.100, 0.103, 0.105]))
    assert fix.frames[2] is not None and fix.frames[2].index == 1
    assert np.linalg.norm(fix.position - (p0 + v * fix.t)) < 5e-5  # within 0.05 mm of where it was then
    newest = Localizer(CAMS, WS, sync_window=0.05).update(frames, now=0.135)  # a window that takes the newest
    assert newest.frame_times[2] == pytest.approx(0.130)


def test_a_two_view_fix_needs_a_recent_three_view_fix_nearby() -> None:
    loc = Localizer(CAMS, WS, two_view_radius=0.002, max_speed=0.05)
    p = np.array([0.004, -0.006, 0.027])
    px = np.stack([project(c.projection, p[None, :])[0][0] for c in CAMS])
    only_two = [_frame(1, 0.0, px[0]), _frame(1, 0.0, px[1]), None]
    fix = loc.update(only_two, now=0.0)
    assert not fix.ok and fix.rejected == REJECTED_TWO_VIEW and loc.rejected_two_view == 1  # nothing to check against
    full = loc.update([_frame(2, 0.1, px[0]), _frame(2, 0.1, px[1]), _frame(1, 0.1, px[2])], now=0.1)
    assert full.ok and full.views == 3 and loc.last_full is not None
    near = p + [0.001, 0, 0]
    pxn = np.stack([project(c.projection, near[None, :])[0][0] for c in CAMS])
    fix = loc.update([_frame(3, 0.133, pxn[0]), _frame(3, 0.133, pxn[1]), None], now=0.133)
    assert fix.ok and fix.views == 2  # 1 mm from a three-view fix 33 ms ago: within 2 mm + 1.7 mm
    far = p + [0.015, 0, 0]  # a miscalibrated pair's self-consistent point, 15 mm off
    pxf = np.stack([project(c.projection, far[None, :])[0][0] for c in CAMS])
    fix = loc.update([_frame(4, 0.166, pxf[0]), _frame(4, 0.166, pxf[1]), None], now=0.166)
    assert not fix.ok and fix.rejected == REJECTED_TWO_VIEW and loc.rejected_two_view == 2


def test_a_two_camera_rig_trusts_its_two_views() -> None:
    loc = Localizer(CAMS[:2], WS)
    p = WS.mean(axis=1)
    px = np.stack([project(c.projection, p[None, :])[0][0] for c in CAMS[:2]])
    fix = loc.update([_frame(1, 0.0, px[0]), _frame(1, 0.0, px[1])], now=0.0)
    assert fix.ok and loc.full_views == 2


# ------------------------------------------------------------------ the emulator's image effects
LENS = (-0.25, 0.08, 0.0008, -0.0005, 0.0)


def _detected(renderer: SphereRenderer, p: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
    d = BlobDetector().detect(_jpeg(renderer.render(p, 0.01, v)))
    assert d.found
    return np.array([d.u, d.v])


def test_a_distorting_lens_is_undone_by_the_camera_files_coefficients() -> None:
    """Rendered through a lens (k1 = -0.25), spheres up to 35 mm from the centre are detected where the
    lens puts them (up to 3.4 px off the ideal projection); undistorted with the lens's coefficients
    they fall within 0.5 px of it.  What remains is the lens's own bias: the centroid of a distorted
    disc of 20-40 px is not the distorted image of its centre."""
    cam = CAMS[0]
    k = intrinsics_of(cam.projection)
    renderer = SphereRenderer(cam, np.random.default_rng(5), effects=ImageEffects(distortion=LENS))
    rng = np.random.default_rng(6)
    kept, raw = [], []
    for p in WS.mean(axis=1) + rng.uniform(-0.035, 0.035, (30, 3)):
        ideal = project(cam.projection, p)[0]
        d = _detected(renderer, p)
        kept.append(np.linalg.norm(undistort_pixels(d, k, np.array(LENS)) - ideal))
        raw.append(np.linalg.norm(d - ideal))
    assert np.max(kept) < 0.5, np.max(kept)
    assert np.max(raw) > 3.0, np.max(raw)
    assert np.median(kept) < 0.25 * np.median(raw)


def test_motion_blur_puts_the_centroid_at_mid_exposure() -> None:
    cam = CAMS[1]
    v = np.array([0.1, 0.0, 0.0])  # 100 mm/s: a 2 mm streak in 20 ms
    renderer = SphereRenderer(cam, np.random.default_rng(7), effects=ImageEffects(exposure_s=0.02))
    p = WS.mean(axis=1)
    d = _detected(renderer, p, v)
    mid = project(cam.projection, p - v * 0.01)[0]
    end = project(cam.projection, p)[0]
    assert np.linalg.norm(d - mid) < 0.3, np.linalg.norm(d - mid)
    assert np.linalg.norm(d - end) > 1.0  # the blur moved it by more than the detection's error
    sharp = _detected(SphereRenderer(cam, np.random.default_rng(7)), p, v)  # no exposure: where it is
    assert np.linalg.norm(sharp - end) < 0.2


def test_bubbles_pull_detections_off_and_triangulation_drops_the_view() -> None:
    """A bubble on the sphere in camera 1 moves its detection by pixels; the two clean views outvote it
    (near the last three-view fix, a frame earlier) and the fix stays within 0.05 mm of the truth."""
    p = np.array([0.003, -0.004, 0.026])
    renderers = [
        SphereRenderer(c, np.random.default_rng(10 + k), effects=ImageEffects(bubble_rate=1.0 if k == 1 else 0.0))
        for k, c in enumerate(CAMS)
    ]
    px = np.stack([_detected(r, p) for r in renderers])
    ideal = np.stack([project(c.projection, p)[0] for c in CAMS])
    off = np.linalg.norm(px - ideal, axis=1)
    assert off[1] > 1.0 and off[[0, 2]].max() < 0.2 and renderers[1].bubbles == 1
    loc = Localizer(CAMS, WS, max_reprojection_px=1.0)
    assert loc.update([_frame(1, -0.033, ideal[k]) for k in range(3)], now=-0.033).views == 3
    fix = loc.update([_frame(2, 0.0, px[k]) for k in range(3)], now=0.0)
    assert fix.ok and fix.used.tolist() == [True, False, True]
    assert np.linalg.norm(fix.position - p) < 5e-5


def test_image_effects_refuse_bad_settings() -> None:
    with pytest.raises(ValueError, match="lens distortion"):
        ImageEffects(distortion=(0.1, 0.2))
    with pytest.raises(ValueError, match="exposure"):
        ImageEffects(exposure_s=-0.01)
    with pytest.raises(ValueError, match="bubble rate"):
        ImageEffects(bubble_rate=1.5)


def test_free_running_30_fps_cameras_at_the_worst_phases_still_give_three_views() -> None:
    """Three cameras at 30 fps, their frames 0, 11 and 22 ms apart (the widest spread the nearest
    frames can have): every update after the first period triangulates all three, at the default window."""
    loc = Localizer(CAMS, WS)
    p = np.array([0.002, 0.001, 0.025])
    px = np.stack([project(c.projection, p[None, :])[0][0] for c in CAMS])
    period, phases = 1 / 30, (0.0, 0.011, 0.022)
    views = []
    for k in range(1, 31):
        now = k * period + 0.026
        frames = [[_frame(k, (k - 1) * period + phi, px[c])] for c, phi in enumerate(phases)]
        views.append(loc.update(frames, now=now).views)
    assert views == [3] * 30


def test_frames_arriving_after_the_update_began_wait_for_the_next_one() -> None:
    loc = Localizer(CAMS, WS)
    p = np.array([0.0, 0.0, 0.025])
    px = np.stack([project(c.projection, p[None, :])[0][0] for c in CAMS])
    fix = loc.update([[_frame(1, 0.100, px[0])], [_frame(1, 0.100, px[1])], [_frame(1, 0.104, px[2])]], now=0.102)
    assert fix.views == 0 and not fix.ok  # two views before any three-view fix; camera 2's frame is not due
    fix = loc.update([[], [], []], now=0.134)
    assert fix.ok and fix.views == 3 and fix.t <= 0.134


def test_a_bubble_within_the_reprojection_limit_is_dropped_at_the_default_threshold() -> None:
    """Bubbles pull camera 1's detection by 4-12 px, partly within the default 4 px limit, where all
    three views used to be kept (fixes 0.7-1.6 mm off). Leaving the suspect view out keeps every fix
    within 0.1 mm."""
    p = np.array([0.003, -0.004, 0.026])
    ideal = np.stack([project(c.projection, p[None, :])[0][0] for c in CAMS])
    bubbly = SphereRenderer(CAMS[1], np.random.default_rng(21), effects=ImageEffects(bubble_rate=1.0))
    clean = [SphereRenderer(c, np.random.default_rng(30 + k)) for k, c in enumerate(CAMS)]
    errors, kept_bubble = [], 0
    for _ in range(40):
        loc = Localizer(CAMS, WS)
        loc.update([_frame(1, 0.0, ideal[c]) for c in range(3)], now=0.0)  # a three-view fix before
        px = np.stack([_detected(clean[0], p), _detected(bubbly, p), _detected(clean[2], p)])
        fix = loc.update([_frame(2, 0.033, px[c]) for c in range(3)], now=0.033)
        assert fix.ok
        kept_bubble += int(fix.used[1])
        errors.append(np.linalg.norm(fix.position - p))
    assert max(errors) < 1e-4, max(errors)
    assert kept_bubble <= 4  # a bubble that hardly moved the detection may stay


def test_a_camera_late_for_one_update_costs_a_view_not_a_period() -> None:
    """Camera 2's frame of one moment arrives after its update; at the next update the newest moment
    (cameras 0 and 1) is triangulated from two views, not the previous moment from three."""
    loc = Localizer(CAMS, WS)
    p0, p1 = np.array([0.0, 0.0, 0.025]), np.array([0.0005, 0.0, 0.025])
    px0 = np.stack([project(c.projection, p0[None, :])[0][0] for c in CAMS])
    px1 = np.stack([project(c.projection, p1[None, :])[0][0] for c in CAMS])
    assert loc.update([[_frame(1, 0.0, px0[k])] for k in range(3)], now=0.004).views == 3
    fix = loc.update([[_frame(2, 0.0333, px0[0])], [_frame(2, 0.0333, px0[1])], []], now=0.0373)
    assert fix.views == 2  # camera 2's frame of this moment is late
    late = [[_frame(3, 0.0667, px1[0])], [_frame(3, 0.0667, px1[1])], [_frame(2, 0.0400, px0[2])]]
    fix = loc.update(late, now=0.0707)
    assert fix.ok and fix.views == 2 and fix.t == pytest.approx(0.0667)
    assert np.linalg.norm(fix.position - p1) < 1e-6


def test_a_revoked_three_view_fix_does_not_anchor_two_view_fixes() -> None:
    """A three-view fix the prediction gate rejected is revoked: the three-view fix before it anchors
    two-view fixes again, so a wrong position cannot admit two-view fixes near itself."""
    loc = Localizer(CAMS, WS)
    a, b = np.array([0.0, 0.0, 0.025]), np.array([0.012, 0.0, 0.025])

    def frames(p: np.ndarray, t: float, index: int, n: int = 3) -> list:
        px = np.stack([project(c.projection, p[None, :])[0][0] for c in CAMS])
        return [[_frame(index, t, px[k])] if k < n else [] for k in range(3)]

    assert loc.update(frames(a, 0.0, 1), now=0.001).views == 3
    wrong = loc.update(frames(b, 0.033, 2), now=0.034)
    assert wrong.views == 3 and loc.last_full is not None and loc.last_full[1] == wrong.t
    loc.revoke(wrong)
    assert loc.last_full is not None and np.allclose(loc.last_full[0], a)
    assert not loc.update(frames(b, 0.066, 3, n=2), now=0.067).ok  # 12 mm from the anchor
    assert loc.update(frames(a, 0.1, 4, n=2), now=0.101).ok  # at the anchor


def test_a_frame_detected_late_never_makes_a_fix_older_than_the_last() -> None:
    """Camera 2's detection runs late: its frame arrived (was stamped) before the frames of cameras 0
    and 1 already triangulated, and is delivered an update later. It alone would make a fix of an
    earlier moment; none is made, the update counts as stale, and fix times never go back."""
    loc = Localizer(CAMS, WS)
    p0, p1 = np.array([0.0, 0.0, 0.025]), np.array([0.0005, 0.0, 0.025])
    px0 = np.stack([project(c.projection, p0[None, :])[0][0] for c in CAMS])
    px1 = np.stack([project(c.projection, p1[None, :])[0][0] for c in CAMS])
    first = loc.update([[_frame(1, 0.0, px0[k])] for k in range(3)], now=0.004)
    assert first.views == 3
    two = loc.update([[_frame(2, 0.0333, px1[0])], [_frame(2, 0.0334, px1[1])], []], now=0.0373)
    assert two.ok and two.views == 2
    late = loc.update([[], [], [_frame(2, 0.0300, px0[2])]], now=0.0707)  # stamped 3 ms before the others
    assert not late.ok and not late.new and loc.stale == 1
    later = loc.update([[_frame(3, 0.0667, px1[0])], [_frame(3, 0.0667, px1[1])], [_frame(3, 0.0667, px1[2])]], 0.0707)
    assert later.ok and later.views == 3 and later.t > two.t > first.t
