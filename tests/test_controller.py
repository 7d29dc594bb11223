"""The sliding-mode controller: Lyapunov signs, Fig. 7, Exp 1-3 behaviour on the twin."""

import dataclasses
import math

import numpy as np
import pytest

from stage_twin.controllers import SlidingModeConfig
from stage_twin.geometry import Pose, check_reachable
from stage_twin.kinematics import PaperModel, PhysicalModel, pose_rate
from stage_twin.loop import MoveConfig, run_move
from stage_twin.params import FrictionParams, ParameterError, ServoParams, TwinParams
from stage_twin.study.experiments import load_experiment, trial_config

POSES = [
    Pose(x * 1e-3, y * 1e-3, math.radians(th)) for x in (-5, 0, 5) for y in (-5, 0, 5) for th in (-8, 0, 8)
]


@pytest.mark.parametrize("line", ["contour", "tangent"])
@pytest.mark.parametrize("model", [PaperModel(), PhysicalModel()], ids=lambda m: m.name)
@pytest.mark.parametrize("step", [1, 2, 3])
def test_each_reaching_law_decreases_its_lyapunov_function(model, step, line, make_controller):
    """V = s^2/2 decreases under the model the controller is given (Eq. 21, 26, 28),
    for either sliding line (no speed limit, so the law itself is tested)."""
    rng = np.random.default_rng(step)
    ctl = make_controller("sliding_mode", model, max_speed=math.inf, line=line)
    for pose in POSES:
        target = Pose(
            pose.x + rng.uniform(-2e-3, 2e-3),
            pose.y + rng.uniform(-2e-3, 2e-3),
            pose.theta + math.radians(rng.uniform(-1, 1)),
        )
        ctl.reset(target)
        s = ctl.surfaces(pose)
        u = ctl.command(pose, step, *s)
        h = 1e-4  # s of a small explicit step under the model
        after = ctl.surfaces(Pose(*(pose.as_array() + h * pose_rate(model, pose, u))))
        k = step - 1
        assert abs(after[k]) < abs(s[k]), (step, pose, s, after)
        if step == 2:  # thetadot = 0 but for the orientation hold k_rot sgn(s1) in u2
            k_rot = 0.001e-3 + 120e-3 * abs(s[0])
            assert pose_rate(model, pose, u)[2] == pytest.approx(
                abs(model.theta_gains(pose)[1]) * k_rot * np.sign(s[0]), rel=1e-9, abs=1e-15
            )


def test_fig7_slope_agrees_with_the_paper_to_three_decimals(make_controller):
    """The sliding line of Eq. 24 is the J_c = J_d contour; its slope at
    [1 mm, 2 mm, 1 deg] with the paper's model is the printed -0.7414
    (Sec. IV-D). Eq. 23 does not depend on the mass."""
    spec = load_experiment("fig7")
    ctl = make_controller("sliding_mode", PaperModel())
    ctl.reset(spec.target)
    assert abs(ctl.slope - spec.paper["paper_slope"]) < 5e-4
    tangent = make_controller("sliding_mode", PaperModel(), line="tangent")
    tangent.reset(spec.target)
    # regression pin (measured 2026-12: -0.727932); no printed value: J_d of the reconstructed Eq. 10.
    assert tangent.slope == pytest.approx(-0.72793, abs=1e-5)


@pytest.fixture(scope="module", params=["contour", "tangent"])
def fig7_result(request):
    line = SlidingModeConfig(line=request.param)
    return run_move(trial_config(load_experiment("fig7"), controller_config=line))


