"""The enveloped, tracked shooting controller (``shooting_envelope``): its
bracket geometry, its least-distance planner, the envelope its plans keep,
and (slow) closed-loop moves with the fiber cable and its bracket on."""

import ast
import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stage_twin.controllers import registry
from stage_twin.controllers import shooting_envelope as se
from stage_twin.controllers.base import Context
from stage_twin.controllers.shooting import _nodes, _paths, plan_moves
from stage_twin.controllers.shooting_path import path_bounds, path_clearance
from stage_twin.geometry import Pose, tips_from_pose
from stage_twin.kinematics import DissipationModel, PhysicalModel
from stage_twin.loop import MoveConfig, run_move
from stage_twin.params import GEOMETRY as G
from stage_twin.params import CableParams, FrictionParams, ParameterError, TwinParams
from stage_twin.plant.disturbances import BRACKET_RADIUS, bracket_point
from stage_twin.sensing.sensors import Sensors

MODEL = PhysicalModel()
FIBER = Sensors().fiber_range()
SOURCE = Path(se.__file__)


def _controller(**config) -> se.EnvelopeController:
    context = Context(MODEL, G, 20e-3, 0.01, FIBER)
    return se.EnvelopeController(se.EnvelopeConfig(**config), context)


def test_registered_and_imports_neither_mujoco_nor_the_plant():
    assert "shooting_envelope" in registry.names()
    entry = registry.entry("shooting_envelope")
    assert entry.config_type is se.EnvelopeConfig
    imported = set()
    for node in ast.walk(ast.parse(SOURCE.read_text())):
        if isinstance(node, ast.Import):
            imported |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
    assert not any("mujoco" in m or "plant" in m for m in imported), imported
    code = "import sys, stage_twin.controllers.shooting_envelope; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_bracket_is_the_twins():
    """The same centre as ``plant.disturbances.bracket_point``, the clamp on the
    face at (0, 0, bracket_angle), outside it below that angle and pressed in
    beyond it; for both signs of the angle."""
    for angle in (math.radians(11.0), math.radians(-8.0)):
        cable = dataclasses.replace(CableParams.typical(), bracket_angle=angle)
        b = se.Bracket.of(cable)
        assert np.allclose(b.centre, bracket_point(cable), atol=1e-12)
        assert b.radius == BRACKET_RADIUS
        at = b.clearance(np.array([0.0, 0.0, angle]))
        assert abs(at) < 1e-9
        assert b.clearance(np.array([0.0, 0.0, 0.9 * angle])) > 0
        assert b.clearance(np.array([0.0, 0.0, 1.1 * angle])) < 0


def test_bracket_clearance_jacobian_equals_central_differences():
    b = se.Bracket.of(CableParams())
    rng = np.random.default_rng(3)
    poses = np.array([rng.uniform(-5e-3, 5e-3, 20), rng.uniform(-5e-3, 5e-3, 20), rng.uniform(-0.2, 0.2, 20)])
    h = np.array([1e-7, 1e-7, 1e-6])
    fd = np.array(
        [
            (b.clearance(poses + h[i] * e[:, None]) - b.clearance(poses - h[i] * e[:, None])) / (2 * h[i])
            for i, e in enumerate(np.eye(3))
        ]
    )
    assert np.abs(b.clearance_jacobian(poses) - fd).max() < 1e-6


def test_nnls_and_least_distance():
    """``_nnls`` reaches scipy's residual; ``_least_distance`` returns a point
    that meets every constraint, no longer than scipy's SLSQP finds, and None
    for constraints that contradict each other."""
    from scipy.optimize import minimize, nnls

    rng = np.random.default_rng(0)
    for _ in range(50):
        m, n = int(rng.integers(3, 18)), int(rng.integers(2, 80))
        a, b = rng.normal(size=(m, n)), rng.normal(size=m)
        x = se._nnls(a, b, 3 * n)
        assert np.all(x >= 0)
        assert np.linalg.norm(a @ x - b) <= np.linalg.norm(a @ nnls(a, b)[0] - b) + 1e-10
    for _ in range(20):
        g_mat = rng.normal(size=(12, 5))
        h = g_mat @ rng.normal(size=5) - rng.uniform(0, 1, 12)  # feasible by construction
        y = se._least_distance(g_mat, h)
        assert y is not None and np.all(g_mat @ y >= h - 1e-9)
        ref = minimize(
            lambda v: v @ v,
            np.zeros(5),
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": lambda v, g_mat=g_mat, h=h: g_mat @ v - h}],
        )
        assert np.linalg.norm(y) <= np.linalg.norm(ref.x) + 1e-6
    assert se._least_distance(np.array([[1.0], [-1.0]]), np.array([1.0, 1.0])) is None  # y >= 1 and y <= -1


