"""The MuJoCo twin: loads, steps without warnings, keeps its loops closed,
agrees with the geometry and the physical model, holds still, rejects bad
input, and is deterministic."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from stage_twin.cli import main
from stage_twin.geometry import Pose, guide_positions, observe, points_of_pose, tips_from_pose
from stage_twin.kinematics import PaperModel, PhysicalModel, pose_rate
from stage_twin.params import (
    FrictionParams,
    ParameterError,
    SensorParams,
    SolverParams,
    TwinParams,
    with_overrides,
)
from stage_twin.plant.twin import DEFAULT_MODEL_PATH, ModelError, SimulationError, Twin
from stage_twin.sensing.sensors import Sensors
from stage_twin.study.mismatch import FRICTION_CASES

DEG = math.pi / 180
FRICTIONS = FRICTION_CASES
DIRS = [(math.cos(a), math.sin(a)) for a in np.radians([0, 45, 90, 135, 180, 270])]


def make(friction="default", **kw) -> Twin:
    return Twin(TwinParams(friction=FRICTIONS[friction], **kw))


@pytest.fixture(scope="module")
def moved():
    """10 s of constant small tip velocities, default friction and friction off.
    Twin.step raises SimulationError on any MuJoCo warning (and on a loop opened
    by 1 um), test_mujoco_warning_raises_simulation_error checks that it does:
    finishing the 1000 steps is the check that none was raised."""
    out = {}
    for name in ("default", "off"):
        twin = make(name)
        u = np.array([1e-4, -6e-5])
        res, truths = [], []
        for k in range(1000):
            twin.step(u)
            res.append(twin.loop_residual())
            if k % 100 == 99:
                truths.append(twin.truth())
        out[name] = (twin, np.array(res), truths)
    return out


@pytest.mark.parametrize("name", ["default", "off"])
@pytest.mark.slow
def test_steps_10_s_without_warnings_and_moves(moved, name):
    twin, _, truths = moved[name]
    assert twin.sim_time == pytest.approx(10.0, abs=1e-6)
    t = truths[-1]
    # The PZTs followed their commands: 1 mm and -0.6 mm of tip travel.
    assert (t.tips.x_q, t.tips.y_p) == pytest.approx((1e-3, -0.6e-3), abs=1e-6)
    assert abs(t.pose.theta) > 0.05 * DEG  # and the passive DOF moved


@pytest.mark.parametrize("name", ["default", "off"])
@pytest.mark.slow
def test_loop_residual_below_10_nm_while_moving(moved, name):
    _, res, _ = moved[name]
    assert res.max() < 10e-9
    assert res.max() > 0.0  # the residual is measured: soft loops never close to the last bit


@pytest.mark.parametrize(
    "sensors, tol_xy, tol_th",
    [
        (SensorParams().ideal(), 5e-9, 1e-5 * DEG),
        (dataclasses.replace(SensorParams().ideal(), encoder_resolution=1e-9), 5e-9, 1e-5 * DEG),
    ],
)
@pytest.mark.parametrize("name", ["default", "off"])
def test_observer_through_sensors_matches_truth(moved, name, sensors, tol_xy, tol_th):
    """Sensors (ideal; or with the encoders' 1 nm quantisation) + Table I
    observer reproduce the twin's true pose within 5 nm and 1e-5 deg."""
    s = Sensors(sensors)
    for t in moved[name][2]:
        m = s.read(t.tips, t.y_qb)
        est, _ = observe(m.tips, m.y_qb)
        assert abs(est.x - t.pose.x) < tol_xy
        assert abs(est.y - t.pose.y) < tol_xy
        assert abs(est.theta - t.pose.theta) < tol_th


def test_default_fiber_chain_observer_error_bound(moved):
    """With the default 16-bit fiber chain (noise off) the observer error is
    set by one fiber count, Sensors.fiber_resolution(y_Q^B) ~ 3 um at
    47.5 mm: theta error <= res / x_P^B, O error <= PQ / x_P^B * res. This is
    a real limit of the sensor chain, 1000x the PZT encoders' 1 nm."""
    s = Sensors(SensorParams().noiseless())
    counts = []  # O error in fiber counts carried through Table I
    for t in moved["default"][2]:
        m = s.read(t.tips, t.y_qb)
        est, _ = observe(m.tips, m.y_qb)
        res = s.fiber_resolution(t.y_qb)
        pq = math.hypot(t.x_pb, t.y_qb)
        assert abs(est.theta - t.pose.theta) <= res / t.x_pb
        e = math.hypot(est.x - t.pose.x, est.y - t.pose.y)
        assert e <= pq / t.x_pb * res
        counts.append(e / (pq / t.x_pb * res))
    # physical bound: half a count (the quantiser rounds; plus 1 % for the lookup table).
    assert max(counts) <= 0.5 * 1.01
    # The bound is not vacuous: the quantisation reaches the pose.
    # regression pin (measured 2026-12: 0.455 of a count at most over the 10 samples).
    assert max(counts) > 0.25
    assert s.fiber_resolution(47.5e-3) == pytest.approx(3e-6, rel=0.01)


@pytest.mark.workspace_poses(every=6)
def test_set_pose_places_twin_consistently_with_geometry(pose):
    twin = make("default")
    twin.set_pose(pose)  # raises SimulationError on a MuJoCo warning while it settles
    t = twin.truth()
    # set_pose writes these joints from the geometry: the 0.05 s settle on the base must not move them.
    assert abs(t.pose.x - pose.x) < 50e-9 and abs(t.pose.y - pose.y) < 50e-9
    assert abs(t.pose.theta - pose.theta) < 1e-4 * DEG
    tips = tips_from_pose(pose)
    assert (t.tips.x_q, t.tips.y_p) == pytest.approx((tips.x_q, tips.y_p), abs=50e-9)
    assert (t.x_pb, t.y_qb) == pytest.approx(guide_positions(pose), abs=50e-9)
    # MuJoCo's sites (right-handed stage frame) sit where the mirrored-frame geometry says, and the
    # loops close there (hinge sites on carriage sites).
    assert t.loop_residual < 1e-12
    pts = points_of_pose(pose)
    w = twin.points_world()
    np.testing.assert_allclose(w["tip_p"][:2], pts["P"], atol=50e-9)
    np.testing.assert_allclose(w["tip_q"][:2], pts["Q"], atol=50e-9)
    np.testing.assert_allclose(w["sample"][:2], pts["O"], atol=50e-9)
    com = twin.data.xipos[twin._stage_body][:2]
    np.testing.assert_allclose(com, pts["C"], atol=50e-9)


def test_positive_yaw_is_counter_clockwise():
    twin = make("off")
    twin.set_pose(Pose(0, 0, 5 * DEG))
    w = twin.points_world()
    # Q = O + y_Q^B (-sin th, cos th): left of the y axis for theta > 0, at 90 + 5 deg from O
    # (MuJoCo's sites, not the yaw joint the test has just set).
    assert w["tip_q"][0] < -1e-3
    q_o = w["tip_q"][:2] - w["sample"][:2]
    assert math.degrees(math.atan2(q_o[1], q_o[0])) == pytest.approx(95.0, abs=1e-4)


TARGETS = [Pose(1e-3, 2e-3, 1 * DEG), Pose(-3e-3, 2e-3, -4 * DEG), Pose(4e-3, -2e-3, 6 * DEG)]


def _drive(friction, target, n, hold=10):
    """Straight line in tip space from home to the target's tips in n ticks, then hold."""
    twin = make(friction)
    u = tips_from_pose(target).as_array() / (n * twin.params.control_period)
    for _ in range(n):
        twin.step(u)
    for _ in range(hold):
        twin.step((0.0, 0.0))
    return twin, u


def _integrate(model, u, duration, steps=400):
    """RK4 of a kinematic model from home under constant tip velocities."""
    x, dt = np.zeros(3), duration / steps
    f = lambda x: pose_rate(model, Pose(*x), u)
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("target", TARGETS)
def test_drive_from_home_to_target_tips(target):
    """Friction off, drive the PZTs on a straight line from home to the
    target's tip positions. The passive DOF is decided by the physics, so
    check: the twin's joints are consistent with geometry (tips and
    carriages = tips_from_pose / guide_positions of its pose within 50 nm,
    Table I recovers its pose within 50 nm, 1e-4 deg)."""
    twin, _ = _drive("off", target, 200)
    t = twin.truth()
    tips = tips_from_pose(target)
    assert (t.tips.x_q, t.tips.y_p) == pytest.approx((tips.x_q, tips.y_p), abs=50e-9)
    geo = tips_from_pose(t.pose)
    assert (geo.x_q, geo.y_p) == pytest.approx((t.tips.x_q, t.tips.y_p), abs=50e-9)
    assert guide_positions(t.pose) == pytest.approx((t.x_pb, t.y_qb), abs=50e-9)
    est, _ = observe(t.tips, t.y_qb)
    assert math.hypot(est.x - t.pose.x, est.y - t.pose.y) < 50e-9
    assert abs(est.theta - t.pose.theta) < 1e-4 * DEG
    assert abs(t.pose.theta - target.theta) > 0.01 * DEG  # the physics chose its own theta


def test_frictionless_path_is_dynamic_not_kinematic():
    """Without friction the passive DOF carries momentum: the path does not
    depend on speed (time-scaling invariance of a conservative system), but
    over a 6 deg move it drifts 7 % from the zero-momentum model integrated
    along the way (that model is exact only from rest, where the tests of
    theta_dot compare it). When the tips stop it keeps turning about T, so
    the poses are compared at the end of the drive, before any hold."""
    target = TARGETS[2]
    th = []
    for n in (100, 300):
        twin, u = _drive("off", target, n, hold=0)
        th.append(twin.pose().theta)
    assert th[0] == pytest.approx(th[1], rel=1e-3)
    kin = _integrate(PhysicalModel(), u, 3.0)[2]
    # regression pin (measured 2026-12: -0.0709); physical bound: not 0 (the zero-momentum model
    # is exact only from rest), which the pin's +-0.01 band keeps clear of.
    assert th[1] / kin - 1 == pytest.approx(-0.071, abs=0.01)


@pytest.mark.parametrize("target", TARGETS)
def test_patch_friction_drive_follows_friction_radius_model(target):
    """With stage-base friction only, the motion is quasi-static and
    memoryless: the integrated PhysicalModel(rho = spin radius) predicts the
    pose reached within 1 %."""
    twin, u = _drive("patch", target, 200)
    x = _integrate(PhysicalModel(rho=FrictionParams().spin_radius), u, 2.0)
    p = twin.pose()
    assert p.theta == pytest.approx(x[2], rel=0.01)
    assert math.hypot(p.x - x[0], p.y - x[1]) < 0.01 * math.hypot(*x[:2])


def _theta_rate(twin, pose, u, ticks=3):
    twin.set_pose(pose)
    for _ in range(ticks):
        twin.step(u)
    return twin.pose_rate()[2], twin.pose()


@pytest.mark.workspace_poses(every=9)
def test_frictionless_twin_follows_physical_model(pose):
    """Friction off, from rest, 0.1 mm/s: twin theta_dot = PhysicalModel
    within 1 % of the gain (|G_theta| |u|), for six input directions. The
    paper model's ratio is reported by ``stage-twin mismatch``, not asserted."""
    twin = make("off")
    phys = PhysicalModel()
    for d in DIRS:
        u = 1e-4 * np.asarray(d)
        w, now = _theta_rate(twin, pose, u)
        pred = phys.theta_gains(now) @ u
        scale = np.linalg.norm(phys.theta_gains(now)) * 1e-4
        assert abs(w - pred) <= 0.01 * max(abs(pred), 0.1 * scale), (d, w, pred)


def test_paper_model_sign_opposite_at_home_friction_off():
    twin = make("off")
    u = np.array([1e-4, 0.0])
    w, now = _theta_rate(twin, Pose(0, 0, 0), u)
    paper = PaperModel().theta_gains(now) @ u
    # regression pin (measured 2026-12: -1.0666); physical bound: the paper/physical model ratio at
    # home, -1.0657, times the twin's 1 % agreement with the physical model when friction is off.
    assert paper / w == pytest.approx(-1.07, abs=0.02)
    assert paper / w == pytest.approx(paper / (PhysicalModel().theta_gains(now) @ u), rel=0.01)


def test_patch_only_friction_follows_friction_radius_model():
    """Quasi-static with Coulomb friction at the CoM: least dissipation,
    i.e. the physical model with rho = the friction radius mu_t / mu."""
    twin = make("patch")
    model = PhysicalModel(rho=FrictionParams().spin_radius)
    for pose in (Pose(0, 0, 0), Pose(2e-3, -3e-3, 5 * DEG)):
        for d in DIRS[:3]:
            u = 1e-4 * np.asarray(d)
            w, now = _theta_rate(twin, pose, u, ticks=5)
            assert w == pytest.approx(model.theta_gains(now) @ u, rel=1e-3)


@pytest.mark.parametrize("pose", [Pose(0, 0, 0), Pose(3e-3, -2e-3, 8 * DEG)])
@pytest.mark.slow
def test_no_creep_while_pzts_hold(pose):
    twin = make("default")
    twin.set_pose(pose)
    start = twin.pose()
    for _ in range(1000):  # 10 s
        twin.step((0.0, 0.0))
    end = twin.pose()
    assert math.hypot(end.x - start.x, end.y - start.y) < 1e-9
    assert abs(end.theta - start.theta) * 0.056 < 1e-9  # < 1 nm at the plate's edge


def test_deterministic():
    def run():
        twin = make("default")
        rng = np.random.default_rng(3)
        for _ in range(50):
            twin.step(rng.uniform(-2e-4, 2e-4, 2))
        return twin.data.qpos.copy(), twin.data.qvel.copy()

    (q1, v1), (q2, v2) = run(), run()
    assert q1.tobytes() == q2.tobytes() and v1.tobytes() == v2.tobytes()


def test_reset_is_deterministic_too():
    twin = make("default")
    q0 = twin.data.qpos.copy()
    for _ in range(10):
        twin.step((1e-4, 1e-4))
    twin.reset()
    assert twin.data.qpos.tobytes() == q0.tobytes()


# -- bad input ------------------------------------------------------------


@pytest.mark.parametrize(
    "friction, needle",
    [
        (dataclasses.replace(FrictionParams(), stage_base_mu=-0.1), "friction.stage_base_mu"),
        (dataclasses.replace(FrictionParams(), guide_force=float("nan")), "friction.guide_force is NaN"),
        (dataclasses.replace(FrictionParams(), hinge_torque=-1e-5), "friction.hinge_torque"),
        (dataclasses.replace(FrictionParams(), spin_radius=float("nan")), "friction.spin_radius"),
        (dataclasses.replace(FrictionParams(), model="coulomb"), "friction.model"),
    ],
)
def test_bad_friction_raises_parameter_error(friction, needle):
    with pytest.raises(ParameterError, match=needle) as exc:
        Twin(TwinParams(friction=friction))
    assert len(str(exc.value).splitlines()) == 1


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"timestep": 0.0}, "timestep"),
        ({"control_period": 0.01005}, "control_period"),
        ({"timestep": float("nan")}, "timestep is NaN"),
    ],
)
def test_bad_timing_raises_parameter_error(kw, needle):
    with pytest.raises(ParameterError, match=needle):
        Twin(TwinParams(**kw))


