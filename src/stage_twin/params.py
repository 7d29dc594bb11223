"""Paper constants and tunable twin parameters, in one typed place.

Everything here is SI (m, kg, s, rad, N). Each constant names its source:
"paper" means Park & Desai, IEEE/ASME TMECH 21(6) 2016, and the section,
equation or table it comes from; "chosen" means a twin parameter we picked,
with the reason beside it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "CONES",
    "FRICTION_MODELS",
    "GEOMETRY",
    "PAD_COUNT",
    "STUCK_ENCODERS",
    "CableParams",
    "FrictionParams",
    "MicroscopeParams",
    "ParameterError",
    "SensorFaultParams",
    "SensorParams",
    "ServoParams",
    "SolverParams",
    "StageGeometry",
    "StickSlipParams",
    "TwinParams",
    "overridable",
    "param_overrides",
    "parse_value",
    "with_overrides",
]


class ParameterError(ValueError):
    """A parameter is out of its allowed range; the message names it."""


def _check(
    name: str,
    value: float,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Refuse ``value`` unless it is a finite real number in [lo, hi] (or the
    open ends): booleans, NaN and +-inf are refused whatever the bounds."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    if math.isnan(value):
        raise ParameterError(f"{name} is NaN")
    if not math.isfinite(value):
        raise ParameterError(f"{name} = {value} is not a finite number")
    if lo_open and not value > lo:
        raise ParameterError(f"{name} = {value} must be > {lo}")
    if not lo_open and value < lo:
        raise ParameterError(f"{name} = {value} must be >= {lo}")
    if hi_open and not value < hi:
        raise ParameterError(f"{name} = {value} must be < {hi}")
    if value > hi:
        raise ParameterError(f"{name} = {value} must be <= {hi}")


def _check_int(name: str, value: int, lo: int, hi: int) -> None:
    """Refuse ``value`` unless it is an integer (not 2.5, not 16.0, not True) in [lo, hi]."""
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        raise ParameterError(f"{name} must be a whole number (an int), got {value!r}")
    _check(name, int(value), lo, hi)


@dataclass(frozen=True)
class StageGeometry:
    """Fixed geometry and inertia of the stage (paper, Sec. II-IV)."""

    d_x: float = -47.5e-3
    """x_W of the PZT2 line, on which tip P moves along y_W [m] (paper Sec. IV-D)."""
    d_y: float = 47.5e-3
    """y_W of the PZT1 line, on which tip Q moves along x_W [m] (paper Sec. IV-D)."""
    stage_side: float = 112e-3
    """Side of the square stage [m] (paper Sec. II)."""
    guide_length: float = 85e-3
    """Length of each linear guide rail [m] (paper Sec. II)."""
    pzt_stroke: float = 63e-3
    """Stroke of each SLC-2490-S PZT stage [m] (paper Sec. II); home at mid-stroke."""
    inertia_c: float = 297.57e-6
    """I_C, moment of inertia about the CoM [kg m^2] (paper Sec. IV-D: 297.57 kg mm^2)."""
    com_body: tuple[float, float] = (39.21e-3, 39.21e-3)
    """C_B = [C_x, C_y], CoM in the body frame {B} [m] (paper Sec. IV-D)."""
    hand_rotation_limit: float = math.radians(28.5)
    """|theta| reachable by hand with the PZTs at home [rad] (paper Sec. III-A, V)."""

    def validate(self) -> StageGeometry:
        """Refuse NaN, inf and values the geometry's formulas cannot use."""
        _check("geometry.d_x", self.d_x, -1.0, 0.0, hi_open=True)
        _check("geometry.d_y", self.d_y, 0.0, 1.0, lo_open=True)
        for name in ("stage_side", "guide_length", "pzt_stroke", "inertia_c"):
            _check(f"geometry.{name}", getattr(self, name), 0.0, 1.0, lo_open=True)
        if len(self.com_body) != 2:
            raise ParameterError(f"geometry.com_body = {self.com_body!r} must be [C_x, C_y]")
        for i, c in enumerate(self.com_body):
            _check(f"geometry.com_body[{i}]", c, -1.0, 1.0)
        # guide_travel is PQ [sin, cos](45 deg - limit): both ends > 0 needs limit < 45 deg.
        _check("geometry.hand_rotation_limit", self.hand_rotation_limit, 0.0, math.pi / 4, True, True)
        return self

    @property
    def mass(self) -> float:
        """Stage mass [kg] (chosen): a uniform square lamina of side a has
        I_C = m a^2 / 6, so m = 6 I_C / a^2 = 142.3 g; an aluminium plate of
        112 x 112 x 4.2 mm weighs the same."""
        return 6.0 * self.inertia_c / self.stage_side**2

    @functools.cached_property
    def guide_travel(self) -> tuple[float, float]:
        """Carriage travel along each guide, as distance from O [m] (derived).

        With the PZTs held at home the tips P and Q are fixed, PQ = 67.18 mm,
        and theta + alpha = 45 deg. The hand-rotation limit +-28.5 deg is
        where a carriage meets the end of its guide, so the travel is
        [PQ sin(45 - 28.5 deg), PQ cos(45 - 28.5 deg)] = [19.08, 64.41] mm:
        45.3 mm of an 85 mm rail, i.e. a carriage about 40 mm long."""
        pq = math.hypot(self.d_x, self.d_y)  # P = (D_x, 0), Q = (0, D_y) at home
        a = math.pi / 4 - self.hand_rotation_limit
        return (pq * math.sin(a), pq * math.cos(a))

    @functools.cached_property
    def pzt_range(self) -> tuple[float, float]:
        """Tip travel of each PZT about its home (mid-stroke) position [m]."""
        return (-self.pzt_stroke / 2, self.pzt_stroke / 2)


