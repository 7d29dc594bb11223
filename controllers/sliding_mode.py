"""Three-step point-to-point sliding-mode controller (paper Sec. IV, Eq. 19-28).

Reconstruction (the extracted text lost signs; each law is re-derived so that
V = s^2/2 decreases under the model the controller is given). Write the
model's pose rate as f = F u, F = [[A + b G], [G]] (3x2), with A, b from
Eq. 5 and G = G_theta the model's thetadot gains (Eq. 10 or the physical
model). Errors e = target - pose; gains in the paper's units (mm, rad, mm/s).

Step 1, s1 = e_theta (Eq. 20-21). u = sigma1 k_rot sgn(s1) [1, 1], with
    sigma1 = sgn(G . [1, 1]), so thetadot = k_rot |G . [1,1]| sgn(s1) and
    V1dot = -k_rot |G . [1,1]| |s1| < 0. The paper's sigma1 = +1 is its
    model's sign at home; the physical model has G . [1,1] < 0 there.
Step 2, s2 = a (x - x_d) - (y - y_d) (Eq. 24-26): the signed offset from
    the sliding line through the target. Its slope a is the slope of the
    J_c = J_d contour (Eq. 24, the paper's -0.7414 for Fig. 7) or, with
    ``line="tangent"``, J_d itself (Eq. 23); ``kinematics.sliding_slope``. Under
    thetadot = 0, u = u1 n with n = [1, -G1/G2] (u2 = -(K1/K2) u1), plus the
    orientation hold c = [0, sigma2 k_rot sgn(s1)], sigma2 = sgn(G2). With
    w2 = [a, -1, 0], s2dot = w2 F (u1 n + c); setting s2dot =
    -k_sld sgn(s2) gives u1 = (-k_sld sgn(s2) - w2 F c) / (w2 F n) (the
    paper's N_sld / (H (J_d - J_c)(...)) of Eq. 25).
Step 3, s3 = e_x (Eq. 27-28). u = u1 n + c with
    c = [0, sigma2 k_rot sgn(s1) + sigma3 k_sld sgn(s2)], sigma3 chosen so
    that this term drives s2 to zero; s3dot = -(e1 F u) = -k_trl sgn(s3)
    gives u1 = (k_trl sgn(s3) - e1 F c) / (e1 F n) (Eq. 27).

Switching: a step ends when its surface is inside its tolerance; a later
step falls back to an earlier one only when that surface leaves a much
wider band (``Tolerances``), so the steps cannot chatter. Commands are scaled
down together (keeping their ratio, hence thetadot = 0) to the speed limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from stage_twin.geometry import Pose
from stage_twin.kinematics import SLIDING_LINES, rate_matrix, sliding_slope
from stage_twin.params import ParameterError
from stage_twin.sensing.observer import Estimate
from stage_twin.units import M_PER_MM as MM

from .base import Context, Entry, Status

__all__ = ["ENTRY", "Gains", "SlidingModeConfig", "SlidingModeController", "SlidingModeStatus", "Tolerances"]


@dataclass(frozen=True)
class Gains:
    """k = k0 + k1 |s| [mm/s], s in rad (step 1) or mm (steps 2, 3) (paper Sec. IV-D)."""

    rot: tuple[float, float] = (0.001, 120.0)
    sld: tuple[float, float] = (0.001, 10.0)
    trl: tuple[float, float] = (0.001, 1.0)

    @staticmethod
    def value(k: tuple[float, float], s: float) -> float:
        return k[0] + k[1] * abs(s)


@dataclass(frozen=True)
class Tolerances:
    """When each step ends, and when a later step hands back to an earlier one (SI).

    Steps 2 and 3 carry correction terms for the earlier surfaces (Eq. 25,
    27), so an earlier surface may wander while a later step runs (step 3
    follows the thetadot = 0 path, which curves away from the straight
    sliding line far from the target). Only leaving the wide fallback band
    hands control back; the gap between the bands is the hysteresis."""

    theta: float = math.radians(1e-3)
    """Step 1 ends when |s1| < theta [rad]."""
    line: float = 0.1e-6
    """Step 2 ends when |s2| < line [m]."""
    theta_fallback: float = math.radians(0.05)
    """Steps 2-3 fall back to step 1 when |s1| exceeds this [rad]."""
    line_fallback: float = 0.5e-3
    """Step 3 falls back to step 2 when |s2| exceeds this [m]."""


@dataclass(frozen=True)
class SlidingModeConfig:
    """The paper's gains (Sec. IV-D), the step tolerances and the sliding line."""

    gains: Gains = field(default_factory=Gains)
    tolerances: Tolerances = field(default_factory=Tolerances)
    line: str = "contour"
    """Which sliding line (``kinematics.SLIDING_LINES``): the paper's J_c contour or the tangent."""

    def validate(self) -> SlidingModeConfig:
        if self.line not in SLIDING_LINES:
            raise ParameterError(f"line = {self.line!r} must be one of {', '.join(SLIDING_LINES)}")
        return self


