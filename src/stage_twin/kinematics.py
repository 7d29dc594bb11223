"""Kinematic models of the stage: the paper's Eq. 5-13 and a physical model.

Both models share the exact rigid-body constraint of Eq. 5 (derived from
the two guide constraints, see ``docs/derivations.md``):

    xdot_O = C^2 u1 - S C u2 + thetadot (Y_O - X_O T)
    ydot_O = S C u1 + C^2 u2 + thetadot (X_O + Y_O T)          (Eq. 5)

with C = cos th, S = sin th, T = tan th, X_O = x_O - D_x, Y_O = D_y - y_O.
They differ only in how the passive degree of freedom moves, i.e. in the
row vector G_theta with thetadot = G_theta . [u1, u2]:

* ``PaperModel``: Eq. 10, thetadot = (C/H)(K1 u1 + K2 u2) with

      H  = 2 I_C C / m + C_x (X_O - C(a+th) R) + C_y (Y_O - S(a+th) R)
      K1 = Y_O - 2 C_y C + S(a+th) R
      K2 = X_O - 2 C_x C + C(a+th) R,       R = sqrt(X_O^2 + Y_O^2).

  The extracted text lost the minus signs; these are the only signs for
  which Eq. 10 equals a direct solution of Eq. 6 as printed,
  m d x v_C = (I_C + m d.d) thetadot with d = C - A (Eq. 9), to 1e-15
  (``tests/test_kinematics.py``).
* ``PhysicalModel``: the stage started from rest with frictionless guides
  and hinges. Both guide reactions act along lines through
  T = P + Q - O, so the angular momentum about T stays zero:
  I_C thetadot + m (C - T) x v_C = 0. Equivalently the motion is the
  tip-velocity-constrained motion of least kinetic energy. With
  rho^2 = I_C / m this gives thetadot = -(C-T) x v_C0 / (rho^2 + |C-T|^2),
  v_C0 the CoM velocity at thetadot = 0. The same form, with rho the
  friction radius mu_t / mu, is the quasi-static motion when stage-base
  Coulomb friction at the CoM dominates (least dissipation). In body
  coordinates it is G_theta = C (b_y, b_x) / (rho^2 + |b|^2) with
  b = C_B - (x_P^B, y_Q^B) (``PhysicalModel.theta_gains``).

Everything is SI; the state X = [x_O, y_O, theta, alpha] of Eq. 13.

Batches: ``tip_map``, the models' ``theta_gains``, ``pose_rate``,
``integrate_path`` and ``integrate_pose`` also take a batch of poses (a
``Pose`` of equal-shape arrays, or an array of shape (3, ...)) and tip
velocities broadcastable to (2, ...); the batch axes trail the component
axes. A single pose and a batch run through the same code (numpy
broadcasting), so there is one copy of each equation. ``rk4_step_jacobians``
differentiates the RK4 steps of a roll-out (for the shooting planner).
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np

from .geometry import Pose, alpha_at, cross2, guide_positions_at, points_of_pose
from .params import GEOMETRY, StageGeometry

__all__ = [
    "MODEL_NAMES",
    "SLIDING_LINES",
    "DissipationModel",
    "PaperModel",
    "PassiveModel",
    "PhysicalModel",
    "integrate_path",
    "integrate_pose",
    "jc",
    "lie_bracket_ranks",
    "lie_bracket_singular_values",
    "make_model",
    "node",
    "paper_eq6_theta_rate",
    "pose_difference_steps",
    "pose_rate",
    "rate_matrix",
    "rk4_step_jacobians",
    "sliding_slope",
    "spiral_invariant",
    "state_rate",
    "tip_map",
    "vector_fields",
]

MODEL_NAMES = ("paper", "physical")


def tip_map(pose: Pose, g: StageGeometry = GEOMETRY) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 5 as v_O = A u + b thetadot: returns (A [2x2], b [2]) [m/rad]
    (shapes (2, 2, ...) and (2, ...) for a batch)."""
    cc, sc, b0, b1 = _tip_terms(pose, g)
    return np.array([[cc, -sc], [sc, cc]]), np.array([b0, b1])