GEOMETRY = StageGeometry()

FRICTION_MODELS = ("none", "patch", "pads3", "pads4")
"""Stage-base friction models: "none"; "patch" (the default): one contact
at the CoM carrying the stage weight, elliptic cone with sliding and
torsional friction (an ellipsoidal limit surface, Howe & Cutkosky 1996);
"pads3", "pads4": the weight rests on three or four feet under the plate,
each a contact with its own mu, loaded as statics says (models/README.md)."""

PAD_COUNT = {"pads3": 3, "pads4": 4}
"""Number of feet of each pad layout."""


@dataclass(frozen=True)
class FrictionParams:
    """Friction of the twin (chosen; the paper names stage-base friction as an
    unmodelled effect but prints no coefficient)."""

    model: str = "patch"
    """Stage-base model, one of FRICTION_MODELS."""
    stage_base_mu: float = 0.15
    """Sliding friction coefficient stage on base plate [-] (chosen: machined
    aluminium on anodised aluminium, lubricated, 0.1-0.2)."""
    spin_radius: float = 0.3826 * 112e-3
    """Torsional friction radius [m]: the spin torque of a uniformly loaded
    112 mm square patch about its centroid is mu N times the mean distance
    of the patch from its centroid, 0.3826 a = 42.9 mm."""
    guide_force: float = 0.01
    """Dry friction of each carriage on its guide [N] (chosen: miniature
    ball rail with light preload and no seal, 0.005-0.05 N unloaded)."""
    hinge_torque: float = 1e-5
    """Dry friction torque of each passive hinge [N m] (chosen: miniature
    deep-groove ball bearing, 3 mm bore, ~ 1e-5 N m)."""
    pad_spacing: float = 50e-3
    """Pad layouts: half-side of the pad square about the plate centre C [m]
    (chosen: feet 6 mm inside the edges of the 112 mm plate). In {B}, about C:
    pads4 at (-s,-s), (s,-s), (s,s), (-s,s); pads3 at (-s,-s), (s,-s), (0,s)."""
    pad_mu: tuple[float, ...] = ()
    """Pad layouts: sliding mu of each pad in the order of ``pad_spacing``
    (empty: ``stage_base_mu`` for every pad). Only with a pads model."""
    pad_radius: float = 2e-3
    """Pad layouts: radius of each foot's flat contact disc [m] (chosen: 4 mm
    feet). Torsional friction of a uniformly loaded disc: mu N (2/3) r."""

    @classmethod
    def off(cls) -> FrictionParams:
        """All friction off: stage-base, guides and hinges."""
        return cls(model="none", stage_base_mu=0.0, guide_force=0.0, hinge_torque=0.0)

    def validate(self) -> None:
        if not isinstance(self.model, str) or self.model not in FRICTION_MODELS:
            raise ParameterError(
                f"friction.model = {self.model!r} must be one of {', '.join(FRICTION_MODELS)}"
            )
        _check("friction.stage_base_mu", self.stage_base_mu, 0.0, 2.0)
        _check("friction.spin_radius", self.spin_radius, 0.0, 1.0)
        _check("friction.guide_force", self.guide_force, 0.0, 100.0)
        _check("friction.hinge_torque", self.hinge_torque, 0.0, 10.0)
        _check("friction.pad_spacing", self.pad_spacing, 5e-3, GEOMETRY.stage_side / 2)
        _check("friction.pad_radius", self.pad_radius, 0.0, 10e-3)
        if not isinstance(self.pad_mu, tuple):
            raise ParameterError(f"friction.pad_mu must be a tuple of numbers, got {self.pad_mu!r}")
        if self.pad_mu:
            n = PAD_COUNT.get(self.model)
            if n is None:
                raise ParameterError(
                    f"friction.pad_mu is set but friction.model = {self.model!r} has no pads "
                    f"(use {' or '.join(PAD_COUNT)})"
                )
            if len(self.pad_mu) != n:
                raise ParameterError(
                    f"friction.pad_mu has {len(self.pad_mu)} entries; friction.model = "
                    f"{self.model!r} has {n} pads"
                )
            for i, mu in enumerate(self.pad_mu):
                _check(f"friction.pad_mu[{i}]", mu, 0.0, 2.0)

    def pad_mus(self) -> tuple[float, ...]:
        """Sliding mu of each pad of the model (empty for "none" and "patch")."""
        n = PAD_COUNT.get(self.model, 0)
        return self.pad_mu if self.pad_mu else (self.stage_base_mu,) * n

    @property
    def torsional_mu(self) -> float:
        """MuJoCo torsional friction coefficient [m] = mu * spin radius."""
        return self.stage_base_mu * self.spin_radius


