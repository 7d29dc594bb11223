"""Iterative shooting within the ranges along the whole path (not the paper's).

``shooting`` keeps the poses 2 mm clear of the PZT and guide ends only
between its constant-ratio tip moves, and knows nothing of the fiber-optic
sensor: its Exp 3 plan takes y_Q^B to 36.17 mm on its own model, 0.7 mm into
the range where the sensor's 16-bit ADC saturates (y_Q^B < 36.85 mm), and
beyond about 20 deg its plans leave a range between their ends. This
controller measures, plans and moves the same way (it is a
``ShootingController``) but plans differently:

* **Every RK4 substep of the roll-out** (``shooting._paths``: one per 0.5 mm
  of tip travel) keeps x_Q, y_P (PZT strokes), x_P^B, y_Q^B (guide travel)
  and y_Q^B (the fiber sensor's range, ``Context.fiber_range``) ``keep_clear``
  inside their ranges (``path_bounds``), or no closer than where the plan
  starts when it starts nearer.
* **Cost: tip travel.** Among the plans that end exactly on the target (the
  model's end pose), it minimises sum_k |d_k|, the length of the path of the
  tip point (x_Q, y_P), i.e. the time to move the plan when both tips keep a
  constant speed along it. Solved with SLSQP (``scipy.optimize``) from the
  Gauss-Newton plan of ``shooting`` (its least-norm plan, several starting
  loops), with analytic Jacobians (``shooting._node_jacobians`` chained with
  ``geometry.limit_value_jacobian``); the range constraints are the smallest
  clearance of each segment per range end, on one RK4 substep per 2 mm of
  tip travel while it optimises (``SOLVE_TRAVEL``; the counts held during a
  solve, solved again if they grew); a final
  Gauss-Newton polish puts the model's end pose on the goal to 1e-13 m. Of
  the plans over the starting loops that pass the check (every substep of
  ``_paths`` ``limit_margin`` inside, miss as ``shooting``), the shortest is
  moved.
* **Corrections below ``optimise_above`` (1 mm)** move the shooting
  controller's own plan (its six starting loops, 6 segments) whenever every
  substep of it passes the same check, and are optimised only when none
  does. Measured on the default twin from [1689.3 um, -1276.9 um,
  4.1044 deg] to [1601.0 um, -1391.7 um, 4 deg] (a 0.14 mm, 0.1 deg
  correction): the shooting plans settled in 4 rounds (8.6-12.4 s, bracket
  gain learned 0.95-1.4), the least-travel loops, as long but shaped
  differently, were answered along the bracket direction with 0.25-0.5 of
  the model's motion and ran 20 rounds into the 100 s limit (8 segments) or
  took 20-31 rounds (6 segments). Far from the limits the cost is not worth
  a plan the twin follows less well.
* **Guard while moving.** The twin does not follow the model exactly (dry
  friction on the guides): if the observed pose comes within ``stop_clear``
  of a range end during a move, the rest of the plan is dropped and the next
  round plans from where the stage stopped (that round teaches no bracket gain).

Chosen defaults (beyond ``ShootingConfig``'s): 8 segments for optimised
plans (6 reach +-25 deg on the model, 8 also +-27.5 deg with about 30 % less
tip travel); keep_clear 2 mm (the loop stops at 0.5 mm, the plan's own
check is 1 mm); stop_clear 0.75 mm; 3 starting loops; 150 SLSQP
iterations; optimise_above 1 mm (the corrections that failed above were
0.1-0.3 mm; first plans are millimetres and degrees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from stage_twin.geometry import Pose, limit_value_jacobian, limit_values
from stage_twin.kinematics import PassiveModel, integrate_path
from stage_twin.params import GEOMETRY, ParameterError, StageGeometry
from stage_twin.sensing.observer import Estimate

from .base import Context, Entry
from .shooting import (
    ShootingConfig,
    ShootingController,
    ShootingStatus,
    _node_jacobians,
    _nodes,
    _paths,
    _plan,
    _pose_jacobians,
    _weights,
    plan_moves,
)

__all__ = [
    "ENTRY",
    "RANGE_NAMES",
    "PathPlan",
    "PathShootingConfig",
    "PathShootingController",
    "PathShootingStatus",
    "path_bounds",
    "path_clearance",
    "plan_path",
]

RANGE_NAMES = ("PZT1 x_Q", "PZT2 y_P", "carriage x_P^B", "carriage y_Q^B (guide and fiber sensor)")
"""The four bounded coordinates of ``geometry.limit_values``, in that order."""

SOLVE_TRAVEL = 2e-3
"""Tip travel per RK4 substep while the planner optimises [m] (the roll-out,
``shooting._paths``, takes one per 0.5 mm; the plan is checked on those). At
2 mm the limit coordinates between two nodes bulge by ~0.01 mm at most, far
inside the 1 mm between ``keep_clear`` and ``limit_margin``, at a quarter of
the cost."""


def path_bounds(
    g: StageGeometry = GEOMETRY, fiber_range: tuple[float, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) [m] of [x_Q, y_P, x_P^B, y_Q^B]: the PZT strokes, the guide
    travel, and for y_Q^B also the range the fiber-optic sensor reads."""
    lo = np.array([g.pzt_range[0], g.pzt_range[0], g.guide_travel[0], g.guide_travel[0]])
    hi = np.array([g.pzt_range[1], g.pzt_range[1], g.guide_travel[1], g.guide_travel[1]])
    if fiber_range is not None:
        lo[3], hi[3] = max(lo[3], fiber_range[0]), min(hi[3], fiber_range[1])
    return lo, hi


