"""Sensor faults (``SensorFaultParams``, ``sensing.faults``) and what the loop
makes of them: each is off by default and leaves the nominal run
bit-identical; each, when on, ends the move in its named outcome or changes
the result the way the physics says; the random ones are reproducible by
seed. Kinematic plant throughout (the faults sit between sensors and
observer, whatever the plant)."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re

import numpy as np
import pytest

from stage_twin.geometry import Pose, guide_positions, limit_excess, observe, tips_from_pose
from stage_twin.kinematics import make_model, pose_rate
from stage_twin.loop import OUTCOMES, SAMPLE_FIELDS, MoveConfig, make_faults, run_move
from stage_twin.params import ParameterError, SensorFaultParams, SensorParams, TwinParams, with_overrides
from stage_twin.sensing.faults import FiberDropout, FiberSpikes, StuckEncoder, TickEvents
from stage_twin.sensing.observer import FIBER_GAIN, JumpLimits, Observer
from stage_twin.sensing.sensors import Measurement

EXP1 = Pose.from_user(-100.0, 100.0, 0.0)

NOMINAL_KINEMATIC = (
    (-0.00020207894341941072, 0.0002019895455679171, 6.809668736642058e-07),
    (-0.00020177545338685016, 0.0002022935502777568, 7.0732100614367965e-06),
)
"""Regression pin: final true and final measured pose [m, m, rad] of
``run_move(MoveConfig(EXP1, plant="kinematic", max_time=3), seed=3)``,
measured at commit bf3ac4b, before any fault code existed (the final true
pose re-measured when the loop stopped stepping after a timed-out move's last
sample: it is now that sample's; the measured pose is unchanged). Another CPU
gives them within 3e-19 m and 2e-16 rad (an AMD EPYC with AVX2: theta
6.809668736640026e-07). The twin's own pin is
``test_disturbances.NOMINAL_MOVE_POSE``."""

PIN_TOLERANCE = (1e-9, 1e-9, 1e-9)
"""[m, m, rad]: one quantum of the PZT sensors (1 nm, Sec. II) for x and y,
6e-8 deg for theta; a regression that moves the run by one tick moves it by
tenths of a micrometre."""

PRESENT_BUT_SILENT = SensorFaultParams(
    dropout_probability=1e-300,
    dropout_duration=0.05,
    spike_probability=1e-300,
    spike_magnitude=50e-6,
    stuck_encoder="x_q",
    stuck_time=3600.0,
)
"""Dropouts, spikes and a stuck encoder all built and drawing their random
numbers every tick, none of which can fire within a move (the encoder
sticks after the run's end)."""


def _run(overrides: dict | None = None, seed: int = 1, **config) -> object:
    twin = with_overrides(TwinParams(), overrides or {})
    fields = dict(target=EXP1, plant="kinematic", controller="shooting", max_time=5.0)
    fields.update(config)
    return run_move(MoveConfig(twin=twin, **fields), seed=seed)


def _digest(samples: dict) -> str:
    h = hashlib.sha256()
    for k in SAMPLE_FIELDS:
        h.update(np.ascontiguousarray(samples[k], dtype=np.float64).tobytes())
    return h.hexdigest()


def _longest_run(mask: np.ndarray) -> int:
    best = cur = 0
    for v in mask:
        cur = cur + 1 if v else 0
        best = max(best, cur)
    return best


# -- off by default ----------------------------------------------------------------------------


def test_faults_are_off_by_default_and_build_nothing():
    p = TwinParams()
    assert p.sensor_faults == SensorFaultParams() and not p.sensor_faults.enabled
    assert make_faults(p, np.random.SeedSequence(0)) == ()
    assert SensorFaultParams.typical().enabled


def test_default_run_bit_identical_with_the_fault_code_present_and_silent():
    """Built faults that never fire draw from their own seed streams, so they
    change nothing: the same bits as the run with no fault code at all."""
    config = MoveConfig(target=EXP1, plant="kinematic", max_time=3.0)
    default = run_move(config, seed=3)
    twin = dataclasses.replace(TwinParams(), sensor_faults=PRESENT_BUT_SILENT)
    assert len(make_faults(twin, np.random.SeedSequence(0))) == 3
    silent = run_move(dataclasses.replace(config, twin=twin), seed=3)
    assert tuple(map(float, silent.final_true)) == tuple(map(float, default.final_true))
    assert tuple(map(float, silent.final_measured)) == tuple(map(float, default.final_measured))
    assert _digest(silent.samples) == _digest(default.samples)
    assert default.samples["valid"].all()  # the jump test never fires on a nominal run
    for got, pin in zip((default.final_true, default.final_measured), NOMINAL_KINEMATIC):
        assert np.all(np.abs(np.asarray(got, float) - pin) <= PIN_TOLERANCE), (got, pin)


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"sensor_faults.dropout_probability": 1.5}, "sensor_faults.dropout_probability = 1.5 must be <= 1"),
        ({"sensor_faults.dropout_probability": 0.1}, "needs sensor_faults.dropout_duration > 0"),
        ({"sensor_faults.spike_probability": 0.1}, "needs sensor_faults.spike_magnitude > 0"),
        ({"sensor_faults.spike_magnitude": -1e-6}, "sensor_faults.spike_magnitude = -1e-06 must be >= 0"),
        ({"sensor_faults.drift_rate": 1.0}, "sensor_faults.drift_rate = 1.0 must be <= 0.001"),
        ({"sensor_faults.stuck_encoder": "x_p"}, "must be one of none, x_q, y_p"),
        ({"sensor_faults.stuck_time": -1.0}, "sensor_faults.stuck_time = -1.0 must be >= 0"),
        ({"sensor_faults.stuck_encoder": 3}, "must be a name"),
    ],
)
def test_bad_fault_parameters_raise_one_line_errors(overrides, needle):
    with pytest.raises(ParameterError, match=r"^[^\n]*$") as info:
        with_overrides(TwinParams(), overrides)
    assert needle in str(info.value)


