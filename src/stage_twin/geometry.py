"""Frames and planar geometry of the stage: the one place for conventions.

Conventions (checked against the paper by ``tests/test_geometry.py``):

* World frame {W}: fixed, z up, theta > 0 counter-clockwise. Tip Q of PZT1
  moves along x_W on the line y = D_y; tip P of PZT2 moves along y_W on the
  line x = D_x (D_x = -47.5 mm, D_y = 47.5 mm). At home the body origin O
  (where the guide lines cross) is at the world origin.
* Body frame {B}: origin O; x_B along the guide that carries P, y_B along
  the guide that carries Q, both pointing from O towards the tips so that
  x_P^B, y_Q^B > 0 (paper Sec. III-B). At theta = 0, x_B = -x_W and
  y_B = +y_W, so {B} is a mirrored frame: the rotation of Eq. 1 is

      R_B^W = [[-cos th, -sin th], [-sin th, cos th]]   (det = -1),

  i.e. a physical rotation by +theta composed with the mirror x -> -x. This
  is the only reading that reproduces Table I's
  O_W = [D_x + x_P^B cos th, y_P + x_P^B sin th] and Eq. 3's
  Q_W = [x_O - y_Q^B sin th, y_O + y_Q^B cos th] = [x_Q, D_y].
* Every function takes and returns SI units (m, rad).
* Batches: a ``Pose`` whose x, y, theta are numpy arrays of one shape is a
  batch of poses; the functions that the models and the shooting planner
  call (``guide_positions``, ``tips_from_pose``, ``alpha_of_pose``,
  ``limit_excess``) broadcast over it, with that shape as trailing axes of
  their results. One code path serves a single pose and a batch.

Points of Fig. 2: P, Q (tips), M (midpoint of PQ), S = (D_x, D_y) (where
the PZT lines cross), T = P + Q - O (where the guide normals through the
tips cross: the centre of rotation with the tips locked), and the paper's
CoR A, on the bisector of angle SMT. O, S, T and A all lie on the circle of
diameter PQ (Fig. 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .params import GEOMETRY, ParameterError, StageGeometry
from .units import apart

__all__ = [
    "Pose",
    "Tips",
    "alpha_at",
    "alpha_of_pose",
    "body_to_world",
    "centred_workspace",
    "check_reachable",
    "cross2",
    "guide_positions",
    "guide_positions_at",
    "limit_excess",
    "limit_value_jacobian",
    "limit_values",
    "limit_violation",
    "observe",
    "points_of_pose",
    "rotation_body_to_world",
    "tips_from_pose",
]


@dataclass(frozen=True)
class Pose:
    """Planar pose of the stage: O_W = (x, y) [m] and theta [rad] (or equal-shape
    arrays of them: a batch, see the module doc)."""

    x: float
    y: float
    theta: float

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    @classmethod
    def from_user(cls, x_um: float, y_um: float, theta_deg: float) -> Pose:
        return cls(x_um * 1e-6, y_um * 1e-6, math.radians(theta_deg))

    def to_user(self) -> list[float]:
        """[x_um, y_um, theta_deg]."""
        return [self.x * 1e6, self.y * 1e6, math.degrees(self.theta)]


@dataclass(frozen=True)
class Tips:
    """What the two PZT sensors read: x_Q (PZT1) and y_P (PZT2) [m]."""

    x_q: float
    y_p: float

    def as_array(self) -> np.ndarray:
        """[x_Q, y_P] [m]."""
        return np.array([self.x_q, self.y_p])


def cross2(a, b) -> float:
    """z-component of the planar cross product a x b."""
    return a[0] * b[1] - a[1] * b[0]


def rotation_body_to_world(theta: float) -> np.ndarray:
    """R_B^W of Eq. 1 (planar part), mirrored frame: columns are x_B, y_B in {W}."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[-c, -s], [-s, c]])


def body_to_world(pose: Pose, point_b) -> np.ndarray:
    """Eq. 29: a point given in {B} [m], expressed in {W} [m]."""
    return rotation_body_to_world(pose.theta) @ np.asarray(point_b, float) + [pose.x, pose.y]


def _xy(pose: Pose, g: StageGeometry) -> tuple[float, float]:
    """X_O = x_O - D_x and Y_O = D_y - y_O (Eq. 5)."""
    return pose.x - g.d_x, g.d_y - pose.y


def guide_positions(pose: Pose, g: StageGeometry = GEOMETRY) -> tuple[float, float]:
    """(x_P^B, y_Q^B) [m]: where the carriages sit on their guides (Eq. 11)."""
    return guide_positions_at(pose.x, pose.y, np.cos(pose.theta), g)