@dataclass(frozen=True)
class ServoParams:
    """PZT position servo standing in for the SmarAct MCS closed loop (chosen)."""

    kp: float = 1e6
    """Position gain [N/m]: 0.2 um of tracking error at 0.2 N of load."""
    damping_ratio: float = 1.0
    """Damping ratio of the slider on its servo; kv = 2 zeta sqrt(kp m)."""
    slider_mass: float = 0.05
    """Moving mass of each PZT slider [kg] (chosen, SLC-2490 carriage)."""
    max_speed: float = 20e-3
    """Commanded tip speed limit [m/s] (chosen, SLC-24 class stick-slip drive)."""

    def validate(self) -> None:
        _check("servo.kp", self.kp, 0.0, 1e9, lo_open=True)
        _check("servo.damping_ratio", self.damping_ratio, 0.0, 100.0, lo_open=True)
        _check("servo.slider_mass", self.slider_mass, 0.0, 10.0, lo_open=True)
        _check("servo.max_speed", self.max_speed, 0.0, 1.0, lo_open=True)

    @property
    def kv(self) -> float:
        return 2.0 * self.damping_ratio * math.sqrt(self.kp * self.slider_mass)


@dataclass(frozen=True)
class CableParams:
    """The fiber-optic sensor cable as a force on the stage (paper Sec. V: "the
    cables of the fiber-optic sensor introduce disturbances ... by physically
    touching the brackets ... At larger angles, the cables bounce back").

    Off by default: every magnitude is 0. ``CableParams.typical()`` gives the
    numbers derived here (all chosen; the paper prints no cable data):

    * A spring-damper along the line from an anchor on the base to a clamp on
      the stage (a MuJoCo spatial tendon). Stiffness: the free cable loop
      bends like a cantilever, k = 3 EI / L^3 with EI = 1e-3 N m^2 (a 2.2 mm
      jacketed fiber: I = pi d^4 / 64 = 1.15e-12 m^4, E ~ 0.9 GPa) and a free
      length L = 0.2 m: k = 0.375 N/m, i.e. 3.75 mN per cm of deflection.
      Preload: the loop is bent at rest, 5 mN of tension at home (k x 13 mm).
      Damping: critical damping of the free cable's first mode, about 1 g of
      cable (5 g/m x 0.2 m) on 0.375 N/m: 2 sqrt(k m) = 0.04 N s/m.
    * The bracket: beyond ``bracket_angle`` (theta with O at home) the clamp
      meets the face of the PZT bracket, a stiff one-sided spring: the cable
      pressed over the l = 10 mm between clamp and bracket edge,
      k_b = 3 EI / l^3 = 3000 N/m. Undamped (it bounces back; the
      stage-base friction and the cable damper dissipate).

    Geometry (chosen; the paper shows no cable routing): the FU-77 head sits
    behind O on the y_B guide line, its cable is clamped at the near edge of
    the plate, (x_B, y_B) = (0, -15) mm, and runs to an anchor on the base at
    W (40, -100) mm, towards the amplifier: a 93.9 mm line.
    """

    stiffness: float = 0.0
    """Spring rate along the anchor-clamp line [N/m] (typical 0.375)."""
    damping: float = 0.0
    """Damping along the anchor-clamp line [N s/m] (typical 0.04)."""
    preload: float = 0.0
    """Tension at the home pose [N] (> 0 pulls the clamp towards the anchor,
    < 0 pushes); needs stiffness > 0 (typical 5e-3)."""
    anchor_x: float = 40e-3
    """x_W of the anchor on the base [m]."""
    anchor_y: float = -100e-3
    """y_W of the anchor on the base [m]."""
    attach_x: float = 0.0
    """x_B of the clamp on the stage, paper body frame {B} [m]."""
    attach_y: float = -15e-3
    """y_B of the clamp on the stage, paper body frame {B} [m]."""
    bracket_stiffness: float = 0.0
    """One-sided stiffness of the bracket contact [N/m] (typical 3000)."""
    bracket_angle: float = math.radians(11.0)
    """theta [rad] at which the clamp meets the bracket face with O at home;
    the sign picks the side (contact for theta beyond it). Chosen: just past
    the +10 deg that the paper's controller reaches (Sec. V)."""

    @classmethod
    def typical(cls) -> CableParams:
        """The derived numbers of the class docstring: cable and bracket on."""
        return cls(stiffness=0.375, damping=0.04, preload=5e-3, bracket_stiffness=3000.0)

    @property
    def enabled(self) -> bool:
        return any(v != 0 for v in (self.stiffness, self.damping, self.preload, self.bracket_stiffness))

    def attach_home(self) -> tuple[float, float]:
        """The clamp in {W} at the home pose [m] (x_W = -x_B at theta = 0)."""
        return (-self.attach_x, self.attach_y)

    def home_length(self) -> float:
        """Length of the anchor-clamp line at home [m]."""
        ax, ay = self.attach_home()
        return math.hypot(self.anchor_x - ax, self.anchor_y - ay)

    def rest_length(self) -> float:
        """Spring rest length [m] that gives ``preload`` at home."""
        return self.home_length() - (self.preload / self.stiffness if self.stiffness > 0 else 0.0)

    def validate(self) -> None:
        _check("cable.stiffness", self.stiffness, 0.0, 1e3)
        _check("cable.damping", self.damping, 0.0, 100.0)
        _check("cable.preload", self.preload, -1.0, 1.0)
        for name in ("anchor_x", "anchor_y", "attach_x", "attach_y"):
            _check(f"cable.{name}", getattr(self, name), -0.5, 0.5)
        _check("cable.bracket_stiffness", self.bracket_stiffness, 0.0, 1e6)
        _check("cable.bracket_angle", self.bracket_angle, -math.pi / 4, math.pi / 4)
        if abs(self.bracket_angle) < 1e-3:
            raise ParameterError(f"cable.bracket_angle = {self.bracket_angle} rad must be >= 0.001 in size")
        if math.hypot(self.attach_x, self.attach_y) < 1e-3:
            raise ParameterError("cable.attach_x, attach_y must put the clamp >= 1 mm from O")
        if self.home_length() < 1e-3:
            raise ParameterError("cable.anchor_x, anchor_y must be >= 1 mm from the clamp at home")
        if self.preload != 0 and self.stiffness == 0:
            raise ParameterError(
                f"cable.preload = {self.preload} N needs cable.stiffness > 0 (the spring's tension at home)"
            )
        if self.rest_length() < 0:
            raise ParameterError(
                f"cable.preload = {self.preload} N must be <= cable.stiffness x home length "
                f"= {self.stiffness * self.home_length():.4g} N"
            )


