"""Sensor chain: PZT encoders, fiber-optic calibration, ADC and lookup table."""

import math

import numpy as np
import pytest

from stage_twin.geometry import Pose, Tips, guide_positions, observe, tips_from_pose
from stage_twin.params import ParameterError, SensorParams
from stage_twin.sensing.sensors import SensorRangeError, Sensors

DEG = math.pi / 180


def test_calibration_curve_and_its_inverse():
    s = Sensors(SensorParams().noiseless())
    p1, p2, p3, p4 = s.params.fiber_calibration
    for v in (7.5, 8.0, 9.0, 9.9):
        assert s.distance_of_voltage(v) == pytest.approx((p1 * math.exp(p2 * v + p3) + p4) * 1e-3)
        assert s.voltage_of_distance(s.distance_of_voltage(v)) == pytest.approx(v, abs=1e-12)


def test_fiber_resolution_is_3_um_at_home():
    """One count of the 16-bit +-10 V ADC is 0.305 mV; near y_Q^B = 47.5 mm
    the calibration's slope turns it into 2.99 um."""
    s = Sensors()
    assert s.lsb == pytest.approx(20.0 / 65536)
    assert s.fiber_resolution(47.5e-3) == pytest.approx(2.99e-6, rel=2e-3)
    # Finite-difference check of the slope it uses.
    v = s.voltage_of_distance(47.5e-3)
    dy = s.distance_of_voltage(v - s.lsb / 2) - s.distance_of_voltage(v + s.lsb / 2)
    assert s.fiber_resolution(47.5e-3) == pytest.approx(dy, rel=1e-6)


def test_ideal_sensors_see_truth():
    s = Sensors(SensorParams().ideal())
    tips = Tips(1.234567891e-3, -2.345678912e-3)
    for y in np.linspace(37.5e-3, 64e-3, 97):
        m = s.read(tips, y)
        assert (m.tips.x_q, m.tips.y_p) == (tips.x_q, tips.y_p)
        assert abs(m.y_qb - y) < 1e-9  # lookup-table interpolation, < 1 nm


def test_encoders_quantise_to_1_nm():
    s = Sensors(SensorParams().noiseless())
    m = s.read(Tips(1.2344e-6, -7.0006e-6), 47.5e-3)
    assert m.tips.x_q == pytest.approx(1.234e-6, abs=1e-15)
    assert m.tips.y_p == pytest.approx(-7.001e-6, abs=1e-15)


def test_default_fiber_chain_error_within_one_count():
    """The 16-bit fiber-optic chain is the resolution limit of the measured
    pose (a real limit of the hardware, not of the twin): its y_Q^B error is
    half an ADC count (plus < 1 nm of table interpolation), and never more
    than Sensors.fiber_resolution(y) = 3 um near 47.5 mm."""
    s = Sensors(SensorParams().noiseless())
    ys = np.linspace(37.5e-3, 64e-3, 501)
    err = np.array([s.read(Tips(0, 0), y).y_qb - y for y in ys])
    res = np.array([s.fiber_resolution(y) for y in ys])
    assert np.all(np.abs(err) <= 0.5 * res * 1.01 + 1e-9)
    assert np.max(np.abs(err) / res) > 0.4  # quantisation is really there


def test_noise_is_seeded():
    tips = Tips(1e-3, 2e-3)
    a = [Sensors(seed=7).read(tips, 47.5e-3) for _ in range(2)]
    assert a[0] == a[1]
    assert Sensors(seed=8).read(tips, 47.5e-3) != a[0]


