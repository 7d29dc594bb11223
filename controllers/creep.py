"""Creep along the passive degree of freedom, learned from dithers (not in the kinematic model).

What it is: the kinematic model (paper Eq. 5 with G_theta) moves the stage
along its passive degree of freedom only through loops of the tips (a Lie
bracket, ``docs/controller.md``): a back-and-forth of one tip moves nothing.
On the twin a back-and-forth does move it when a lateral force acts on the
stage, because while the stage slides its Coulomb friction follows the slip
and no longer holds the force: the stage creeps along the passive direction
by an amount proportional to the tip travel, with the sign of the force,
whichever way the tips go. Measured on the twin at home, five cycles of
+-0.5 mm (5 mm of tip travel, 1 mm/s): with the cable's typical 5 mN preload
(x, y, theta) moved (-41, -41 um, -0.049 deg) for either tip alone and
-57 um for both together (1.41 x the travel); at 4x (20 mN) -161 um per 5 mm;
without preload 0.5 um; on the nominal twin 0.1 um. Four pads and three pads
creep too (the pads' load shifts with the slip direction): -86 um for both
tips together, under 5 um for either alone. The stage-base mu 0.05: -4.5 um.

How the controller uses it (``shooting_envelope``): near the target it
dithers each of four tip directions once (``PATTERNS``) and measures the
creep rate of each along the bracket direction w (the normal of the plane
of first-order motions, weighted [m, m, D_y theta], ``shooting``); the rates
of other directions are the second harmonic through the four (the creep of a
back-and-forth does not change sign with the direction, so it is even in the
direction angle). A correction along w whose sign a pattern creeps with is
then made by dithering that pattern (no loop, so almost no first-order
error); the rest by loops whose aim allows for the creep they will cause.

Everything here is numpy on tip displacements [m]; nothing imports MuJoCo.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["FORGET", "PATTERNS", "CreepModel", "dither"]

_H = math.sqrt(0.5)
PATTERNS = np.array([[1.0, 0.0], [0.0, 1.0], [_H, _H], [_H, -_H]])
"""Unit tip directions [dx_Q, dy_P] of the identification dithers: at 0, 90,
45 and -45 deg in the tip plane (cos 2 phi = 1, -1, 0, 0; sin 2 phi = 0, 0, 1, -1)."""


FORGET = 0.25
"""Share of its weight a known rate keeps when a new dither of the pattern is
learned (measured at stage-base mu 0.05: the 45 deg pattern's rate fell from
-5.8 to -0.7 um per mm of travel over five dithers near the target)."""


def dither(direction: np.ndarray, amplitude: float, cycles: int) -> np.ndarray:
    """Tip displacements (2 cycles x 2) [m] of ``cycles`` strokes of
    ``amplitude`` along ``direction`` and back: travel 2 amplitude cycles, no net move."""
    d = np.asarray(direction, float) * amplitude
    return np.array([d, -d] * cycles)


class CreepModel:
    """Creep rates along w per metre of tip travel of the four ``PATTERNS``,
    learned from dithers; a rate whose measured creep was within ``3 noise``
    of zero counts as zero (the averaged pose's noise, module doc)."""

    def __init__(self, noise: float):
        self.noise = noise
        self.rates = np.full(len(PATTERNS), np.nan)
        """[-] (m along w per m of tip travel); NaN until measured."""
        self._sigma = np.full(len(PATTERNS), np.inf)

    def unknown(self) -> int | None:
        """The first pattern not yet measured, or None."""
        missing = np.flatnonzero(np.isnan(self.rates))
        return int(missing[0]) if missing.size else None

    def learn(self, k: int, creep: float, travel: float) -> None:
        """Record a dither of pattern ``k``: ``creep`` [m along w] over ``travel`` [m]
        (averaged with what was known, weighted by travel squared, the old
        weight times ``FORGET``: the rate changes with the pose and the friction state)."""
        rate, sigma = creep / travel, self.noise / travel
        if np.isnan(self.rates[k]):
            self.rates[k], self._sigma[k] = rate, sigma
            return
        w_old, w_new = FORGET / self._sigma[k] ** 2, 1.0 / sigma**2
        self.rates[k] = (w_old * self.rates[k] + w_new * rate) / (w_old + w_new)
        self._sigma[k] = 1.0 / math.sqrt(w_old + w_new)

    def skip(self, k: int) -> None:
        """Pattern ``k`` cannot be dithered here (a range too near): its rate counts
        as zero until a dither of it is learned."""
        self.rates[k], self._sigma[k] = 0.0, np.inf

    def significant(self) -> np.ndarray:
        """The measured rates, those within 3 sigma of zero set to zero (NaN: 0)."""
        r = np.nan_to_num(self.rates)
        return np.where(np.abs(r) > 3.0 * self._sigma, r, 0.0)

    def harmonics(self) -> tuple[float, float, float]:
        """rate(phi) = a0 + a1 cos 2 phi + b1 sin 2 phi, least squares through the
        four patterns (orthogonal columns: a0 the mean, a1 and b1 half-differences)."""
        r = self.significant()
        return float(r.mean()), float(0.5 * (r[0] - r[1])), float(0.5 * (r[2] - r[3]))

    def predict(self, moves: np.ndarray) -> float:
        """Creep along w [m] of a plan of straight tip displacements (k x 2) [m]."""
        a0, a1, b1 = self.harmonics()
        if a0 == a1 == b1 == 0.0:
            return 0.0
        moves = np.asarray(moves, float).reshape(-1, 2)
        length = np.hypot(moves[:, 0], moves[:, 1])
        ok = length > 0
        c2 = np.zeros_like(length)
        s2 = np.zeros_like(length)
        c2[ok] = (moves[ok, 0] ** 2 - moves[ok, 1] ** 2) / length[ok] ** 2
        s2[ok] = 2.0 * moves[ok, 0] * moves[ok, 1] / length[ok] ** 2
        return float(np.sum(length * (a0 + a1 * c2 + b1 * s2)))

    def best(self, need: float) -> int | None:
        """The pattern that creeps the way of ``need`` fastest, or None."""
        r = self.significant() * math.copysign(1.0, need)
        k = int(np.argmax(r))
        return k if r[k] > 0 else None