def guide_positions_at(x, y, cos_theta, g: StageGeometry = GEOMETRY) -> tuple[Any, Any]:
    """``guide_positions`` at x_O, y_O with cos theta given: X_O / C, Y_O / C."""
    return (x - g.d_x) / cos_theta, (g.d_y - y) / cos_theta


def tips_from_pose(pose: Pose, g: StageGeometry = GEOMETRY) -> Tips:
    """Actuator positions that put the stage at ``pose`` (inverse of Table I).

    From Eq. 3, Q_W = O_W + y_Q^B (-sin th, cos th) with y_Q = D_y, and
    P_W = O_W + x_P^B (-cos th, -sin th) with x_P = D_x:
    x_Q = x_O - Y_O tan th, y_P = y_O - X_O tan th.
    """
    big_x, big_y = _xy(pose, g)
    t = np.tan(pose.theta)
    return Tips(x_q=pose.x - big_y * t, y_p=pose.y - big_x * t)


def alpha_of_pose(pose: Pose, g: StageGeometry = GEOMETRY) -> float:
    """alpha = angle QPO, tan alpha = y_Q^B / x_P^B = Y_O / X_O (Eq. 11) [rad]."""
    return alpha_at(pose.x, pose.y, g)


def alpha_at(x, y, g: StageGeometry = GEOMETRY) -> Any:
    """``alpha_of_pose`` at x_O, y_O: atan2(Y_O, X_O)."""
    return np.arctan2(g.d_y - y, x - g.d_x)


def observe(tips: Tips, y_qb: float, g: StageGeometry = GEOMETRY) -> tuple[Pose, float]:
    """Table I: the state from the two PZT sensors and the fiber-optic y_Q^B.

    Returns (pose, alpha). r = PQ/2; x_P^B = sqrt(4 r^2 - y_Q^B^2);
    alpha = atan(y_Q^B / x_P^B); theta = atan((D_y - y_P)/(x_Q - D_x)) - alpha;
    O_W = [D_x + x_P^B cos th, y_P + x_P^B sin th].
    """
    pq2 = (tips.x_q - g.d_x) ** 2 + (g.d_y - tips.y_p) ** 2
    if not 0.0 < y_qb < math.sqrt(pq2):
        raise ValueError(f"y_Q^B = {y_qb * 1e3:.3f} mm outside (0, PQ = {math.sqrt(pq2) * 1e3:.3f} mm)")
    x_pb = math.sqrt(pq2 - y_qb**2)
    alpha = math.atan2(y_qb, x_pb)
    theta = math.atan2(g.d_y - tips.y_p, tips.x_q - g.d_x) - alpha
    pose = Pose(g.d_x + x_pb * math.cos(theta), tips.y_p + x_pb * math.sin(theta), theta)
    return pose, alpha


def points_of_pose(pose: Pose, g: StageGeometry = GEOMETRY) -> dict[str, np.ndarray]:
    """The named points of Fig. 2 in {W} [m]: O, P, Q, M, S, T, A, C and the
    radius r of the circle with diameter PQ."""
    x_pb, y_qb = guide_positions(pose, g)
    o = np.array([pose.x, pose.y])
    r_bw = rotation_body_to_world(pose.theta)
    p = o + r_bw @ [x_pb, 0.0]
    q = o + r_bw @ [0.0, y_qb]
    m = 0.5 * (p + q)
    r = 0.5 * float(np.hypot(*(q - p)))
    alpha = alpha_of_pose(pose, g)
    # A - M = r(-cos alpha, sin alpha): bisector of angle SMT (see module doc).
    a = m + r * np.array([-math.cos(alpha), math.sin(alpha)])
    return {
        "O": o,
        "P": p,
        "Q": q,
        "M": m,
        "S": np.array([g.d_x, g.d_y]),
        "T": p + q - o,
        "A": a,
        "C": o + r_bw @ np.asarray(g.com_body),
        "r": np.array(r),
    }


def _hardware(tips: Tips, x_pb: float, y_qb: float, g: StageGeometry):
    """(name, value, range, what) of each hardware-limited coordinate [m]."""
    return (
        ("PZT1 x_Q", tips.x_q, g.pzt_range, "stroke"),
        ("PZT2 y_P", tips.y_p, g.pzt_range, "stroke"),
        ("carriage x_P^B", x_pb, g.guide_travel, "guide travel"),
        ("carriage y_Q^B", y_qb, g.guide_travel, "guide travel"),
    )