def test_solver_settings_default_to_the_file_and_reach_the_model():
    """SolverParams' defaults are models/stage.xml's <option>; set, they reach the MjModel."""
    bare = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL_PATH)).opt
    default = Twin().model.opt
    for name in ("cone", "noslip_iterations", "tolerance", "iterations"):
        assert getattr(default, name) == getattr(bare, name), name
    opt = Twin(
        TwinParams(solver=SolverParams(cone="pyramidal", noslip_iterations=3, tolerance=1e-6, iterations=7))
    ).model.opt
    assert (opt.cone, opt.noslip_iterations, opt.tolerance, opt.iterations) == (
        mujoco.mjtCone.mjCONE_PYRAMIDAL,
        3,
        1e-6,
        7,
    )
    swept = with_overrides(TwinParams(), {"solver.noslip_iterations": 5.0, "solver.cone": "pyramidal"})
    assert swept.solver == SolverParams(cone="pyramidal", noslip_iterations=5)


@pytest.mark.parametrize(
    "solver, needle",
    [
        (SolverParams(cone="round"), "solver.cone"),
        (SolverParams(noslip_iterations=-1), "solver.noslip_iterations"),
        (SolverParams(iterations=2.5), "solver.iterations = 2.5 must be a whole number"),  # type: ignore[arg-type]
        (SolverParams(tolerance=float("nan")), "solver.tolerance is NaN"),
    ],
)
def test_bad_solver_settings_raise_parameter_error(solver, needle):
    with pytest.raises(ParameterError, match=needle) as exc:
        Twin(TwinParams(solver=solver))
    assert len(str(exc.value).splitlines()) == 1