@dataclass(frozen=True)
class StickSlipParams:
    """The PZT positioners' own motion under their closed position loop
    (SmarAct SLC-2490-S stick-slip drives on the MCS controller, paper Sec. II,
    V; the paper names "the inherent dynamics of the actuators", Sec. V).

    Off by default: every field is 0. Each control period the loop compares
    its (lagged) target with the measured tip position and, if the error is
    outside the dead band, takes a whole number of steps towards it; each
    step may slip (be missed, or doubled). ``plant.disturbances.StickSlipDrive``
    implements it; ``StickSlipParams.typical()`` gives the chosen numbers.
    """

    step: float = 0.0
    """Step width [m]: the tip advances in whole steps (typical 50e-9: a few
    tens of nm in stepping mode; 0 = continuous)."""
    dead_band: float = 0.0
    """No correction while |target - position| <= this [m] (typical 30e-9).
    Stepping only, so the tip rests within max(dead_band, step / 2)."""
    slip_probability: float = 0.0
    """Chance per step that it slips: half of the slips are missed steps,
    half extra steps, seeded from the run's seed [-] (typical 0.02; stick-slip
    step widths vary by ~5 % with load and direction, attocube positioner
    glossary)."""
    settle_time: float = 0.0
    """Time constant of the closed loop's first-order lag on its target [s]
    (typical 5e-3: half a 100 Hz control period)."""

    @classmethod
    def typical(cls) -> StickSlipParams:
        return cls(step=50e-9, dead_band=30e-9, slip_probability=0.02, settle_time=5e-3)

    @property
    def enabled(self) -> bool:
        return any(v != 0 for v in (self.step, self.dead_band, self.slip_probability, self.settle_time))

    def validate(self) -> None:
        _check("stick_slip.step", self.step, 0.0, 10e-6)
        _check("stick_slip.dead_band", self.dead_band, 0.0, 10e-6)
        _check("stick_slip.slip_probability", self.slip_probability, 0.0, 0.5)
        _check("stick_slip.settle_time", self.settle_time, 0.0, 1.0)
        if self.slip_probability > 0 and self.step == 0:
            raise ParameterError(
                f"stick_slip.slip_probability = {self.slip_probability} needs stick_slip.step > 0"
            )