def path_clearance(
    poses: np.ndarray, lo: np.ndarray, hi: np.ndarray, g: StageGeometry = GEOMETRY
) -> np.ndarray:
    """How far [m] inside (lo, hi) each bounded coordinate is at poses (3, ...):
    shape (4, ...), negative outside."""
    v = limit_values(Pose(*poses), g)
    shape = (4,) + (1,) * (v.ndim - 1)
    return np.minimum(v - lo.reshape(shape), hi.reshape(shape) - v)


@dataclass(frozen=True)
class PathPlan:
    """A plan of ``plan_path`` (SI)."""

    moves: np.ndarray
    """Tip displacements (segments x 2) [m]."""
    miss: float
    """|model end pose - goal| [m, theta weighted by D_y]."""
    travel: float
    """Tip travel sum_k |d_k| [m] (the cost)."""
    clearance: np.ndarray
    """Smallest clearance of x_Q, y_P, x_P^B, y_Q^B over every RK4 substep of
    ``shooting._paths`` (start included) [m], (4,)."""
    optimised: bool
    """SLSQP ended with success (else the plan is the Gauss-Newton start, polished)."""

    @property
    def duration(self) -> float:
        """Sum over segments of the larger tip displacement [m]: divided by a tip
        speed, the time the plan takes."""
        return float(np.abs(self.moves).max(axis=1).sum())


def _travel(z: np.ndarray, eps: float) -> tuple[float, np.ndarray]:
    """sum_k sqrt(|z_k|^2 + eps^2) and its gradient (z: segments x 2, flattened)."""
    d = z.reshape(-1, 2)
    n = np.sqrt((d**2).sum(axis=1) + eps**2)
    return float(n.sum()), (d / n[:, None]).ravel()


def _roll(model: PassiveModel, p0: np.ndarray, moves: np.ndarray, counts: list[int], g: StageGeometry):
    """``shooting._paths`` at given substep counts."""
    paths, pose = [], p0
    for d, n in zip(moves, counts):
        paths.append(integrate_path(model, pose, d, 1.0, n, g))
        pose = paths[-1][-1]
    return paths


def _counts(moves: np.ndarray) -> list[int]:
    """Substeps per move while optimising: one per ``SOLVE_TRAVEL``, at least 2."""
    return [max(2, math.ceil(float(np.max(np.abs(d))) / SOLVE_TRAVEL)) for d in moves]