@pytest.mark.parametrize("target", [(100, 100, 10), (100, 100, -10), (-700, 400, 7.5)])
def test_plans_keep_the_envelope_the_ranges_and_the_bracket(target):
    """From home the planner's plan ends on the target (model) with theta
    inside [min, max] of start and target widened by twice the margin at
    every 0.5 mm substep, every range 1 mm inside and the clamp clear of the
    bracket; shooting's plan for +10 deg swings past the target angle."""
    c = _controller()
    start, goal = Pose(0.0, 0.0, 0.0), Pose.from_user(*target)
    c.reset(goal)
    moves = c._feasible_plan(start, goal, float(np.linalg.norm((goal.as_array()) * c._scale)))
    assert moves is not None
    nodes = _nodes(_paths(c.model, start.as_array(), moves, G))  # the model it plans with
    assert np.linalg.norm((nodes[-1] - goal.as_array()) * [1, 1, G.d_y]) < 1e-9
    lo, hi = min(0.0, goal.theta), max(0.0, goal.theta)
    margin = 2 * c.config.theta_margin
    assert lo - margin <= nodes[:, 2].min() and nodes[:, 2].max() <= hi + margin
    assert path_clearance(nodes.T, *path_bounds(G, FIBER), G).min() >= c.config.limit_margin
    assert c.bracket is not None
    assert c.bracket.clearance(nodes.T).min() > 0
    if target == (100, 100, 10):
        shoot, _ = plan_moves(MODEL, start, goal, 6, G)
        assert _nodes(_paths(MODEL, start.as_array(), shoot, G))[:, 2].max() > goal.theta + margin


# A replan of Exp 2 near the bracket, as the controller asked for it on Exp 2's
# trial 0 (typical guides, the guide ratio fitted by then): the pose it had
# strayed to, the goal, its bounds (``envelope_bounds``) and the rest of its plan.
REPLAN_START = Pose(-0.9371726600410427e-3, -0.5416552086204831e-3, 0.14327876462917932)
REPLAN_BOUNDS = (
    # [x_Q, y_P, x_P^B, y_Q^B, theta, bracket clearance] [m, m, m, m, rad, m]
    np.array([-29.5e-3, -29.5e-3, 21.0787717391e-3, 38.8486908381e-3, -4.36249873189e-3, 72.27289422e-6]),
    np.array([29.5e-3, 29.5e-3, 62.4088539638e-3, 62.4088539638e-3, 0.178896248329, math.inf]),
)
REPLAN_WARM = np.array(
    [
        [-0.83278954708291143e-3, -1.3689254717371027e-3],
        [0.48852139704639111e-3, 1.7809812550223145e-3],
        [0.48852139704639111e-3, 1.7809812550223145e-3],
        [-2.5615010336930439e-3, -0.41989201881790372e-3],
        [-2.5615010336930439e-3, -0.41989201881790372e-3],
        [3.0766370456602140e-3, 0.47637932810682592e-6],
        [3.0766370456602140e-3, 0.47637932810682592e-6],
        [-1.3759803764263120e-3, -2.1925687095561228e-3],
    ]
)


def test_a_replan_near_the_bracket_converges_inside_its_bounds(monkeypatch):
    """With a replan's share of each step once inside the bounds (``REPLAN_STEP``),
    the replan stops before its 40 steps with its end on the goal and the
    clamp at least the check's margin off the bracket (a quarter of the
    goal's clearance) at every 0.5 mm substep; with full steps it runs all
    40, alternating between two residuals, and its polish presses the clamp
    into the bracket."""
    model = DissipationModel(G, guide_ratio=0.037047498946303735, spin_radius=FrictionParams().spin_radius)
    bracket = se.Bracket.of(CableParams())
    goal = Pose.from_user(100, 100, 10)
    need = 0.25 * float(bracket.clearance(goal.as_array()[:, None])[0])
    steps = [0]
    jacobians = se._node_jacobians

    def counted(*args):
        steps[0] += 1
        return jacobians(*args)

    monkeypatch.setattr(se, "_node_jacobians", counted)

    def plan(**options):
        steps[0] = 0
        moves = se.plan_envelope(
            model,
            REPLAN_START,
            goal,
            REPLAN_BOUNDS,
            8,
            G,
            warm=REPLAN_WARM,
            shortest=False,
            bracket=bracket,
            **options,
        )
        nodes = _nodes(_paths(model, REPLAN_START.as_array(), moves, G))
        miss = float(np.linalg.norm((nodes[-1] - goal.as_array()) * [1, 1, G.d_y]))
        return miss, float(bracket.clearance(nodes.T).min()), steps[0]

    miss, clearance, n = plan(inside_step=se.REPLAN_STEP, end_tolerance=se.REPLAN_TOLERANCE)
    assert miss < 1e-9 and clearance >= need and n < 40
    miss, clearance, n = plan()  # full steps, as first plans take them
    assert miss < 1e-9 and clearance < 0 and n == 40