def limit_violation(
    tips: Tips, x_pb: float, y_qb: float, g: StageGeometry = GEOMETRY, margin: float = 0.0
) -> str | None:
    """Which hardware limit the tip positions and carriage positions [m]
    violate (PZT strokes, guide ends), or None. ``margin`` [m] shrinks each range."""
    (p_lo, p_hi), (g_lo, g_hi) = g.pzt_range, g.guide_travel
    p_lo, p_hi, g_lo, g_hi = p_lo + margin, p_hi - margin, g_lo + margin, g_hi - margin
    pzt_ok = p_lo <= tips.x_q <= p_hi and p_lo <= tips.y_p <= p_hi
    if pzt_ok and g_lo <= x_pb <= g_hi and g_lo <= y_qb <= g_hi:
        return None  # the common case, checked without building the names (once per tick)
    for name, v, (lo, hi), what in _hardware(tips, x_pb, y_qb, g):
        if not lo + margin <= v <= hi - margin:
            shown, low, high = apart(v * 1e3, (lo + margin) * 1e3, (hi - margin) * 1e3)
            return f"{name} = {shown} mm, outside the {what} [{low}, {high}] mm"
    return None


def limit_excess(pose: Pose, g: StageGeometry = GEOMETRY, margin: float = 0.0) -> np.ndarray:
    """How far [m] x_Q, y_P, x_P^B and y_Q^B at ``pose`` are beyond their
    ranges shrunk by ``margin`` (0 inside), shape (4,) + the pose's shape."""
    return np.array(
        [
            np.maximum(np.maximum(v - (hi - margin), (lo + margin) - v), 0.0)
            for _, v, (lo, hi), _ in _hardware(tips_from_pose(pose, g), *guide_positions(pose, g), g)
        ]
    )


def limit_values(pose: Pose, g: StageGeometry = GEOMETRY) -> np.ndarray:
    """[x_Q, y_P, x_P^B, y_Q^B] at ``pose`` [m]: the coordinates the PZT strokes
    and the guide travel bound (``tips_from_pose``, ``guide_positions``);
    shape (4,) + the pose's shape."""
    tips = tips_from_pose(pose, g)
    return np.array([tips.x_q, tips.y_p, *guide_positions(pose, g)])


def limit_value_jacobian(pose: Pose, g: StageGeometry = GEOMETRY) -> np.ndarray:
    """d ``limit_values`` / d [x, y, theta], shape (4, 3) + the pose's shape.

    With X_O = x - D_x, Y_O = D_y - y, c = cos th, t = tan th:
    x_Q = x - Y_O t, y_P = y - X_O t, x_P^B = X_O / c, y_Q^B = Y_O / c, so
    d x_Q = [1, t, -Y_O / c^2], d y_P = [-t, 1, -X_O / c^2],
    d x_P^B = [1 / c, 0, X_O t / c], d y_Q^B = [0, -1 / c, Y_O t / c]."""
    big_x, big_y = _xy(pose, g)
    c, t = np.cos(pose.theta), np.tan(pose.theta)
    one, zero = np.ones_like(t), np.zeros_like(t)
    return np.array(
        [
            [one, t, -big_y / c**2],
            [-t, one, -big_x / c**2],
            [one / c, zero, big_x * t / c],
            [zero, -one / c, big_y * t / c],
        ]
    )


def check_reachable(
    pose: Pose, g: StageGeometry = GEOMETRY, margin: float = 0.0, what: str = "target"
) -> None:
    """Raise ParameterError naming ``what`` (the target, a start pose, a flag)
    and the limit if ``pose`` is outside the mechanism's reach: PZT strokes,
    guide ends, or the angular range."""
    lim = g.hand_rotation_limit
    if not abs(pose.theta) < lim:
        deg, lim_deg = math.degrees(pose.theta), math.degrees(lim)
        shown, limit = f"{deg:.3f}", f"{lim_deg:.1f}"
        if f"{abs(deg):.3f}" == f"{lim_deg:.3f}":  # just beyond: enough digits to show it
            shown, limit = apart(deg, math.copysign(lim_deg, deg))
            limit = limit.lstrip("-")
        raise ParameterError(f"{what} theta = {shown} deg is outside the angular range +-{limit} deg")
    problem = limit_violation(tips_from_pose(pose, g), *guide_positions(pose, g), g, margin)
    if problem:
        raise ParameterError(f"{what} needs {problem}")


def centred_workspace(
    theta: float, g: StageGeometry = GEOMETRY, resolution: float = 0.1e-3, samples: int = 21
) -> float:
    """Side [m] of the largest square of O positions centred on home that
    ``check_reachable`` accepts at orientation ``theta`` [rad] (Sec. V: the
    paper prints 32 x 32 mm at +-10 deg, and 63 x 63 mm at 0 deg from the PZT
    strokes alone). Grown in ``resolution`` steps, checked on a
    ``samples`` x ``samples`` grid."""

    def inside(half: float) -> bool:
        grid = np.linspace(-half, half, samples)
        try:
            for x in grid:
                for y in grid:
                    check_reachable(Pose(float(x), float(y), theta), g)
        except ParameterError:
            return False
        return True

    half = 0.0
    while inside(half + resolution):
        half += resolution
    return 2 * half