def _tip_terms(pose: Pose, g: StageGeometry):
    """The entries of Eq. 5 (``tip_map``): C^2, S C and b = (Y_O - X_O T, X_O + Y_O T)."""
    th = pose.theta
    return _tip_entries(pose.x, pose.y, np.cos(th), np.sin(th), np.tan(th), g)


def _tip_entries(x, y, c, s, t, g: StageGeometry):
    """``_tip_terms`` at x_O, y_O with C, S, T of theta given."""
    big_x, big_y = x - g.d_x, g.d_y - y
    return c * c, s * c, big_y - big_x * t, big_x + big_y * t


class PassiveModel(Protocol):
    """How the passive degree of freedom moves: thetadot = G_theta . u."""

    name: str

    def theta_gains(self, pose: Pose, alpha: float | None = None) -> np.ndarray:
        """G_theta [rad/m], shape (2,) (+ the batch shape). ``alpha`` overrides
        Eq. 11 (for the paper's 4-state fields, where alpha is a state of its own)."""
        ...

    def gain_terms(self, x, y, theta, cos_theta, alpha: float | None = None, u=None) -> tuple[Any, Any]:
        """The two entries of ``theta_gains`` at x_O, y_O, theta, with C = cos theta
        given (the planner's roll-outs take the trigonometry once per stage).
        ``u``: the tip velocities (u1, u2), for a model whose G_theta depends on
        their direction (``DissipationModel``); the others ignore it."""
        ...


class _GainsFromTerms:
    """``theta_gains`` as the array of ``gain_terms``: one copy of each model."""

    def gain_terms(self, x, y, theta, cos_theta, alpha: float | None = None, u=None) -> tuple[Any, Any]:
        raise NotImplementedError

    def theta_gains(self, pose: Pose, alpha: float | None = None) -> np.ndarray:
        return np.array(self.gain_terms(pose.x, pose.y, pose.theta, np.cos(pose.theta), alpha))


class PaperModel(_GainsFromTerms):
    """Eq. 10/13 of the paper, with the signs reconstructed (module doc)."""

    name = "paper"

    def __init__(self, g: StageGeometry = GEOMETRY):
        self.g = g

    def h_k1_k2(self, pose: Pose, alpha: float | None = None) -> tuple[float, float, float]:
        """H, K1, K2 of Eq. 10 [m]."""
        return self._h_k1_k2(pose.x, pose.y, pose.theta, np.cos(pose.theta), alpha)

    def _h_k1_k2(self, x, y, theta, c, alpha: float | None):
        g = self.g
        big_x, big_y = x - g.d_x, g.d_y - y
        a = alpha_at(x, y, g) if alpha is None else alpha  # Eq. 11
        r = np.hypot(big_x, big_y)
        cx, cy = g.com_body
        ca, sa = np.cos(a + theta), np.sin(a + theta)
        h = 2 * g.inertia_c * c / g.mass + cx * (big_x - ca * r) + cy * (big_y - sa * r)
        k1 = big_y - 2 * cy * c + sa * r
        k2 = big_x - 2 * cx * c + ca * r
        return h, k1, k2

    def gain_terms(self, x, y, theta, cos_theta, alpha: float | None = None, u=None) -> tuple[Any, Any]:
        h, k1, k2 = self._h_k1_k2(x, y, theta, cos_theta, alpha)
        q = cos_theta / h
        return q * k1, q * k2