def test_float_clearance_and_feedback():
    """The guard's float clearance is ``path_clearance``'s; the feedback's tip
    velocities are the weighted least-squares answer through the rate matrix."""
    from stage_twin.kinematics import rate_matrix

    c = _controller()
    c.reset(Pose(0.0, 0.0, 0.0))
    lo, hi = c.bounds
    rng = np.random.default_rng(1)
    for _ in range(10):
        p = np.array([rng.uniform(-5e-3, 5e-3), rng.uniform(-5e-3, 5e-3), rng.uniform(-0.2, 0.2)])
        assert abs(c._clearance(*p) - float(path_clearance(p, lo, hi, G).min())) < 1e-12
        e = np.array([3e-6, -2e-6, 1e-5])
        du = c._feedback(Pose(*p), p + e)
        f = rate_matrix(c.model, Pose(*p), G) * c._scale[:, None]
        ref = np.linalg.lstsq(f, e * c._scale, rcond=None)[0] / c.config.track_time
        assert np.allclose(du, ref, rtol=1e-9, atol=1e-15)


def test_bad_config_is_refused():
    for bad in (
        {"theta_margin": 0.0},
        {"track_time": -1.0},
        {"gain_range": (2.0, 3.0)},
        {"bracket_angle": 0.0},
        {"nudge_below": -1e-6},
        {"nudge_tau": 0.0},
        {"nudge_take_up": 1.5},
        {"skew_above": 0.0},
    ):
        with pytest.raises(ParameterError, match="shooting_envelope"):
            se.EnvelopeConfig(**bad).validate()


CABLE = dataclasses.replace(TwinParams(), cable=CableParams.typical())


@pytest.mark.slow
def test_exp2_with_the_cable_keeps_theta_off_the_bracket():
    """Exp 2 with the typical cable (5 mN preload, bracket at 11 deg):
    shooting_path is stopped as diverged within 40 s (theta pulled to -5 deg);
    in its first 50 s shooting_envelope keeps theta within [-0.5, 11) deg, and
    its first plan (tracked, replanned: 71 mm of tip travel planned with the
    guides' friction in the model, 52 mm without) ends within 1 mm and 1.5 deg
    of the target. It does not settle within 120 s (docs/controller.md: the
    rounds near the bracket stall), which this test does not claim."""
    target = Pose.from_user(100, 100, 10)
    old = run_move(MoveConfig(target=target, controller="shooting_path", twin=CABLE, max_time=40.0), seed=0)
    assert old.outcome == "diverged"
    r = run_move(MoveConfig(target=target, controller="shooting_envelope", twin=CABLE, max_time=50.0), seed=0)
    assert r.outcome == "timeout", r.reason
    theta = np.degrees(r.samples["theta"])
    assert theta.min() > -0.5 and theta.max() < 11.0
    assert r.controller_info["plans"] >= 2
    err = r.final_true - target.as_array()
    assert np.abs(err[:2]).max() < 1e-3 and abs(err[2]) < math.radians(1.5)


@pytest.mark.slow
def test_a_target_no_other_test_names():
    """[905 um, -399 um, 4.48 deg] on the default twin: settled, within 0.15 um."""
    target = Pose.from_user(905.0, -398.8, 4.48)
    r = run_move(MoveConfig(target=target, controller="shooting_envelope"), seed=1)
    assert r.outcome == "settled", r.reason
    assert np.abs(r.final_true - target.as_array())[:2].max() < 0.15e-6


