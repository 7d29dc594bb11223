"""Iterative shooting: a point-to-point controller that is not the paper's.

Why it exists: the paper's three steps (``sliding_mode``) cannot end exactly
on a target that needs a rotation. With x, y and theta to place and two
inputs, one combination of the three errors is invariant to first order
near the target (a Lie-bracket direction, ``docs/controller.md``); the
paper's step 3 only has first-order corrections, so the stage stops where
they balance. Moving along a bracket needs a loop of the tips, which this
controller plans.

How: stand still for ``average_ticks`` ticks and average the observed pose
(Table I). If it is outside ``tolerance``, plan ``segments`` constant tip
displacements d_k that take the controller's kinematic model (Eq. 5 with
the model's G_theta) from that pose exactly to the target with little tip
travel: Gauss-Newton on the three end-pose equations, each step the
least-norm solution of the linearised equations (theta weighted by D_y).
Move the plan at ``speed`` and plan again. A round leaves only the error
that the model did not predict, so on a plant close to the model the error
shrinks by the mismatch factor every round.

Along the bracket direction the twin with dry guide friction can answer a
loop of the tips with the opposite sign to the model (``docs/controller.md``),
which would make the rounds diverge. So each round also measures the bracket
gain (plant / model along that direction) and the next round aims at the
bracket error divided by it; bracket errors under ``bracket_dead_band`` are
left alone, because the loop they need costs more first-order error than
they are worth.

Chosen defaults: 6 segments (enough for one loop of the tips); tip speed
2 mm/s (1/10 of the PZT limit, so the twin's servos follow closely);
0.5 s of averaging per round far from the target, 2.5 s within 1 um (the
per-tick noise of the observed pose, 0.36 um / 4.4e-4 deg, averages to
~0.02 um);
tolerance 0.07 um / 7e-4 deg, inside the loop's settle band (0.1 um / 1e-3
deg) by the noise of the average.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from stage_twin.geometry import Pose, limit_excess
from stage_twin.kinematics import (
    PassiveModel,
    integrate_path,
    pose_difference_steps,
    rate_matrix,
    rk4_step_jacobians,
)
from stage_twin.params import GEOMETRY, ParameterError, StageGeometry
from stage_twin.sensing.observer import Estimate

from .base import Context, Entry, Status

__all__ = ["ENTRY", "ShootingConfig", "ShootingController", "ShootingStatus", "plan_moves", "roll_out"]

MEASURE, MOVE = 1, 2
"""The controller's phases, reported as ``ShootingStatus.phase``."""


def _segment(model: PassiveModel, pose: np.ndarray, d: np.ndarray, g: StageGeometry) -> np.ndarray:
    """Poses ((n + 1) x 3) along a move of the tips by d = [dx_Q, dy_P] [m] at a
    constant ratio: RK4, n = one substep per 0.5 mm of tip travel, at least 2."""
    n = max(2, math.ceil(float(np.max(np.abs(d))) / 0.5e-3))
    return integrate_path(model, pose, d, 1.0, n, g)


def _paths(model: PassiveModel, start: np.ndarray, moves: np.ndarray, g: StageGeometry) -> list[np.ndarray]:
    """``_segment`` for each move in turn, from ``start``."""
    paths, pose = [], np.asarray(start, float)
    for d in moves:
        paths.append(_segment(model, pose, d, g))
        pose = paths[-1][-1]
    return paths


def roll_out(
    model: PassiveModel, start: np.ndarray, moves: np.ndarray, g: StageGeometry = GEOMETRY
) -> list[np.ndarray]:
    """Poses [x, y, theta] at the start and after each tip displacement in ``moves`` (k x 2)."""
    return [np.asarray(start, float)] + [path[-1] for path in _paths(model, start, moves, g)]


def _node_jacobians(
    model: PassiveModel, paths: list[np.ndarray], moves: np.ndarray, g: StageGeometry
) -> np.ndarray:
    """d pose / d moves ((N + 1) x 3 x 2k) at the start and after each of the N
    RK4 substeps of the ``_paths`` of ``moves`` (the nodes in the order of
    ``_nodes``): the chain rule over the substeps, whose Jacobians come from one
    batched ``rk4_step_jacobians``."""
    counts = [len(path) - 1 for path in paths]
    seg = np.repeat(np.arange(len(moves)), counts)
    steps = rk4_step_jacobians(
        model, np.concatenate([path[:-1] for path in paths]).T, moves[seg].T, 1.0 / np.array(counts)[seg], g
    )
    sens = np.zeros((len(seg) + 1, 3, moves.size))
    z = sens[0]
    by_pose, by_move = list(steps[:, :, :3]), list(steps[:, :, 3:])
    for i, k in enumerate(seg):  # d pose / d moves after each substep
        z = by_pose[i] @ z
        z[:, 2 * k : 2 * k + 2] += by_move[i]
        sens[i + 1] = z
    return sens