class PhysicalModel(_GainsFromTerms):
    """Zero angular momentum about T (frictionless, from rest); see module doc.

    ``rho`` is the radius [m] weighting rotation against CoM translation:
    sqrt(I_C/m) (default, inertia) or the friction radius mu_t/mu.
    """

    name = "physical"

    def __init__(self, g: StageGeometry = GEOMETRY, rho: float | None = None):
        self.g = g
        self.rho2 = g.inertia_c / g.mass if rho is None else rho**2

    def gain_terms(self, x, y, theta, cos_theta, alpha: float | None = None, u=None) -> tuple[Any, Any]:
        """thetadot = -(C - T) x (A u) / (rho^2 + |C - T|^2) (module doc), in {B}:
        T - O = P + Q - 2 O = R (x_P^B, y_Q^B) and C - O = R C_B (Eq. 1, 29), so
        C - T = R b with b = C_B - (x_P^B, y_Q^B) and |C - T| = |b|; the columns
        of A (Eq. 5) are cos th (-x_B, y_B), and x_B x y_B = -1 (mirrored {B}).
        So (C - T) x A = -cos th (b_y, b_x). ``alpha`` is not used."""
        g = self.g
        x_pb, y_qb = guide_positions_at(x, y, cos_theta, g)  # Eq. 11
        bx, by = g.com_body[0] - x_pb, g.com_body[1] - y_qb
        q = cos_theta / (self.rho2 + bx * bx + by * by)
        return q * by, q * bx


class DissipationModel:
    """The quasi-static motion of least dissipation with the dry friction of the
    guides and hinges as well as the stage-base patch's.

    Measured on the twin at Exp 2's target (``docs/controller.md``, "The
    guides' dry friction"): with 0.02 N per carriage a loop planned for
    +16 um along the bracket direction moved the twin +45.1 um, this model
    +44.9 um, ``PhysicalModel`` +16 um; the same loop's answer depends on
    its shape because a carriage that stops sliding costs nothing.

    At a pose, for tip velocities u, thetadot = w minimises the power (in units
    of the stage-base friction force mu N, so only ratios enter)

        P(w) = sqrt(|v_C|^2 + r^2 w^2) + k_g (|s_P| + |s_Q|) + k_h |w|

    with v_C = A u + w c the CoM velocity (A, b of Eq. 5; c = b + R'(theta) C_B),
    s_P, s_Q the carriages' sliding rates along their guides (d x_P^B / dt,
    d y_Q^B / dt of Eq. 11, affine in w), r the patch's spin radius (elliptic
    friction cone: MuJoCo's), k_g = guide force / (mu N) and k_h = the two
    hinges' torque / (mu N) [m]. P is convex in w: its minimum is at a kink
    (a carriage or the hinges at rest) or where the smooth part balances the
    kinks' constant slopes, solved in closed form for each sign pattern;
    the least of those candidates is the answer. With k_g = k_h = 0 this is
    ``PhysicalModel(rho=r)``.

    A constant external ``force`` on the stage (in {W}, in units of mu N; the
    fiber cable's preload) applied at ``force_point`` (in {B} [m]) does work
    at the rate F . v_point = F . (A u + w c_F) (c_F = b + R'(theta) point_B),
    and the motion minimises P(w) - F . c_F w: the kinks' slopes shift by
    e = F . c_F. Then w is no longer odd in u, so a back-and-forth of the tips
    creeps the stage along the passive DoF towards the force (measured on
    the twin at home, five strokes of +0.5 mm and back on one tip with the
    typical 5 mN preload: -41 um in x and y; this model -46 um;
    ``docs/controller.md``, "The creep").

    w is homogeneous of degree 1 in u but not linear, so ``gain_terms`` takes
    the tip velocities' direction ``u`` and returns the gradient dw/du there:
    w = G . u (Euler) and d thetadot / du = G, what the planner's Jacobians
    need. Without ``u`` it returns the gains of the smooth part alone.
    """

    name = "dissipation"

    def __init__(
        self,
        g: StageGeometry = GEOMETRY,
        guide_ratio: float = 0.0,
        spin_radius: float = 0.3826 * 112e-3,
        hinge_ratio: float = 0.0,
        force: tuple[float, float] = (0.0, 0.0),
        force_point: tuple[float, float] = (0.0, 0.0),
    ):
        self.g = g
        self.guide_ratio, self.hinge_ratio = float(guide_ratio), float(hinge_ratio)
        self.rho2 = float(spin_radius) ** 2
        self.force = (float(force[0]), float(force[1]))
        self.force_point = (float(force_point[0]), float(force_point[1]))
        self._plain = self.guide_ratio == 0.0 and self.hinge_ratio == 0.0 and self.force == (0.0, 0.0)
        self._kernel = (
            g.d_x,
            g.d_y,
            *g.com_body,
            self.rho2,
            self.guide_ratio,
            self.hinge_ratio,
            *self.force,
            *self.force_point,
        )
        """The parameters ``least_dissipation.gains`` takes, in its order."""

    def theta_gains(self, pose: Pose, alpha: float | None = None, u=None) -> np.ndarray:
        return np.array(self.gain_terms(pose.x, pose.y, pose.theta, np.cos(pose.theta), alpha, u))

    def gain_terms(self, x, y, theta, cos_theta, alpha: float | None = None, u=None) -> tuple[Any, Any]:
        """G_theta by ``least_dissipation``: floats for one pose of floats (the
        planner's roll-outs), else arrays of the inputs' broadcast shape."""
        with_u = u is not None and not self._plain
        u1, u2 = u if u is not None else (0.0, 0.0)
        if (
            isinstance(x, float)
            and isinstance(y, float)
            and isinstance(theta, float)
            and isinstance(cos_theta, float)
            and isinstance(u1, float)
            and isinstance(u2, float)
        ):
            return _least_dissipation().gains(x, y, cos_theta, math.sin(theta), u1, u2, self._kernel, with_u)
        args = np.broadcast_arrays(*(np.asarray(v, float) for v in (x, y, cos_theta, np.sin(theta), u1, u2)))
        flat = [np.ascontiguousarray(a).ravel() for a in args]
        g0, g1 = np.empty(flat[0].size), np.empty(flat[0].size)
        _least_dissipation().gains_many(*flat, self._kernel, with_u, g0, g1)
        return g0.reshape(args[0].shape), g1.reshape(args[0].shape)