def test_overrides_set_every_fault_field():
    p = with_overrides(
        TwinParams(),
        {
            "sensor_faults.dropout_probability": 0.01,
            "sensor_faults.dropout_duration": 0.1,
            "sensor_faults.spike_probability": 0.001,
            "sensor_faults.spike_magnitude": 5e-5,
            "sensor_faults.drift_rate": 1e-8,
            "sensor_faults.stuck_encoder": "y_p",
            "sensor_faults.stuck_time": 2,
        },
    )
    f = p.sensor_faults
    assert f.stuck_encoder == "y_p" and f.stuck_time == 2.0 and f.drift_rate == 1e-8
    kinds = [type(x).__name__ for x in make_faults(p, np.random.SeedSequence(0))]
    assert kinds == ["StuckEncoder", "FiberDrift", "FiberSpikes", "FiberDropout"]


# -- the jump test -----------------------------------------------------------------------------


def test_fiber_gain_bounds_both_passive_models():
    """FIBER_GAIN: the largest |d y_Q^B/dt| per unit tip speed (|u_i| <= 1) over
    the reachable workspace, both passive models (a coarser grid than the one
    it was computed on, so at most equal)."""
    xs = np.linspace(-31e-3, 31e-3, 21)
    ths = np.radians(np.linspace(-28.5, 28.5, 20))
    x, y, th = (a.ravel() for a in np.meshgrid(xs, xs, ths, indexing="ij"))
    ok = np.all(np.asarray(limit_excess(Pose(x, y, th))) <= 0, axis=0)
    x, y, th = x[ok], y[ok], th[ok]
    pose = Pose(x, y, th)
    y0 = np.asarray(guide_positions(pose)[1])
    h = 1e-9
    gains = {}
    for name in ("physical", "paper"):
        model = make_model(name)
        per_input = []
        for u in ((1.0, 0.0), (0.0, 1.0)):
            rate = pose_rate(model, pose, np.array(u)[:, None] * np.ones_like(x))
            moved = Pose(x + h * rate[0], y + h * rate[1], th + h * rate[2])
            per_input.append(np.abs(np.asarray(guide_positions(moved)[1]) - y0) / h)
        gains[name] = float(np.max(per_input[0] + per_input[1]))
    assert gains["physical"] < gains["paper"] <= FIBER_GAIN
    assert gains["physical"] > 1.5 and gains["paper"] > 0.95 * FIBER_GAIN  # the bound is tight


def _reading(pose: Pose, dy: float = 0.0, dx_q: float = 0.0) -> Measurement:
    tips = tips_from_pose(pose)
    return Measurement(dataclasses.replace(tips, x_q=tips.x_q + dx_q), guide_positions(pose)[1] + dy, 0.0)


