"""Shooting off the cable bracket, theta in an envelope, tracked on the estimate (not the paper's).

Why it exists: measured on Exp 2 ([100 um, 100 um, +10 deg]) with the fiber
cable on (``CableParams.typical()``, bracket at 11 deg) and with
``--profile hardware``, both earlier shooting controllers stop as
``diverged`` (|e_theta| grew 5 deg past its start value, the stage near
-5 deg): ``shooting`` after 5.6 s, ``shooting_path`` after 9.7 s. Their plans
pass x = +2.5 to +5.8 mm on the way, and that presses the cable clamp into
the bracket: the clamp is 15 mm from O and the bracket face is where the
clamp is at (0, 0, 11 deg), 2.86 mm away in +x at home, so a translation
meets it as surely as a rotation does. In contact the bracket's 3000 N/m
takes over the passive degree of freedom (0.5 mm of tip travel moving +x
at (2.5, 3.0 mm, -0.4 deg): theta -0.434 deg on the twin, -0.068 deg on the
model), and the plans, moved open loop, follow it the wrong way.

How (the same rounds as ``shooting``: stand still, average, plan, move; the
same guard as ``shooting_path`` near a range end):

* **Bounds on every RK4 substep of every plan**: every range of
  ``shooting_path.path_bounds`` ``keep_clear`` inside; theta within the
  move's envelope [min(theta_0, theta_target) - ``theta_margin``, max(...)
  + ``theta_margin``] (``theta_envelope``; no swing past the target angle,
  no wrong-way turn); the clamp ``bracket_clear`` off the bracket face
  (``Bracket``, from the cable's default routing; or half the target's
  clearance when that is less: Exp 2's target is 0.145 mm from the face).
  Each bound is relaxed to where a plan starts when it starts outside.
* **A planner without SLSQP** (``plan_envelope``): sequential least-distance
  programming on the linearised end pose (equalities) and the bounds near
  their limits (inequalities), one non-negative least squares per step
  (``_nnls``, Lawson and Hanson 1974), analytic Jacobians
  (``shooting._node_jacobians``), a trust region; then a polish of the end
  pose. 0.1-0.2 s for a first plan here, where ``shooting_path``'s SLSQP
  plans take 0.3-3 s. A replan takes 0.8 of each step once inside its
  bounds (``REPLAN_STEP``): with full steps it alternated between two
  residuals, and its polish pressed the clamp into the bracket.
* **Tracking on the estimate** during large plans: a feedback term takes
  the first-order part of (predicted - observed pose) out in
  ``track_time`` (``_feedback``), and beyond ``track_tolerance`` the rest of
  the plan is replanned from the observed pose, warm-started from the
  unmoved rest (the nearby local solution, not another one).
* **Corrections** move ``shooting``'s plan when it keeps the bounds, else
  the enveloped plan; the learned bracket gain's size is held in
  ``gain_range``; an aimed goal with no plan falls back to the target.
* **The guides' dry friction in the model** (``controllers.friction_fit``):
  plans, rolled out and differentiated with ``kinematics.DissipationModel``
  (the passive DoF as the motion of least dissipation, carriages that stick
  included), whose one unknown, the ratio of guide to stage-base friction,
  is fitted on the way from the estimates. On Exp 2 with 0.02 N guides a
  loop planned for +16 um along w moved the twin +45 um; this model predicts
  +45 um, the physical model +16 um. The fitted ratio is in ``describe``.
* **Moves the twin can follow quasi-statically**: each move's tip velocity
  ramps up and down over ``ramp_time`` (a velocity step at a reversal asks
  the stage for 57 mN of inertial force, near its friction at mu 0.05),
  and in corrections a tip that reverses first takes up its lost motion
  (``tip_backlash``: the servo's deflection under the friction load flips,
  3.2 um of x_Q at mu 1.0), measured from the commands and the encoders.
* **Nudges for the last micrometres**: a correction under ``nudge_below``
  whose theta the x, y move leaves within half the tolerance is closed on
  each tick's estimate for ``nudge_time`` (``_nudge``), so the lost motion
  is taken up whatever it is (it scatters from 0.7 to 2.9 um round to
  round at mu 1.0: the take-up above, open loop, left the rounds walking
  +-0.1-1.8 um around the target).
* **The creep along the passive direction** (``controllers.creep``): with
  a lateral force on the stage (the cable's preload) every back-and-forth
  of the tips creeps the stage along w towards the force, -12 um per mm of
  tip travel with the typical 5 mN preload, -47 with the 4x cable. Loops
  then undo what they correct. The first correction round dithers each of
  four tip directions once to measure the rates; then a correction along
  w that the creep can make is a dither (``creep_share`` of it), unless a
  loop is shorter and creeps little; a loop against the creep aims past
  the goal by the creep it will cause (``creep_overshoot``) and one dither
  cycle, so that dithers finish from the side they correct, and allows for
  what a loop's creep does in the plane, learned from the last loops'
  misses (``_creep_skew``: 28 um a loop on an Exp 2 trial with the typical
  cable, round after round, before). Dithers keep the ranges as plans do
  (``_dither``).

What it does not do (docs/controller.md, docs/robustness.md): settle Exp 2
and +10 deg with the 4x preloaded cable (0/5 each on the paper suite: near
the bracket, loops along w no larger than it allows break even with the
creep they cause; the typical cable settles 25/25); settle reliably on
four pads (15/20: that twin's passive motion is not one patch's least
dissipation); reach targets the bracket covers (at +10 deg, x beyond about
+0.25 mm).

Chosen defaults (beyond ``PathShootingConfig``'s): theta_margin 0.25 deg;
bracket_clear 0.5 mm (the twin strays ~0.3 mm from a plan before it is
replanned); track_tolerance 0.3 mm (about 0.36 deg of theta at D_y; the
per-tick noise of the estimate, 0.36 um, is 1000 times smaller); track_time
0.25 s; replan only while 10 mm of tip travel is left (nearer the end a
replan needs a loop as large as the rest); gain_range [0.5, 2]; 8 segments
for large plans, shooting's 6 for corrections under ``optimise_above``.
Creep: dithers of 0.5 mm strokes, at most 24 cycles a round, 85 % of the
creep needed (a rate 15 % off still leaves the error on the dithers' side);
measured rates count when beyond 3 x 0.33 um of pose noise per travel.
Nudges: under 2 um, 4 s each, time constant 0.3 s (the estimate's noise
then moves the tips 0.046 um), half the measured lost motion taken up
first (docs/controller.md: 99/100 on the suite's mu 0.5 and 1.0 cells,
93/100 without).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from stage_twin.geometry import Pose, limit_value_jacobian, limit_values, tips_from_pose
from stage_twin.kinematics import DissipationModel, PassiveModel, rate_matrix
from stage_twin.params import GEOMETRY, CableParams, FrictionParams, ParameterError, StageGeometry
from stage_twin.sensing.observer import Estimate

from .base import Context, Entry
from .creep import PATTERNS, CreepModel, dither
from .friction_fit import GuideFrictionFit, nominal_guide_ratio
from .shooting import MOVE, ShootingController, _node_jacobians, _nodes, _paths, _plan, _weights, plan_moves
from .shooting_path import (
    PathPlan,
    PathShootingConfig,
    PathShootingController,
    PathShootingStatus,
    _counts,
    _polish,
    _roll,
    path_clearance,
)

__all__ = [
    "ENTRY",
    "EnvelopeConfig",
    "EnvelopeController",
    "envelope_bounds",
    "plan_envelope",
    "theta_envelope",
]


def theta_envelope(theta0: float, theta_goal: float, margin: float) -> tuple[float, float]:
    """[lo, hi] [rad] of theta along a plan from theta0 to theta_goal: between
    the two, widened by ``margin`` on each side."""
    return min(theta0, theta_goal) - margin, max(theta0, theta_goal) + margin


@dataclass(frozen=True)
class Bracket:
    """Where the fiber cable's clamp meets the PZT bracket (``CableParams``):
    the clamp, at ``clamp`` [m] in {W} at the home pose and carried with the
    stage, must stay outside the circle of ``radius`` [m] about ``centre``
    [m, {W}] (``plant.disturbances.bracket_point``, the same construction)."""

    clamp: tuple[float, float]
    centre: tuple[float, float]
    radius: float = 1.0

    @classmethod
    def of(cls, cable: CableParams) -> Bracket:
        """The bracket of ``cable``'s geometry (its magnitudes do not matter:
        a plan keeps clear of it whether or not the cable pulls)."""
        ax, ay = cable.attach_home()
        c, s = math.cos(cable.bracket_angle), math.sin(cable.bracket_angle)
        p = np.array([c * ax - s * ay, s * ax + c * ay])  # the clamp at (0, 0, bracket_angle)
        tangent = np.array([-p[1], p[0]]) / math.hypot(*p)
        centre = p + math.copysign(1.0, cable.bracket_angle) * tangent
        return cls((ax, ay), (float(centre[0]), float(centre[1])), 1.0)

    def clearance(self, poses: np.ndarray) -> np.ndarray:
        """Distance [m] of the clamp from the bracket face at poses (3, ...)
        (negative: pressed into it)."""
        x, y, th = poses[0], poses[1], poses[2]
        c, s = np.cos(th), np.sin(th)
        ax, ay = self.clamp
        dx = x + c * ax - s * ay - self.centre[0]
        dy = y + s * ax + c * ay - self.centre[1]
        return np.hypot(dx, dy) - self.radius

    def clearance_jacobian(self, poses: np.ndarray) -> np.ndarray:
        """d ``clearance`` / d [x, y, theta]: shape (3, ...)."""
        x, y, th = poses[0], poses[1], poses[2]
        c, s = np.cos(th), np.sin(th)
        ax, ay = self.clamp
        dx = x + c * ax - s * ay - self.centre[0]
        dy = y + s * ax + c * ay - self.centre[1]
        n = np.hypot(dx, dy)
        nx, ny = dx / n, dy / n
        return np.array([nx, ny, nx * (-s * ax - c * ay) + ny * (c * ax - s * ay)])


NO_BRACKET = 1.0
"""The clearance [m] reported when no bracket is given (far beyond any bound)."""


def envelope_bounds(
    start: Pose,
    goal: Pose,
    lo: np.ndarray,
    hi: np.ndarray,
    theta_range: tuple[float, float],
    keep_clear: float,
    bracket: Bracket | None,
    bracket_clear: float,
    g: StageGeometry = GEOMETRY,
) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the bounded coordinates (``_bounded``: [x_Q, y_P, x_P^B,
    y_Q^B, theta, bracket clearance] [m, m, m, m, rad, m]) that a plan from
    ``start`` to ``goal`` keeps: each range ``keep_clear`` inside, theta in
    ``theta_range``, the clamp ``bracket_clear`` from the bracket (or half as
    far as it is at the goal, when that is nearer); each relaxed to where
    ``start`` is when it is outside."""
    v0 = _bounded(start.as_array()[None, :], g, bracket)[:, 0]
    at_goal = float(_bounded(goal.as_array()[None, :], g, bracket)[5, 0])
    near = min(bracket_clear, 0.5 * at_goal, at_goal)
    th_lo, th_hi = min(theta_range[0], goal.theta), max(theta_range[1], goal.theta)
    b_lo = np.concatenate([lo + keep_clear, [th_lo, near]])
    b_hi = np.concatenate([hi - keep_clear, [th_hi, math.inf]])
    return np.minimum(b_lo, v0), np.maximum(b_hi, v0)


