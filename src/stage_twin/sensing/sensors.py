"""The stage's sensors as the real hardware has them (paper Sec. II and V).

* Two PZT position sensors (SmarAct SLC-2490-S): x_Q and y_P with 1 nm
  resolution.
* A fiber-optic distance sensor (Keyence FU-77 on an FS-V31 amplifier) for
  y_Q^B, read by a 16-bit ADC (Sensoray 626) and converted to distance with a
  lookup table built from the calibration curve of Fig. 8,
  y [mm] = p1 exp(p2 v + p3) + p4 with v the amplifier output [V].

With the default +-10 V range one ADC count is 0.305 mV, which near
y_Q^B = 47.5 mm is dy/dv * LSB = p2 (y - p4) * 0.305 mV = 3.0 um: the
fiber-optic channel, not the 1 nm PZT sensors, sets the measured pose's
resolution (``fiber_resolution``). Each control tick averages
``fiber_oversampling`` ADC samples; the amplifier noise dithers them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import Tips
from ..params import GEOMETRY, SensorParams, StageGeometry

__all__ = ["Measurement", "SensorRangeError", "Sensors"]


NOISE_BLOCK = 256
"""Ticks of sensor noise drawn at once (``Sensors._next_noise``)."""


class SensorRangeError(RuntimeError):
    """A reading left the sensor's range (ADC saturated)."""


@dataclass(frozen=True)
class Measurement:
    """One sample of what the real stage's sensors report (SI)."""

    tips: Tips
    y_qb: float
    """Fiber-optic distance y_Q^B after ADC and lookup table [m]."""
    fiber_voltage: float
    """The ADC reading it came from [V]."""
    valid: bool = True
    """False when a fault spoiled this sample (``stage_twin.sensing.faults``)."""
    fault: str = ""
    """What spoiled it (empty when valid)."""