def test_observer_flags_a_jump_above_the_limit_and_not_below():
    params = TwinParams()
    lim = JumpLimits.of(params.servo.max_speed, params.control_period, params.sensors)
    assert lim.tip == pytest.approx(1.25 * 200e-6) and lim.fiber == pytest.approx(1.25 * FIBER_GAIN * 200e-6)
    y0 = guide_positions(EXP1)[1]
    fiber = lim.fiber_limit(y0)
    assert 0 < fiber - lim.fiber < 10e-6  # the noise allowance: a few um at the fiber's slope
    obs = Observer(limits=lim)
    assert obs.estimate(_reading(EXP1)).valid  # the first reading has nothing to jump from
    below = obs.estimate(_reading(EXP1, dy=fiber - 1e-6))
    assert below.valid
    obs = Observer(limits=lim)
    obs.estimate(_reading(EXP1))
    above = obs.estimate(_reading(EXP1, dy=fiber + 1e-6))
    assert not above.valid
    assert above.fault.startswith(f"jump of {(fiber + 1e-6) * 1e6:.1f} um in one tick (y_Q^B; limit")
    # the jump is measured from the last accepted reading, not the spoiled one
    assert obs.last == (tips_from_pose(EXP1).x_q, tips_from_pose(EXP1).y_p, y0)
    assert obs.estimate(_reading(EXP1)).valid
    # the encoders have their own, tighter limit (the tips move at most v_max T)
    tip = lim.tip + lim.encoder_noise
    assert obs.estimate(_reading(EXP1, dx_q=tip * 0.99)).valid
    jump = obs.estimate(_reading(EXP1, dx_q=2 * tip))
    assert not jump.valid and "(x_Q; limit" in jump.fault
    # without limits the observer only passes validity on
    assert Observer().estimate(_reading(EXP1, dy=1e-3)).valid


class _Offset:
    """A step of ``d`` on y_Q^B from ``after`` on: a wrong reading that persists."""

    def __init__(self, after: float, d: float):
        self.after, self.d = after, d

    def apply(self, m: Measurement, t: float) -> Measurement:
        return dataclasses.replace(m, y_qb=m.y_qb + self.d) if t >= self.after else m


def test_a_persistent_jump_holds_the_tips_and_ends_as_sensor_fault(monkeypatch):
    import stage_twin.loop as loop

    monkeypatch.setattr(loop, "make_faults", lambda params, seed: (_Offset(0.2, 1e-3),))
    r = _run(controller="sliding_mode", fault_timeout=0.3)
    valid = r.samples["valid"].astype(bool)
    assert r.outcome == "sensor_fault" and r.reason.startswith("stopped: sensor fault: jump of ")
    # 1 mm from the last accepted reading, give or take the one tick the stage moved since
    jump = float(re.search(r"jump of ([0-9.]+) um in one tick \(y_Q\^B; limit", r.reason).group(1))
    assert abs(jump - 1000.0) <= FIBER_GAIN * 200.0
    assert valid[:20].all() and not valid[20:].any() and len(valid) == 20 + 30
    assert np.all(r.samples["u1"][~valid] == 0) and np.all(r.samples["u2"][~valid] == 0)
    last = np.array([r.samples[k][19] for k in ("x_meas", "y_meas", "theta_meas")])
    np.testing.assert_array_equal(r.final_measured, last)  # the last valid estimate


@pytest.mark.parametrize(("magnitude", "flagged"), [(700e-6, True), (600e-6, False)])
def test_spikes_above_the_jump_limit_are_flagged_below_are_not(magnitude, flagged):
    limit = JumpLimits.of(20e-3, 0.01, SensorParams()).fiber_limit(guide_positions(EXP1)[1])
    assert (magnitude > limit) == flagged  # 700 um above the 664 um limit, 600 um below
    r = _run({"sensor_faults.spike_probability": 0.02, "sensor_faults.spike_magnitude": magnitude})
    s = r.samples
    spiked = np.abs(s["y_qb_meas"] - s["y_qb"]) > magnitude / 2
    assert spiked.sum() >= 2
    np.testing.assert_allclose(np.abs(s["y_qb_meas"] - s["y_qb"])[spiked], magnitude, atol=3e-6)
    if flagged:
        np.testing.assert_array_equal(s["valid"].astype(bool), ~spiked)
        assert r.outcome == "settled"  # a one-tick flagged spike is ridden through
    else:
        assert s["valid"].all()


# -- dropouts ------------------------------------------------------------------------------------


