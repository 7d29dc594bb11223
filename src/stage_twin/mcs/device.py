"""A virtual SmarAct MCS: two positioner channels backed by the twin's PZT servos.

``VirtualMCS`` owns a ``Twin`` and the stage's ``Sensors`` and answers command
strings (``handle``); ``tick`` advances the twin one control period. It has
no sockets and no clock of its own (``mcs.server`` gives it both) and knows
no controller.

Channels: 0 is PZT1 (x_Q, the tip Q along x_W), 1 is PZT2 (y_P). Positions
are in nm (``GP``, ``MPA``, ``MPR``, ``SP``), closed-loop speed in nm/s
(``SCLS``; 0 = no speed control), acceleration in um/s^2 (``SCLA``; 0 = none),
hold time in ms (60000 = hold for ever): the MCS's units (EPICS
motorSmarAct, ALBA-Synchrotron/smaract; ``docs/hardware.md``).

The servo target model. Each control period a channel that is targeting
sets its PZT set-point rate (the twin's actuator input, ``Twin.step``) to
reach its target within the period, limited by the closed-loop speed, a
braking speed sqrt(2 a d) and a rate change of a T under an acceleration a,
and the servo's own ``max_speed``. Once the set-point is at the target:

* hold time 0: the channel is stopped (status 0) with its set-point there;
  the slider's position may lag it by the servo's following error (about
  0.2 um under the stage's friction on the nominal twin). The positioner is
  a stick-slip drive, self-locking at rest, so nothing moves after.
* hold time > 0: the channel closes the loop on its sensor, as the MCS
  does: each period it moves the set-point by half the remaining error
  between the target and its reading (integral action on top of the twin's
  proportional servo), stays "targeting" (4) until the reading is within
  ``REACHED`` of the target, then "holding" (3) for the hold time, still
  correcting, then stopped (0).

Sensors are sampled once per control period (after each step, and at a
reset), with the noise stream of the in-process loop: ``GP`` and the fiber
extension read the latest sample.

Twin-only extensions (not part of the MCS; their names start with X, which
no MCS command does) are listed in ``EXTENSIONS``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..geometry import Pose
from ..params import TwinParams
from ..plant.base import SimulationError
from ..plant.twin import Twin
from ..sensing.sensors import Sensors
from . import protocol as P

__all__ = ["CHANNELS", "EXTENSIONS", "HOLD_FOREVER", "REACHED", "VirtualMCS", "rng_seeds"]

CHANNELS = 2
"""Positioner channels: 0 = PZT1 (x_Q), 1 = PZT2 (y_P)."""

HOLD_FOREVER = 60000
"""Hold time that never ends [ms] (the EPICS driver's HOLD_FOREVER)."""

NM = 1e-9
REACHED = 2e-9
"""A closed-loop move with a hold time has reached its target when the
channel's reading is within this [m] (chosen: two sensor counts, above the
1 nm noise)."""

HOLD_GAIN = 0.5
"""Fraction of the remaining sensor error added to the set-point each period
while a channel closes its loop (chosen: converges in a few periods, no overshoot)."""

SENSOR_MODES = {0: "disabled", 1: "enabled", 2: "power save"}
"""``SSE``/``GSE`` modes (ALBA ``constants.py``)."""

EXTENSIONS = {
    "XV": "twin extension version: answers :XV1 (a real MCS answers E-1,2)",
    "XCLK": "the clock: :XCLK<0 lockstep | 1 realtime>,<control period in us>",
    "XF": "fiber-optic ADC counts of the latest sample: :XF<n>,<count1>,...,<countn> "
    "(the DAQ's oversamples of one control period), or :XFS<volts> when the ADC saturated",
    "XSTEP": "lockstep only: advance N control periods (default 1): :XT<simulated time [s]>",
    "XTRUTH": "ground truth (SI, decimal): :XTRUTH<t>,<x>,<y>,<theta>,<x_Q>,<y_P>,<y_Q^B>,"
    "<x_P^B>,<loop residual>,<set-point 0>,<set-point 1>",
    "XRESET": "XRESET<x>,<y>,<theta>[,<entropy>[,<spawn key>...]]: the twin at rest at the pose "
    "(SI), the channels as at power-up (stopped, no speed or acceleration control, not "
    "referenced, no SP offset), sensors enabled; with a seed, the twin and sensors seeded "
    "as run_move seeds them",
}
"""Twin-only commands; answers with floats are in Python's repr (exact round trip)."""

MAX_STEPS = 360_000
"""Longest ``XSTEP`` [control periods] (an hour at 100 Hz)."""


def rng_seeds(entropy: int, spawn_key: tuple[int, ...] = ()) -> tuple[np.random.SeedSequence, ...]:
    """(sensor, plant) seeds of a run of seed ``SeedSequence(entropy, spawn_key)``:
    its children 0 and 3, as ``loop._rig`` spawns them."""
    children = np.random.SeedSequence(entropy, spawn_key=spawn_key).spawn(4)
    return children[0], children[3]


@dataclass
class Channel:
    """One positioner's controller state (SI inside)."""

    target: float | None = None
    """Physical target [m], None when not moving."""
    status: int = P.STOPPED
    hold: float = 0.0
    """Hold time [s] (inf: for ever)."""
    hold_until: float = math.inf
    speed: int = 0
    """Closed-loop speed [nm/s], 0 = no speed control."""
    accel: int = 0
    """Closed-loop acceleration [um/s^2], 0 = no acceleration control."""
    rate: float = 0.0
    """Set-point rate of the last period [m/s]."""
    referenced: bool = False
    offset: int = 0
    """Logical scale: reading [nm] = physical [nm] - offset (``SP``)."""
    closing: bool = False
    """The set-point reached the target and the loop closes on the sensor."""


@dataclass
class VirtualMCS:
    """The device: a twin, its sensors, two channels, and the command set."""

    params: TwinParams = field(default_factory=TwinParams)
    seed: int = 0
    lockstep: bool = True
    on_tick: Callable[[VirtualMCS], None] | None = None
    """Called after every control period (the server's recording)."""

    def __post_init__(self) -> None:
        self.params = self.params.validate()
        self.failure = ""
        """Why the twin stopped (a SimulationError): every later step refuses."""
        self._seeded: tuple[int, tuple[int, ...]] | None = None
        self.reset(Pose(0.0, 0.0, 0.0), self.seed)
        self.handlers: dict[str, Callable[[P.Command], bytes]] = {
            "GNC": self._gnc,
            "GCM": lambda c: (c.ints(0), P.answer("CM", 0))[1],
            "SCM": self._scm,
            "GST": lambda c: P.answer("ST", self._ch(c, 1)[0], 1),
            "GP": self._gp,
            "GS": lambda c: P.answer("S", (ch := self._ch(c, 1)[0]), self.channels[ch].status),
            "MPA": self._mpa,
            "MPR": self._mpr,
            "S": self._stop,
            "SP": self._sp,
            "GCLS": lambda c: P.answer("CLS", (ch := self._ch(c, 1)[0]), self.channels[ch].speed),
            "SCLS": self._scls,
            "GCLA": lambda c: P.answer("CLA", (ch := self._ch(c, 1)[0]), self.channels[ch].accel),
            "SCLA": self._scla,
            "GPPK": lambda c: P.answer("PPK", (ch := self._ch(c, 1)[0]), int(self.channels[ch].referenced)),
            "FRM": self._frm,
            "GSE": lambda c: (c.ints(0), P.answer("SE", self.sensor_mode))[1],
            "SSE": self._sse,
            "XV": lambda c: (c.ints(0), P.answer("XV", 1))[1],
            "XCLK": lambda c: (
                c.ints(0),
                P.answer("XCLK", 0 if self.lockstep else 1, round(self.params.control_period * 1e6)),
            )[1],
            "XF": self._xf,
            "XSTEP": self._xstep,
            "XTRUTH": self._xtruth,
            "XRESET": self._xreset,
        }

    # -- state ------------------------------------------------------------------------
    def reset(self, pose: Pose, entropy: int | None = None, spawn_key: tuple[int, ...] = ()) -> None:
        """The twin at rest at ``pose``, channels stopped at its tips; with
        ``entropy``, the twin and sensors seeded as ``run_move(seed)`` seeds
        them (``rng_seeds``); without, the present seeds go on."""
        seeded = None if entropy is None else (int(entropy), tuple(spawn_key))
        if seeded is not None or self._seeded is None:
            seeded = seeded or (self.seed, ())
            sensor_seed, plant_seed = rng_seeds(*seeded)
            if self._seeded is None or self.params.stick_slip.enabled:  # the twin draws only with stick-slip
                self.twin = Twin(self.params, seed=plant_seed)
            self.sensors = Sensors(self.params.sensors, sensor_seed, self.params.geometry)
            self._seeded = seeded
        self.twin.set_pose(pose)
        self.failure = ""
        self.channels = [Channel() for _ in range(CHANNELS)]  # as at power-up
        self.sensor_mode = 1
        self._sample()

    def _sample(self) -> None:
        truth = self.twin.truth()
        self.sample = self.sensors.sample(truth.tips, truth.y_qb)

    @property
    def time(self) -> float:
        return self.twin.sim_time

    def tick(self) -> None:
        """One control period: set-point rates from the channels, the twin
        stepped, statuses updated, the sensors sampled. Raises
        SimulationError if the twin failed (now or before)."""
        if self.failure:
            raise SimulationError(self.failure)
        period = self.params.control_period
        act = self.twin.data.act
        rates = [self._rate(ch, float(act[i]), i, period) for i, ch in enumerate(self.channels)]
        try:
            self.twin.step((rates[0], rates[1]))
        except SimulationError as exc:
            self.failure = str(exc)
            for ch in self.channels:
                ch.status, ch.target, ch.rate = P.STOPPED, None, 0.0
            raise
        act = self.twin.data.act
        self._sample()
        for i, ch in enumerate(self.channels):
            self._after(ch, float(act[i]), i)
        if self.on_tick is not None:
            self.on_tick(self)

    def _reading(self, i: int) -> float:
        """Channel i's latest sensor reading (physical) [m]."""
        x_q, y_p, _counts, _saturated = self.sample
        return x_q if i == 0 else y_p

    def _rate(self, ch: Channel, act: float, i: int, period: float) -> float:
        if ch.target is None:
            ch.rate = 0.0
            return 0.0
        if ch.closing:  # integral action on the sensor reading (module doc)
            r = HOLD_GAIN * (ch.target - self._reading(i)) / period
        else:
            r = (ch.target - act) / period
        limit = self.params.servo.max_speed
        if ch.speed > 0:
            limit = min(limit, ch.speed * NM)
        if ch.accel > 0 and not ch.closing:
            a = ch.accel * 1e-6
            limit = min(limit, math.sqrt(2 * a * abs(ch.target - act)))  # braking to the target
            lo, hi = ch.rate - a * period, ch.rate + a * period
            r = min(max(r, lo), hi)
        r = min(max(r, -limit), limit)
        ch.rate = r
        return r

    def _after(self, ch: Channel, act: float, i: int) -> None:
        """Status after a period (module doc)."""
        if ch.target is None:
            return
        t = self.time
        if not ch.closing:
            if abs(ch.target - act) > 1e-12:
                return
            if ch.hold == 0:
                self._finish(ch)
                return
            ch.closing = True
        if ch.status in (P.TARGETING, P.FINDING_REF):
            if abs(ch.target - self._reading(i)) <= REACHED:
                if ch.status == P.FINDING_REF:
                    ch.referenced = True
                ch.status, ch.hold_until = P.HOLDING, t + ch.hold
        elif ch.status == P.HOLDING and t >= ch.hold_until - 1e-12:
            self._finish(ch)

    def _finish(self, ch: Channel) -> None:
        if ch.status == P.FINDING_REF:
            ch.referenced = True
        ch.status, ch.target, ch.rate, ch.closing = P.STOPPED, None, 0.0, False

    # -- commands ---------------------------------------------------------------------
    def handle(self, command: bytes | None) -> bytes:
        """The answer to one command string (None: one that overflowed);
        never raises for anything a client sends."""
        if command is None:
            return P.error(P.OVERFLOW)
        try:
            cmd = P.parse(command)
            handler = self.handlers.get(cmd.name)
            if handler is None:
                return P.error(P.INVALID_COMMAND)
            return handler(cmd)
        except P.ParseError as exc:
            return P.error(exc.code, exc.channel)

    def _ch(self, c: P.Command, n_min: int, n_max: int | None = None) -> tuple[int, ...]:
        """Integer parameters, the first a channel index (invalid: E-1,7)."""
        values = c.ints(n_min, n_max)
        if not 0 <= values[0] < CHANNELS:
            raise P.ParseError(P.INVALID_PARAMETER)
        return values

    def _gnc(self, c: P.Command) -> bytes:
        c.ints(0)
        return P.answer("N", CHANNELS)

    def _scm(self, c: P.Command) -> bytes:
        (mode,) = c.ints(1)
        if mode == 0:
            return P.error(0)
        if mode == 1:  # asynchronous mode is not implemented
            raise P.ParseError(P.NOT_PROCESSABLE)
        raise P.ParseError(P.INVALID_PARAMETER)

    def _check_sensor(self, ch: int) -> None:
        if self.sensor_mode == 0:
            raise P.ParseError(P.SENSOR_DISABLED, ch)

    def _gp(self, c: P.Command) -> bytes:
        (ch,) = self._ch(c, 1)
        self._check_sensor(ch)
        return P.answer("P", ch, round(self._reading(ch) / NM) - self.channels[ch].offset)

    def _hold(self, ms: int, ch: int) -> float:
        if not 0 <= ms <= HOLD_FOREVER:
            raise P.ParseError(P.INVALID_PARAMETER, ch)
        return math.inf if ms == HOLD_FOREVER else ms * 1e-3

    def _move(self, ch: int, physical_nm: int, hold: float, status: int = P.TARGETING) -> bytes:
        self._check_sensor(ch)
        lo, hi = self.params.geometry.pzt_range
        if not lo <= physical_nm * NM <= hi:
            raise P.ParseError(P.RANGE_LIMIT, ch)
        c = self.channels[ch]
        c.target, c.hold, c.status, c.closing, c.hold_until = physical_nm * NM, hold, status, False, math.inf
        return P.error(0, ch)

    def _mpa(self, c: P.Command) -> bytes:
        ch, pos, ms = self._ch(c, 3)
        return self._move(ch, pos + self.channels[ch].offset, self._hold(ms, ch))

    def _mpr(self, c: P.Command) -> bytes:
        """Relative to the present reading (the MCS accumulates relative moves
        only with SARP, which this device does not have)."""
        ch, diff, ms = self._ch(c, 3)
        hold = self._hold(ms, ch)
        return self._move(ch, round(self._reading(ch) / NM) + diff, hold)

    def _stop(self, c: P.Command) -> bytes:
        """``S<ch>`` stops one channel; ``S`` alone stops all (set-points stay)."""
        values = self._ch(c, 1) if c.params else c.ints(0)
        for i in values or range(CHANNELS):
            ch = self.channels[i]
            ch.status, ch.target, ch.rate, ch.closing = P.STOPPED, None, 0.0, False
        return P.error(0, values[0] if values else -1)

    def _sp(self, c: P.Command) -> bytes:
        ch, pos = self._ch(c, 2)
        self.channels[ch].offset = round(self._reading(ch) / NM) - pos
        return P.error(0, ch)

    def _scls(self, c: P.Command) -> bytes:
        ch, v = self._ch(c, 2)
        if not 0 <= v <= 100_000_000:  # the range public clients check (labcontrol's driver)
            raise P.ParseError(P.INVALID_PARAMETER, ch)
        self.channels[ch].speed = v
        return P.error(0, ch)

    def _scla(self, c: P.Command) -> bytes:
        ch, a = self._ch(c, 2)
        if not 0 <= a <= 10_000_000:
            raise P.ParseError(P.INVALID_PARAMETER, ch)
        self.channels[ch].accel = a
        return P.error(0, ch)

    def _frm(self, c: P.Command) -> bytes:
        """FRM<ch>,<direction 0-3>,<hold ms>,<auto zero 0|1>: drive to the reference
        mark, which the twin's SLC positioners have at mid-stroke (physical 0);
        then referenced (GPPK 1); auto zero makes the mark read 0."""
        ch, direction, ms, auto_zero = self._ch(c, 4)
        if not 0 <= direction <= 7 or auto_zero not in (0, 1):
            raise P.ParseError(P.INVALID_PARAMETER, ch)
        hold = self._hold(ms, ch)
        if auto_zero:
            self.channels[ch].offset = 0
        return self._move(ch, 0, hold if hold > 0 else 1e-3, P.FINDING_REF)

    def _sse(self, c: P.Command) -> bytes:
        (mode,) = c.ints(1)
        if mode not in SENSOR_MODES:
            raise P.ParseError(P.INVALID_PARAMETER)
        self.sensor_mode = mode
        return P.error(0)

    # -- twin-only extensions -----------------------------------------------------------
    def _xf(self, c: P.Command) -> bytes:
        c.ints(0)
        _x, _y, counts, saturated = self.sample
        if not math.isnan(saturated):
            return P.answer("XFS", repr(float(saturated)))
        return P.answer("XF", counts.size, *(int(v) for v in counts.tolist()))

    def _xstep(self, c: P.Command) -> bytes:
        (n,) = c.ints(0, 1) or (1,)
        if not self.lockstep:
            raise P.ParseError(P.WRONG_MODE)
        if not 1 <= n <= MAX_STEPS:
            raise P.ParseError(P.INVALID_PARAMETER)
        try:
            for _ in range(n):
                self.tick()
        except SimulationError as exc:
            return P.answer("XERR", " ".join(str(exc).replace(":", ";").split()))
        return P.answer("XT", repr(self.time))

    def _xtruth(self, c: P.Command) -> bytes:
        c.ints(0)
        s = self.twin.truth()
        act = self.twin.data.act.tolist()
        values = (self.time, *s.pose.as_array().tolist(), s.tips.x_q, s.tips.y_p, s.y_qb, s.x_pb)
        return P.answer("XTRUTH", *(repr(float(v)) for v in (*values, s.loop_residual, *act)))

    def _xreset(self, c: P.Command) -> bytes:
        if len(c.params) < 3:
            raise P.ParseError(P.TOO_FEW)
        if len(c.params) > 3 + 1 + 8:
            raise P.ParseError(P.TOO_MANY)
        x, y, theta = P.Command(c.name, c.params[:3]).floats(3)
        if not all(p.isdigit() and len(p) <= 40 for p in c.params[3:]):  # SeedSequence entropy: >= 0
            raise P.ParseError(P.SYNTAX)
        seed = tuple(int(p) for p in c.params[3:])
        if not all(math.isfinite(v) for v in (x, y, theta)):
            raise P.ParseError(P.INVALID_PARAMETER)
        from ..geometry import check_reachable
        from ..params import ParameterError

        try:
            check_reachable(Pose(x, y, theta), self.params.geometry, margin=0.0, what="XRESET")
        except ParameterError:
            raise P.ParseError(P.RANGE_LIMIT) from None
        try:
            if seed:
                self.reset(Pose(x, y, theta), seed[0], tuple(seed[1:]))
            else:
                self.reset(Pose(x, y, theta))
        except SimulationError as exc:
            self.failure = str(exc)
            return P.answer("XERR", " ".join(str(exc).replace(":", ";").split()))
        return P.error(0)
