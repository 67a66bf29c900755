"""The PD speed controller: the paper's law, plus the clamps and resets the original lacked."""

import math

import pytest

from donkey_l2d.parts.speed_controller import PDSpeedController


def test_first_steps_follow_the_papers_incremental_law():
    """throttle += Kp*e + Kd*(e - e_prev) from 0.15, with e_prev = 0 (L2D_FACTS)."""
    pd = PDSpeedController()
    throttle, e_prev = 0.15, 0.0
    for measured in (0.0, 0.0, 0.02, 0.08, 0.15, 0.3):
        e = 0.5 - measured
        throttle += 0.005 * e + 0.05 * (e - e_prev)
        e_prev = e
        assert pd.run(0.5, measured) == pytest.approx(throttle, abs=1e-12)


def test_output_is_clamped_and_the_integral_does_not_wind_up():
    pd = PDSpeedController(max_throttle=0.3)
    for _ in range(2000):  # wheels stuck: measured speed stays 0
        assert pd.run(0.5, 0.0) <= 0.3
    assert pd.run(0.5, 0.0) == pytest.approx(0.3)
    # once the car moves too fast the throttle drops at once (no 2000-step windup to unwind)
    assert pd.run(0.5, 1.0) < 0.3 - 0.02


def test_zero_setpoint_or_bad_input_gives_zero_and_restarts_clean():
    pd = PDSpeedController()
    for _ in range(50):
        pd.run(0.5, 0.2)
    assert pd.run(0.0, 0.2) == 0.0
    assert pd.run(0.5, 0.0) == pytest.approx(0.15 + 0.0025 + 0.025)  # fresh start
    for bad in ((math.nan, 0.1), (0.5, math.inf), (None, 0.1), (0.5, None)):
        assert pd.run(*bad) == 0.0


def test_reset_per_episode():
    pd = PDSpeedController()
    for _ in range(30):
        pd.run(0.5, 0.1)
    pd.reset()
    assert pd.run(0.5, 0.0) == pytest.approx(0.1775)


@pytest.mark.parametrize("kwargs, match", [
    (dict(kp=-1.0), "gains"), (dict(kd=math.nan), "finite"),
    (dict(min_throttle=0.5, max_throttle=0.2), "min_throttle"),
    (dict(start_throttle=0.9), "start_throttle"), (dict(period_s=0.0), "period_s"),
])
def test_bad_configuration_is_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PDSpeedController(**kwargs)