def test_missing_model_file(tmp_path):
    with pytest.raises(ModelError, match="does not exist") as exc:
        Twin(model_path=tmp_path / "nope.xml")
    assert len(str(exc.value).splitlines()) == 1


@pytest.mark.parametrize(
    "text, needle",
    [
        ("<mujoco><worldbody><body name='stage'></worldbody></mujoco>", "not valid XML"),
        ("<mujoco><worldbody><bogus/></worldbody></mujoco>", "not a valid MJCF"),
        (
            "<mujoco><worldbody><body name='stage'><joint type='free'/><geom size='0.01'/>"
            "</body></worldbody></mujoco>",
            "lacks",
        ),
    ],
)
def test_malformed_model_file(tmp_path, text, needle):
    path = tmp_path / "broken.xml"
    path.write_text(text)
    with pytest.raises(ModelError, match=needle) as exc:
        Twin(model_path=path)
    assert len(str(exc.value).splitlines()) == 1


def test_truncated_copy_of_real_model(tmp_path):
    text = DEFAULT_MODEL_PATH.read_text()
    path = tmp_path / "stage.xml"
    path.write_text(text[: len(text) // 2])
    with pytest.raises(ModelError, match="not valid XML"):
        Twin(model_path=path)


def test_step_rejects_bad_command():
    twin = make("off")
    for bad in ((float("nan"), 0.0), (0.0,), (1.0, 2.0, 3.0)):
        with pytest.raises(SimulationError, match="tip velocity"):
            twin.step(bad)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["move", "--target", "0", "1e9", "0"], "PZT2 y_P"),
        (["move", "--target", "0", "-30000", "0"], "y_Q^B"),
        (["move", "--target", "0", "0", "-29"], "angular range"),
    ],
)
def test_cli_bad_targets_exit_2(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(argv))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_mujoco_warning_raises_simulation_error(tmp_path, monkeypatch):
    """A NaN in the state makes MuJoCo warn (mjWARN_BADQPOS) and reset; the twin
    must refuse to go on instead of returning the reset state."""
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the cwd
    twin = make("default")
    twin.data.qpos[twin._q["stage_x"]] = float("nan")
    with pytest.raises(SimulationError, match="MuJoCo warning"):
        twin.step((0.0, 0.0))