def test_moves_ramp_up_and_down_and_still_move_exactly_their_displacement():
    """Each queued move: its ticks sum to the move, no tip faster than the
    plan speed, and the first and last ticks at a tenth of the peak or less
    (50 ms ramps at 100 Hz: 5 ticks)."""
    c = _controller()
    c.reset(Pose(0.0, 0.0, 0.0))
    moves = np.array([[0.5e-3, 0.2e-3], [-1.3e-3, 0.9e-3], [30e-6, -10e-6]])
    c._enqueue(moves)
    ticks = np.array(c._queue)
    period, v = c.period, c.config.speed
    start = 0
    for d, shape in zip(moves, c._tick_plan(moves), strict=True):
        u = ticks[start : start + len(shape)]
        start += len(shape)
        assert np.allclose(u.sum(axis=0) * period, d, rtol=1e-12, atol=1e-18)
        assert np.abs(u).max() <= v * (1 + 1e-12)
        peak = np.abs(u).max()
        assert np.abs(u[0]).max() <= 0.1 * peak + 1e-18 or len(shape) < 10
    assert start == len(ticks)
    assert np.allclose(se.ramp_shape(7, 0), 1.0)
    assert math.isclose(se.ramp_shape(40, 5).sum(), 40.0, rel_tol=1e-12)


def test_ramped_strokes_do_not_creep_the_low_friction_twin():
    """Five back-and-forths of 0.5 mm on both tips at mu 0.05 (no cable), each
    tip at 2 mm/s: with velocity steps the stage's inertia (0.4 m/s^2 at each
    reversal against 70 mN of friction) creeps it 5.8 um; ramped as the
    controller ramps them, 0.12 um (asserted: under a tenth)."""
    params = dataclasses.replace(
        TwinParams(), friction=dataclasses.replace(TwinParams().friction, stage_base_mu=0.05)
    )
    c = _controller()
    c.reset(Pose(0.0, 0.0, 0.0))
    strokes = np.array([[0.5e-3, 0.5e-3], [-0.5e-3, -0.5e-3]] * 5)

    def creep(ramped: bool) -> float:
        from stage_twin.plant.twin import Twin

        twin = Twin(params)
        twin.set_pose(Pose.from_user(30, -30, 0.5))
        period = params.substeps * params.timestep
        for _ in range(round(0.5 / period)):
            twin.step((0.0, 0.0))
        p0 = twin.pose().as_array()
        c._queue.clear()
        if ramped:
            c._enqueue(strokes)
        else:
            se.ShootingController._enqueue(c, strokes)
        for u in list(c._queue):
            twin.step((float(u[0]), float(u[1])))
        for _ in range(round(1.0 / period)):
            twin.step((0.0, 0.0))
        return float(np.hypot(*(twin.pose().as_array() - p0)[:2]))

    stepped, ramped = creep(False), creep(True)
    assert stepped > 1.0e-6
    assert ramped < 0.1 * stepped


def test_the_lost_motion_of_a_reversing_tip_is_measured_and_taken_up():
    """At stage-base mu 1.0 the servo's compliance under the friction load
    swallows 3.2 um of x_Q at each reversal: a -2 um step after moving +x
    moves the tip 0.0 um. After a move each way the controller has measured
    the lost motion from its commands and the encoders (2-4 um), and with it
    taken up, the same -2 um step moves the tip -2 um within 0.3 um."""
    from stage_twin.plant.twin import Twin

    params = dataclasses.replace(
        TwinParams(), friction=dataclasses.replace(TwinParams().friction, stage_base_mu=1.0)
    )
    period = params.substeps * params.timestep

    def run(backlash: bool) -> tuple[float, np.ndarray]:
        c = _controller(backlash=backlash)
        c.reset(Pose(0.0, 0.0, 0.0))
        twin = Twin(params)
        twin.set_pose(Pose.from_user(30, -30, 0.5))

        def rest() -> Pose:
            for _ in range(round(0.5 / period)):
                twin.step((0.0, 0.0))
            return twin.pose()

        c._tips0 = tips_from_pose(rest(), G).as_array()

        def move(d) -> Pose:
            c._enqueue(np.array([d]))
            while c._queue:
                u = c._queue.popleft()
                twin.step((float(u[0]), float(u[1])))
                c._sent += u * period
            pose = rest()
            c._measure_backlash(pose)
            return pose

        for d in ((0.2e-3, 0.0), (-0.2e-3, 0.0), (0.2e-3, 0.0)):
            before = move(d)
        after = move((-2e-6, 0.0))
        return tips_from_pose(after, G).x_q - tips_from_pose(before, G).x_q, c.tip_backlash

    moved_without, _ = run(False)
    moved_with, backlash = run(True)
    assert abs(moved_without) < 0.3e-6
    assert 2e-6 < backlash[0] < 4e-6
    assert abs(moved_with + 2e-6) < 0.3e-6