def _bounded(nodes: np.ndarray, g: StageGeometry, bracket: Bracket | None) -> np.ndarray:
    """[x_Q, y_P, x_P^B, y_Q^B, theta, bracket clearance] at each pose of
    ``nodes`` (N x 3): 6 x N."""
    far = np.full(len(nodes), NO_BRACKET) if bracket is None else bracket.clearance(nodes.T)
    return np.vstack([limit_values(Pose(*nodes.T), g), nodes[:, 2], far])


def _bounded_jacobian(
    nodes: np.ndarray, sens: np.ndarray, g: StageGeometry, bracket: Bracket | None
) -> np.ndarray:
    """d ``_bounded`` / d moves at each node: 6 x N x 2k, from the node Jacobians
    ``sens`` (N x 3 x 2k), ``geometry.limit_value_jacobian`` and
    ``Bracket.clearance_jacobian``."""
    dv = np.einsum("lpn,npk->lnk", limit_value_jacobian(Pose(*nodes.T), g), sens)
    if bracket is None:
        db = np.zeros_like(sens[None, :, 2, :])
    else:
        db = np.einsum("pn,npk->nk", bracket.clearance_jacobian(nodes.T), sens)[None]
    return np.concatenate([dv, sens[None, :, 2, :], db])


def _nnls(a: np.ndarray, b: np.ndarray, maxiter: int) -> np.ndarray:
    """argmin ||a x - b|| over x >= 0: the active-set algorithm of Lawson and
    Hanson (Solving Least Squares Problems, 1974, ch. 23), as
    ``scipy.optimize.nnls`` has it; here so that a plan does not import
    scipy.optimize (0.6-1.9 s the first time)."""
    n = a.shape[1]
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    tol = 10 * np.finfo(float).eps * float(np.abs(a).sum(axis=0).max(initial=0.0)) * max(a.shape)
    w = a.T @ b
    for _ in range(maxiter):
        if passive.all() or float(np.max(w, where=~passive, initial=-np.inf)) <= tol:
            break
        passive[int(np.argmax(np.where(passive, -np.inf, w)))] = True
        while True:
            z = np.zeros(n)
            z[passive] = np.linalg.lstsq(a[:, passive], b, rcond=None)[0]
            if np.all(z[passive] > tol):
                break
            bad = passive & (z <= tol) & (x > z)
            if not bad.any():
                break
            alpha = float(np.min(x[bad] / (x[bad] - z[bad])))
            x = x + alpha * (z - x)
            passive &= x > tol
        x = z
        w = a.T @ (b - a @ x)
    return x


def _least_distance(g_mat: np.ndarray, h: np.ndarray) -> np.ndarray | None:
    """The smallest y (2-norm) with g_mat y >= h, or None if there is none:
    least-distance programming through one non-negative least squares
    (Lawson and Hanson, 1974, ch. 23)."""
    n = g_mat.shape[1]
    e = np.vstack([g_mat.T, h[None, :]])
    f = np.zeros(n + 1)
    f[-1] = 1.0
    u = _nnls(e, f, 3 * e.shape[1])
    r = e @ u - f
    if abs(r[-1]) < 1e-12:
        return None
    return -r[:n] / r[-1]