@dataclass(frozen=True)
class SensorParams:
    """Sensors as the real stage has them (paper Sec. V)."""

    encoder_resolution: float = 1e-9
    """PZT position sensor resolution [m] (paper Sec. II: 1 nm)."""
    encoder_noise: float = 1e-9
    """PZT sensor noise, std [m] (chosen: about one count)."""
    fiber_calibration: tuple[float, float, float, float] = (204.2, -0.1763, 0.25, -8.126)
    """p of y = p1 exp(p2 v + p3) + p4: distance y [mm] from amplifier
    voltage v [V] (paper Sec. V, Fig. 8, R^2 = 0.9978)."""
    adc_bits: int = 16
    """ADC resolution (paper Sec. V: Sensoray 626, 16 bit)."""
    adc_range: float = 10.0
    """ADC input range +-[V] (Sensoray 626 data sheet: +-10 V or +-5 V)."""
    fiber_noise: float = 0.3e-3
    """Fiber-optic amplifier output noise, std [V] (chosen: about one ADC
    count of the +-10 V range, typical of an analog amplifier output)."""
    fiber_oversampling: int = 64
    """ADC samples averaged per control tick (chosen: the Sensoray 626 samples
    at up to 15 kHz, so 64 samples fit in a 10 ms tick; with about one count
    of noise as dither this refines the 3 um count to about 0.4 um)."""
    lut_points: int = 4096
    """Entries of the voltage-to-distance lookup table (paper Sec. V)."""

    def validate(self, geometry: StageGeometry | None = None) -> None:
        """Ranges of every field; with ``geometry``, also that the calibration
        curve reaches every y_Q^B of the guide travel (``check_calibration``)."""
        _check("sensors.encoder_resolution", self.encoder_resolution, 0.0, 1e-3)
        _check("sensors.encoder_noise", self.encoder_noise, 0.0, 1e-3)
        _check_int("sensors.adc_bits", self.adc_bits, 1, 32)
        _check("sensors.adc_range", self.adc_range, 0.0, 100.0, lo_open=True)
        _check("sensors.fiber_noise", self.fiber_noise, 0.0, 1.0)
        _check_int("sensors.lut_points", self.lut_points, 2, 1_000_000)
        _check_int("sensors.fiber_oversampling", self.fiber_oversampling, 1, 100_000)
        cal = self.fiber_calibration
        if not isinstance(cal, (tuple, list)) or len(cal) != 4:
            raise ParameterError(f"sensors.fiber_calibration = {cal!r} must be four numbers p1..p4")
        for i, p in enumerate(cal):
            _check(f"sensors.fiber_calibration[{i}]", p)
        for i in (0, 1):  # y = p1 exp(p2 v + p3) + p4 is invertible only with p1, p2 != 0
            if cal[i] == 0:
                raise ParameterError(
                    f"sensors.fiber_calibration[{i}] (p{i + 1}) = 0: the curve "
                    "y = p1 exp(p2 v + p3) + p4 is then constant in v and cannot be inverted"
                )
        if geometry is not None:
            self.check_calibration(geometry)

    def check_calibration(self, geometry: StageGeometry) -> None:
        """The curve must give a finite voltage for both ends of the guide travel:
        v = (ln((y - p4) / p1) - p3) / p2 needs (y - p4) / p1 > 0 (y in mm)."""
        p1, _p2, _p3, p4 = self.fiber_calibration
        for y in geometry.guide_travel:
            if not (y * 1e3 - p4) / p1 > 0:
                raise ParameterError(
                    f"sensors.fiber_calibration = {tuple(self.fiber_calibration)} never reads "
                    f"y_Q^B = {y * 1e3:.2f} mm of the guide travel (needs (y - p4) / p1 > 0)"
                )

    def noiseless(self) -> SensorParams:
        return dataclasses.replace(self, encoder_noise=0.0, fiber_noise=0.0)

    def ideal(self) -> SensorParams:
        """No noise, no quantisation: the observer sees the true geometry."""
        return dataclasses.replace(
            self,
            encoder_noise=0.0,
            fiber_noise=0.0,
            encoder_resolution=0.0,
            adc_bits=32,
            adc_range=100.0,
            fiber_oversampling=1,
        )


CONES = ("elliptic", "pyramidal")
"""Friction cones MuJoCo offers (``SolverParams.cone``)."""