_LEAST_DISSIPATION: Any = None


def _least_dissipation() -> Any:
    """``stage_twin.least_dissipation`` (compiled with Numba), imported with the
    first ``DissipationModel`` that moves: the CLI starts without Numba."""
    global _LEAST_DISSIPATION
    if _LEAST_DISSIPATION is None:
        from . import least_dissipation

        _LEAST_DISSIPATION = least_dissipation
    return _LEAST_DISSIPATION


def make_model(name: str, g: StageGeometry = GEOMETRY) -> PassiveModel:
    if name == "paper":
        return PaperModel(g)
    if name == "physical":
        return PhysicalModel(g)
    raise ValueError(f"model = {name!r} must be one of {', '.join(MODEL_NAMES)}")


def paper_eq6_theta_rate(pose: Pose, u, g: StageGeometry = GEOMETRY) -> float:
    """thetadot solved directly from Eq. 6 as printed, m d x v_C = (I_C + m d.d)
    thetadot, with d = C - A (Eq. 9) and v_C from Eq. 8. Used to check Eq. 10."""
    pts = points_of_pose(pose, g)
    a, _ = tip_map(pose, g)
    ct = pts["C"] - pts["T"]
    w = np.array([-ct[1], ct[0]])  # dv_C/dthetadot = z x (C - T)
    v_c0 = a @ np.asarray(u, float)
    d = pts["C"] - pts["A"]
    m = g.mass
    return m * cross2(d, v_c0) / (g.inertia_c + m * d @ d - m * cross2(d, w))


def pose_rate(
    model: PassiveModel,
    pose: Pose,
    u,
    alpha: float | None = None,
    g: StageGeometry = GEOMETRY,
    direction=None,
) -> np.ndarray:
    """[xdot_O, ydot_O, thetadot] for tip velocities u = [u1, u2] (Eq. 5 + model).
    ``direction``: the tip velocities at which a direction-dependent G_theta is
    taken (default u; ``rk4_step_jacobians`` passes the move's u with unit u)."""
    u = np.asarray(u, float)
    d = u if direction is None else np.asarray(direction, float)
    return np.array(_pose_rate_terms(model, pose, u[0], u[1], alpha, g, (d[0], d[1])))