def plan_envelope(
    model: PassiveModel,
    start: Pose,
    goal: Pose,
    bounds: tuple[np.ndarray, np.ndarray],
    segments: int = 8,
    g: StageGeometry = GEOMETRY,
    warm: np.ndarray | None = None,
    phase: float = 0.0,
    iterations: int = 40,
    near: float = 5e-3,
    shortest: bool = True,
    bracket: Bracket | None = None,
    inside_step: float = 1.0,
    end_tolerance: float = 1e-9,
) -> np.ndarray:
    """Tip displacements (k x 2) [m] that take ``model`` from ``start`` to
    ``goal`` with every RK4 substep (one per 2 mm of tip travel) inside
    ``bounds`` (``envelope_bounds``) and the least sum of squared tip
    displacements: sequential least-distance programming from ``warm`` (or
    ``shooting``'s Gauss-Newton plan with starting loop ``phase``). Each step
    linearises the end pose (equalities) and every bound of every substep
    within ``near`` [m, theta at D_y] of its limit (inequalities) about the
    plan, solves for the least-norm plan that meets them (the equalities by
    their null space, the inequalities by ``_least_distance``) and moves
    towards it inside a trust region; then ``shooting_path._polish`` of the
    end pose on the 0.5 mm substeps. The caller checks the result (the bounds
    on those substeps, the miss). With ``inside_step`` < 1 the iterate takes
    that share of each step once it is inside the bounds; it stops inside
    them with its end within ``end_tolerance`` [m, weighted] of the goal, for
    the polish to close (replans: ``REPLAN_STEP``, ``REPLAN_TOLERANCE``)."""
    p0, target = start.as_array(), goal.as_array()
    if warm is None:
        warm, _, _ = _plan(model, start, goal, segments, g, 30, phase, 2e-3)
    moves = np.array(warm, float)
    k = moves.size
    scale = max(float(np.abs(moves).max()), 1e-7)  # [m]: the variables are moves / scale
    lo, hi = bounds
    unit = np.array([1.0, 1.0, 1.0, 1.0, g.d_y, 1.0]) / scale  # each bound row in units of scale
    w = _weights(g) / scale
    z = moves.ravel() / scale
    anchor, trust = (1.0, 0.2) if shortest else (0.0, 0.5)
    counts = _counts(moves)  # held while it iterates (a change would move the nodes)
    for i in range(iterations):
        moves = z.reshape(-1, 2) * scale
        if i % 10 == 9:  # the segments' lengths changed: count their substeps again
            counts = [max(a, b) for a, b in zip(counts, _counts(moves))]
        paths = _roll(model, p0, moves, counts, g)
        nodes = _nodes(paths)
        sens = _node_jacobians(model, paths, moves, g) * scale  # d pose / d z
        v = _bounded(nodes[1:], g, bracket)
        r_end = (nodes[-1] - target) * w
        over = np.maximum(v - hi[:, None], 0.0) + np.maximum(lo[:, None] - v, 0.0)
        inside = float(over.max()) < 1e-5
        if inside or i >= iterations // 2:
            anchor, trust = 0.0, 0.5  # shaped (or out of time): now only meet the end pose
        if float(np.linalg.norm(r_end)) < end_tolerance / scale and inside:
            break  # the polish puts the end on the goal; 10 um past a bound is inside the check
        jac_end = w[:, None] * sens[-1]
        jac_b = _bounded_jacobian(nodes[1:], sens[1:], g, bracket) * unit[:, None, None]  # 6 x N x k
        # Linearised: jac_end z' = jac_end z - r_end; lo <= v + jac_b (z' - z) <= hi.
        u_svd, sv, vt = np.linalg.svd(jac_end)
        rank = int((sv > sv[0] * 1e-10).sum())
        z_p = vt[:rank].T @ ((u_svd[:, :rank].T @ (jac_end @ z * anchor - r_end)) / sv[:rank]) + z * (
            1 - anchor
        )
        basis = vt[rank:].T  # k x (k - rank), orthonormal: z' = z_p + basis y
        s_lo = ((v - lo[:, None]) * unit[:, None]).ravel()  # slack [scale units], 5N
        s_hi = ((hi[:, None] - v) * unit[:, None]).ravel()
        jb = jac_b.reshape(-1, k)
        base = jb @ (z_p - z)  # change of each bound row at y = 0
        pick_lo, pick_hi = s_lo < near / scale, s_hi < near / scale
        g_mat = np.vstack([jb[pick_lo] @ basis, -jb[pick_hi] @ basis])
        h = np.concatenate([-s_lo[pick_lo] - base[pick_lo], -s_hi[pick_hi] + base[pick_hi]])
        y = _least_distance(g_mat, h) if len(h) else np.zeros(basis.shape[1])
        if y is None:
            break  # no plan meets the linearised bounds here
        step = z_p + basis @ y - z
        cap = trust * max(float(np.linalg.norm(z)), 1.0)
        norm = float(np.linalg.norm(step))
        z = z + (step * cap / norm if norm > cap else step) * (inside_step if inside else 1.0)
    moves, _ = _polish(model, p0, target, z.reshape(-1, 2) * scale, g)
    return moves