def test_adc_saturates_below_36_8_mm():
    """With the +-10 V range, v = 10 V is y_Q^B = 36.85 mm: closer carriages
    (theta > about +11.8 deg with the tips at home) cannot be measured."""
    s = Sensors(SensorParams().noiseless())
    assert s.distance_of_voltage(10.0) == pytest.approx(36.85e-3, abs=0.01e-3)
    with pytest.raises(SensorRangeError, match="ADC range"):
        s.read(Tips(0, 0), 30e-3)
    pq = math.hypot(47.5e-3, 47.5e-3)  # tips at home: y_Q^B = PQ sin(45 deg - theta)
    s.read(Tips(0, 0), pq * math.sin((45 - 11.5) * DEG))
    with pytest.raises(SensorRangeError):
        s.read(Tips(0, 0), pq * math.sin((45 - 12) * DEG))


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("encoder_resolution", -1e-9, "sensors.encoder_resolution"),
        ("fiber_noise", float("nan"), "sensors.fiber_noise is NaN"),
        ("adc_bits", 0, "sensors.adc_bits"),
        ("fiber_calibration", (1.0, float("nan"), 0.0, 0.0), r"sensors.fiber_calibration\[1\]"),
    ],
)
def test_bad_sensor_parameters(field, value, needle):
    import dataclasses

    with pytest.raises(ParameterError, match=needle) as exc:
        Sensors(dataclasses.replace(SensorParams(), **{field: value}))
    assert len(str(exc.value).splitlines()) == 1


def test_observer_through_default_chain_error_bound():
    """Through Table I, a y_Q^B error dy moves theta by dy / x_P^B and O by
    PQ / x_P^B * dy: with one fiber count that is a few um and ~4e-3 deg."""
    s = Sensors(SensorParams().noiseless())
    for pose in (Pose(0, 0, 0), Pose(3e-3, -2e-3, 5 * DEG), Pose(-4e-3, 4e-3, -10 * DEG)):
        tips = tips_from_pose(pose)
        x_pb, y_qb = guide_positions(pose)
        est, _ = observe(*next((m.tips, m.y_qb) for m in [s.read(tips, y_qb)]))
        dy = s.fiber_resolution(y_qb)
        pq = math.hypot(x_pb, y_qb)
        assert abs(est.theta - pose.theta) <= dy / x_pb
        assert math.hypot(est.x - pose.x, est.y - pose.y) <= pq / x_pb * dy


def test_readings_are_one_noise_draw_per_tick_across_noise_blocks():
    """Each tick's noise is the next 2 + oversampling standard normals of the
    sensors' stream, whatever block they were drawn in: every reading over
    two and a half blocks equals the chain computed from per-tick draws
    (encoders: true + noise, quantised; fiber: mean of the quantised
    oversamples, through the lookup table)."""
    from stage_twin.sensing.sensors import NOISE_BLOCK

    p = SensorParams()
    s = Sensors(p, seed=11)
    rng = np.random.default_rng(11)
    tips, y_qb = Tips(1.234567e-3, -2.345678e-3), 47.5e-3
    for _ in range(NOISE_BLOCK * 5 // 2):
        m = s.read(tips, y_qb)
        z = rng.standard_normal(2 + p.fiber_oversampling)
        res = p.encoder_resolution
        assert m.tips.x_q == round((tips.x_q + p.encoder_noise * z[0]) / res) * res
        assert m.tips.y_p == round((tips.y_p + p.encoder_noise * z[1]) / res) * res
        volts = np.rint((s.voltage_of_distance(y_qb) + p.fiber_noise * z[2:]) / s.lsb) * s.lsb
        assert m.fiber_voltage == float(np.add.reduce(volts)) / volts.size
        assert m.y_qb == float(np.interp(m.fiber_voltage, s._lut_v, s._lut_y))


def test_a_saturated_oversample_is_refused_whatever_the_mean():
    """The ADC range holds for every oversample, not just their mean: a reading
    whose mean is inside +-adc_range but whose noisiest sample is not is refused."""
    p = SensorParams(fiber_noise=0.2)
    s = Sensors(p, seed=3)
    y_edge = s.distance_of_voltage(p.adc_range - 0.3)  # mean 0.3 V inside, noise 0.2 V per sample
    with pytest.raises(SensorRangeError, match="ADC range"):
        for _ in range(50):
            s.read(Tips(0.0, 0.0), y_edge)
