"""Client-side current safety: clip, slew limit and the I^2 t budget."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware_bridge.safety import CurrentLimiter, SafetyLimits


def test_clip_and_slew() -> None:
    lim = CurrentLimiter(SafetyLimits(100.0, slew=600.0), 2)
    out = lim.apply([500.0, -50.0], dt=0.1)  # slew allows 60 A per 0.1 s
    np.testing.assert_allclose(out, [60.0, -50.0])
    out = lim.apply([500.0, -50.0], dt=0.1)
    np.testing.assert_allclose(out, [100.0, -50.0])  # clipped at the limit
    out = lim.apply([-100.0, -50.0], dt=0.05)
    np.testing.assert_allclose(out, [70.0, -50.0])


def test_non_finite_requests_raise_instead_of_being_clipped() -> None:
    lim = CurrentLimiter(SafetyLimits(100.0), 3)
    for bad in ([math.nan, 0, 0], [0, math.inf, 0], [0, 0]):
        with pytest.raises(ValueError, match="finite"):
            lim.apply(bad, 0.03)


def test_thermal_budget_derates_then_recovers() -> None:
    limits = SafetyLimits(100.0, slew=1e9, continuous=50.0, thermal_budget=7500.0 * 2.0)
    lim = CurrentLimiter(limits, 1)
    dt = 0.01
    sent = [lim.apply([100.0], dt)[0] for _ in range(400)]  # (100^2 - 50^2) * t reaches the budget at t = 2 s
    sent = np.array(sent)
    t_derate = np.argmax(sent < 100.0) * dt
    assert t_derate == pytest.approx(2.0, abs=2 * dt)
    assert np.all(sent[int(2.1 / dt) :] == 50.0)  # held at the continuous rating, not above
    assert lim.heat[0] == pytest.approx(limits.budget, rel=0.01)
    for _ in range(100):  # running below the rating cools the coil
        lim.apply([0.0], dt)
    assert lim.heat[0] < limits.budget
    assert lim.apply([100.0], dt)[0] == 100.0  # full current again


def test_default_never_derates_a_coil_held_at_the_limit() -> None:
    limits = SafetyLimits(100.0)
    assert limits.i_cont == 100.0 and limits.budget == pytest.approx((100**2 - 80**2) * 30.0)
    lim = CurrentLimiter(limits, 1)
    assert all(lim.apply([100.0], 0.1)[0] == 100.0 for _ in range(3000))  # 300 s at the limit
    assert lim.derated_updates == 0
    with pytest.raises(ValueError, match="continuous"):
        SafetyLimits(100.0, continuous=120.0)


def test_frame_lock_converges_to_the_margin_after_the_newest_frame() -> None:
    """Frames every 1/30 s at an arbitrary phase: the loop's phase settles to run 4 ms after each."""
    from hardware_bridge.runner import _phase_step

    dt = 1 / 30
    for frame_phase in (0.0, 0.005, 0.017, 0.029, 0.0333):
        shift, waits, steps = 0.0, [], []
        for k in range(200):
            tick = k * dt + shift
            newest = frame_phase + np.floor((tick - frame_phase) / dt) * dt  # the last frame before the tick
            step = _phase_step(tick - newest, 0.004, dt)
            shift += step
            waits.append(tick - newest)
            steps.append(step)
        assert abs(np.mean(waits[-20:]) - 0.004) < 5e-4, (frame_phase, waits[-5:])
        assert max(abs(s) for s in steps) <= 0.002  # the rate never jumps by more than 2 ms


def test_the_prediction_gate_uses_the_policys_estimate_and_velocity() -> None:
    """A fix 3 mm from where the estimate (moving at 20 mm/s) says the sample is at the fix's time passes
    a 5 mm gate; one 8 mm away is rejected with its miss; without an estimate, the measurement history
    predicts."""
    import eddy_gym
    from eddy_gym.observation import ObservationLayout, Observer
    from hardware_bridge.localization import REJECTED_PREDICTION, Fix
    from hardware_bridge.runner import gate_fix

    class Estimating:
        def state_estimate(self) -> np.ndarray:
            return np.array([[0.0, 0.0, 0.025, 0.02, 0.0, 0.0]])

    s = eddy_gym.load_system("5coil")
    observer = Observer(ObservationLayout(s.n_coils, s.workspace_center, s.current_limit))
    observer.reset(0.0, [0.0, 0.0, 0.025])

    def fix_at(x: float, t: float) -> Fix:
        return Fix(np.array([x, 0.0, 0.025]), True, True, np.ones(3, bool), t, 0.1, np.full(3, t))

    # handover at 10 s on the fix clock; the policy last updated at policy time 1.0; the fix is at 1.5:
    # predicted x = 0.02 m/s * 0.5 s = 10 mm
    kept, miss = gate_fix(fix_at(0.013, 11.5), Estimating(), observer, 0.005, 10.0, 1.0)
    assert kept.ok and miss == 0.0
    dropped, miss = gate_fix(fix_at(0.018, 11.5), Estimating(), observer, 0.005, 10.0, 1.0)
    assert not dropped.ok and dropped.rejected == REJECTED_PREDICTION and miss == pytest.approx(0.008)
    # no estimate: the observer's last measurement (at rest at x = 0) predicts
    dropped, miss = gate_fix(fix_at(0.013, 11.5), object(), observer, 0.005, 10.0, 1.0)
    assert not dropped.ok and miss == pytest.approx(0.013)
    assert gate_fix(fix_at(0.013, 11.5), object(), observer, 0.005, 10.0, None)[0].ok  # before the first update