def _nodes(paths: list[np.ndarray]) -> np.ndarray:
    """Every pose of the ``_paths`` once, start first (N + 1) x 3: the nodes of
    ``_node_jacobians``."""
    return np.concatenate([paths[0][:1], *(path[1:] for path in paths)])


def _pose_jacobians(
    model: PassiveModel, paths: list[np.ndarray], moves: np.ndarray, g: StageGeometry
) -> np.ndarray:
    """d pose / d moves ((k + 1) x 3 x 2k) at the start and after each move, for
    the ``_paths`` of ``moves`` (``_node_jacobians`` at the segment ends)."""
    ends = np.cumsum([0] + [len(path) - 1 for path in paths])
    return _node_jacobians(model, paths, moves, g)[ends]


def _weights(g: StageGeometry) -> np.ndarray:
    """Pose error weights: [m, m, theta times D_y]."""
    return np.array([1.0, 1.0, g.d_y])


def _residual(paths: list[np.ndarray], goal: np.ndarray, keep_clear: float, g: StageGeometry) -> np.ndarray:
    """What the plan of these ``_paths`` misses: (end pose - goal) weighted by
    ``_weights``, then the ``limit_excess`` (margin ``keep_clear``) after each move."""
    ends = np.array([path[-1] for path in paths]).T  # 3 x k
    excess = limit_excess(Pose(*ends), g, keep_clear).T  # k x 4
    return np.concatenate([(ends[:, -1] - goal) * _weights(g), excess.ravel()])


def _jacobian(
    model: PassiveModel, paths: list[np.ndarray], moves: np.ndarray, keep_clear: float, g: StageGeometry
) -> np.ndarray:
    """d ``_residual`` / d moves: ``_pose_jacobians``, and for the limit excess
    d excess / d pose by central differences (``pose_difference_steps``; the
    excess is piecewise linear in smooth functions of the pose)."""
    sens = _pose_jacobians(model, paths, moves, g)
    step, bumps = pose_difference_steps(g)
    ends = np.array([path[-1] for path in paths]).T  # 3 x k
    bumped = limit_excess(Pose(*(ends[:, :, None] + bumps[:, None])), g, keep_clear)  # 4 x k x 6
    slope = ((bumped[:, :, :3] - bumped[:, :, 3:]) / (2 * step)).transpose(1, 0, 2)  # k x 4 x 3
    return np.concatenate([_weights(g)[:, None] * sens[-1], (slope @ sens[1:]).reshape(-1, moves.size)])


def plan_moves(
    model: PassiveModel,
    start: Pose,
    target: Pose,
    segments: int = 6,
    g: StageGeometry = GEOMETRY,
    iterations: int = 30,
    phase: float = 0.0,
    keep_clear: float = 2e-3,
) -> tuple[np.ndarray, float]:
    """Tip displacements (segments x 2) [m] that take ``model`` from ``start``
    to ``target``; returns them and the end-pose miss [m, theta weighted by
    D_y]. Starts from the straight first-order move plus a small loop sized
    for the bracket part of the error, then Gauss-Newton with least-norm
    steps, so the plan stays close to that short start. Where a pose between
    moves comes within ``keep_clear`` [m] of a PZT or guide end, the excess is
    one more residual. ``phase`` turns the loop (another local solution)."""
    moves, miss, _ = _plan(model, start, target, segments, g, iterations, phase, keep_clear)
    return moves, miss


def _plan(
    model: PassiveModel,
    start: Pose,
    target: Pose,
    segments: int,
    g: StageGeometry,
    iterations: int,
    phase: float,
    keep_clear: float,
) -> tuple[np.ndarray, float, int]:
    """``plan_moves``, also returning how many Gauss-Newton steps it took
    (for ``benchmarks/planner.py``)."""
    p0, goal = start.as_array(), target.as_array()
    moves = np.zeros((segments, 2))
    paths = _paths(model, p0, moves, g)
    r, jac = _residual(paths, goal, keep_clear, g), _jacobian(model, paths, moves, keep_clear, g)
    flat = -np.linalg.pinv(jac[:3]) @ r[:3]  # first order: one straight move, split
    # A loop of the tips moves the stage along the bracket direction w by ~size^2 / D_y.
    w = np.cross(jac[:3, 0], jac[:3, 1])
    beta = abs(float(w @ r[:3])) / float(np.linalg.norm(w))
    size = math.sqrt(beta * g.d_y) + 1e-3 * math.sqrt(float(np.linalg.norm(r[:3])) * g.d_y)
    ring = 2 * math.pi * np.arange(segments) / segments + phase
    flat += 0.3 * size * np.column_stack([np.cos(ring), np.sin(ring)]).ravel()
    steps = 0
    for _ in range(iterations):  # Gauss-Newton, least-norm steps, in a trust region
        moves = flat.reshape(segments, 2)
        paths = _paths(model, p0, moves, g)
        r = _residual(paths, goal, keep_clear, g)
        if np.linalg.norm(r) < 1e-13:
            break
        steps += 1
        step = -np.linalg.pinv(_jacobian(model, paths, moves, keep_clear, g)) @ r
        cap = 0.5 * max(float(np.linalg.norm(flat)), size, 1e-7)  # [m]
        norm = float(np.linalg.norm(step))
        flat = flat + (step * cap / norm if norm > cap else step)
    else:  # out of iterations: r is for the plan before the last step
        r = _residual(_paths(model, p0, flat.reshape(segments, 2), g), goal, keep_clear, g)
    return flat.reshape(segments, 2), float(np.linalg.norm(r[:3])), steps