class Sensors:
    """Sensor models with seeded noise; ``read`` maps ground truth to readings."""

    def __init__(
        self,
        params: SensorParams | None = None,
        seed: int | np.random.SeedSequence = 0,
        geometry: StageGeometry = GEOMETRY,
    ):
        self.params = params or SensorParams()
        self.params.validate(geometry)
        self.rng = np.random.default_rng(seed)
        self._encoder: list[list[float]] = []
        """The two encoders' noise of the next ticks [m], a row per tick (``_next_noise``)."""
        self._fiber = np.empty((0, 0))
        """The fiber's oversampled noise of the next ticks [V], a row per tick."""
        self._fiber_extremes: list[tuple[float, float]] = []
        """(min, max) of each row of ``_fiber``."""
        self._next = 0
        p = self.params
        self.lsb = 2 * p.adc_range / 2**p.adc_bits
        # Lookup table over the voltages the guide travel can produce (Sec. V:
        # the table is built from calibration data over the full range).
        glo, ghi = geometry.guide_travel
        v_hi, v_lo = self.voltage_of_distance(glo), self.voltage_of_distance(ghi)
        self._lut_v = np.linspace(v_lo, v_hi, p.lut_points)
        self._lut_y = np.array([self.distance_of_voltage(v) for v in self._lut_v])

    # Calibration curve (Fig. 8) and its inverse, SI at the interface.
    def distance_of_voltage(self, v: float) -> float:
        p1, p2, p3, p4 = self.params.fiber_calibration
        return (p1 * math.exp(p2 * v + p3) + p4) * 1e-3

    def voltage_of_distance(self, y: float) -> float:
        p1, p2, p3, p4 = self.params.fiber_calibration
        return (math.log((y * 1e3 - p4) / p1) - p3) / p2

    def fiber_range(self) -> tuple[float, float]:
        """The y_Q^B [m] the fiber-optic channel reads: the calibration curve at
        +adc_range (the ADC saturates nearer: 36.85 mm by default) and at
        -adc_range, within the lookup table (the guide travel)."""
        adc = self.params.adc_range
        lo, hi = self.distance_of_voltage(adc), self.distance_of_voltage(-adc)
        return max(lo, float(self._lut_y.min())), min(hi, float(self._lut_y.max()))

    def fiber_resolution(self, y: float) -> float:
        """Distance of one ADC count at y_Q^B = y [m]."""
        _p1, p2, _p3, p4 = self.params.fiber_calibration
        return abs(p2 * (y * 1e3 - p4)) * 1e-3 * self.lsb

    def _quantise(self, x: float, step: float) -> float:
        return round(x / step) * step if step > 0 else x

    def _next_noise(self) -> tuple[list[float], np.ndarray, tuple[float, float]]:
        """This tick's noise: the two encoders' [m], the fiber's oversamples [V]
        and their (min, max). Drawn ``NOISE_BLOCK`` ticks at a time (standard
        normal draws of a row per tick: the encoders', then the fiber's) and
        scaled by the noise levels: the same numbers as one draw per tick."""
        if self._next == len(self._encoder):
            p = self.params
            z = self.rng.standard_normal((NOISE_BLOCK, 2 + p.fiber_oversampling))
            self._encoder = (z[:, :2] * p.encoder_noise).tolist()
            self._fiber = z[:, 2:] * p.fiber_noise
            # fiber_noise >= 0: a row's extremes are those of its draws, scaled.
            lo, hi = z[:, 2:].min(axis=1) * p.fiber_noise, z[:, 2:].max(axis=1) * p.fiber_noise
            self._fiber_extremes = list(zip(lo.tolist(), hi.tolist()))
            self._next = 0
        i = self._next
        self._next += 1
        return self._encoder[i], self._fiber[i], self._fiber_extremes[i]

    def read(self, tips: Tips, y_qb: float) -> Measurement:
        """Sample the sensors for true tip positions and true y_Q^B [m]."""
        return self.convert(*self.sample(tips, y_qb), y_qb)

    def sample(self, tips: Tips, y_qb: float) -> tuple[float, float, np.ndarray, float]:
        """What the hardware hands over for true tips and y_Q^B [m]: the two
        encoder readings x_Q, y_P [m] (noise, then ``encoder_resolution``),
        the ``fiber_oversampling`` ADC counts of this tick (float array of
        whole numbers) and, when the ADC saturated, the offending voltage
        [V] (else NaN). ``convert`` turns them into a ``Measurement``, so
        that a device can sample here and a client convert elsewhere
        (``stage_twin.mcs``) with the same numbers as ``read``."""
        p = self.params
        (e_x, e_y), v, (n_lo, n_hi) = self._next_noise()
        res = p.encoder_resolution
        x_q = self._quantise(tips.x_q + e_x, res)
        y_p = self._quantise(tips.y_p + e_y, res)
        v0 = self.voltage_of_distance(y_qb)
        v += v0  # the oversamples' voltages, computed in place
        # v rises with its noise (rounding keeps the order): its extremes are
        # the noise's plus v0, the same numbers as v.min() and v.max().
        lo, hi = n_lo + v0, n_hi + v0
        if not (lo >= -p.adc_range and hi < p.adc_range):
            return x_q, y_p, v, hi if hi >= p.adc_range else lo
        v /= self.lsb  # to ADC counts
        np.rint(v, out=v)
        return x_q, y_p, v, math.nan

    def convert(
        self, x_q: float, y_p: float, counts: np.ndarray, saturated: float, y_qb: float = math.nan
    ) -> Measurement:
        """The ``Measurement`` of one ``sample``: ADC counts to volts, their
        mean through the lookup table to y_Q^B. Raises SensorRangeError when
        the ADC saturated (``saturated`` is the voltage; ``y_qb`` the true
        distance named in the message) or the mean is outside the table.
        ``counts`` is turned into volts in place."""
        p = self.params
        if not math.isnan(saturated):
            raise SensorRangeError(
                f"fiber-optic voltage {saturated:.3f} V at y_Q^B = "
                f"{y_qb * 1e3:.3f} mm is outside the ADC range +-{p.adc_range} V"
            )
        v = counts
        v *= self.lsb  # back to volts, in place: the sum below depends on the buffer's
        # alignment in its last bit (numpy's pairwise SIMD sum), and ``read`` keeps
        # the buffer it always summed
        volts = float(np.add.reduce(v)) / v.size  # the mean of the quantised samples
        if not self._lut_v[0] <= volts <= self._lut_v[-1]:
            raise SensorRangeError(
                f"fiber-optic voltage {volts:.3f} V is outside the lookup table "
                f"[{self._lut_v[0]:.3f}, {self._lut_v[-1]:.3f}] V"
            )
        y = float(np.interp(volts, self._lut_v, self._lut_y))
        return Measurement(Tips(x_q, y_p), y, volts)
