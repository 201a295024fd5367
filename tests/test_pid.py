"""The PID feature against hand-computed outputs, its clipping and its reset."""

import pytest

from lkbench.scenario import Pid
from lkbench.sensors.pid import PIDFeature


def test_three_steps_by_hand():
    pid = PIDFeature(Pid(kp=0.4, ki=0.05, kd=0.1, i_max=1.0, u_max=0.8), dt_s=0.1)
    # e=0.5: I=0.05, no derivative on the first step: 0.4*0.5 + 0.05*0.05 = 0.2025
    assert pid.step(0.5) == pytest.approx(0.2025)
    # e=0.3: I=0.08, D=(0.3-0.5)/0.1=-2: 0.12 + 0.004 - 0.2 = -0.076
    assert pid.step(0.3) == pytest.approx(-0.076)
    # e=-0.2: I=0.06, D=(-0.2-0.3)/0.1=-5: -0.08 + 0.003 - 0.5 = -0.577
    assert pid.step(-0.2) == pytest.approx(-0.577)
    assert pid.integral == pytest.approx(0.06)


def test_integral_and_output_are_clipped():
    pid = PIDFeature(Pid(kp=1.0, ki=1.0, kd=0.0, i_max=0.5, u_max=0.8), dt_s=1.0)
    assert pid.step(0.3) == pytest.approx(0.6)  # I = 0.3
    assert pid.step(0.3) == pytest.approx(0.8)  # I = 0.6 -> 0.5; 0.3 + 0.5
    assert pid.integral == pytest.approx(0.5)
    assert pid.step(10.0) == pytest.approx(0.8)  # output clipped
    assert pid.step(-10.0) == pytest.approx(-0.8)
    assert pid.integral == pytest.approx(-0.5)


def test_reset_forgets_integral_and_previous_error():
    pid = PIDFeature(Pid(kp=0.4, ki=0.05, kd=0.1), dt_s=0.1)
    first = pid.step(0.5)
    pid.step(-0.7)
    pid.reset()
    assert pid.integral == 0.0
    assert pid.step(0.5) == first  # derivative is 0 again after reset


def test_scaled_maps_the_output_range_to_unit_interval():
    pid = PIDFeature(Pid(u_max=0.8), dt_s=0.1)
    assert pid.scaled(0.8) == pytest.approx(1.0)
    assert pid.scaled(-0.4) == pytest.approx(-0.5)


def test_non_positive_period_is_rejected():
    with pytest.raises(ValueError, match="dt_s: 0.0 is out of range"):
        PIDFeature(Pid(), dt_s=0.0)