def test_a_short_dropout_is_ridden_through():
    r = _run({"sensor_faults.dropout_probability": 0.02, "sensor_faults.dropout_duration": 0.2}, max_time=10)
    s = r.samples
    invalid = ~s["valid"].astype(bool)
    assert r.outcome == "settled"
    assert invalid.sum() >= 20 and _longest_run(invalid) < round(r.config.fault_timeout / 0.01)
    assert np.all(np.isnan(s["y_qb_meas"][invalid])) and np.all(np.isnan(s["x_meas"][invalid]))
    assert np.all(np.isfinite(s["y_qb_meas"][~invalid]))
    assert np.all(s["u1"][invalid] == 0) and np.all(s["u2"][invalid] == 0)
    assert np.all(np.abs(r.final_true - EXP1.as_array())[:2] < 0.2e-6)


def test_a_dropout_longer_than_fault_timeout_ends_as_sensor_fault():
    r = _run({"sensor_faults.dropout_probability": 0.02, "sensor_faults.dropout_duration": 1.0}, max_time=10)
    invalid = ~r.samples["valid"].astype(bool)
    assert r.outcome == "sensor_fault" and r.reason == "stopped: sensor fault: fiber dropout"
    assert _longest_run(invalid) == round(r.config.fault_timeout / 0.01) and invalid[-1]
    assert np.all(np.isfinite(r.final_measured))  # the last valid estimate, not the lost one


def test_dropout_length_is_whole_ticks_and_extends_on_a_new_start():
    d = FiberDropout(0.05, 0.034, 0.01, 7)
    assert d.ticks == 3
    active = np.array([d.active(k * 0.01) for k in range(2000)])
    starts = np.array([d.events.event(k) != 0 for k in range(2000)])
    expect = np.array([starts[max(0, k - 2) : k + 1].any() for k in range(2000)])
    np.testing.assert_array_equal(active, expect)
    assert FiberDropout(0.5, 1e-6, 0.01, 0).ticks == 1  # at least one tick


# -- seeds ---------------------------------------------------------------------------------------


def test_tick_events_depend_on_seed_and_tick_only():
    a, b = TickEvents(0.1, 3), TickEvents(0.1, 3)
    late_first = [b.event(k) for k in (9000, 5, 4100)]
    assert late_first == [a.event(k) for k in (9000, 5, 4100)]
    assert [a.event(k) for k in range(5000)] == [b.event(k) for k in range(5000)]
    other = TickEvents(0.1, 4)
    assert [a.event(k) for k in range(200)] != [other.event(k) for k in range(200)]
    hits = np.array([a.event(k) for k in range(20000)])
    assert np.mean(hits != 0) == pytest.approx(0.1, abs=0.01)
    assert set(hits[hits != 0]) == {-1, 1}


def test_random_faults_are_reproducible_by_seed():
    faults = {
        "sensor_faults.dropout_probability": 0.02,
        "sensor_faults.dropout_duration": 0.05,
        "sensor_faults.spike_probability": 0.02,
        "sensor_faults.spike_magnitude": 1e-3,
    }
    a, b, c = (_run(faults, seed=s, max_time=2.0) for s in (5, 5, 6))
    np.testing.assert_array_equal(a.samples["y_qb_meas"], b.samples["y_qb_meas"])  # NaN == NaN here
    np.testing.assert_array_equal(a.samples["valid"], b.samples["valid"])
    assert not np.array_equal(a.samples["valid"], c.samples["valid"])


def test_each_random_fault_draws_from_its_own_stream():
    seed = np.random.SeedSequence(11)
    p = TwinParams()
    drop = {"sensor_faults.dropout_probability": 0.05, "sensor_faults.dropout_duration": 0.02}
    alone = make_faults(with_overrides(p, drop), seed)
    both = make_faults(
        with_overrides(
            p, {**drop, "sensor_faults.spike_probability": 0.3, "sensor_faults.spike_magnitude": 1e-5}
        ),
        seed,
    )
    d1, d2 = alone[-1], both[-1]
    assert isinstance(d1, FiberDropout) and isinstance(d2, FiberDropout)
    assert [d1.active(k * 0.01) for k in range(1000)] == [d2.active(k * 0.01) for k in range(1000)]
    assert isinstance(both[0], FiberSpikes)
    # asking make_faults again with the same SeedSequence gives the same faults (no spawning)
    again = make_faults(with_overrides(p, drop), seed)[-1]
    assert [again.active(k * 0.01) for k in range(1000)] == [d1.active(k * 0.01) for k in range(1000)]


# -- drift ---------------------------------------------------------------------------------------

PRECISE = {"sensors.adc_bits": 24, "sensors.fiber_noise": 1e-5}
"""A 24-bit ADC with 10 uV of amplifier noise: 0.01 um of fiber noise per tick
instead of 0.36 um, so that a 0.25 um drift effect shows in one run."""