def _polish(
    model: PassiveModel, p0: np.ndarray, goal: np.ndarray, moves: np.ndarray, g: StageGeometry
) -> tuple[np.ndarray, float]:
    """Least-norm Gauss-Newton steps on the end pose alone (the substep counts of
    ``_paths``): the model's end pose onto the goal; returns moves and miss."""
    w = _weights(g)
    miss = math.inf
    for _ in range(8):
        paths = _paths(model, p0, moves, g)
        r = (paths[-1][-1] - goal) * w
        miss = float(np.linalg.norm(r))
        if miss < 1e-13:
            break
        jac = w[:, None] * _pose_jacobians(model, paths, moves, g)[-1]
        moves = moves - (np.linalg.pinv(jac) @ r).reshape(moves.shape)
    return moves, miss


class _Problem:
    """The constraints of ``plan_path`` at fixed substep counts, in the solver's
    variables z = moves / scale: the end pose (equalities, [m, D_y rad] / scale)
    and, per segment and range end, the smallest slack over the segment's
    substeps (inequalities, [mm]), with their Jacobians; one roll-out per z."""

    def __init__(
        self,
        model: PassiveModel,
        p0: np.ndarray,
        goal: np.ndarray,
        counts: list[int],
        scale: float,
        lo: np.ndarray,
        hi: np.ndarray,
        g: StageGeometry,
    ):
        self.model, self.p0, self.goal, self.counts, self.scale = model, p0, goal, counts, scale
        self.lo, self.hi, self.g, self.w = lo, hi, g, _weights(g)
        self.segment = np.repeat(np.arange(len(counts)), counts)  # of each node after the start
        self._key: bytes | None = None

    def _state(self, z: np.ndarray) -> None:
        if z.tobytes() == self._key:
            return
        moves = z.reshape(-1, 2) * self.scale
        paths = _roll(self.model, self.p0, moves, self.counts, self.g)
        self.nodes, self.sens = _nodes(paths), _node_jacobians(self.model, paths, moves, self.g)
        after = Pose(*self.nodes[1:].T)
        v = limit_values(after, self.g)  # 4 x N
        slack = np.concatenate([v - self.lo[:, None], self.hi[:, None] - v]) * 1e3  # 8 x N [mm]
        dv = np.einsum("lpn,npk->lnk", limit_value_jacobian(after, self.g), self.sens[1:])
        dv = np.concatenate([dv, -dv]) * (1e3 * self.scale)  # 8 x N x 2S
        k = len(self.counts)
        self._slack, self._slack_jac = np.empty((8, k)), np.empty((8, k, 2 * k))
        rows = np.arange(8)
        for i in range(k):
            idx = np.flatnonzero(self.segment == i)
            at = idx[np.argmin(slack[:, idx], axis=1)]
            self._slack[:, i], self._slack_jac[:, i] = slack[rows, at], dv[rows, at]
        self._key = z.tobytes()

    def ends(self, z: np.ndarray) -> np.ndarray:
        self._state(z)
        return (self.nodes[-1] - self.goal) * self.w / self.scale

    def ends_jac(self, z: np.ndarray) -> np.ndarray:
        self._state(z)
        return self.w[:, None] * self.sens[-1]

    def slack(self, z: np.ndarray) -> np.ndarray:
        self._state(z)
        return self._slack.ravel()

    def slack_jac(self, z: np.ndarray) -> np.ndarray:
        self._state(z)
        return self._slack_jac.reshape(-1, 2 * len(self.counts))


