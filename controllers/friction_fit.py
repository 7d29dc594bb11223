"""The guides' dry friction, fitted on the way: the ratio of ``DissipationModel``.

Why: the twin's passive degree of freedom follows the motion of least
dissipation, and with dry friction on the carriages that motion depends on
the ratio k_g = guide force / stage-base friction force (``kinematics.
DissipationModel``). Measured at Exp 2 (mu 0.15, 0.02 N guides, k_g 0.096):
a loop planned for +16 um along the bracket direction moved the twin
+45.1 um, the dissipation model at k_g 0.096 +44.9 um, ``PhysicalModel``
+16 um. The ratio is a property of the stage the controller cannot be told
(0 to 0.43 over the paper suite's friction grid), so it is fitted.

How: while the tips move, every ``window`` ticks the observed change of the
pose is compared with what ``DissipationModel`` predicts at each ratio of
``RATIOS`` for the tip displacement observed over the window (the tips of
the estimated poses, ``geometry.tips_from_pose``, so the servos' lag does
not count); theta's misses (weighted by D_y) are summed per ratio. The
ratio is the grid's least sum, refined by a parabola through it and its
neighbours in log(ratio + ``RATIO_FLOOR``). Only estimates: no MuJoCo.
Fitted, so named as fitted (``GuideFrictionFit.ratio``), and reported.
"""

from __future__ import annotations

import math

import numpy as np

from stage_twin.geometry import Pose, tips_from_pose
from stage_twin.kinematics import DissipationModel, integrate_pose
from stage_twin.params import GEOMETRY, FrictionParams, StageGeometry

__all__ = ["RATIOS", "GuideFrictionFit", "nominal_guide_ratio"]

RATIOS = (0.0, 0.01, 0.02, 0.035, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.45, 0.7, 1.0)
"""The grid of k_g fitted over: no guide friction to guides as strong as the
stage-base friction (the paper suite's grid spans 0 to 0.43)."""

RATIO_FLOOR = 0.01
"""The parabola's axis is log(k_g + this) (the grid is about even in it)."""


def nominal_guide_ratio(g: StageGeometry = GEOMETRY) -> float:
    """k_g of the twin's defaults (``FrictionParams``: 0.01 N a carriage, mu
    0.15 on the stage's weight): 0.048, the prior before anything is fitted."""
    f = FrictionParams()
    return f.guide_force / (f.stage_base_mu * g.mass * 9.81)


class GuideFrictionFit:
    """Least squares of theta's misses over ``RATIOS`` (module doc).

    ``window`` ticks a window (0.2 s at 100 Hz: 0.4 mm of tip travel at
    2 mm/s, where the ratios differ by 1e-4 rad and the estimate's noise
    is 8e-6 rad a tick); windows with less than ``min_travel`` [m] of tip
    travel are skipped; ``ratio`` answers once ``min_windows`` counted.
    Each window's prediction is one RK4 step (measured on 1500 random 0.4 mm
    windows, theta x D_y against 32 steps: at most 46 nm off, 11 nm with two
    steps, where neighbouring ratios of the grid differ by up to 32 um).
    """

    def __init__(
        self,
        g: StageGeometry = GEOMETRY,
        window: int = 20,
        min_windows: int = 5,
        min_travel: float = 0.1e-3,
    ):
        self.g, self.window, self.min_windows, self.min_travel = g, window, min_windows, min_travel
        spin = FrictionParams().spin_radius
        self.models = [DissipationModel(g, guide_ratio=k, spin_radius=spin) for k in RATIOS]
        self.misses = np.zeros(len(RATIOS))
        """Sum of squared theta misses [m^2, theta weighted by D_y] per ratio."""
        self.windows = 0
        self._start: tuple[np.ndarray, np.ndarray] | None = None
        self._ticks = 0
        self._ratio: float | None = None
        """``ratio``'s answer, computed when a window is counted (the loop asks every tick)."""

    def _ends(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """A window's end: the pose and its tips [x_Q, y_P] [m]."""
        return pose.as_array(), tips_from_pose(pose, self.g).as_array()

    def observe(self, pose: Pose, moving: bool) -> None:
        """One tick's estimated pose; ``moving``: the tips are being moved."""
        if not moving:
            self._start = None
            return
        if self._start is None:
            self._start, self._ticks = self._ends(pose), 0
            return
        self._ticks += 1
        if self._ticks >= self.window:
            here = self._ends(pose)
            self._fit(self._start, here)
            self._start, self._ticks = here, 0

    def _fit(self, start: tuple[np.ndarray, np.ndarray], end: tuple[np.ndarray, np.ndarray]) -> None:
        d = end[1] - start[1]
        if float(np.hypot(*d)) < self.min_travel:
            return
        dy = self.g.d_y
        for i, model in enumerate(self.models):
            theta = integrate_pose(model, start[0], d, 1.0, 1, self.g)[2]  # one RK4 step (class doc)
            self.misses[i] += ((end[0][2] - theta) * dy) ** 2
        self.windows += 1
        if self.windows >= self.min_windows:
            self._ratio = self._least()

    def ratio(self) -> float | None:
        """The fitted k_g, or None before ``min_windows`` windows."""
        return self._ratio

    def _least(self) -> float:
        """The grid's least sum of misses, refined by the parabola (module doc)."""
        i = int(np.argmin(self.misses))
        if i == 0 or i == len(RATIOS) - 1:
            return RATIOS[i]
        xs = [math.log(RATIOS[j] + RATIO_FLOOR) for j in (i - 1, i, i + 1)]
        ys = [float(self.misses[j]) for j in (i - 1, i, i + 1)]
        den = (xs[0] - xs[1]) * (xs[0] - xs[2]) * (xs[1] - xs[2])
        a = (xs[2] * (ys[1] - ys[0]) + xs[1] * (ys[0] - ys[2]) + xs[0] * (ys[2] - ys[1])) / den
        b = (xs[2] ** 2 * (ys[0] - ys[1]) + xs[1] ** 2 * (ys[2] - ys[0]) + xs[0] ** 2 * (ys[1] - ys[2])) / den
        if not a > 0:
            return RATIOS[i]
        x = min(max(-b / (2 * a), xs[0]), xs[2])
        return max(0.0, math.exp(x) - RATIO_FLOOR)