@pytest.mark.slow
def test_fig7_kinematic_run_reaches_the_target_in_x_and_stays_near(fig7_result):
    """Fig. 7 with the paper's model on itself: x converges to nanometres, y and
    theta stop where the two corrections that share u2 in step 3 (k_rot sgn(s1)
    and k_sld sgn(s2), Eq. 27) balance. Measured: 6.63 um / 0.032 deg with the
    paper's contour line, 0.39 um / 0.0019 deg with the tangent line (the
    contour line is not a thetadot = 0 path, so step 3 must hold the stage on
    it against the model all the way in)."""
    r = fig7_result
    err = r.config.target.as_array() - r.final_true
    # regression pins (measured 2026-12: 6.63 um / 0.0317 deg contour, 0.39 um / 0.0019 deg tangent);
    # physical bound: none, it is where the law balances (an independent implementation of the three
    # steps ends 6-7 um / 0.03 deg off with the contour line).
    y_max, theta_max = {"contour": (7e-6, 0.035), "tangent": (0.5e-6, 0.003)}[r.controller_info["line"]]
    assert abs(err[0]) < 10e-9
    assert abs(err[1]) < y_max
    assert abs(math.degrees(err[2])) < theta_max
    assert set(np.unique(r.samples["phase"])) == {1, 2, 3}
    speeds = np.abs(np.vstack([r.samples["u1"], r.samples["u2"]]))
    assert speeds.max() <= ServoParams().max_speed + 1e-12


@pytest.mark.slow
def test_fig7_step_2_reaches_the_sliding_line_at_the_node(fig7_result):
    """All thetadot = 0 paths at theta_d meet at the node X* where the CoM is
    over T (docs/controller.md), so step 2 meets the sliding line through the
    target near there: 0.5-0.7 mm from X* = (-8.30, 8.30) mm, 12 mm from where
    step 1 ended (paper Sec. VI: "larger travel distance along with a less
    intuitive path")."""
    s = fig7_result.samples
    k = int(np.flatnonzero((s["phase"][:-1] == 2) & (s["phase"][1:] == 3))[0]) + 1
    th = fig7_result.config.target.theta
    g = fig7_result.config.twin.geometry
    node = np.array([g.d_x + g.com_body[0] * math.cos(th), g.d_y - g.com_body[1] * math.cos(th)])
    # regression pin (measured 2026-12: 0.48 mm contour, 0.69 mm tangent); physical bound: 0 in the
    # limit of an exact thetadot = 0 step 2 (every such path at theta_d runs through the node).
    assert np.hypot(s["x"][k] - node[0], s["y"][k] - node[1]) < 1e-3
    # regression pin (measured 2026-12: 12.3 mm contour, 12.9 mm tangent; step 1 ends 12.4 mm from
    # the node); physical bound: none, the paper says only "larger travel distance".
    k1 = int(np.flatnonzero((s["phase"][:-1] == 1) & (s["phase"][1:] == 2))[0]) + 1
    assert np.hypot(s["x"][k] - s["x"][k1], s["y"][k] - s["y"][k1]) > 10e-3


@pytest.mark.xfail(
    strict=True,
    reason="known weakness: step-3 corrections of s1 and s2 share u2 "
    "and balance 0.39-6.6 um / 0.0019-0.032 deg off (see docs/controller.md)",
)
@pytest.mark.slow
def test_fig7_converges_within_10_nm_and_1e_4_deg(fig7_result):
    err = fig7_result.config.target.as_array() - fig7_result.final_true
    assert abs(err[0]) < 10e-9 and abs(err[1]) < 10e-9 and abs(math.degrees(err[2])) < 1e-4


@pytest.mark.parametrize("target_um_deg", [(-100, 100, 0), (50, -80, 0), (-300, 200, 0), (1000, -500, 0)])
@pytest.mark.slow
def test_translations_converge_on_the_twin_by_ground_truth(target_um_deg):
    """Exp 1 and other theta = 0 targets (mixed signs) on the twin, default friction
    and sensors: within 0.5 um and 0.02 deg of the target by ground truth."""
    r = run_move(
        MoveConfig(
            target=Pose.from_user(*target_um_deg), max_time=40.0, start_jitter=(0.5e-6, math.radians(5e-4))
        ),
        seed=3,
    )
    assert r.converged, r.reason
    err = r.config.target.as_array() - r.final_true
    assert abs(err[0]) < 0.5e-6 and abs(err[1]) < 0.5e-6
    assert abs(math.degrees(err[2])) < 0.02


@pytest.mark.xfail(
    strict=True,
    reason="known weakness: targets that need a rotation end where the "
    "step-3 corrections balance, 7.7 um / 0.037 deg off for this one (docs/controller.md)",
)
@pytest.mark.slow
def test_a_target_of_one_degree_converges_on_the_twin():
    r = run_move(MoveConfig(target=Pose.from_user(100, -50, 1), max_time=40.0), seed=3)
    err = r.config.target.as_array() - r.final_true
    assert abs(err[0]) < 0.5e-6 and abs(err[1]) < 0.5e-6 and abs(math.degrees(err[2])) < 0.02