def _pose_rate_terms(
    model: PassiveModel, pose: Pose, u1, u2, alpha: float | None, g: StageGeometry, direction=None
):
    """``pose_rate``'s three entries, for u1, u2 given apart."""
    th = pose.theta
    return _rate_entries(
        model, pose.x, pose.y, th, np.cos(th), np.sin(th), np.tan(th), u1, u2, alpha, g, direction
    )


def _rate_entries(
    model: PassiveModel, x, y, th, c, s, t, u1, u2, alpha: float | None, g: StageGeometry, direction=None
):
    """``_pose_rate_terms`` at x_O, y_O, theta with C, S, T of theta given: the one
    copy of Eq. 5 + the model's G_theta."""
    g0, g1 = model.gain_terms(x, y, th, c, alpha, (u1, u2) if direction is None else direction)
    thetadot = g0 * u1 + g1 * u2
    cc, sc, b0, b1 = _tip_entries(x, y, c, s, t, g)  # A = [[cc, -sc], [sc, cc]], b (Eq. 5)
    return cc * u1 + -sc * u2 + b0 * thetadot, sc * u1 + cc * u2 + b1 * thetadot, thetadot


def rate_matrix(model: PassiveModel, pose: Pose, g: StageGeometry = GEOMETRY, u=None) -> np.ndarray:
    """F (3x2): [xdot_O, ydot_O, thetadot] = F u, i.e. [[A + b G_theta], [G_theta]]
    with A, b of Eq. 5 (``tip_map``) and G_theta of the model [m/m, rad/m], at one
    pose of floats (for a batch: ``tip_map`` and ``PassiveModel.theta_gains``);
    G_theta taken at tip velocities ``u`` for a direction-dependent model."""
    x, y, th = pose.x, pose.y, pose.theta
    c = float(np.cos(th))  # the trigonometry once (the loop's controllers call this every tick)
    g0, g1 = model.gain_terms(x, y, th, c, None, u)
    cc, sc, b0, b1 = _tip_entries(x, y, c, float(np.sin(th)), float(np.tan(th)), g)  # A, b (Eq. 5)
    return np.array([[cc + b0 * g0, -sc + b0 * g1], [sc + b1 * g0, cc + b1 * g1], [g0, g1]])


def _rk4_step(f, p: np.ndarray, h) -> np.ndarray:
    """One classic RK4 step of p' = f(p) of size h (``rk4_step_jacobians``
    differentiates it line by line)."""
    half = h / 2
    k1 = f(p)
    k2 = f(p + half * k1)
    k3 = f(p + half * k2)
    k4 = f(p + h * k3)
    return p + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def integrate_path(
    model: PassiveModel, pose: np.ndarray, u, duration: float, substeps: int, g: StageGeometry = GEOMETRY
) -> np.ndarray:
    """[x, y, theta] at the start and after each of ``substeps`` equal classic RK4
    steps while tip velocities u [m/s] are held for ``duration`` [s] (Eq. 5 + the
    model); shape (substeps + 1, 3, ...). The model is driftless, so u = d / 1 s
    over 1 s is the path of a tip displacement d."""
    u = np.asarray(u, float)
    h = duration / substeps
    start = np.asarray(pose, float)
    if start.ndim == 1 and u.ndim == 1:
        return np.array(_path_of_one(model, start.tolist(), u.tolist(), h, substeps, g))
    f = lambda p: pose_rate(model, Pose(p[0], p[1], p[2]), u, g=g)
    path = [start]
    for _ in range(substeps):
        path.append(_rk4_step(f, path[-1], h))
    return np.array(path)


