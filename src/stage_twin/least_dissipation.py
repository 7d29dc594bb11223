"""The gains G_theta of ``kinematics.DissipationModel`` (the motion of least
dissipation), compiled with Numba: one kernel for one pose (``gains``, the
planners' roll-outs) and for a batch (``gains_many``, their Jacobians), so
both see the same candidates in the same order with the same floating-point
operations. The planners call it thousands of times a plan
(``controllers.shooting_envelope``, the friction fit); in Python floats one
call took 4.3 us, in numpy a batch of 1251 poses 0.55 ms.

It replaces those two implementations, which differed in one candidate: the
numpy batch also tried w = 0 without hinge friction, where it is no kink,
and returned the gains (0, 0) wherever thetadot passes through zero (every
one of 40 such tip directions tried; ``tests/test_dissipation.py``).

The trigonometry stays with the caller (C = cos theta, S = sin theta): these
are +, -, *, /, sqrt and comparisons, exact in IEEE 754 on any machine.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["gains", "gains_many"]


def _compiled(function):
    """``numba.njit`` with its on-disk cache where one can be written (beside
    this file, else the user's cache folder), else without it (a read-only
    install and home: each process compiles again, 0.6 s)."""
    try:
        return njit(cache=True)(function)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(function)


@_compiled
def gains(x, y, c, s, u1, u2, p, with_u):
    """G_theta = (d thetadot / d u1, d thetadot / d u2) [rad/m] at x_O, y_O, C, S
    for tip velocities (u1, u2), ``p`` = (D_x, D_y, C_B x, C_B y, r^2, k_g, k_h,
    F_x, F_y, point x, point y) (``DissipationModel``'s). ``with_u`` False: the
    smooth part's gains, -A^T c / alpha (no tip motion, or no dry friction)."""
    d_x, d_y, cx, cy, rho2, k_g, k_h, fx, fy, px, py = p
    big_x, big_y = x - d_x, d_y - y
    b0, b1 = big_y - big_x * s / c, big_x + big_y * s / c  # Eq. 5
    c0, c1 = b0 + s * cx - c * cy, b1 - c * cx - s * cy  # d v_C / d w
    cc, sc = c * c, s * c  # A = [[cc, -sc], [sc, cc]]
    alpha_ = c0 * c0 + c1 * c1 + rho2
    gb0, gb1 = cc * c0 + sc * c1, -sc * c0 + cc * c1  # A^T c
    if not with_u:
        return -gb0 / alpha_, -gb1 / alpha_
    e = fx * (b0 + s * px - c * py) + fy * (b1 - c * px - s * py)  # F . d v_point / d w
    a0, a1 = cc * u1 - sc * u2, sc * u1 + cc * u2  # A u
    beta = a0 * c0 + a1 * c1
    gamma = a0 * a0 + a1 * a1
    if gamma == 0.0:  # no tip motion: the smooth part's gains
        return -gb0 / alpha_, -gb1 / alpha_
    d = max(alpha_ * gamma - beta * beta, 1e-300)
    n_p = b0 / c + big_x * s / cc  # d s_P / d w
    n_q = -b1 / c + big_y * s / cc  # d s_Q / d w
    sp0, sq0 = a0 / c, -(a1 / c)  # s_P, s_Q at w = 0
    gd0 = alpha_ * (2 * (cc * a0 + sc * a1)) - 2 * beta * gb0  # d (alpha gamma - beta^2) / d u
    gd1 = alpha_ * (2 * (-sc * a0 + cc * a1)) - 2 * beta * gb1
    # Candidates: the kinks (s_P = 0, s_Q = 0, and w = 0 where the hinges have
    # friction), then the smooth balance of each sign pattern of (s_P, s_Q, w)
    # (of (s_P, s_Q) alone without hinge friction); the first of least power wins,
    # a NaN never (none below inf: the first).
    best, g0, g1 = np.inf, -(cc / c) / n_p, (sc / c) / n_p
    hinged = k_h > 0.0
    for j in range(11):
        kappa = room = 0.0
        if j == 0:
            w = -(a0 / c) / n_p
        elif j == 1:
            w = (a1 / c) / n_q
        elif j == 2:
            if not hinged:
                continue
            w = 0.0
        else:
            sh = 1.0 if (j - 3) % 2 == 0 else -1.0
            if sh < 0.0 and not hinged:
                continue
            sp = 1.0 if j < 7 else -1.0
            sq = 1.0 if (j - 3) % 4 < 2 else -1.0
            kappa = k_g * (sp * n_p + sq * n_q) - e
            if hinged:
                kappa = kappa + sh * k_h
            room = alpha_ - kappa * kappa
            if room <= 0.0:
                continue  # the kinks' slopes outweigh the smooth part
            w = (-beta - kappa * math.sqrt(d / room)) / alpha_
        power = (
            math.sqrt(max(alpha_ * w * w + 2 * beta * w + gamma, 0.0))
            + k_g * (abs(sp0 + n_p * w) + abs(sq0 + n_q * w))
            + k_h * abs(w)
            - e * w
        )
        if power < best:  # (j = 0: its gradient is already g0, g1)
            best = power
            if j == 1:
                g0, g1 = (sc / c) / n_q, (cc / c) / n_q
            elif j == 2:
                g0, g1 = 0.0, 0.0
            elif j > 2:
                half = kappa / (2 * math.sqrt(d * room))
                g0, g1 = (-gb0 - half * gd0) / alpha_, (-gb1 - half * gd1) / alpha_
    return g0, g1


@_compiled
def gains_many(x, y, c, s, u1, u2, p, with_u, g0, g1):
    """``gains`` at each entry of the 1-D arrays x .. u2 (one length), into g0, g1."""
    for i in range(x.size):
        g0[i], g1[i] = gains(x[i], y[i], c[i], s[i], u1[i], u2[i], p, with_u)