@dataclass(frozen=True)
class EnvelopeConfig(PathShootingConfig):
    """``PathShootingConfig`` and the envelope and tracking tunables (module doc: chosen defaults)."""

    theta_margin: float = math.radians(0.25)
    """How far past the start or the target angle a plan may turn theta [rad]."""
    bracket: bool = True
    """Keep the cable clamp clear of the PZT bracket (``Bracket``; the cable's
    default routing, ``CableParams``) whether or not a cable is modelled."""
    bracket_angle: float = math.radians(11.0)
    """theta [rad] at which the clamp meets the bracket with O at home (``CableParams.bracket_angle``)."""
    bracket_clear: float = 0.5e-3
    """Plans keep the clamp this far from the bracket face [m] (or half as far
    as the target is, when it is nearer)."""
    gain_range: tuple[float, float] = (0.5, 2.0)
    """The size of the learned bracket gain is held in this range (``_aim``)."""
    track_time: float = 0.25
    """Time constant [s] in which the feedback takes out a deviation from the plan."""
    replan_above: float = 10e-3
    """Replan only while more than this much tip travel is left [m] (nearer the
    end a replan needs a loop as large as the rest; the next round corrects)."""
    track_tolerance: float = 0.3e-3
    """Replan the rest of a move when the observed pose is this far from the
    predicted one [m, theta weighted by D_y]."""
    replans: int = 40
    """Replans at most per round (then the round's plan is moved to its end)."""
    plan_iterations: int = 40
    """Gauss-Newton projection steps per plan."""
    creep: bool = True
    """Learn the creep along the passive degree of freedom from dithers and use it
    in corrections (``controllers.creep``)."""
    creep_amplitude: float = 0.5e-3
    """Stroke of a dither [m] (one cycle: 1 mm of tip travel, 0.5 s at 2 mm/s)."""
    creep_cycles: int = 24
    """Dither cycles at most per correction; a larger creep is left to a loop."""
    creep_share: float = 0.85
    """A dither aims at this share of the creep needed, so that a rate a little
    off leaves the error on the side dithers correct (they creep one way only)."""
    creep_overshoot: float = 1.0
    """A loop against the creep aims past the goal along w by this share of the
    creep it is expected to cause (and one dither cycle), so that dithers finish."""
    creep_dead_band: float = 0.02e-6
    """Bracket errors under this are left alone by dithers [m]."""
    guide_ratio: float | None = dataclasses.field(default_factory=nominal_guide_ratio)
    """Plan with ``DissipationModel`` at this guide friction ratio (the prior
    before ``fit_guide_ratio`` has one: the nominal twin's, 0.048); None: with
    the model the loop gives (``--model``)."""
    fit_guide_ratio: bool = True
    """Fit the ratio on the way (``controllers.friction_fit``) and plan with it."""
    ramp_time: float = 0.05
    """Each move's tip velocity ramps up and down over this time [s]. A step
    from +2 to -2 mm/s within a tick asks 0.4 m/s^2 of the 0.142 kg stage,
    57 mN, near the stage-base friction at mu 0.05 (70 mN): five
    back-and-forths of 0.5 mm on both tips there creep the twin 5.8 um with
    steps and 0.12 um with 50 ms ramps (``tests/test_shooting_envelope.py``)."""
    backlash: bool = True
    """Take up each tip's lost motion when it reverses (``_enqueue``): the
    servo's compliance under the friction load, measured from the encoders."""
    backlash_min: float = 1e-6
    """Lost motion under this [m] is left to the rounds: measured with the
    cable (no preload) at +10 deg and the nominal friction, taking up the
    0.3 um measured there kept the last loops cycling +-0.1-1 um around the
    target for 60 s (a 0.3 um error of one tip is as large as the loops'
    own), where the rounds without it settled."""
    nudge_below: float = 2e-6
    """A correction round whose error is under this [m, theta weighted by D_y],
    and whose theta error would be within half ``tolerance`` once x and y are
    taken out to first order, is a nudge: for ``nudge_time`` the tips follow
    a feedback on each tick's estimate (``_nudge``: x and y towards the
    target, time constant ``nudge_tau``), which takes up the lost motion
    whatever it is (0: off)."""
    nudge_time: float = 4.0
    """How long a nudge lasts [s] before the rounds measure again."""
    nudge_tau: float = 0.3
    """Time constant of a nudge [s]: the per-tick noise of the estimate,
    0.36 um, moves the tips by 0.36 sqrt(period / (2 tau)) = 0.046 um."""
    nudge_take_up: float = 0.5
    """Share of a reversing tip's measured lost motion a nudge takes up first
    (``_start_nudge``; the measured values scatter by a factor of 2 or more)."""
    skew_above: float = 10e-6
    """A loop expected to creep at least this much along w [m] teaches the
    next round what its creep did in the plane (``_creep_skew``)."""
    creep_noise: float = 0.33e-6
    """Noise of a dither's measured creep [m]: the difference of two averaged
    poses (~0.05 um each, ``ShootingConfig.average_ticks``); rates within
    3 x this per travel count as zero."""

    def validate(self) -> EnvelopeConfig:
        super().validate()
        r = self.ramp_time
        if not (isinstance(r, (int, float)) and math.isfinite(r) and 0 <= r <= 1.0):
            raise ParameterError(f"shooting_envelope.ramp_time = {r!r} s must be 0 to 1")
        k = self.guide_ratio
        if k is not None and not (isinstance(k, (int, float)) and math.isfinite(k) and 0 <= k <= 10):
            raise ParameterError(f"shooting_envelope.guide_ratio = {k!r} must be none or 0 to 10")
        for name in ("replans", "plan_iterations", "creep_cycles"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ParameterError(f"shooting_envelope.{name} = {v!r} must be a whole number >= 0")
        if not (
            isinstance(self.bracket_angle, (int, float)) and 1e-3 <= abs(self.bracket_angle) <= math.pi / 4
        ):
            raise ParameterError(
                f"shooting_envelope.bracket_angle = {self.bracket_angle!r} rad must be 0.001 to pi/4 in size"
            )
        lo_g, hi_g = self.gain_range
        if not (math.isfinite(lo_g) and math.isfinite(hi_g) and 0 < lo_g <= 1 <= hi_g):
            raise ParameterError(
                f"shooting_envelope.gain_range = {self.gain_range} must hold 0 < lo <= 1 <= hi"
            )
        for name, hi in (
            ("theta_margin", math.radians(5.0)),
            ("bracket_clear", 10e-3),
            ("track_tolerance", 10e-3),
            ("track_time", 10.0),
            ("replan_above", 1.0),
            ("creep_amplitude", 5e-3),
            ("creep_overshoot", 2.0),
            ("creep_share", 1.0),
            ("creep_dead_band", 1e-3),
            ("creep_noise", 1e-3),
            ("backlash_min", 1e-3),
            ("nudge_time", 60.0),
            ("nudge_tau", 10.0),
            ("nudge_take_up", 1.0),
            ("skew_above", 1e-3),
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= hi):
                raise ParameterError(f"shooting_envelope.{name} = {v!r} must be in (0, {hi:g}]")
        n = self.nudge_below
        if not (isinstance(n, (int, float)) and math.isfinite(n) and 0 <= n <= 1e-3):
            raise ParameterError(f"shooting_envelope.nudge_below = {n!r} m must be 0 to 0.001")
        return self


def ramp_shape(n: int, ramp: int) -> np.ndarray:
    """n tick weights summing to n: 1 in the middle, linear over ``ramp`` ticks
    at each end (at most n / 2), so a move of n ticks starts and ends slowly
    and still moves exactly its displacement. ``ramp`` 0: all ones."""
    r = min(ramp, n // 2)
    if r <= 0:
        return np.ones(n)
    i = np.arange(n) + 0.5
    w = np.minimum(1.0, np.minimum(i, n - i) / r)
    return w * (n / float(w.sum()))


REPLAN_STEP = 0.8
"""The share of each least-distance step a replan takes once inside its bounds
(``plan_envelope``'s ``inside_step``). Measured on Exp 2's trial 0 (typical
guides), full steps alternated between two end residuals, e.g. 0.3 and 0.15
mm, as bounds entered and left the linearisation: each replan ran all 40 steps
and 4 of its 5 failed their check, the polish of the last 0.1 mm pressing the
clamp into the bracket (by 12-490 um). Of 29 replans of Exp 1-3 (nominal,
typical cable, mu 1.0; 3 trials each) 21 met the bracket's margin and the end
with full steps, all 29 with 0.8 (tests/test_shooting_envelope.py has one).
Taken by first plans as well, the paper suite settled 717/745 (pads4 9/20),
by replans alone 725/745 (each with the guide-ratio fit's one RK4 step;
722/745 before either), so only replans take it."""

REPLAN_TOLERANCE = 1e-5
"""[m, weighted] A replan stops once its end is this near the goal inside its
bounds: the polish closes 10 um without leaving the bracket's margin."""

REPLAN_PAUSE = 50
"""Ticks of the plan moved before a replan that failed its check is tried
again (0.5 s; measured on Exp 2, every tick's retry cost 40 failed plans,
5.2 s of wall in a 9 s move, and none passed)."""

BACKLASH_MOTION = 0.01e-6
"""A tip moving less than this in a move [m] keeps its direction (no reversal)."""

BACKLASH_LIMIT = 20e-6
"""The lost motion taken up is held below this [m] (3.2 um measured at mu 1.0)."""


def _travel(moves: np.ndarray) -> float:
    """Tip travel [m] of a plan of straight tip displacements (k x 2)."""
    return float(np.hypot(moves[:, 0], moves[:, 1]).sum())


class EnvelopeController(PathShootingController):
    """``PathShootingController`` with enveloped plans, tracked and replanned (module doc)."""

    config: EnvelopeConfig

    def __init__(self, config: EnvelopeConfig, context: Context):
        super().__init__(config, context)
        self.bracket = (
            Bracket.of(dataclasses.replace(CableParams(), bracket_angle=config.bracket_angle))
            if config.bracket
            else None
        )
        self.replanned = 0
        """Moves replanned on the way since ``reset``."""
        self._lo_hi = (self.bounds[0].tolist(), self.bounds[1].tolist())
        self.tip_backlash = np.full(2, math.nan)
        """Each tip's lost motion at a reversal [m] (x_Q, y_P), once measured."""
        self._sent = np.zeros(2)
        """The tip displacement commanded since the first estimate [m]."""
        self._tips0: np.ndarray | None = None
        self._last_dir = np.zeros(2)
        """Each tip's direction of motion in the last move that moved it (0: none yet)."""
        self._lag_after = {1.0: np.full(2, math.nan), -1.0: np.full(2, math.nan)}
        """Commanded minus encoder displacement at rest after moving each way [m]."""
        fit = config.fit_guide_ratio and config.guide_ratio is not None
        self.friction_fit = GuideFrictionFit(self.geometry) if fit else None
        """The guides' friction ratio fitted on the way (kept over moves: the same stage)."""
        if config.guide_ratio is not None:
            self.model = self._dissipation(config.guide_ratio)

    def describe(self) -> dict[str, Any]:
        ratio = self.model.guide_ratio if isinstance(self.model, DissipationModel) else math.nan
        bx, by = (float(b) for b in self.tip_backlash)
        return {
            **super().describe(),
            "replanned": self.replanned,
            "guide_ratio": ratio,
            "backlash_x_q_m": bx,
            "backlash_y_p_m": by,
        }

    def reset(self, target: Pose) -> None:
        super().reset(target)
        self.replanned = 0
        self._expected: list[np.ndarray] = []
        """Predicted pose before each tick of the plan, and at its end."""
        self._moves: list[np.ndarray] = []
        """The plan being moved: its tip displacements [m]."""
        self._shapes: list[np.ndarray] = []
        """Each of ``_moves``' share per tick (``_tick_plan``)."""
        self._goal: Pose | None = None
        self._envelope: tuple[float, float] | None = None
        """theta [rad] every plan of the move keeps to (``theta_envelope`` of the
        first plan's start and the target), or no further out than its start."""
        self._round_replans = 0
        self._retry_below = math.inf
        """Ticks left in the queue under which a failed replan is tried again."""
        self._track = False
        self._fallback = False
        self.creep = CreepModel(self.config.creep_noise)
        self._nudge_left = 0
        """Ticks of the nudge still to go (``nudge_below``)."""
        self._nudged = np.zeros(2)
        """The tip displacement the nudge has commanded [m]."""
        self._take_up = np.zeros(2)
        """The nudge's take-up velocities [m/s], sent for its first ``_take_ticks``."""
        self._take_ticks = 0
        self._loop_creep = 0.0
        """The creep the last round's loop was expected to cause [m along w] (0: none)."""
        self._creep_skew: np.ndarray | None = None
        """What a loop's creep does in the plane beside ``_creep_direction``, per
        unit of creep along w (x, y, D_y theta; learned from the loops' misses)."""
        self._dithered: tuple[int, float, float, float] | None = None
        """The last round's dither: pattern, w-coordinate before, creep expected
        from its first-order move, dither travel [m]."""

    def _dissipation(self, ratio: float) -> DissipationModel:
        return DissipationModel(self.geometry, guide_ratio=ratio, spin_radius=FrictionParams().spin_radius)

    def _fit_friction(self, pose: Pose) -> None:
        """Feed the fit a tick and plan with its ratio once it moved by 10 %
        (and 0.002) from the one planned with."""
        fit = self.friction_fit
        if fit is None:
            return
        fit.observe(pose, bool(self._queue))
        k = fit.ratio()
        now = self.model.guide_ratio if isinstance(self.model, DissipationModel) else None
        if k is not None and (now is None or abs(k - now) > 0.1 * now + 0.002):
            self.model = self._dissipation(k)

    def update(self, estimate: Estimate, t: float) -> np.ndarray:
        pose = estimate.pose
        if self._tips0 is None:
            self._tips0 = tips_from_pose(pose, self.geometry).as_array()
        self._fit_friction(pose)
        x, y, th = pose.x, pose.y, pose.theta
        clearance = self._clearance(x, y, th)
        if self._nudge_left > 0:
            return self._nudge(pose, clearance)
        if self._queue and clearance < self.config.stop_clear:  # shooting_path's guard
            self._queue.clear()
            self._last = None
            self.cut_short += 1
        expected = None
        if self._queue and self._goal is not None:
            expected = self._expected[len(self._expected) - 1 - len(self._queue)]
            s = self._scale
            dev = math.sqrt(
                (x - expected[0]) ** 2 + (y - expected[1]) ** 2 + ((th - expected[2]) * s[2]) ** 2
            )
            if (
                self._track
                and dev > self.config.track_tolerance
                and self._round_replans < self.config.replans
                and len(self._queue) <= self._retry_below
                and len(self._queue) * self.period * self.config.speed > self.config.replan_above
            ):
                self._replan(pose)
                expected = self._expected[0]
        u = ShootingController.update(self, estimate, t)  # the rounds (the guard is above)
        st = self._status
        self._status = PathShootingStatus(st.phase, st.e_x, st.e_y, st.e_theta, st.bracket_gain, clearance)
        if self._track or self._fallback:
            self._last = None  # a large or fallback round teaches no bracket gain
        if expected is not None and st.phase == MOVE and self._goal is not None and self._track:
            u = u + self._feedback(pose, expected)
        self._sent += u * self.period
        return u

    def _xy_move(self, pose: Pose, e0: float, e1: float) -> tuple[float, float, float]:
        """The tip displacement [m] that moves x and y by (e0, e1) to first
        order (the model's rate matrix at ``pose``, its x, y rows), and the
        theta change it makes [rad]; zeros where the rows are singular."""
        (a, b), (c, d), (g0, g1) = rate_matrix(self.model, pose, self.geometry).tolist()
        det = a * d - b * c
        if det == 0.0:
            return 0.0, 0.0, 0.0
        du0, du1 = (d * e0 - b * e1) / det, (a * e1 - c * e0) / det
        return du0, du1, g0 * du0 + g1 * du1

    def _start_nudge(self, du0: float, du1: float) -> None:
        """Begin a nudge (``nudge_below``) whose first-order tip move is (du0,
        du1) [m] (``_xy_move``): a tip that has to reverse first
        takes up ``nudge_take_up`` of its measured lost motion over 0.1 s
        (half: the readings scatter by a factor of two, and a take-up short
        of the lost motion does not move the tip; the feedback does the rest)."""
        cfg = self.config
        turn = np.sign([du0, du1])
        lost = np.where(np.isfinite(self.tip_backlash), self.tip_backlash, 0.0)
        take = np.where((turn != 0) & (turn == -self._last_dir), turn * cfg.nudge_take_up * lost, 0.0)
        self._take_ticks = max(1, round(0.1 / self.period))
        self._take_up = take / (self._take_ticks * self.period)
        self._nudge_left = max(1, round(cfg.nudge_time / self.period))
        self._nudged = np.zeros(2)
        self._last = None
        self._goal = None
        self._track = False

    def _nudge(self, pose: Pose, clearance: float) -> np.ndarray:
        """One tick of a nudge: the tip velocities that take this tick's x and y
        error out in ``nudge_tau`` (``_xy_move``; theta is left to the rounds:
        a nudge starts only when what it leaves of theta is within half the
        tolerance), after the take-up (``_start_nudge``); at its end each tip
        that moved keeps the direction it moved."""
        cfg = self.config
        self._nudge_left -= 1
        du0, du1, _ = self._xy_move(pose, self._target[0] - pose.x, self._target[1] - pose.y)
        u = self._capped(du0 / cfg.nudge_tau, du1 / cfg.nudge_tau)
        if self._take_ticks > 0:
            self._take_ticks -= 1
            u = u + self._take_up
        if clearance < cfg.stop_clear:
            u = np.zeros(2)
        d = u * self.period
        self._nudged += d
        self._sent += d
        if self._nudge_left == 0:
            turn = np.sign(self._nudged) * (np.abs(self._nudged) > BACKLASH_MOTION)
            self._last_dir = np.where(turn != 0, turn, self._last_dir)
        e = self._target - pose.as_array()
        self._status = PathShootingStatus(MOVE, e[0], e[1], e[2], self.bracket_gain, clearance)
        return u

    def _clearance(self, x: float, y: float, th: float) -> float:
        """``path_clearance`` of one pose, its smallest entry [m], in floats
        (``geometry.limit_value_jacobian``: x_Q = x - Y_O tan, y_P = y - X_O tan,
        x_P^B = X_O / cos, y_Q^B = Y_O / cos with X_O = x - D_x, Y_O = D_y - y)."""
        g = self.geometry
        big_x, big_y = x - g.d_x, g.d_y - y
        c, t = math.cos(th), math.tan(th)
        lo, hi = self._lo_hi
        v = (x - big_y * t, y - big_x * t, big_x / c, big_y / c)
        return min(min(vi - li, hi_i - vi) for vi, li, hi_i in zip(v, lo, hi))

    def _feedback(self, pose: Pose, expected: np.ndarray) -> np.ndarray:
        """Tip velocities [m/s] that take the first-order part of (expected -
        observed pose) out in ``track_time``: least squares through the model's
        rate matrix F (x, y and theta weighted by D_y; the 2 x 2 normal
        equations), at most half the plan speed."""
        f = rate_matrix(self.model, pose, self.geometry).tolist()
        dy = self.geometry.d_y
        (a0, b0), (a1, b1), (a2, b2) = f
        a2, b2 = a2 * dy, b2 * dy
        e0, e1, e2 = expected[0] - pose.x, expected[1] - pose.y, (expected[2] - pose.theta) * dy
        m00, m01, m11 = a0 * a0 + a1 * a1 + a2 * a2, a0 * b0 + a1 * b1 + a2 * b2, b0 * b0 + b1 * b1 + b2 * b2
        r0, r1 = a0 * e0 + a1 * e1 + a2 * e2, b0 * e0 + b1 * e1 + b2 * e2
        det = m00 * m11 - m01 * m01
        if not det > 0:
            return np.zeros(2)
        k = 1.0 / (det * self.config.track_time)
        return self._capped((m11 * r0 - m01 * r1) * k, (m00 * r1 - m01 * r0) * k)

    def _capped(self, u0: float, u1: float) -> np.ndarray:
        """Tip velocities (u0, u1) [m/s] scaled down to at most half the plan speed."""
        cap = 0.5 * min(self.config.speed, self.max_speed)
        norm = math.hypot(u0, u1)
        scale = cap / norm if norm > cap else 1.0
        return np.array([u0 * scale, u1 * scale])

    # -- creep (controllers.creep) -----------------------------------------------------------

    def _correction(self, mean: Pose, err: np.ndarray) -> np.ndarray | None:
        """A correction round (error under ``optimise_above``) with the creep
        learned: first a dither of each pattern to measure it, then along w
        a dither of the pattern that creeps the needed way (with the
        first-order move in front), else a loop whose aim allows for the creep
        it will cause. Large rounds, and every round with ``creep`` off: the
        plan for the aimed goal (``shooting``)."""
        cfg, w, scale = self.config, self._bracket, self._scale
        self._measure_backlash(mean)
        s_now = float(w @ (mean.as_array() * scale))
        if self._dithered is not None:
            done, s0, expected, travel = self._dithered
            self.creep.learn(done, s_now - s0 - expected, travel)
            self._dithered = None
        if self._loop_creep != 0.0:  # what the last loop's creep did in the plane
            e = err * scale
            seen = -(e - float(w @ e) * w) / self._loop_creep
            skew = seen if self._creep_skew is None else 0.5 * (self._creep_skew + seen)
            self._creep_skew = skew * min(1.0, 1.0 / max(float(np.linalg.norm(skew)), 1e-300))
            self._loop_creep = 0.0
        size = float(np.linalg.norm(err * scale))
        if size < cfg.nudge_below:
            du0, du1, turned = self._xy_move(mean, float(err[0]), float(err[1]))
            if abs(float(err[2]) - turned) < 0.5 * cfg.tolerance[1]:
                self._start_nudge(du0, du1)
                return None  # stand still this tick; the nudge moves from the next
        if not cfg.creep or size >= cfg.optimise_above:
            return super()._correction(mean, err)
        unknown = self.creep.unknown()
        if unknown is not None:  # measure the creep of that pattern
            for amplitude in (cfg.creep_amplitude, 0.5 * cfg.creep_amplitude, 0.25 * cfg.creep_amplitude):
                moves = self._dither(mean, unknown, s_now, np.zeros((0, 2)), amplitude, 1)
                if moves is not None:
                    return moves
            self.creep.skip(unknown)  # every stroke of it leaves a range: not here
            return super()._correction(mean, err)
        beta = float(w @ (err * scale))
        creep_dir = self._creep_direction(mean)
        # The first-order move leaves along w what the creep is to do, and takes
        # out in the plane what the creep will do there.
        first = self._first_order(mean, err - beta * creep_dir)
        need = beta - self.creep.predict(first)
        k = self.creep.best(need) if abs(need) > cfg.creep_dead_band else None
        shake: tuple[int, float, int] | None = None  # pattern, amplitude, cycles
        if k is not None:
            per_cycle = 2.0 * cfg.creep_amplitude * abs(float(self.creep.significant()[k]))
            goal = cfg.creep_share * abs(need)
            cycles = math.ceil(goal / per_cycle)
            if cycles <= cfg.creep_cycles:
                shake = (k, cfg.creep_amplitude * goal / (cycles * per_cycle), cycles)
        aim = self._aim(err)  # learns the bracket gain from the last loop
        moves = self._feasible_plan(mean, Pose(*(mean.as_array() + aim)), float(np.linalg.norm(aim * scale)))
        creep = self.creep.predict(moves) if moves is not None else 0.0
        if shake is not None:
            # The dither, unless the loop is shorter and creeps little beside its aim.
            intended = abs(float(w @ (aim * scale)))
            shaken = _travel(first) + 2.0 * shake[1] * shake[2]
            if moves is None or abs(creep) > 0.25 * intended or shaken <= _travel(moves):
                shaking = self._dither(mean, shake[0], s_now, first, shake[1], shake[2])
                if shaking is not None:
                    return shaking
        if creep != 0.0 and moves is not None:
            # Aim so that loop + creep end past the goal along w, by a share of
            # the creep and a dither cycle, where a dither can bring it back.
            back = self.creep.best(-beta)
            past = 0.0
            if back is not None:
                cycle = 2.0 * cfg.creep_amplitude * abs(float(self.creep.significant()[back]))
                past = math.copysign(cfg.creep_overshoot * abs(creep) + cycle, beta)
            loop_dir = creep_dir + (0.0 if self._creep_skew is None else self._creep_skew / scale)
            model = err + past * w / scale - creep * loop_dir  # what the model's loop must do
            b_m = float(w @ (model * scale))
            tried = model + (b_m / self.bracket_gain - b_m) * w / scale
            again = self._feasible_plan(
                mean, Pose(*(mean.as_array() + tried)), float(np.linalg.norm(tried * scale))
            )
            if again is not None:
                moves, aim = again, tried
                creep = self.creep.predict(moves)
        # The next round learns the loop's gain from what the creep did not do,
        # unless the creep is not small beside what the loop aimed at.
        intended = abs(float(w @ (aim * scale)))
        learn = moves is not None and abs(creep) < 0.25 * intended
        self._last = (err - creep * creep_dir, aim) if learn else None
        self._loop_creep = creep if moves is not None and abs(creep) >= cfg.skew_above else 0.0
        return moves

    def _creep_direction(self, pose: Pose) -> np.ndarray:
        """The passive direction at ``pose`` (tips fixed: the null space of
        d [x_Q, y_P] / d pose, ``geometry.limit_value_jacobian``), unweighted,
        scaled to 1 along w: the pose change of a creep of 1 along w [m, m, rad]."""
        jac = limit_value_jacobian(pose, self.geometry)[:2]
        n = np.cross(jac[0], jac[1])
        return n / float(self._bracket @ (n * self._scale))

    def _first_order(self, mean: Pose, err: np.ndarray) -> np.ndarray:
        """One straight tip displacement (1 x 2) [m]: least squares through the
        model's rate matrix at ``mean`` (x, y, theta weighted by D_y); a model
        whose G_theta depends on the tips' direction (``DissipationModel``) is
        taken again at the direction found, twice."""
        u = None
        for _ in range(3 if isinstance(self.model, DissipationModel) else 1):
            f = rate_matrix(self.model, mean, self.geometry, u) * self._scale[:, None]
            d = np.linalg.lstsq(f, err * self._scale, rcond=None)[0]
            u = (float(d[0]), float(d[1])) if float(np.hypot(*d)) > 0 else None
        return d.reshape(1, 2)

    def _dither(
        self, mean: Pose, k: int, s_now: float, first: np.ndarray, amplitude: float, cycles: int
    ) -> np.ndarray | None:
        """``first`` then ``cycles`` strokes of pattern ``k`` from ``mean``;
        remembered, so that the next round learns its creep. Teaches no bracket
        gain, not tracked. None if a substep of its roll-out comes nearer a range
        end than ``limit_margin`` (or than the start is). The bracket is not
        checked: refusing dithers within half ``bracket_clear`` of it cost 22
        of 745 trials of the paper suite (cable 4x without preload 15/25, was
        25/25)."""
        moves = np.concatenate([first, dither(PATTERNS[k], amplitude, cycles)])
        p0 = mean.as_array()
        if self._range_clearance(p0, _nodes(_paths(self.model, p0, moves, self.geometry))) is None:
            return None
        self._dithered = (k, s_now, self.creep.predict(first), 2.0 * amplitude * cycles)
        self._last = None
        self._goal = None
        self._track = False
        self._fallback = False
        return moves

    def _aim(self, err: np.ndarray) -> np.ndarray:
        """``ShootingController._aim`` with the size of the learned bracket gain
        held in ``gain_range`` (its sign kept: with dry guide friction the twin
        can answer a loop with the opposite sign, ``docs/controller.md``).
        Measured with the cable on, the gain learned from rounds near its
        noise (0.07 mm corrections on [150 um, -80 um, 4 deg]) ran 0.84, 0.46,
        0.22, and the next aim, divided by it, was several times the error."""
        aim = super()._aim(err)
        lo, hi = self.config.gain_range
        size = abs(self.bracket_gain)
        if lo <= size <= hi:
            return aim
        self.bracket_gain = math.copysign(min(max(size, lo), hi), self.bracket_gain)
        w = self._bracket
        beta = float(w @ (err * self._scale))
        wanted = beta / self.bracket_gain if abs(beta) > self.config.bracket_dead_band else 0.0
        return err + (wanted - beta) * w / self._scale

    # -- planning ---------------------------------------------------------------------------

    def _bounds(self, start: Pose, goal: Pose) -> tuple[np.ndarray, np.ndarray]:
        """``envelope_bounds`` from ``start``: theta within the round's envelope
        (set by its first plan: between where the round started and its goal)."""
        lo, hi = self.bounds
        env = self._envelope or theta_envelope(start.theta, goal.theta, self.config.theta_margin)
        cfg = self.config
        return envelope_bounds(
            start, goal, lo, hi, env, cfg.keep_clear, self.bracket, cfg.bracket_clear, self.geometry
        )

    def _range_clearance(self, p0: np.ndarray, nodes: np.ndarray) -> np.ndarray | None:
        """The least clearance of each range over ``nodes`` (n x 3) [m], if every
        pose is ``limit_margin`` inside every range or no nearer its end than
        ``p0`` is; else None."""
        lo, hi, g = *self.bounds, self.geometry
        need = np.minimum(self.config.limit_margin, path_clearance(p0, lo, hi, g))
        clearance = path_clearance(nodes.T, lo, hi, g).min(axis=1)
        return clearance if np.all(clearance >= need - 1e-9) else None

    def _check(self, start: Pose, goal: Pose, moves: np.ndarray, error: float) -> PathPlan | None:
        """The plan of ``moves`` if every 0.5 mm substep of its roll-out is
        ``limit_margin`` inside every range (or no nearer than the start), theta
        within twice ``theta_margin`` of [start, goal] (the planner aims at
        once: its substeps are 2 mm apart), and its end misses by < 1 nm or 5 %
        of ``error``."""
        g = self.geometry
        p0 = start.as_array()
        nodes = _nodes(_paths(self.model, p0, moves, g))
        miss = float(np.linalg.norm((nodes[-1] - goal.as_array()) * _weights(g)))
        if not (math.isfinite(miss) and miss <= max(1e-9, 0.05 * error)):
            return None
        clearance = self._range_clearance(p0, nodes)
        if clearance is None:
            return None
        env = self._envelope or theta_envelope(start.theta, goal.theta, self.config.theta_margin)
        slack = self.config.theta_margin
        th = nodes[:, 2]
        th_lo, th_hi = min(env[0], start.theta, goal.theta), max(env[1], start.theta, goal.theta)
        if th.min() < th_lo - slack or th.max() > th_hi + slack:
            return None
        if self.bracket is not None:
            near = self.bracket.clearance(np.array([p0, goal.as_array()]).T)
            need_b = min(
                0.5 * self.config.bracket_clear, 0.25 * float(near[1]), float(near[1]), float(near[0])
            )
            if float(self.bracket.clearance(nodes.T).min()) < need_b - 1e-9:
                return None
        travel = float(np.linalg.norm(moves, axis=1).sum())
        return PathPlan(moves, miss, travel, clearance, optimised=False)

    def _feasible_plan(self, start: Pose, goal: Pose, error: float) -> np.ndarray | None:
        """A plan that passes ``_check``: for a correction under
        ``optimise_above`` shooting's own plan (over its six starting loops), else
        (or when none passes) ``plan_envelope``'s shortest plan from shooting's
        plan at each of ``starts`` starting loops, the first that passes.
        (Tried and not kept: a failing correction projected into the bounds
        with the least change; Exp 2 then timed out at 120 s, where this
        settles in 42 s.)"""
        cfg, g = self.config, self.geometry
        if self._envelope is None:  # the move's first plan: from where the stage starts
            self._envelope = theta_envelope(start.theta, goal.theta, cfg.theta_margin)
        best: PathPlan | None = None
        if error < cfg.optimise_above:
            for phase in np.linspace(0.0, 2 * math.pi, 6, endpoint=False):
                moves, _ = plan_moves(self.model, start, goal, cfg.fine_segments, g, phase=phase)
                best = self._check(start, goal, moves, error)
                if best is not None:
                    break
        if best is None:
            bounds = self._bounds(start, goal)
            for phase in np.linspace(0.0, 2 * math.pi, cfg.starts, endpoint=False):
                moves = plan_envelope(
                    self.model,
                    start,
                    goal,
                    bounds,
                    cfg.segments,
                    g,
                    phase=float(phase),
                    iterations=cfg.plan_iterations,
                    bracket=self.bracket,
                )
                best = self._check(start, goal, moves, error)
                if best is not None:
                    break
        self._goal = None
        self._fallback = False
        if best is None and self.target is not None and goal != self.target:
            # The goal aimed past the target along the bracket direction (the
            # learned bracket gain) has no plan: plan for the target itself and
            # learn the gain again.
            self.bracket_gain = 1.0
            err = float(np.linalg.norm((self.target.as_array() - start.as_array()) * self._scale))
            fallback = self._feasible_plan(start, self.target, err)
            self._fallback = True
            return fallback
        if best is None:
            return None
        self.plans.append(best)
        self._goal = goal
        self._round_replans = 0
        self._retry_below = math.inf
        # Track (feedback and replans) only the large plans: a correction's loop
        # is answered by the twin with its own bracket gain, which the next
        # round learns; feedback would fight it.
        self._track = error >= cfg.optimise_above
        self._arm(start, best.moves)
        return best.moves

    # -- tracking -----------------------------------------------------------------------------

    def _tick_plan(self, moves: np.ndarray) -> list[np.ndarray]:
        """Each move's share per tick (``ramp_shape``: n weights summing to n,
        ramped over ``ramp_time`` at each end), at <= the plan speed per tip."""
        v = min(self.config.speed, self.max_speed)
        ramp = round(self.config.ramp_time / self.period)
        return [ramp_shape(self._ticks_of(d, v) + ramp, ramp) for d in moves]

    def _enqueue(self, moves: np.ndarray) -> None:
        """Queue the tick velocities of ``moves``, each ramped up and down
        (``_tick_plan``). Untracked rounds (corrections, dithers) first take up
        the lost motion of each tip that reverses, alone (``tip_backlash``)."""
        take_up = self.config.backlash and not self._track
        for d in moves:
            turn = np.sign(d) * (np.abs(d) > BACKLASH_MOTION)
            reversing = (
                (turn != 0) & (turn == -self._last_dir) & (self.tip_backlash >= self.config.backlash_min)
            )
            if take_up and reversing.any():
                pre = np.where(reversing, turn * self.tip_backlash, 0.0)
                self._queue_move(pre)
            self._queue_move(d)
            self._last_dir = np.where(turn != 0, turn, self._last_dir)

    def _queue_move(self, d: np.ndarray) -> None:
        (shape,) = self._tick_plan(d[None, :])
        self._queue.extend(np.outer(shape, d / (len(shape) * self.period)))

    def _measure_backlash(self, mean: Pose) -> None:
        """At rest (a round's averaged pose): commanded minus encoder
        displacement of each tip, kept by the direction it last moved; the
        lost motion is the difference between the two directions' (the
        servo's deflection under the friction load flips at a reversal:
        measured at mu 1.0, 3.2 um of x_Q; at mu 0.15, 0.5 um)."""
        if self._tips0 is None:
            return
        lag = self._sent - (tips_from_pose(mean, self.geometry).as_array() - self._tips0)
        for j in range(2):
            if self._last_dir[j] != 0:
                self._lag_after[float(self._last_dir[j])][j] = lag[j]
        b = self._lag_after[1.0] - self._lag_after[-1.0]
        self.tip_backlash = np.where(np.isfinite(b), np.clip(b, 0.0, BACKLASH_LIMIT), math.nan)

    def _arm(self, start: Pose, moves: np.ndarray) -> None:
        """Remember the plan and the pose the model predicts before each of its
        ticks (at the share of each move done, linear between the 0.5 mm
        substeps of its roll-out)."""
        shapes = self._tick_plan(moves)
        paths = _paths(self.model, start.as_array(), moves, self.geometry)
        expected = []
        for path, shape in zip(paths, shapes, strict=True):
            n = len(shape)
            at = (np.cumsum(shape) - shape) / n * (len(path) - 1)
            idx = np.arange(len(path))
            expected.append(np.column_stack([np.interp(at, idx, path[:, j]) for j in range(3)]))
        self._expected = list(np.concatenate([*expected, paths[-1][-1:]]))
        self._moves, self._shapes = list(moves), shapes

    def _remaining(self) -> np.ndarray:
        """The tip displacements of the plan not yet sent [m], split so that there
        are at least ``segments`` of them (a split move follows the same path)."""
        left = len(self._queue)
        rest: list[np.ndarray] = []
        for d, shape in zip(reversed(self._moves), reversed(self._shapes)):
            if left <= 0:
                break
            k = min(len(shape), left)
            rest.insert(0, d * (float(shape[len(shape) - k :].sum()) / len(shape)))
            left -= k
        while len(rest) < self.config.segments:
            i = int(np.argmax([np.abs(d).max() for d in rest]))
            rest[i : i + 1] = [rest[i] / 2, rest[i] / 2]
        return np.array(rest)

    def _replan(self, pose: Pose) -> None:
        """Replan the rest of the move from the observed ``pose``, warm-started
        from the unmoved rest; keep moving the old plan if no replan passes."""
        assert self._goal is not None
        self._round_replans += 1
        goal = self._goal
        warm = self._remaining()
        error = float(np.linalg.norm((goal.as_array() - pose.as_array()) * self._scale))
        moves = plan_envelope(
            self.model,
            pose,
            goal,
            self._bounds(pose, goal),
            len(warm),
            self.geometry,
            warm=warm,
            iterations=self.config.plan_iterations,
            shortest=False,
            bracket=self.bracket,
            inside_step=REPLAN_STEP,
            end_tolerance=REPLAN_TOLERANCE,
        )
        plan = self._check(pose, goal, moves, error)
        if plan is None:  # not again for REPLAN_PAUSE ticks (each try costs a plan)
            self._retry_below = len(self._queue) - REPLAN_PAUSE
            return
        self._retry_below = math.inf
        self.replanned += 1
        self._last = None  # this round teaches no bracket gain
        self._queue.clear()
        self._enqueue(plan.moves)
        self._arm(pose, plan.moves)


def _build(config: EnvelopeConfig, context: Context) -> EnvelopeController:
    return EnvelopeController(config, context)


ENTRY = Entry(
    "shooting_envelope",
    "iterative shooting (not the paper's) with theta kept between start and target and every "
    "range kept along each plan, replanned on the estimate as the stage drifts",
    EnvelopeConfig,
    PathShootingStatus,
    _build,
)