def _path_of_one(
    model: PassiveModel, p: list[float], u: list[float], h: float, substeps: int, g: StageGeometry
) -> list[Any]:
    """``integrate_path`` of one pose: the steps of ``_rk4_step`` entry by entry, in
    the same order, so the same numbers (tested), without a numpy array per stage
    (the shooting planner's roll-outs, thousands of steps a plan)."""
    (u1, u2), half, sixth = u, h / 2, h / 6

    def rate(x: float, y: float, th: float) -> tuple[Any, Any, Any]:
        c, s, t = float(np.cos(th)), float(np.sin(th)), float(np.tan(th))
        return _rate_entries(model, x, y, th, c, s, t, u1, u2, None, g)

    x, y, th = p
    path: list[Any] = [p]
    for _ in range(substeps):
        k1 = rate(x, y, th)
        k2 = rate(x + half * k1[0], y + half * k1[1], th + half * k1[2])
        k3 = rate(x + half * k2[0], y + half * k2[1], th + half * k2[2])
        k4 = rate(x + h * k3[0], y + h * k3[1], th + h * k3[2])
        x = x + sixth * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        y = y + sixth * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        th = th + sixth * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        path.append((x, y, th))
    return path


def integrate_pose(
    model: PassiveModel, pose: np.ndarray, u, duration: float, substeps: int, g: StageGeometry = GEOMETRY
) -> np.ndarray:
    """[x, y, theta] after holding tip velocities u [m/s] for ``duration`` [s]:
    the end of ``integrate_path``."""
    return integrate_path(model, pose, u, duration, substeps, g)[-1]