@dataclass(frozen=True)
class SolverParams:
    """MuJoCo's constraint-solver settings (``<option>`` of models/stage.xml,
    overwritten at load like the other runtime values). The defaults are the
    file's; models/README.md ("Timestep and solver") measures what each one
    costs and changes."""

    cone: str = "elliptic"
    """Friction cone, one of CONES: "elliptic" makes the patch's sliding and
    torsional friction an ellipsoidal limit surface (models/README.md)."""
    noslip_iterations: int = 20
    """Iterations of the no-slip post-solver (0: off): it removes the soft
    contact's creep under the friction load."""
    tolerance: float = 1e-8
    """Main solver's relative tolerance (0: always ``iterations``)."""
    iterations: int = 100
    """Main solver's iteration cap."""

    def validate(self) -> None:
        if self.cone not in CONES:
            raise ParameterError(f"solver.cone = {self.cone!r} must be one of {', '.join(CONES)}")
        for name, lo, hi in (("noslip_iterations", 0, 1000), ("iterations", 1, 10_000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int):
                raise ParameterError(f"solver.{name} = {v!r} must be a whole number")
            _check(f"solver.{name}", v, lo, hi)
        _check("solver.tolerance", self.tolerance, 0.0, 1e-2)


@dataclass(frozen=True)
class MicroscopeParams:
    """How real the simulated microscope image is (``sensing.microscope``).

    The defaults are the ideal image: a flat pink tissue core and three black
    fiducial marks on white glass, rendered as MuJoCo draws them, and the
    pixel scale the measurement uses is the true one (the I rows of Table II
    are bit-identical to those before this group existed). Each option is a
    step of image formation, applied to the rendered image in this order:

    1. the sample: a procedural stain texture on the tissue core, fixed to
       the stage (it moves and turns with it), seeded by ``texture_seed``;
    2. the illumination: brightness falls off towards the corners
       (``vignetting``);
    3. the optics: a Gaussian point-spread function (``blur``);
    4. the camera: photon shot noise (``photons``), then 8-bit quantisation;
    5. the measurement: the pixel scale it believes is off by ``scale_error``
       (the world keeps the true scale).

    The reference image at home goes through steps 1-4 as well (its own
    noise draw). ``MicroscopeParams.typical()`` gives the chosen magnitudes
    of the field docstrings; ``docs/robustness.md`` ("Disturbance and fault
    models") collects them with what they do to the I row.
    """

    tissue_contrast: float = 0.0
    """Relative std of the core's transmitted brightness [-] (0: the flat
    disc). The stain's optical density varies as a Gaussian random field, so
    the brightness is log-normal with mean 1 (typical 0.25, chosen: a
    stained section seen at 5 um/px, where nuclei-rich and stroma regions
    differ by about a quarter in brightness)."""
    tissue_feature: float = 20e-6
    """Shortest wavelength of the texture [m]; the field mixes wavelengths
    from this to 4 times it (chosen: 20 um, a few cells; below 4 px the
    texture averages out in the pixels)."""
    texture_seed: int = 0
    """Seed of the texture: which tissue core it is (the same core in every
    trial, as in the paper's experiments)."""
    blur: float = 0.0
    """Standard deviation of the Gaussian point-spread function [px] (typical
    1.0: the diffraction PSF of a 4x, NA 0.1 objective has sigma
    0.21 lambda / NA = 1.2 um, 0.23 px; the rest is defocus: 30 um off focus
    at NA 0.1 is a blur disc of about 3 um radius, and the lens and sensor
    MTF; together about one 5 um pixel)."""
    photons: float = 0.0
    """Photons (photo-electrons) per pixel at full scale (255) for shot
    noise [-] (0: no noise). Typical 5000: a machine-vision CMOS pixel holds
    about 10 000 e- at full well and a camera is exposed to about half of
    it, so the relative noise at white is 1/sqrt(5000) = 1.4 %."""
    vignetting: float = 0.0
    """Fraction of the brightness lost at the image corners [-]; the loss
    grows as the squared distance from the image centre (typical 0.2: 10 to
    30 % at the corners of a microscope camera without flat-field
    correction)."""
    scale_error: float = 0.0
    """Relative error of the pixel scale the measurement believes [-]: it
    converts pixels to metres with (1 + scale_error) times the true scale,
    so a displacement d is measured as (1 + scale_error) d (typical 5e-3: in
    Table II the I rows exceed the M rows in size in all six coordinates, by
    0.05 to 1.04 um at 100 um, 0.5 % on average: consistent with a pixel
    scale calibrated 0.5 % too large)."""

    @classmethod
    def typical(cls) -> MicroscopeParams:
        """A real bright-field image: texture, blur, noise, vignetting, scale error."""
        return cls(tissue_contrast=0.25, blur=1.0, photons=5000.0, vignetting=0.2, scale_error=5e-3)

    @property
    def enabled(self) -> bool:
        """Whether the image differs from the ideal one (steps 1-4)."""
        return self.tissue_contrast > 0 or self.blur > 0 or self.photons > 0 or self.vignetting > 0

    def validate(self) -> None:
        _check("microscope.tissue_contrast", self.tissue_contrast, 0.0, 2.0)
        _check("microscope.tissue_feature", self.tissue_feature, 1e-6, 1e-3)
        if isinstance(self.texture_seed, bool) or not isinstance(self.texture_seed, int):
            raise ParameterError(f"microscope.texture_seed must be a whole number, got {self.texture_seed!r}")
        _check("microscope.texture_seed", self.texture_seed, 0, 2**63 - 1)
        _check("microscope.blur", self.blur, 0.0, 50.0)
        if self.photons != 0:
            _check("microscope.photons", self.photons, 1.0, 1e9)
        _check("microscope.vignetting", self.vignetting, 0.0, 0.9)
        _check("microscope.scale_error", self.scale_error, -0.5, 0.5)


STUCK_ENCODERS = ("none", "x_q", "y_p")
"""What ``SensorFaultParams.stuck_encoder`` can name: no encoder, the PZT1
sensor (x_Q) or the PZT2 sensor (y_P)."""


@dataclass(frozen=True)
class SensorFaultParams:
    """Faults of the stage's sensors, between the sensors and the observer
    (``stage_twin.sensing.faults``; the loop builds them in ``loop.make_faults``).

    Off by default: every probability, magnitude and rate is 0 and no encoder
    is stuck; a fault that is off is not built, so it draws no random number
    and the nominal run is bit-identical. Random faults are seeded from the
    run's fault seed (``run_move``), one independent stream per fault, and
    drawn on the tick grid (``TwinParams.control_period``): the same seed
    gives the same fault times whatever else is on.

    * Fiber-optic dropouts: the reflected light is lost for a moment (the
      fiber bent past its minimum radius as the cable moves, a speck on the
      reflector). The FS-V31 amplifier flags a lost signal, so the reading
      comes back without a number (NaN) and ``valid=False, fault="fiber
      dropout"``; the loop holds still and stops after ``fault_timeout``.
    * Spikes on the fiber-optic channel: electrical pick-up on the analog
      line to the ADC. A plausible but wrong y_Q^B, ``valid=True``; the
      observer flags those larger than the stage can move in one tick
      (``sensing.observer.Observer``).
    * Drift of the fiber-optic calibration: the LED, the fiber and the
      amplifier change with temperature, so the lookup table of Fig. 8 no
      longer fits: y_Q^B read = true + ``drift_rate`` t, ``valid=True``.
    * A stuck PZT encoder: from ``stuck_time`` on, one PZT position reading
      freezes at its last value, ``valid=True``.

    ``SensorFaultParams.typical()`` gives the magnitudes argued in the field
    docstrings (all chosen: the paper reports no sensor faults) and
    ``docs/robustness.md`` ("Disturbance and fault models") collects them.
    """

    dropout_probability: float = 0.0
    """Chance per control tick that a dropout starts [-] (typical 1e-4: one
    in 100 s of motion). A start during a dropout extends it."""
    dropout_duration: float = 0.0
    """Length of each dropout [s], rounded to whole ticks, at least one
    (typical 0.05: a cable flick; 5 ticks, well inside the loop's 0.5 s
    ``fault_timeout``, so the loop rides through it)."""
    spike_probability: float = 0.0
    """Chance per control tick of a spike on y_Q^B [-] (typical 1e-3: one
    per 10 s, switching pick-up from the PZT drive electronics)."""
    spike_magnitude: float = 0.0
    """Size of each spike on y_Q^B [m], sign random (typical 50e-6: 5 mV on
    the single-ended analog line, 16 counts of the +-10 V 16-bit ADC, is
    about 50 um at the slope of Fig. 8 near y_Q^B = 47.5 mm, 9.8 um/mV)."""
    drift_rate: float = 0.0
    """Drift of the fiber-optic reading, y_Q^B read - true, per second [m/s]
    (typical 10e-9: at y_Q^B = 47.5 mm the amplifier sits at 8.8 V, so an
    assumed 0.1 %/K intensity coefficient of LED and amplifier is 8.8 mV/K,
    86 um/K at 9.8 um/mV; a lab drifting 0.5 K/h makes that 12 nm/s)."""
    stuck_encoder: str = "none"
    """Which PZT position reading freezes: one of ``STUCK_ENCODERS``
    (typical "none": a stuck sensor is a failure to study on its own, not a
    magnitude)."""
    stuck_time: float = 0.0
    """From when the encoder is stuck [s] (the reading of the first tick at
    or after it is the one that stays)."""

    @classmethod
    def typical(cls) -> SensorFaultParams:
        """Dropouts, spikes and drift at the magnitudes of the field docstrings."""
        return cls(
            dropout_probability=1e-4,
            dropout_duration=0.05,
            spike_probability=1e-3,
            spike_magnitude=50e-6,
            drift_rate=10e-9,
        )

    @property
    def enabled(self) -> bool:
        return (
            self.dropout_probability > 0
            or self.spike_probability > 0
            or self.drift_rate != 0
            or self.stuck_encoder != "none"
        )

    def validate(self) -> None:
        _check("sensor_faults.dropout_probability", self.dropout_probability, 0.0, 1.0)
        _check("sensor_faults.dropout_duration", self.dropout_duration, 0.0, 3600.0)
        _check("sensor_faults.spike_probability", self.spike_probability, 0.0, 1.0)
        _check("sensor_faults.spike_magnitude", self.spike_magnitude, 0.0, 10e-3)
        _check("sensor_faults.drift_rate", self.drift_rate, -1e-3, 1e-3)
        _check("sensor_faults.stuck_time", self.stuck_time, 0.0, 3600.0)
        if self.stuck_encoder not in STUCK_ENCODERS:
            raise ParameterError(
                f"sensor_faults.stuck_encoder = {self.stuck_encoder!r} must be one of "
                f"{', '.join(STUCK_ENCODERS)}"
            )
        if self.dropout_probability > 0 and self.dropout_duration <= 0:
            raise ParameterError(
                f"sensor_faults.dropout_probability = {self.dropout_probability} needs "
                "sensor_faults.dropout_duration > 0"
            )
        if self.spike_probability > 0 and self.spike_magnitude <= 0:
            raise ParameterError(
                f"sensor_faults.spike_probability = {self.spike_probability} needs "
                "sensor_faults.spike_magnitude > 0"
            )


@dataclass(frozen=True)
class TwinParams:
    """Everything the dynamic twin needs besides the MJCF file."""

    geometry: StageGeometry = field(default_factory=StageGeometry)
    friction: FrictionParams = field(default_factory=FrictionParams)
    servo: ServoParams = field(default_factory=ServoParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    cable: CableParams = field(default_factory=CableParams)
    stick_slip: StickSlipParams = field(default_factory=StickSlipParams)
    sensor_faults: SensorFaultParams = field(default_factory=SensorFaultParams)
    microscope: MicroscopeParams = field(default_factory=MicroscopeParams)
    solver: SolverParams = field(default_factory=SolverParams)
    timestep: float = 1e-4
    """Physics step [s]: the loop closures use solref = 2 timestep."""
    control_period: float = 0.01
    """Control period [s] (paper Sec. V: 100 Hz)."""

    def validate(self) -> TwinParams:
        self.geometry.validate()
        self.friction.validate()
        self.servo.validate()
        self.sensors.validate(self.geometry)
        self.cable.validate()
        self.stick_slip.validate()
        self.sensor_faults.validate()
        self.microscope.validate()
        self.solver.validate()
        _check("timestep", self.timestep, 1e-6, 1e-3)
        _check("control_period", self.control_period, self.timestep, 1.0)
        ratio = self.control_period / self.timestep
        if abs(ratio - round(ratio)) > 1e-6:
            raise ParameterError(
                f"control_period = {self.control_period} must be a whole number of "
                f"timesteps ({self.timestep})"
            )
        return self

    @property
    def substeps(self) -> int:
        return round(self.control_period / self.timestep)


def overridable() -> tuple[str, ...]:
    """The parameter groups of TwinParams a user may set as ``group.field``
    (every group but the paper's fixed geometry)."""
    return tuple(
        f.name
        for f in dataclasses.fields(TwinParams)
        if f.name != "geometry" and f.default_factory is not dataclasses.MISSING
    )


def parse_value(text: str) -> float | int | str:
    """A value as typed on the command line or read from TOML: a number if it
    reads as one, else the text (for fields such as ``friction.model``)."""
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text.strip()


def whole_number_field(name: str) -> bool:
    """The dotted parameter ``name`` (``"sensors.adc_bits"``) is a field of
    ``TwinParams`` that holds a whole number (False for any other name)."""
    group, _, field = name.partition(".")
    value = getattr(getattr(TwinParams(), group, None), field, None) if field else None
    return isinstance(value, int) and not isinstance(value, bool)


def parse_override(name: str, text: str) -> float | int | str:
    """``parse_value(text)`` for the parameter ``name`` as typed on the command
    line: a whole-number field refuses a number written with a point or an
    exponent (``16.0``, ``1e1``), as ``TwinParams.validate`` refuses 16.0."""
    value = parse_value(text)
    if isinstance(value, float) and math.isfinite(value) and whole_number_field(name):
        raise ParameterError(f"parameter {name} = {text.strip()} must be a whole number (e.g. 16, not 16.0)")
    return value


def with_overrides(twin: TwinParams, overrides: dict[str, object]) -> TwinParams:
    """A copy of ``twin`` with dotted fields (``"servo.kp"``, ``"friction.model"``)
    replaced, each checked for its type (a whole number for an int field) and
    the result validated; a ParameterError names the bad one."""
    groups = overridable()
    for name, value in overrides.items():
        group, _, fname = name.partition(".")
        if group not in groups or not fname:
            raise ParameterError(
                f"parameter {name!r} must be one of {', '.join(g + '.<field>' for g in groups)}"
            )
        sub = getattr(twin, group)
        known = {f.name: f for f in dataclasses.fields(sub)}
        if fname not in known:
            raise ParameterError(f"parameter {name!r}: {group} has no field {fname!r}")
        current = getattr(sub, fname)
        if isinstance(current, bool) or not isinstance(current, (int, float, str)):
            raise ParameterError(f"parameter {name!r} cannot be set from a single value")
        if isinstance(current, str):
            if not isinstance(value, str):
                raise ParameterError(f"parameter {name} = {value!r} must be a name (text)")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"parameter {name} = {value!r} must be a number")
        elif not math.isfinite(value):
            raise ParameterError(f"parameter {name} = {value!r} must be a finite number")
        elif isinstance(current, int):
            if float(value) != int(value):
                raise ParameterError(f"parameter {name} = {value!r} must be a whole number")
            value = int(value)
        else:
            value = float(value)
        twin = dataclasses.replace(twin, **{group: dataclasses.replace(sub, **{fname: value})})
    return twin.validate()


def param_overrides(value: Any) -> dict[str, Any]:
    """``params`` of the Python adapters (``stage_twin.gym``, ``stage_twin.mm``) as
    {name: value}: a mapping, or --param-style "group.field=V" strings."""
    if value is None:
        return {}
    if isinstance(value, Mapping):
        return dict(value)
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ParameterError(f"params = {value!r} must be a dict or a list of 'group.field=value'")
    out: dict[str, Any] = {}
    for text in value:
        name, sep, v = str(text).partition("=")
        if not sep or not name.strip() or not v.strip():
            raise ParameterError(f"params entry {text!r} must look like group.field=value")
        out[name.strip()] = parse_value(v)
    return out