@dataclass(frozen=True)
class ShootingConfig:
    """Tunables of the shooting controller (module doc: chosen defaults)."""

    segments: int = 6
    """Constant tip displacements per plan."""
    speed: float = 2e-3
    """Tip speed while a plan is moved [m/s] (clipped to the PZT limit)."""
    average_ticks: int = 50
    """Readings averaged before a plan while the error is large."""
    fine_ticks: int = 250
    """Readings averaged when the error is within ``fine_below``: the noise of
    the mean is then ~0.02 um, and a run loop whose settle test needs 2 s of
    stillness sees the stage still for 2.5 s before the next move."""
    fine_below: float = 1e-6
    """[m, theta weighted by D_y]"""
    tolerance: tuple[float, float] = (0.07e-6, math.radians(7e-4))
    """Done when the averaged |e_x|, |e_y| < [0] [m] and |e_theta| < [1] [rad]."""
    limit_margin: float = 1e-3
    """Plans keep the PZTs and carriages this far from their ends [m]."""
    bracket_dead_band: float = 0.1e-6
    """Bracket components of the error below this [m] are left alone."""
    adapt_above: float = 0.2e-6
    """Learn the bracket gain only from rounds that aimed at least this far
    along the bracket direction [m] (below, sensor noise dominates)."""

    def validate(self) -> ShootingConfig:
        for name in ("segments", "average_ticks", "fine_ticks"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ParameterError(f"shooting.{name} = {v!r} must be a whole number >= 1")
        if self.segments < 2:
            raise ParameterError(f"shooting.segments = {self.segments} must be >= 2 (a loop of the tips)")
        for name in ("speed", "fine_below", "limit_margin", "bracket_dead_band", "adapt_above"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"shooting.{name} = {v!r} must be a finite number >= 0")
        if not self.speed > 0:
            raise ParameterError(f"shooting.speed = {self.speed} m/s must be > 0")
        if not all(math.isfinite(v) and v > 0 for v in self.tolerance):
            raise ParameterError(f"shooting.tolerance = {self.tolerance} must be two numbers > 0")
        return self


@dataclass(frozen=True)
class ShootingStatus(Status):
    """``phase`` 1 measure, 2 move; the observed error and the learned bracket gain."""

    e_x: float = 0.0
    """target - observed x [m]."""
    e_y: float = 0.0
    """target - observed y [m]."""
    e_theta: float = 0.0
    """target - observed theta [rad]."""
    bracket_gain: float = 1.0
    """Plant / model response along the bracket direction, learned each round."""

    UNITS: ClassVar[dict[str, str]] = {"e_x": "m", "e_y": "m", "e_theta": "rad", "bracket_gain": ""}
    PHASES: ClassVar[dict[int, str]] = {MEASURE: "measure", MOVE: "move"}


class ShootingController:
    """Plan, move, measure, plan again (module doc)."""

    def __init__(self, config: ShootingConfig, context: Context):
        self.config = config.validate()
        self.model, self.geometry = context.model, context.geometry
        self.max_speed, self.period = context.max_speed, context.period
        self.target: Pose | None = None
        self.bracket_gain = 1.0
        self._status = ShootingStatus(MEASURE)

    @property
    def status(self) -> ShootingStatus:
        return self._status

    def describe(self) -> dict[str, Any]:
        return {"bracket_gain": self.bracket_gain}

    def reset(self, target: Pose) -> None:
        self.target = target
        self._queue: deque[np.ndarray] = deque()  # tip velocities still to send [m/s]
        cfg = self.config
        self._readings = np.empty((max(cfg.average_ticks, cfg.fine_ticks), 3))
        """The poses observed since the last plan, the first ``_n_readings`` rows."""
        self._n_readings = 0
        self._target = target.as_array()
        self.bracket_gain = 1.0
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self._scale = np.array([1.0, 1.0, self.geometry.d_y])
        # Unit normal (x, y, D_y theta) of the plane of first-order motions at the target.
        f = rate_matrix(self.model, target, self.geometry) * self._scale[:, None]
        w = np.cross(f[:, 0], f[:, 1])
        self._bracket = w / np.linalg.norm(w)

    def update(self, estimate: Estimate, t: float) -> np.ndarray:
        if self.target is None:
            raise RuntimeError("controller.reset(target) must be called before update")
        pose = estimate.pose
        e = self._target - pose.as_array()
        phase = MOVE if self._queue else MEASURE
        self._status = ShootingStatus(phase, e[0], e[1], e[2], self.bracket_gain)
        if self._queue:
            return self._queue.popleft()
        n = self._n_readings = self._n_readings + 1
        self._readings[n - 1] = (pose.x, pose.y, pose.theta)
        if n < self.config.average_ticks:
            return np.zeros(2)
        mean = Pose(*(np.add.reduce(self._readings[:n], axis=0) / n))
        err = self._target - mean.as_array()
        if n < self.config.fine_ticks and np.linalg.norm(err * self._scale) < self.config.fine_below:
            return np.zeros(2)  # close: average longer before deciding
        self._n_readings = 0
        tol = self.config.tolerance
        if abs(err[0]) < tol[0] and abs(err[1]) < tol[0] and abs(err[2]) < tol[1]:
            return np.zeros(2)
        moves = self._correction(mean, err)
        if moves is None:
            return np.zeros(2)  # no plan within the limits: stand still (the loop times out)
        self._enqueue(moves)
        return self._queue.popleft()

    def _enqueue(self, moves: np.ndarray) -> None:
        """Queue the tick velocities of ``moves``: whole ticks at <= the speed
        per move, so each move is exact."""
        v = min(self.config.speed, self.max_speed)
        for d in moves:
            n = self._ticks_of(d, v)
            self._queue.extend([d / (n * self.period)] * n)

    def _ticks_of(self, d: np.ndarray, v: float) -> int:
        """Whole ticks for tip displacement ``d`` [m] with no tip faster than ``v`` [m/s]."""
        return max(1, math.ceil(float(np.max(np.abs(d))) / (v * self.period)))

    def _correction(self, mean: Pose, err: np.ndarray) -> np.ndarray | None:
        """This round's tip displacements from the averaged pose ``mean`` with
        error ``err`` (target - mean), or None: the plan for the aimed goal
        (``_aim``), remembered so that the next round learns the bracket gain."""
        aim = self._aim(err)
        moves = self._feasible_plan(
            mean, Pose(*(mean.as_array() + aim)), float(np.linalg.norm(aim * self._scale))
        )
        self._last = (err, aim) if moves is not None else None
        return moves

    def _aim(self, err: np.ndarray) -> np.ndarray:
        """The correction to plan for: ``err``, with its bracket component
        divided by the gain the last round showed (module doc)."""
        w = self._bracket
        if self._last is not None:
            before, aimed = self._last
            intended = float(w @ (aimed * self._scale))
            achieved = float(w @ ((before - err) * self._scale))
            if abs(intended) > self.config.adapt_above:
                gain = achieved / intended
                sign = 1.0 if gain >= 0 else -1.0
                gain = sign * min(max(abs(gain), 0.2), 5.0)
                if sign * self.bracket_gain > 0:  # same sign: halfway, in log scale
                    gain = sign * math.sqrt(abs(gain * self.bracket_gain))
                self.bracket_gain = gain
        beta = float(w @ (err * self._scale))
        # Below the dead band a loop costs more error than it removes: first order only.
        wanted = beta / self.bracket_gain if abs(beta) > self.config.bracket_dead_band else 0.0
        return err + (wanted - beta) * w / self._scale

    def _feasible_plan(self, start: Pose, goal: Pose, error: float) -> np.ndarray | None:
        """The first plan, over a few starting loops, that keeps to the limits and
        whose model end pose misses by less than 1 nm or 5 % of ``error`` [m]
        (the next round plans for the rest)."""
        for phase in np.linspace(0.0, 2 * math.pi, 6, endpoint=False):
            moves, miss = plan_moves(
                self.model, start, goal, self.config.segments, self.geometry, phase=phase
            )
            if miss > max(1e-9, 0.05 * error):
                continue
            poses = roll_out(self.model, start.as_array(), moves, self.geometry)
            if not any(limit_excess(Pose(*p), self.geometry, self.config.limit_margin).any() for p in poses):
                return moves
        return None


def _build(config: ShootingConfig, context: Context) -> ShootingController:
    return ShootingController(config, context)


ENTRY = Entry(
    "shooting",
    "iterative shooting (not the paper's): plans tip loops on the kinematic model, learns the bracket gain",
    ShootingConfig,
    ShootingStatus,
    _build,
)
