"""The Table I observer as its own stage between the sensors and the controller.

The loop runs plant -> sensors -> fault wrappers -> observer -> controller:
the observer turns the two PZT readings and the fiber-optic distance into
the pose (paper Table I, Eq. 11; ``geometry.observe``) and passes the
measurement's validity on, so a controller never acts on a reading a fault
has spoiled.

It also checks what a real controller can check without a model of the
fault: that no reading jumps further than the stage can move in one
control tick (``JumpLimits``). Such a reading is flagged
``valid=False, fault="jump of N um in one tick (...)"``; the loop holds the
tips still on it and stops after ``fault_timeout`` if it persists. The
jump is measured from the last reading the observer accepted: while the
loop holds still the stage does not move, so the bound stays one tick's
worth however long the readings stay wrong.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ..geometry import Pose, observe
from ..params import GEOMETRY, SensorParams, StageGeometry
from .sensors import Measurement

__all__ = ["FIBER_GAIN", "JUMP_MARGIN", "JUMP_SIGMAS", "Estimate", "JumpLimits", "Observer"]

FIBER_GAIN = 2.63
"""Largest |d y_Q^B / dt| per unit tip speed, over tip velocities with
|u1|, |u2| <= 1 and the whole reachable workspace (+-31 mm, +-28.5 deg):
1.69 for the physical passive model (the twin's physics), 2.63 for the
paper's Eq. 13 (which the kinematic plant can integrate). Computed on a
63 x 63 x 58 grid; ``tests/test_faults.py`` checks it against both models."""

JUMP_MARGIN = 1.25
"""Safety factor on the kinematic bound of one tick's motion (chosen): the
PZT servo's following error and the integration add a little to v_max T;
measured on the nominal twin at the speed limit (Exp 2, 30 s): tips
1.0002 v_max T, y_Q^B 1.015 v_max T (below its 1.69 bound)."""

JUMP_SIGMAS = 6.0
"""Noise allowance of the jump test: this many standard deviations of the
difference of two readings, plus one quantisation step (chosen: a Gaussian
difference beyond 6 sigma has a chance of 2e-9 per tick, a false alarm in
about two months at 100 Hz)."""


@dataclass(frozen=True)
class Estimate:
    """The observed pose of O and alpha (SI), and whether it can be trusted."""

    pose: Pose
    alpha: float
    """Angle alpha of Eq. 11 [rad]."""
    valid: bool = True
    """False when a sensor reading behind it is invalid (``Measurement.valid``)
    or jumped further than the stage can move in a tick (``JumpLimits``)."""
    fault: str = ""
    """Why it is invalid (empty when valid)."""


@dataclass(frozen=True)
class JumpLimits:
    """The largest change of each reading between two ticks that the stage
    can make, plus the sensors' noise (SI)."""

    tip: float
    """Encoders x_Q, y_P: JUMP_MARGIN v_max T [m] (the tips move at most
    v_max T in a tick)."""
    fiber: float
    """y_Q^B: JUMP_MARGIN FIBER_GAIN v_max T [m]."""
    encoder_noise: float
    """Noise allowance of an encoder difference [m]: JUMP_SIGMAS sqrt(2)
    sigma + one count."""
    fiber_noise_volts: float
    """Noise allowance of a fiber-optic difference at the amplifier [V]:
    JUMP_SIGMAS sqrt(2) sigma of a tick's mean + one ADC count; times the
    slope of the calibration at the reading it is metres."""
    calibration: tuple[float, float, float, float]
    """``SensorParams.fiber_calibration`` (for the slope dy/dv)."""

    @classmethod
    def of(cls, max_speed: float, period: float, sensors: SensorParams) -> JumpLimits:
        """The limits for a PZT speed limit [m/s], a control period [s] and the sensors."""
        step = max_speed * period
        lsb = 2 * sensors.adc_range / 2**sensors.adc_bits
        sigma_v = math.sqrt(sensors.fiber_noise**2 + lsb**2 / 12) / math.sqrt(sensors.fiber_oversampling)
        return cls(
            tip=JUMP_MARGIN * step,
            fiber=JUMP_MARGIN * FIBER_GAIN * step,
            encoder_noise=JUMP_SIGMAS * math.sqrt(2) * sensors.encoder_noise + sensors.encoder_resolution,
            fiber_noise_volts=JUMP_SIGMAS * math.sqrt(2) * sigma_v + lsb,
            calibration=sensors.fiber_calibration,
        )

    def fiber_limit(self, y_qb: float) -> float:
        """Largest credible change of y_Q^B in a tick at the reading y_qb [m]."""
        _p1, p2, _p3, p4 = self.calibration
        slope = abs(p2 * (y_qb * 1e3 - p4)) * 1e-3  # dy/dv of Fig. 8 [m/V]
        return self.fiber + slope * self.fiber_noise_volts


class Observer:
    """Table I: pose from x_Q, y_P (PZT sensors) and y_Q^B (fiber-optic sensor).

    With ``limits`` it also flags readings that jump further than the stage
    can move in one tick (module doc); without, it only passes validity on.
    """

    def __init__(self, geometry: StageGeometry = GEOMETRY, limits: JumpLimits | None = None):
        self.geometry = geometry
        self.limits = limits
        self.last: tuple[float, float, float] | None = None
        """The last accepted readings (x_Q, y_P, y_Q^B) [m]."""

    def jump(self, m: Measurement) -> str:
        """Why ``m`` cannot follow the last accepted readings ("" when it can)."""
        if self.limits is None or self.last is None:
            return ""
        lim = self.limits
        last_x_q, last_y_p, last_y_qb = self.last
        d_x_q, d_y_p, d_y_qb = m.tips.x_q - last_x_q, m.tips.y_p - last_y_p, m.y_qb - last_y_qb
        tip, fiber = lim.tip + lim.encoder_noise, lim.fiber_limit(last_y_qb)
        if abs(d_x_q) <= tip and abs(d_y_p) <= tip and abs(d_y_qb) <= fiber:
            return ""
        for name, d, limit in (("x_Q", d_x_q, tip), ("y_P", d_y_p, tip), ("y_Q^B", d_y_qb, fiber)):
            if not abs(d) <= limit:
                return f"jump of {abs(d) * 1e6:.1f} um in one tick ({name}; limit {limit * 1e6:.1f} um)"
        return ""

    def estimate(self, m: Measurement) -> Estimate:
        if m.valid:
            fault = self.jump(m)
            if fault:
                m = dataclasses.replace(m, valid=False, fault=fault)
        if not m.valid:
            try:
                pose, alpha = observe(m.tips, m.y_qb, self.geometry)
            except ValueError:  # no pose for these readings (a lost signal is NaN)
                pose, alpha = Pose(math.nan, math.nan, math.nan), math.nan
            return Estimate(pose, alpha, False, m.fault)
        pose, alpha = observe(m.tips, m.y_qb, self.geometry)
        self.last = (m.tips.x_q, m.tips.y_p, m.y_qb)
        return Estimate(pose, alpha, m.valid, m.fault)