def plan_path(
    model: PassiveModel,
    start: Pose,
    target: Pose,
    segments: int = 8,
    g: StageGeometry = GEOMETRY,
    fiber_range: tuple[float, float] | None = None,
    keep_clear: float = 2e-3,
    phase: float = 0.0,
    iterations: int = 150,
) -> PathPlan:
    """Tip displacements (segments x 2) [m] that take ``model`` from ``start``
    to ``target`` with the least tip travel, every RK4 substep of the roll-out
    ``keep_clear`` [m] inside the ``path_bounds`` (or no closer than at the
    start). ``phase`` turns the starting loop of the Gauss-Newton plan
    (another local solution). Module doc: how."""
    p0, goal = start.as_array(), target.as_array()
    lo, hi = path_bounds(g, fiber_range)
    # Each bound with its margin, relaxed to where the start is when it is nearer.
    v0 = limit_values(start, g)
    lo_in, hi_in = np.minimum(lo + keep_clear, v0), np.maximum(hi - keep_clear, v0)
    warm, _, _ = _plan(model, start, target, segments, g, 30, phase, keep_clear)
    scale = max(float(np.abs(warm).max()), 1e-7)  # [m]: the solver's variables are moves / scale
    optimised, moves = False, warm
    from scipy.optimize import minimize  # here, not at import: scipy.optimize takes 0.6 s to load

    for _ in range(3):  # the substep counts are held during a solve; solve again if they grew
        counts = _counts(moves)
        problem = _Problem(model, p0, goal, counts, scale, lo_in, hi_in, g)
        res = minimize(
            _travel,
            moves.ravel() / scale,
            args=(1e-3,),
            jac=True,
            method="SLSQP",
            constraints=[
                {"type": "eq", "fun": problem.ends, "jac": problem.ends_jac},
                {"type": "ineq", "fun": problem.slack, "jac": problem.slack_jac},
            ],
            options={"maxiter": iterations, "ftol": 1e-5},
        )
        if not (res.success and np.all(np.isfinite(res.x))):
            break  # keep the last solution (or the Gauss-Newton start)
        optimised, moves = True, res.x.reshape(segments, 2) * scale
        if all(n <= c for n, c in zip(_counts(moves), counts)):
            break
    moves, miss = _polish(model, p0, goal, moves, g)
    nodes = _nodes(_paths(model, p0, moves, g))
    return PathPlan(
        moves=moves,
        miss=miss,
        travel=float(np.linalg.norm(moves, axis=1).sum()),
        clearance=path_clearance(nodes.T, lo, hi, g).min(axis=1),
        optimised=optimised,
    )