def pose_difference_steps(g: StageGeometry = GEOMETRY) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference steps over a pose [m, m, rad] and the 3 x 6 offsets
    +step_j e_j (j = x, y, theta), then -step_j e_j. 1e-7 m, and 1e-7 m / D_y
    for theta: the models vary on the scale of D_y, so the truncation error
    (1e-7 / D_y)^2 ~ 1e-12 and the rounding error eps D_y / 1e-7 ~ 1e-10 are
    both small relative to the derivative."""
    step = 1e-7 * np.array([1.0, 1.0, 1.0 / g.d_y])
    return step, np.concatenate([np.diag(step), -np.diag(step)], axis=1)


def rk4_step_jacobians(
    model: PassiveModel, starts: np.ndarray, u: np.ndarray, h, g: StageGeometry = GEOMETRY
) -> np.ndarray:
    """Derivatives of RK4 steps of size h [s] (scalar or N), as ``integrate_path``
    takes them, from the poses ``starts`` (3 x N) under tip velocities u (2 x N),
    with respect to [start, u]: shape (N, 3, 5), columns x, y, theta, u1, u2.

    The chain rule through the stages of ``_rk4_step``, k_i = f(q_i, u) at
    q_1 = p, q_2 = p + h/2 k_1, q_3 = p + h/2 k_2, q_4 = p + h k_3:
    dk_i = A_i dq_i + F_i du, with F_i = [f(q_i, e_1), f(q_i, e_2)] (f is linear
    in u; a direction-dependent G_theta is taken at the move's u, where it is
    dthetadot/du) and A_i = df/dpose at q_i by central differences
    (``pose_difference_steps``). The stages are evaluated by ``_rk4_step``
    itself, each as one batched ``pose_rate`` call on 9 N poses.
    """
    n = starts.shape[1]
    step, bumps = pose_difference_steps(g)
    # Batch columns: q + step_j e_j, q - step_j e_j (j = 0, 1, 2), then q three times, with u, e_1, e_2.
    offsets = np.concatenate([bumps, np.zeros((3, 3))], axis=1)
    uu = np.zeros((2, 9, n))
    uu[:, :7] = u[:, None]
    uu[0, 7] = uu[1, 8] = 1.0
    slopes: list[np.ndarray] = []  # A_i, (N, 3, 3)
    rates: list[np.ndarray] = []  # F_i, (N, 3, 2)

    direction = np.broadcast_to(u[:, None], uu.shape)  # a direction-dependent G_theta at the move's u

    def f(q: np.ndarray) -> np.ndarray:  # k_i, recording A_i and F_i on the way
        out = pose_rate(model, Pose(*(q[:, None] + offsets[:, :, None])), uu, g=g, direction=direction)
        slopes.append(((out[:, :3] - out[:, 3:6]) / (2 * step[:, None])).transpose(2, 0, 1))
        rates.append(out[:, 7:9].transpose(2, 0, 1))
        return out[:, 6]

    _rk4_step(f, np.asarray(starts, float), h)
    hh = np.broadcast_to(h, (n,))[:, None, None]
    eye = np.eye(3, 5)  # d p / d[p, u]

    def dk(i: int, dq: np.ndarray) -> np.ndarray:  # d k_i / d[p, u]
        out = slopes[i] @ dq
        out[:, :, 3:] += rates[i]
        return out

    dk1 = dk(0, eye)
    dk2 = dk(1, eye + hh / 2 * dk1)
    dk3 = dk(2, eye + hh / 2 * dk2)
    dk4 = dk(3, eye + hh * dk3)
    return eye + hh / 6 * (dk1 + 2 * dk2 + 2 * dk3 + dk4)


def state_rate(model: PassiveModel, state, u, g: StageGeometry = GEOMETRY) -> np.ndarray:
    """Eq. 13: Xdot for X = [x_O, y_O, theta, alpha].

    alphadot follows from differentiating Eq. 11:
    alphadot = -thetadot - C^2 [u1 (X_O T + Y_O) + u2 (X_O - Y_O T)] / (X_O^2 + Y_O^2).
    """
    x, y, th, al = (float(v) for v in state)
    pose = Pose(x, y, th)
    rate = pose_rate(model, pose, u, al, g)
    c, t = math.cos(th), math.tan(th)
    big_x, big_y = x - g.d_x, g.d_y - y
    u1, u2 = float(u[0]), float(u[1])
    alphadot = -rate[2] - c * c * (u1 * (big_x * t + big_y) + u2 * (big_x - big_y * t)) / (
        big_x**2 + big_y**2
    )
    return np.array([rate[0], rate[1], rate[2], alphadot])


def vector_fields(model: PassiveModel, g: StageGeometry = GEOMETRY):
    """g1, g2 of Eq. 16 as functions of the 4-state X."""
    return (lambda s: state_rate(model, s, (1.0, 0.0), g), lambda s: state_rate(model, s, (0.0, 1.0), g))


def _jacobian(f, s: np.ndarray, h: np.ndarray) -> np.ndarray:
    cols = []
    for i in range(len(s)):
        e = np.zeros_like(s)
        e[i] = h[i]
        cols.append((f(s + e) - f(s - e)) / (2 * h[i]))
    return np.array(cols).T


def _bracket(f, k, h):
    """Lie bracket [f, k](s) = Dk f - Df k, by central differences."""
    return lambda s: _jacobian(k, s, h) @ f(s) - _jacobian(f, s, h) @ k(s)


def lie_bracket_singular_values(model: PassiveModel, state, g: StageGeometry = GEOMETRY) -> list[np.ndarray]:
    """Singular values of G1 = {g1, g2}, G2 = G1 + {g3}, G3 = G2 + {g4, g5}
    (Eq. 15-17) at the 4-state ``state``, each divided by its largest.

    Lengths are scaled by D_y and every column is normalised, so the values
    are dimensionless; shapes (2,), (3,), (4,). The smallest value of G3 is
    how far the distribution is from losing its last dimension.
    """
    s0 = np.asarray(state, float)
    scale = np.array([g.d_y, g.d_y, 1.0, 1.0])
    h = 1e-4 * scale
    g1, g2 = vector_fields(model, g)
    g3 = _bracket(g1, g2, h)
    g4 = _bracket(g1, g3, h)
    g5 = _bracket(g2, g3, h)
    cols = [f(s0) / scale for f in (g1, g2, g3, g4, g5)]

    def normalised(vectors):
        m = np.array(vectors).T
        sv = np.linalg.svd(m / np.linalg.norm(m, axis=0), compute_uv=False)
        return sv / sv[0]

    return [normalised(cols[:2]), normalised(cols[:3]), normalised(cols)]


def lie_bracket_ranks(
    model: PassiveModel, state, g: StageGeometry = GEOMETRY, rtol: float = 1e-6
) -> list[int]:
    """Ranks of G1 = {g1, g2}, G2 = G1 + {g3}, G3 = G2 + {g4, g5} (Eq. 15-17):
    the singular values of ``lie_bracket_singular_values`` above ``rtol``."""
    return [int(np.sum(sv > rtol)) for sv in lie_bracket_singular_values(model, state, g)]


def jc(model: PassiveModel, pose: Pose, g: StageGeometry = GEOMETRY) -> float:
    """Eq. 22: Jc = ydot_O / xdot_O under thetadot = 0, i.e. with
    u2 = -(K1/K2) u1 (u in the null space of G_theta)."""
    k1, k2 = model.theta_gains(pose)
    a, _ = tip_map(pose, g)
    v = a @ np.array([k2, -k1])
    return float(v[1] / v[0])


SLIDING_LINES = ("contour", "tangent")
"""The two readings of the sliding line of Eq. 24 (``sliding_slope``)."""


def sliding_slope(
    model: PassiveModel, target: Pose, g: StageGeometry = GEOMETRY, line: str = "contour"
) -> float:
    """Slope a of the sliding line through the target (Eq. 23-24).

    ``"contour"`` (the paper's definition): the line is the set of points
    where J_c = J_d (Eq. 24), so a is the slope of the J_c contour through
    the target, -(dJc/dx)/(dJc/dy). This gives the paper's a = -0.7414 for
    Fig. 7 (it read a off the contour plot of Fig. 6).
    ``"tangent"``: a = J_d (Eq. 23), the thetadot = 0 direction of motion at
    the target, which the derivation of Eq. 26 assumes. The two agree only
    where the thetadot = 0 paths are straight (theta = 0, ``docs/controller.md``).
    """
    if line == "tangent":
        return jc(model, target, g)
    if line != "contour":
        raise ValueError(f"line = {line!r} must be one of {', '.join(SLIDING_LINES)}")
    h = 1e-6  # [m]; J_c is smooth on this scale (central differences, error O(h^2))
    at = lambda dx, dy: jc(model, Pose(target.x + dx, target.y + dy, target.theta), g)
    return -(at(h, 0.0) - at(-h, 0.0)) / (at(0.0, h) - at(0.0, -h))


def node(theta: float, g: StageGeometry = GEOMETRY) -> np.ndarray:
    """X*(theta) [m]: the position of O at which the CoM is over T, where
    G_theta of the physical model vanishes and all thetadot = 0 paths at this
    theta meet: X* = (D_x + C_x cos th, D_y - C_y cos th) (docs/derivations.md)."""
    c = math.cos(theta)
    return np.array([g.d_x + g.com_body[0] * c, g.d_y - g.com_body[1] * c])


def spiral_invariant(pose: Pose, g: StageGeometry = GEOMETRY) -> float:
    """phi - tan(theta) ln(r / 1 m): constant along every thetadot = 0 path of the
    physical model at fixed theta, (r, phi) the polar coordinates of O about
    the node X*(theta) [rad].

    At fixed theta, T = (D_x, D_y) - tan th (Y_O, X_O) and C are affine in O,
    and C - T = (1/cos th) Rot(th) (O - X*). Under thetadot = 0 the CoM moves
    along C - T (for any rho), so O moves at the constant angle theta to the
    ray from X*: the paths are logarithmic spirals of pitch theta about X*
    (straight rays at theta = 0, where the paper's straight sliding line is a
    path). Defined modulo 2 pi."""
    d = np.array([pose.x, pose.y]) - node(pose.theta, g)
    return math.atan2(d[1], d[0]) - math.tan(pose.theta) * math.log(math.hypot(*d))