@pytest.mark.parametrize("rate", [0.04e-6, -0.04e-6])
def test_drift_on_y_qb_moves_the_observed_pose_as_table_I_says(rate):
    """With y_Q^B read = true + d t, Table I puts the observed pose at
    true + J d t (J = d pose / d y_Q^B, -1 um/um in x and y at Exp 1). The
    sliding-mode controller holds the observed pose at the target, so the
    true pose settles off by -J times the drift integrated, while the move
    reports settled within its 0.1 um band."""
    r = _run({**PRECISE, "sensor_faults.drift_rate": rate}, controller="sliding_mode", max_time=20)
    tips, y = tips_from_pose(EXP1), guide_positions(EXP1)[1]
    h = 1e-9
    jac = (observe(tips, y + h)[0].as_array() - observe(tips, y - h)[0].as_array()) / (2 * h)
    np.testing.assert_allclose(jac[:2], [-1.0, -1.0], atol=1e-3)
    s = r.samples
    # tick by tick: true - observed = -J d t (the readings' noise is 0.01 um)
    for i, (true_k, meas_k) in enumerate((("x", "x_meas"), ("y", "y_meas"))):
        slope = np.polyfit(s["t"], s[true_k] - s[meas_k], 1)[0]
        assert slope == pytest.approx(-jac[i] * rate, rel=0.05)
    assert r.outcome == "settled"
    t_end, hold = r.sim_time, r.config.hold_time
    # the reported (window-mean) measured pose sits J d t from the truth...
    np.testing.assert_allclose(
        (r.final_true - r.final_measured)[:2],
        -jac[:2] * rate * (t_end - hold / 2),
        atol=abs(rate) * hold + 0.02e-6,
    )
    # ...so the true pose is off the target in the direction -J d, beyond the band it claims
    err = (r.final_true - EXP1.as_array())[:2]
    assert np.all(np.sign(err) == np.sign(-jac[:2] * rate))
    assert np.all(np.abs(err) > r.config.settle_band[0])


# -- stuck encoder -------------------------------------------------------------------------------


@pytest.mark.parametrize("encoder", ["x_q", "y_p"])
def test_a_stuck_encoder_shows_in_the_samples_and_the_move_fails(encoder):
    r = _run({"sensor_faults.stuck_encoder": encoder, "sensor_faults.stuck_time": 0.3}, max_time=10)
    s = r.samples
    after = s["t"] >= 0.3 - 1e-9
    meas = s[f"{encoder}_meas"][after]
    assert np.all(meas == meas[0]) and s["valid"].all()  # frozen, and nothing flags it
    assert np.ptp(s[encoder][after]) > 10e-6  # while the tip itself moves on
    assert r.outcome in OUTCOMES and r.outcome != "settled"
    assert np.max(np.abs(r.final_true - EXP1.as_array())[:2]) > 10e-6


def test_stuck_encoder_freezes_at_the_first_tick_at_or_after_its_time():
    f = StuckEncoder("y_p", 0.5)
    m = [_reading(Pose(0.0, k * 1e-6, 0.0)) for k in range(4)]
    out = [f.apply(mk, t).tips.y_p for mk, t in zip(m, (0.49, 0.5, 0.51, 0.52))]
    assert out[0] == m[0].tips.y_p and out[1] == out[2] == out[3] == m[1].tips.y_p
    assert f.apply(m[3], 0.6).tips.x_q == m[3].tips.x_q
    with pytest.raises(ValueError, match="x_q or y_p"):
        StuckEncoder("none", 0.0)


def test_typical_faults_leave_the_move_settling():
    r = _run(
        {**{f"sensor_faults.{k}": v for k, v in dataclasses.asdict(SensorFaultParams.typical()).items()}},
        max_time=10,
    )
    assert r.outcome == "settled" and math.isfinite(r.settle_time)


def test_sweeps_take_the_new_groups():
    from stage_twin.study.sweep import parse_param

    assert parse_param("sensor_faults.drift_rate=0,1e-8") == ("sensor_faults.drift_rate", [0, 1e-8])
    assert parse_param("sensor_faults.stuck_encoder=x_q,y_p")[1] == ["x_q", "y_p"]
    assert parse_param("microscope.blur=0,1.5")[1] == [0, 1.5]
    with pytest.raises(ParameterError, match=r"sensor_faults\.spike_probability = 2"):
        parse_param("sensor_faults.spike_probability=2")