def test_a_small_error_is_nudged_and_a_reversing_tip_takes_up_half_its_lost_motion():
    """A round with a 1.5 um error in the plane of first-order motions is a
    nudge (no plan): each tick's tip velocities move x and y to the target
    in ``nudge_tau`` (the model's x, y rows), after a take-up of half the
    measured lost motion of the tip that reverses. An error whose theta
    part the x, y move would leave beyond half the tolerance is not."""
    from stage_twin.kinematics import rate_matrix

    c = _controller()
    here = Pose.from_user(30, -30, 0.5)
    c.reset(here)
    c._lag_after[-1.0] = np.array([-3e-6, -2e-6])  # at rest: 0 after +, so 3 and 2 um lost
    c._last_dir = np.array([1.0, 1.0])
    du = np.array([-1.2e-6, 0.9e-6])  # x_Q reverses, y_P goes on
    f = rate_matrix(c.model, here, G)
    goal = here.as_array() + f @ du
    c.reset(Pose(*goal))
    c._tips0 = tips_from_pose(here, G).as_array()
    assert c._correction(here, goal - here.as_array()) is None
    assert np.allclose(c.tip_backlash, [3e-6, 2e-6], atol=1e-15)
    assert c._nudge_left == round(c.config.nudge_time / c.period)
    take = c._take_up * c._take_ticks * c.period
    assert np.allclose(take, [-1.5e-6, 0.0], atol=1e-15)
    u = c._nudge(here, 1.0) - c._take_up
    assert np.allclose(u, du / c.config.nudge_tau, rtol=1e-6, atol=1e-12)
    c.reset(Pose(goal[0], goal[1], goal[2] + 1e-5))  # 5.7e-4 deg more of theta than the move gives
    assert c._correction(here, c._target - here.as_array()) is not None
    assert c._nudge_left == 0


@pytest.mark.slow
def test_nudges_settle_the_high_friction_twin_sooner():
    """At stage-base mu 1.0 on [30 um, -30 um, 0.5 deg], seeds 0-3: with
    nudges every move settles (measured 24-27 s); without, the same moves
    take longer on average (measured 30-42 s and one timeout at 60 s)."""
    params = dataclasses.replace(
        TwinParams(), friction=dataclasses.replace(TwinParams().friction, stage_base_mu=1.0)
    )

    def times(nudge_below: float) -> list[float]:
        out = []
        for seed in range(4):
            config = se.EnvelopeConfig(nudge_below=nudge_below)
            move = MoveConfig(
                target=Pose.from_user(30, -30, 0.5),
                controller="shooting_envelope",
                controller_config=config,
                twin=params,
                max_time=60.0,
            )
            r = run_move(move, seed=seed)
            out.append(r.sim_time if r.outcome == "settled" else math.inf)
        return out

    nudged, plain = times(se.EnvelopeConfig().nudge_below), times(0.0)
    assert max(nudged) < 32.0, nudged
    assert sum(plain) > sum(nudged) + 8.0, (plain, nudged)


def test_a_loops_creep_teaches_the_next_round_what_it_did_in_the_plane():
    """After a loop expected to creep -80 um along w, the next round's error
    in the plane of first-order motions, divided by -80 um, is the skew of
    that creep (two loops: their mean, its size held at most 1)."""
    c = _controller()
    here = Pose.from_user(30, -30, 0.5)
    c.reset(here)
    w, scale = c._bracket, c._scale
    inplane = np.cross(w, [0.0, 0.0, 1.0])
    inplane = 28e-6 * inplane / np.linalg.norm(inplane)  # [m, m, D_y rad]
    err = (inplane + 5e-6 * w) / scale
    c._loop_creep = -80e-6
    c._correction(here, err)
    assert np.allclose(c._creep_skew, inplane / 80e-6, atol=1e-12)
    c._loop_creep = -10e-6  # 2.8 in size: held at 1
    c._correction(here, err)
    expected = 0.5 * (inplane / 80e-6 + inplane / 10e-6)
    assert np.allclose(c._creep_skew, expected / np.linalg.norm(expected), atol=1e-12)