def test_paper_model_on_the_twin_turns_the_wrong_way_and_is_stopped():
    """Eq. 13 as printed has the opposite thetadot sign to the twin at home: step 1
    runs away; the loop detects the divergence and stops the move."""
    r = run_move(MoveConfig(target=Pose.from_user(100, 100, 10), model="paper", max_time=20.0))
    assert not r.converged
    assert r.reason.startswith("diverged")
    assert r.final_true[2] < 0  # turned away from the +10 deg target
    # regression pin (measured 2026-12: 0.40 s); physical bound: none tighter than max_time.
    assert r.sim_time < 2.0


@pytest.mark.parametrize(
    "change",
    [
        {"friction": FrictionParams(stage_base_mu=1.5)},
        {"servo": ServoParams(kp=1e3)},
    ],
    ids=["friction", "servo_lag"],
)
def test_failure_is_reported_not_a_hang_or_crash(change):
    """Exp 1 with stage-base mu = 1.5, or a servo 1000x softer, has not settled
    after 5 s: the move ends at the time limit as a timeout (no exception, no
    hang), and the report agrees with the ground truth (the stage is far
    outside the settle band)."""
    config = MoveConfig(
        target=Pose.from_user(-100, 100, 0), max_time=5.0, twin=dataclasses.replace(TwinParams(), **change)
    )
    r = run_move(config)
    assert not r.converged
    # regression pin (measured 2026-12: timeout, 8.1 um off with friction, 6.3 um with servo lag);
    # physical bound: none, a better controller could settle within 5 s.
    assert r.reason == "timeout"
    err = r.config.target.as_array() - r.final_true
    assert np.abs(err[:2]).max() > 10 * config.settle_band[0]
    assert r.sim_time <= 5.02


def test_targets_outside_the_workspace_are_refused_before_anything_moves(monkeypatch):
    import stage_twin.loop as loop

    def no_plant(*args):
        raise AssertionError("a plant was built for an unreachable target")

    monkeypatch.setattr(loop, "make_plant", no_plant)
    for bad, needle in [
        ((40000, 0, 0), "PZT1 x_Q = 40.000 mm, outside the stroke"),
        ((0, 0, 29), "angular range"),
        ((-30000, 30000, 10), "PZT1 x_Q = -33.086 mm, outside the stroke"),
    ]:
        with pytest.raises(ParameterError, match=needle):
            check_reachable(Pose.from_user(*bad))
        with pytest.raises(ParameterError, match=needle):
            run_move(MoveConfig(target=Pose.from_user(*bad)))


def test_a_carriage_at_its_guide_end_stops_the_move():
    """Kinematic plant, physical model, Exp 2: step 1 drives carriage Q to the
    end of its guide (63.9 mm, 0.5 mm short of the 64.41 mm end); the loop
    stops the move instead of running past the hardware."""
    twin = TwinParams()
    config = MoveConfig(
        target=Pose.from_user(100, 100, 10),
        plant="kinematic",
        max_time=30.0,
        twin=dataclasses.replace(twin, sensors=twin.sensors.ideal()),
    )
    r = run_move(config)
    assert not r.converged
    assert r.reason.startswith("stopped at a hardware limit: carriage y_Q^B")
    assert r.samples["y_qb"].max() <= 64.41e-3 - config.limit_margin + 1e-4


@pytest.mark.parametrize("plant", ["twin", "kinematic"])
def test_a_timed_out_move_ends_at_max_time_on_its_last_sample(plant):
    """A move that runs out of time is sampled at 0, T, ..., max_time and not
    stepped after its last sample: it simulated max_time, and its final true
    pose is the last sample's."""
    r = run_move(MoveConfig(target=Pose.from_user(100, 100, 10), plant=plant, max_time=1.5))
    assert r.outcome == "timeout"
    assert r.sim_time == pytest.approx(1.5, abs=1e-9)
    assert len(r.samples["t"]) == 151
    assert list(r.final_true) == [r.samples[k][-1] for k in ("x", "y", "theta")]