@dataclass(frozen=True)
class SlidingModeStatus(Status):
    """The active step (``phase``: 1 rotate, 2 reach the line, 3 slide) and the surfaces."""

    s1: float = 0.0
    """e_theta [rad] (Eq. 20)."""
    s2: float = 0.0
    """Signed offset from the sliding line [m] (Eq. 24)."""
    s3: float = 0.0
    """e_x [m] (Eq. 27)."""

    UNITS: ClassVar[dict[str, str]] = {"s1": "rad", "s2": "m", "s3": "m"}
    PHASES: ClassVar[dict[int, str]] = {1: "rotate", 2: "reach line", 3: "slide"}


class SlidingModeController:
    """The paper's controller around a given passive-DOF model (paper or physical)."""

    def __init__(self, config: SlidingModeConfig, context: Context):
        self.config = config.validate()
        self.model, self.geometry, self.max_speed = context.model, context.geometry, context.max_speed
        self.gains, self.tolerances = config.gains, config.tolerances
        self.target: Pose | None = None
        self.slope = float("nan")
        """Slope a of the sliding line through the current target (Eq. 24), set by ``reset``."""
        self._status = SlidingModeStatus(1)

    @property
    def status(self) -> SlidingModeStatus:
        return self._status

    def describe(self) -> dict[str, Any]:
        return {"slope_a": self.slope, "line": self.config.line}

    def reset(self, target: Pose) -> None:
        self.target = target
        self.slope = sliding_slope(self.model, target, self.geometry, self.config.line)
        self._w2 = np.array([self.slope, -1.0, 0.0])
        """s2 = w2 . (pose - target) (Eq. 24)."""
        self._step = 1

    def surfaces(self, pose: Pose) -> tuple[float, float, float]:
        """s1 [rad], s2 [m], s3 [m] at ``pose``."""
        t = self.target
        if t is None:
            raise RuntimeError("controller.reset(target) must be called first")
        s1 = t.theta - pose.theta
        s2 = self.slope * (pose.x - t.x) - (pose.y - t.y)
        s3 = t.x - pose.x
        return s1, s2, s3

    def _next_step(self, s1: float, s2: float) -> int:
        tol = self.tolerances
        step = self._step
        if step > 1 and abs(s1) > tol.theta_fallback:
            step = 1
        if step > 2 and abs(s2) > tol.line_fallback:
            step = 2
        if step == 1 and abs(s1) < tol.theta:
            step = 2
        if step == 2 and abs(s2) < tol.line:
            step = 3
        return step

    def update(self, estimate: Estimate, t: float) -> np.ndarray:
        if self.target is None:
            raise RuntimeError("controller.reset(target) must be called before update")
        pose = estimate.pose
        s1, s2, s3 = self.surfaces(pose)
        self._step = self._next_step(s1, s2)
        u = self.command(pose, self._step, s1, s2, s3)
        self._status = SlidingModeStatus(self._step, s1, s2, s3)
        return u

    def command(self, pose: Pose, step: int, s1: float, s2: float, s3: float) -> np.ndarray:
        """The reaching law of ``step`` at ``pose`` (module doc) [m/s]."""
        f = rate_matrix(self.model, pose, self.geometry)  # rows xdot, ydot, thetadot per unit u
        g0, g1 = f[2].tolist()
        k_rot = Gains.value(self.gains.rot, s1) * MM
        if step == 1:
            speed = math.copysign(1.0, g0 + g1) * k_rot * _sign(s1)
            u = np.array([speed, speed])  # sigma1 k_rot sgn(s1) [1, 1] (Eq. 21)
        else:
            n = np.array([1.0, -g0 / g1])
            c = np.array([0.0, math.copysign(1.0, g1) * k_rot * _sign(s1)])
            w2 = self._w2
            k_sld = Gains.value(self.gains.sld, s2 / MM) * MM
            if step == 2:
                s2_rate = w2 @ f  # ds2/dt per unit u (Eq. 24)
                u1 = (-k_sld * _sign(s2) - s2_rate @ c) / (s2_rate @ n)
            else:
                hold_line = -math.copysign(1.0, w2 @ f[:, 1])
                c[1] += hold_line * k_sld * _sign(s2)
                k_trl = Gains.value(self.gains.trl, s3 / MM) * MM
                x_rate = f[0]  # dx/dt per unit u, whose e_x step 3 drives (Eq. 27)
                u1 = (k_trl * _sign(s3) - x_rate @ c) / (x_rate @ n)
            u = u1 * n + c
        peak = max(map(abs, u.tolist()))
        return u * (self.max_speed / peak) if peak > self.max_speed else u


def _sign(x: float) -> float:
    """sgn(x) as ``np.sign`` gives it for a float (0 at 0, NaN at NaN)."""
    return 1.0 if x > 0 else -1.0 if x < 0 else 0.0 if x == 0 else x


def _build(config: SlidingModeConfig, context: Context) -> SlidingModeController:
    return SlidingModeController(config, context)


ENTRY = Entry(
    "sliding_mode",
    "the paper's three-step sliding-mode controller (Sec. IV, Eq. 19-28)",
    SlidingModeConfig,
    SlidingModeStatus,
    _build,
)