@pytest.mark.parametrize("theta_deg", [0.0, 8.0, -8.0])
def test_stage_turned_by_hand_turns_about_T_on_the_circle_of_diameter_PQ(theta_deg):
    """Fig. 3-4: with the PZTs held and friction off, a torque on the stage
    turns it about T = P + Q - O, a point of the circle with diameter PQ. (The
    paper's CoR A is also on that circle but on the bisector of angle SMT; A = T
    only at theta = 0.)"""
    twin = Twin(TwinParams(friction=FrictionParams.off()))
    pose = Pose(1e-3, -2e-3, math.radians(theta_deg))
    twin.set_pose(pose)
    body = mujoco.mj_name2id(twin.model, mujoco.mjtObj.mjOBJ_BODY, "stage")
    twin.data.xfrc_applied[body, 5] = 1e-3  # 1 mN m about z, at the CoM
    for _ in range(3):
        twin.step((0.0, 0.0))
    vx, vy, omega = twin.pose_rate()
    o = twin.pose()
    icr = np.array([o.x - vy / omega, o.y + vx / omega])
    pts = points_of_pose(o)
    assert omega > 0  # a positive torque turns it counter-clockwise
    # physical bound: 0 with rigid servos and loops; the 5 um allows for their stiffness
    # (regression pin, measured 2026-12: 0.72 um).
    assert np.linalg.norm(icr - pts["T"]) < 5e-6
    assert abs(np.linalg.norm(icr - pts["M"]) - float(pts["r"])) < 5e-6
    if theta_deg != 0.0:
        assert np.linalg.norm(pts["A"] - pts["T"]) > 1e-3
    # The centre is T, not A, also from theta = 0 (where A and T part by 48 um as the stage turns).
    assert np.linalg.norm(icr - pts["T"]) < 0.1 * np.linalg.norm(pts["A"] - pts["T"])