@dataclass(frozen=True)
class PathShootingConfig(ShootingConfig):
    """``ShootingConfig`` and the whole-path planner's tunables (module doc: chosen defaults)."""

    segments: int = 8
    keep_clear: float = 2e-3
    """The plan keeps every substep this far inside every range [m] (or no closer than at its start)."""
    stop_clear: float = 0.75e-3
    """A move is cut short when the observed pose comes this close to a range end [m]."""
    starts: int = 3
    """Starting loops (phases) tried per plan; the shortest plan that passes is moved."""
    iterations: int = 150
    """SLSQP iterations per plan."""
    optimise_above: float = 1e-3
    """Corrections smaller than this [m, theta weighted by D_y] move the shooting
    controller's plan when it stays inside the ranges (module doc: why)."""
    fine_segments: int = 6
    """Segments of those plans (``ShootingConfig``'s default)."""

    def validate(self) -> PathShootingConfig:
        super().validate()
        for name in ("starts", "iterations", "fine_segments"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ParameterError(f"shooting_path.{name} = {v!r} must be a whole number >= 1")
        for name in ("keep_clear", "stop_clear", "optimise_above"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"shooting_path.{name} = {v!r} must be a finite number >= 0")
        if not self.stop_clear <= self.limit_margin <= self.keep_clear:
            raise ParameterError(
                f"shooting_path: stop_clear = {self.stop_clear} <= limit_margin = {self.limit_margin} "
                f"<= keep_clear = {self.keep_clear} [m] must hold"
            )
        return self


@dataclass(frozen=True)
class PathShootingStatus(ShootingStatus):
    """``ShootingStatus`` and the observed pose's clearance to the nearest range end."""

    clearance: float = 0.0
    """Smallest distance of x_Q, y_P, x_P^B, y_Q^B at the observed pose to a range end [m]."""

    UNITS: ClassVar[dict[str, str]] = {**ShootingStatus.UNITS, "clearance": "m"}


class PathShootingController(ShootingController):
    """``ShootingController`` with whole-path plans of least tip travel and a guard (module doc)."""

    config: PathShootingConfig

    def __init__(self, config: PathShootingConfig, context: Context):
        super().__init__(config, context)
        self.bounds = path_bounds(context.geometry, context.fiber_range)
        self.fiber_range = context.fiber_range
        self.cut_short = 0
        """Moves cut short by the guard since ``reset``."""
        self.plans: list[PathPlan] = []
        """Every plan moved since ``reset``."""
        self._status = PathShootingStatus(self._status.phase)

    @property
    def status(self) -> PathShootingStatus:
        return self._status  # type: ignore[return-value]

    def describe(self) -> dict[str, Any]:
        first = self.plans[0] if self.plans else None
        return {
            **super().describe(),
            "plans": len(self.plans),
            "cut_short": self.cut_short,
            "first_plan_travel_m": first.travel if first else math.nan,
            "first_plan_clearance_m": float(first.clearance.min()) if first else math.nan,
        }

    def reset(self, target: Pose) -> None:
        super().reset(target)
        self.cut_short = 0
        self.plans = []

    def update(self, estimate: Estimate, t: float) -> np.ndarray:
        lo, hi = self.bounds
        clearance = float(path_clearance(estimate.pose.as_array(), lo, hi, self.geometry).min())
        if self._queue and clearance < self.config.stop_clear:
            self._queue.clear()  # stop here; the next round plans from where the stage is
            self._last = None
            self.cut_short += 1
        u = super().update(estimate, t)
        self._status = PathShootingStatus(**vars(super().status), clearance=clearance)
        return u

    def _feasible_plan(self, start: Pose, goal: Pose, error: float) -> np.ndarray | None:
        """A plan whose every substep is ``limit_margin`` inside every range (or
        no closer than at the start) and whose model end pose misses by less
        than 1 nm or 5 % of ``error`` [m]: for a correction under
        ``optimise_above`` the shooting controller's plan when it passes (over
        its six starting loops), else the plan of least tip travel over
        ``starts`` starting loops (module doc)."""
        lo, hi = self.bounds
        need = np.minimum(self.config.limit_margin, path_clearance(start.as_array(), lo, hi, self.geometry))

        def passes(plan: PathPlan) -> bool:
            return plan.miss <= max(1e-9, 0.05 * error) and bool(np.all(plan.clearance >= need - 1e-9))

        best: PathPlan | None = None
        if error < self.config.optimise_above:
            for phase in np.linspace(0.0, 2 * math.pi, 6, endpoint=False):
                moves, miss = plan_moves(
                    self.model, start, goal, self.config.fine_segments, self.geometry, phase=phase
                )
                nodes = _nodes(_paths(self.model, start.as_array(), moves, self.geometry))
                clearance = path_clearance(nodes.T, lo, hi, self.geometry).min(axis=1)
                travel = float(np.linalg.norm(moves, axis=1).sum())
                plan = PathPlan(moves, miss, travel, clearance, optimised=False)
                if passes(plan):
                    best = plan
                    break
        if best is None:
            for phase in np.linspace(0.0, 2 * math.pi, self.config.starts, endpoint=False):
                plan = plan_path(
                    self.model,
                    start,
                    goal,
                    self.config.segments,
                    self.geometry,
                    self.fiber_range,
                    self.config.keep_clear,
                    float(phase),
                    self.config.iterations,
                )
                if passes(plan) and (best is None or plan.travel < best.travel):
                    best = plan
        if best is None:
            return None
        self.plans.append(best)
        return best.moves


def _build(config: PathShootingConfig, context: Context) -> PathShootingController:
    return PathShootingController(config, context)


ENTRY = Entry(
    "shooting_path",
    "iterative shooting (not the paper's) with every substep of each plan inside the PZT, guide "
    "and fiber-sensor ranges, least tip travel",
    PathShootingConfig,
    PathShootingStatus,
    _build,
)
