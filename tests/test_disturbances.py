"""Plant-side disturbances (cable, stick-slip drive, stage-base pads): each is
off by default and leaves the nominal twin bit-identical; each, when on,
changes the motion in the direction the physics says; random ones are
reproducible by seed."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import stage_twin.plant.twin as twin_module
from stage_twin.geometry import Pose, body_to_world, cross2, points_of_pose
from stage_twin.kinematics import tip_map
from stage_twin.loop import MoveConfig, run_move
from stage_twin.params import (
    GEOMETRY,
    CableParams,
    FrictionParams,
    ParameterError,
    StickSlipParams,
    TwinParams,
    with_overrides,
)
from stage_twin.plant.disturbances import BRACKET_RADIUS, bracket_point, pad_loads
from stage_twin.plant.twin import CABLE_TENDONS, Twin
from stage_twin.study.sweep import parse_param

DEG = math.pi / 180

# -- the nominal twin is unchanged ---------------------------------------------
#
# Floats from a simulation differ in their last digits between CPUs (numpy and
# MuJoCo pick SIMD kernels at run time), so "unchanged" is tested within one
# process: the default twin against the same twin with the disturbance code
# present and switched off, bit for bit. The regression pins below are
# compared within a stated tolerance.

NOMINAL_TWIN_POSE = (4.8913579837189455e-06, -3.298664315212296e-06, -2.240077142993546e-05)
"""Regression pin: final pose [m, m, rad] of the default twin after 50 ticks of
seeded random tip velocities (the run of ``test_twin.test_deterministic``),
measured at commit 6d4cd10, before any disturbance code existed. Another CPU
gives it within 4e-17 m (an AMD EPYC with AVX2: 4.891357983683422e-06)."""

NOMINAL_MOVE_POSE = (-0.00014012654421323138, 0.00014019857050519646, -1.6134287302510694e-07)
"""Regression pin: final true pose [m, m, rad] of ``run_move`` to Exp 1's target
[-100 um, 100 um, 0], seed 5, 2 s, default everything. Measured at commit
6d4cd10 as (-1.3971269431230785e-04, 1.3976316038322203e-04,
-1.401900394752916e-08), before any disturbance code; re-measured after the
planner work rewrote the physical model's G_theta in body coordinates (the
same equation, 3e-16 relative to each component), which moves the
controller's commands in the last digit: 1.6e-16 m here; re-measured again when
the loop stopped stepping the plant after a timed-out move's last sample (it
simulated one 10 ms tick past ``max_time``): one tick less motion, 0.41 um
here, the samples unchanged."""

PIN_TOLERANCE_M = 1e-9
"""How far a pinned position may be on another machine [m]: one quantum of the
PZT sensors (1 nm, Sec. II), 400 times less than the one-tick regression above
and 1e7 times more than the 1.7e-18 m two CPUs differ by here."""

PIN_TOLERANCE_RAD = 1e-9
"""The same for theta [rad]: 6e-8 deg, 170 times less than the pinned angle."""

SWITCHED_OFF = dataclasses.replace(
    TwinParams(),
    cable=dataclasses.replace(CableParams(), anchor_x=0.09, anchor_y=0.01, attach_y=0.03),
    stick_slip=StickSlipParams(),
    friction=dataclasses.replace(FrictionParams(), model="patch"),
)
"""Every disturbance at zero magnitude, the cable's geometry moved: off."""


def _nominal_twin_pose(twin: Twin) -> tuple[float, float, float]:
    rng = np.random.default_rng(3)
    for _ in range(50):
        twin.step(rng.uniform(-2e-4, 2e-4, 2))
    p = twin.pose()
    return (p.x, p.y, p.theta)


@pytest.fixture
def cable_tendons_loaded(monkeypatch):
    """Twins built from here on keep the cable's tendons (at zero force)."""
    load = twin_module._load_model
    monkeypatch.setattr(twin_module, "_load_model", lambda *a, **kw: load(*a, **{**kw, "cable": True}))


def _close(pose, pin) -> bool:
    x, y, th = (float(v) for v in pose)
    return (
        abs(x - pin[0]) <= PIN_TOLERANCE_M
        and abs(y - pin[1]) <= PIN_TOLERANCE_M
        and abs(th - pin[2]) <= PIN_TOLERANCE_RAD
    )


def test_default_twin_bit_identical_with_the_disturbance_code_present_and_off(cable_tendons_loaded):
    default = _nominal_twin_pose(Twin(TwinParams()))
    with_code = Twin(SWITCHED_OFF)
    assert with_code.model.ntendon == len(CABLE_TENDONS) and with_code.drive is None
    assert _nominal_twin_pose(with_code) == default
    assert _close(default, NOMINAL_TWIN_POSE)


def test_default_move_bit_identical_with_the_disturbance_code_present_and_off(cable_tendons_loaded):
    target = Pose(-100e-6, 100e-6, 0.0)
    default = run_move(MoveConfig(target=target, max_time=2.0), seed=5)
    with_code = run_move(MoveConfig(target=target, max_time=2.0, twin=SWITCHED_OFF), seed=5)
    assert tuple(map(float, with_code.final_true)) == tuple(map(float, default.final_true))
    for key in default.samples:
        assert np.asarray(with_code.samples[key]).tobytes() == np.asarray(default.samples[key]).tobytes(), key
    assert _close(default.final_true, NOMINAL_MOVE_POSE)


def test_regression_pins_fail_on_a_one_tick_change():
    """The tolerance is tight enough to see the one-tick regression of the pin's docstring."""
    before = (-1.3971269431230785e-04, 1.3976316038322203e-04, -1.401900394752916e-08)
    assert not _close(before, NOMINAL_MOVE_POSE)
    assert not _close(np.add(NOMINAL_MOVE_POSE, (2 * PIN_TOLERANCE_M, 0, 0)), NOMINAL_MOVE_POSE)


def test_disturbances_are_off_by_default():
    p = TwinParams()
    assert not p.cable.enabled and not p.stick_slip.enabled and p.friction.model == "patch"
    twin = Twin(p)
    assert twin.drive is None
    assert twin.model.nq == 12  # no tilt joints
    assert np.all(twin.model.tendon_stiffness == 0) and np.all(twin.model.tendon_damping == 0)
    assert np.all(twin.cable_force() == 0)
    assert twin.data.ncon == 1  # only the patch touches the base


def test_seed_does_not_touch_the_nominal_twin():
    """The seed drives only the random disturbances, and the nominal twin has none."""
    assert _nominal_twin_pose(Twin(TwinParams(), seed=12345)) == _nominal_twin_pose(Twin(TwinParams()))


# -- the fiber-optic cable -----------------------------------------------------

PRELOAD_ONLY = CableParams(stiffness=0.375, preload=5e-3)


def _cable_line(c: CableParams, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Clamp position in {W} and the unit vector from it to the anchor, from
    the parameters and the geometry alone (not from the twin)."""
    clamp = body_to_world(pose, (c.attach_x, c.attach_y))
    to_anchor = np.array([c.anchor_x, c.anchor_y]) - clamp
    return clamp, to_anchor / np.linalg.norm(to_anchor)


def _torque_about(point: np.ndarray, c: CableParams, pose: Pose, tension: float) -> float:
    clamp, n = _cable_line(c, pose)
    return cross2(clamp - point, tension * n)


@pytest.mark.parametrize("pose", [Pose(0, 0, 0), Pose(1e-3, -2e-3, 5 * DEG), Pose(-2e-3, 1e-3, -6 * DEG)])
@pytest.mark.parametrize("preload", [5e-3, -5e-3])
def test_cable_preload_turns_the_held_stage_the_way_its_torque_about_T_points(pose, preload):
    """PZTs held, all friction off: the stage can only turn about T = P + Q - O
    (Fig. 3-4), so the preload's generalised force is its torque about T,
    computed here from the anchor geometry. The stage turns that way."""
    c = dataclasses.replace(PRELOAD_ONLY, preload=preload)
    tau_t = _torque_about(points_of_pose(pose)["T"], c, pose, preload)
    twin = Twin(TwinParams(friction=FrictionParams.off(), cable=c))
    twin.set_pose(pose)  # places, then settles 50 ms: the cable acts meanwhile
    for _ in range(5):
        twin.step((0.0, 0.0))
    turned = twin.pose().theta - pose.theta
    assert abs(tau_t) > 1e-5 and abs(turned) > 1e-4 * DEG
    assert np.sign(turned) == np.sign(tau_t)


def test_cable_torque_sign_about_T_is_not_about_O_at_home():
    """The test above means something: at home the preload's torque about O
    points the other way from its torque about T."""
    pts = points_of_pose(Pose(0, 0, 0))
    c = PRELOAD_ONLY
    assert (
        _torque_about(pts["T"], c, Pose(0, 0, 0), c.preload)
        < 0
        < _torque_about(pts["O"], c, Pose(0, 0, 0), c.preload)
    )


@pytest.mark.parametrize("preload", [5e-3, -5e-3])
def test_cable_preload_biases_the_passive_rotation_of_a_move(preload):
    """Default friction, 1 s of pure u1 from home: a sliding stage takes the
    least-dissipation motion, and an extra generalised force tau_T on the
    passive DOF shifts that minimum the way tau_T points."""
    c = dataclasses.replace(PRELOAD_ONLY, preload=preload)
    turned = {}
    for name, cable in (("off", CableParams()), ("on", c)):
        twin = Twin(TwinParams(cable=cable))
        theta0 = twin.pose().theta
        for _ in range(100):
            twin.step((1e-4, 0.0))
        turned[name] = twin.pose().theta - theta0
    tau_t = _torque_about(points_of_pose(Pose(0, 0, 0))["T"], c, Pose(0, 0, 0), preload)
    shift = turned["on"] - turned["off"]
    assert abs(shift) > 1e-4 * DEG  # measured 1.0e-3 deg of a -0.024 deg turn
    assert np.sign(shift) == np.sign(tau_t)


def test_cable_force_is_the_preloaded_spring():
    """Held by default friction: the force on the clamp points at the anchor,
    is the preload at home and k (L - L0) elsewhere (L from the geometry)."""
    c = CableParams.typical()
    twin = Twin(TwinParams(cable=dataclasses.replace(c, bracket_stiffness=0.0)))
    for pose in (Pose(0, 0, 0), Pose(2e-3, -1e-3, -8 * DEG)):
        twin.set_pose(pose)
        clamp, n = _cable_line(c, pose)
        np.testing.assert_allclose(twin.cable_clamp(), clamp, atol=1e-8)
        length = np.linalg.norm(np.array([c.anchor_x, c.anchor_y]) - clamp)
        expect = c.stiffness * (length - c.rest_length()) * n
        np.testing.assert_allclose(twin.cable_force(), expect, rtol=1e-4, atol=1e-9)
    twin.set_pose(Pose(0, 0, 0))
    assert np.linalg.norm(twin.cable_force()) == pytest.approx(c.preload, rel=1e-4)


def test_bracket_is_a_stiff_one_sided_spring_that_pushes_back():
    """Only the bracket on (3000 N/m, contact from theta = 11 deg at O home):
    none before contact; beyond it k_b x penetration (from the face geometry),
    pointing out of the face; with friction off the stage bounces back."""
    c = CableParams(bracket_stiffness=3000.0)
    twin = Twin(TwinParams(cable=c))  # default friction holds the stage where it is put
    twin.set_pose(Pose(0, 0, c.bracket_angle - 0.2 * DEG))
    assert np.all(twin.cable_force() == 0)
    twin.set_pose(Pose(0, 0, c.bracket_angle + 0.1 * DEG))
    clamp = twin.cable_clamp()
    away = clamp - bracket_point(c)
    depth = BRACKET_RADIUS - np.linalg.norm(away)
    assert depth > 1e-5  # 26 um into the face
    np.testing.assert_allclose(twin.cable_force(), 3000.0 * depth * away / np.linalg.norm(away), rtol=1e-6)
    free = Twin(TwinParams(friction=FrictionParams.off(), cable=c))
    free.set_pose(Pose(0, 0, c.bracket_angle + 0.5 * DEG))
    for _ in range(3):
        free.step((0.0, 0.0))
    assert free.pose().theta < c.bracket_angle and free.pose_rate()[2] < 0


# -- the stick-slip drive ------------------------------------------------------


def _drive(ss: StickSlipParams, seed=0, move=100, hold=50, u=(1e-4, -6e-5)):
    """``move`` ticks of constant u, then ``hold`` ticks of zero; returns the
    twin and the tip errors (target - position) of every tick."""
    twin = Twin(TwinParams(stick_slip=ss), seed=seed)
    errs = []
    for k in range(move + hold):
        twin.step(u if k < move else (0.0, 0.0))
        assert twin.drive is not None
        errs.append(twin.drive.target - twin.tip_positions())
    return twin, np.array(errs)


@pytest.mark.parametrize("band", [60e-9, 200e-9])
def test_dead_band_leaves_a_tip_error_below_the_band_and_none_above(band):
    """Steps of 20 nm (finer than the band): at rest the loop stops correcting
    as soon as the error is inside the band, so an error is left, and never
    one outside it. Without band or steps only the creep of the loaded stage
    within one 10 ms tick is left: < 5 nm (measured 2.3 nm, decaying; the
    nominal P-D servo leaves 190 nm)."""
    _, errs = _drive(StickSlipParams(step=20e-9, dead_band=band))
    rest = np.abs(errs[-20:])
    assert rest.max() <= band + 1e-12
    assert rest.max() > 20e-9  # measured 70 nm with the 200 nm band
    _, free = _drive(StickSlipParams(settle_time=1e-6))  # on, but no band or steps
    assert np.abs(free[-20:]).max() < 5e-9


def test_tip_moves_in_whole_steps():
    ss = StickSlipParams(step=50e-9, dead_band=30e-9)
    twin = Twin(TwinParams(stick_slip=ss))
    drive = twin.drive
    assert drive is not None
    start = twin.data.act.copy()
    for _ in range(30):
        twin.step((3.3e-5, -1.7e-5))
        np.testing.assert_allclose(twin.data.act - start, drive.steps * ss.step, atol=1e-15)
    assert np.all(np.abs(drive.steps) > 0)


def test_settling_lag_is_first_order():
    """Constant u: the loop's target lags the command by v T (1 - a) / a per
    axis, a = 1 - exp(-T / settle_time) (the discrete first-order lag)."""
    tau, u = 5e-3, np.array([1e-4, -6e-5])
    twin, errs = _drive(StickSlipParams(settle_time=tau), move=50, hold=0, u=tuple(u))
    a = 1 - math.exp(-0.01 / tau)
    assert twin.drive is not None
    lag = twin.drive.target - twin.drive.lagged
    np.testing.assert_allclose(lag, u * 0.01 * (1 - a) / a, rtol=1e-9)
    np.testing.assert_allclose(errs[-1], lag, rtol=0.02)  # the tip follows y within 2 %


def test_slips_are_seeded():
    ss = StickSlipParams(step=50e-9, dead_band=30e-9, slip_probability=0.05)
    a, ea = _drive(ss, seed=7, move=40, hold=5)
    b, eb = _drive(ss, seed=7, move=40, hold=5)
    c, _ = _drive(ss, seed=8, move=40, hold=5)
    assert a.drive is not None and c.drive is not None
    assert a.data.qpos.tobytes() == b.data.qpos.tobytes() and ea.tobytes() == eb.tobytes()
    assert a.data.qpos.tobytes() != c.data.qpos.tobytes()
    assert np.all(a.drive.slips > 0) and not np.array_equal(a.drive.slips, c.drive.slips)


def test_run_move_seeds_the_twin():
    """run_move hands the twin a child of its SeedSequence: same seed
    same run, another seed another run (only because slips are random)."""
    tp = TwinParams(stick_slip=StickSlipParams(step=50e-9, dead_band=30e-9, slip_probability=0.05))
    cfg = MoveConfig(target=Pose(-100e-6, 100e-6, 0.0), max_time=1.5, hold_time=0.5, twin=tp)
    a, b, c = run_move(cfg, seed=3), run_move(cfg, seed=3), run_move(cfg, seed=4)
    assert a.final_true.tobytes() == b.final_true.tobytes()
    assert a.final_true.tobytes() != c.final_true.tobytes()
    assert a.reason and c.reason


# -- stage-base pads -------------------------------------------------------------


def _pads(model: str, pad_mu: tuple[float, ...] = (), **kw) -> FrictionParams:
    """A pads model with guide and hinge friction off (stage-base friction only)."""
    return dataclasses.replace(
        FrictionParams(), model=model, pad_mu=pad_mu, guide_force=0.0, hinge_torque=0.0, **kw
    )


def _normal_forces(twin: Twin) -> np.ndarray:
    f, out = np.zeros(6), []
    for i in range(twin.data.ncon):
        mujoco.mj_contactForce(twin.model, twin.data, i, f)
        out.append(f[0])
    return np.array(out)


def _carried(twin: Twin) -> tuple[float, np.ndarray]:
    """Weight [N] on the base and its CoM in {B} [m], from the parts (stage at
    C_B, the two carriages at x_P^B = y_Q^B = 47.5 mm at home)."""
    m_c = [
        twin.model.body_mass[mujoco.mj_name2id(twin.model, mujoco.mjtObj.mjOBJ_BODY, b)]
        for b in ("carriage_p", "carriage_q")
    ]
    masses = np.array([GEOMETRY.mass, *m_c])
    points = np.array([GEOMETRY.com_body, (47.5e-3, 0.0), (0.0, 47.5e-3)])
    return float(masses.sum() * 9.81), masses @ points / masses.sum()


def _statics(points_b: np.ndarray, weight: float, com_b: np.ndarray) -> np.ndarray:
    a = np.vstack([np.ones(len(points_b)), points_b.T])
    return np.linalg.pinv(a) @ (weight * np.array([1.0, *com_b]))


def _layout(f: FrictionParams) -> np.ndarray:
    units = {3: [(-1, -1), (1, -1), (0, 1)], 4: [(-1, -1), (1, -1), (1, 1), (-1, 1)]}
    n = {"pads3": 3, "pads4": 4}[f.model]
    return np.asarray(GEOMETRY.com_body) + f.pad_spacing * np.asarray(units[n], float)


@pytest.mark.parametrize("model", ["pads3", "pads4"])
def test_pads_carry_the_weight_as_statics_says(model):
    """At rest: the pad normal forces sum to m g of everything the base
    carries and split as statics says: three pads, the unique solution; four,
    equal pad compliance under a rigid plate (minimum norm)."""
    f = _pads(model)
    twin = Twin(TwinParams(friction=f))
    weight, com = _carried(twin)
    forces = _normal_forces(twin)
    assert len(forces) == len(_layout(f))
    assert forces.sum() == pytest.approx(weight, rel=1e-6)
    np.testing.assert_allclose(forces, _statics(_layout(f), weight, com), rtol=1e-3)  # measured 4e-4
    np.testing.assert_allclose(twin.pad_loads, _statics(_layout(f), weight, com), rtol=1e-9)


@pytest.mark.parametrize("model", ["pads3", "pads4"])
def test_sliding_pads_carry_the_tipping_moment_of_their_friction(model):
    """Sliding at 0.1 mm/s the split moves (measured 3.5 % / 1.9 %), by the
    physical tipping moment: the pad friction acts at z = 0, the drive that
    balances it at the carriages (z = 6 mm). Rigid-plate statics with that
    moment gives the measured split (to 5e-5 / 2e-4)."""
    f = _pads(model)
    twin = Twin(TwinParams(friction=f))
    for _ in range(5):
        twin.step((1e-4, 0.0))
    d, m = twin.data, twin.model
    forces, friction, out = np.zeros(6), np.zeros(2), []
    for i in range(d.ncon):
        mujoco.mj_contactForce(m, d, i, forces)  # on geom2 (the pad), contact frame
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, d.contact[i].geom2).startswith("pad_")
        friction += (d.contact[i].frame.reshape(3, 3).T @ forces[:3])[:2]
        out.append(forces[0])
    normal = np.array(out)
    weight, com = _carried(twin)
    drive, height = -friction, 6e-3  # horizontal balance; carriages at z = 6 mm
    flip = np.array([-1.0, 1.0])  # {B} -> MuJoCo stage frame (= {W} at home)
    pads = _layout(f) * flip
    a = np.vstack([np.ones(len(pads)), pads.T])
    rhs = np.array([weight, *(weight * com * flip + height * drive)])
    assert np.abs(normal / _statics(_layout(f), weight, com) - 1).max() > 0.01
    np.testing.assert_allclose(normal, np.linalg.pinv(a) @ rhs, rtol=1e-3)


def _least_dissipation_rate(pose: Pose, u, points_w, loads, mus, rhos) -> float:
    """thetadot that minimises the Coulomb dissipation sum mu_i N_i
    sqrt(|v_i|^2 + rho_i^2 thetadot^2) of the contacts under the tip
    constraint of Eq. 5 (the quasi-static motion of a sliding stage)."""
    a, b = tip_map(pose)
    o = np.array([pose.x, pose.y])

    def power(w: float) -> float:
        v_o = a @ np.asarray(u) + b * w
        total = 0.0
        for p, n, mu, rho in zip(points_w, loads, mus, rhos):
            r = np.asarray(p) - o
            v = v_o + w * np.array([-r[1], r[0]])
            total += mu * n * math.sqrt(v @ v + rho**2 * w**2)
        return total

    return float(minimize_scalar(power, bounds=(-1.0, 1.0), method="bounded", options={"xatol": 1e-12}).x)


def _rate(f: FrictionParams, pose: Pose, u) -> tuple[float, Pose]:
    twin = Twin(TwinParams(friction=f))
    twin.set_pose(pose)
    for _ in range(5):
        twin.step(u)
    return float(twin.pose_rate()[2]), twin.pose()


@pytest.mark.parametrize(
    "model, pad_mu",
    [("pads3", ()), ("pads4", ()), ("pads3", (0.3, 0.1, 0.15)), ("pads4", (0.3, 0.15, 0.15, 0.05))],
)
@pytest.mark.parametrize("pose, u", [(Pose(0, 0, 0), (1e-4, 0.0)), (Pose(2e-3, -3e-3, 5 * DEG), (0.0, 1e-4))])
def test_pads_change_the_passive_rotation_as_statics_predicts(model, pad_mu, pose, u):
    """A pure u1 (or u2) move: the twin's thetadot with pads follows the
    least-dissipation rate of the pads, loaded as statics says, within 3 %
    (measured 0.2-1.3 %: the sliding pads also carry the tipping moment of
    their friction), and differs from the patch's the way that prediction
    does."""
    weight, com = _carried(Twin(TwinParams(friction=_pads("pads3"))))
    f = _pads(model, pad_mu)
    w_pads, now = _rate(f, pose, u)
    points = [body_to_world(now, p) for p in _layout(f)]
    rho = 2.0 / 3.0 * f.pad_radius
    pred = _least_dissipation_rate(now, u, points, _statics(_layout(f), weight, com), f.pad_mus(), [rho] * 4)
    patch = _pads("patch")
    w_patch, now_p = _rate(patch, pose, u)
    pred_patch = _least_dissipation_rate(
        now_p,
        u,
        [body_to_world(now_p, GEOMETRY.com_body)],
        [weight],
        [patch.stage_base_mu],
        [patch.spin_radius],
    )
    assert w_pads == pytest.approx(pred, rel=0.03)
    assert w_patch == pytest.approx(pred_patch, rel=0.01)
    assert abs(pred / pred_patch - 1) > 0.05  # the layout matters (15-66 % here)
    assert np.sign(w_pads / w_patch - 1) == np.sign(pred / pred_patch - 1)


def test_pads_hold_still():
    twin = Twin(TwinParams(friction=dataclasses.replace(FrictionParams(), model="pads3")))
    twin.set_pose(Pose(3e-3, -2e-3, 8 * DEG))
    start = twin.pose()
    for _ in range(300):
        twin.step((0.0, 0.0))
    end = twin.pose()
    assert math.hypot(end.x - start.x, end.y - start.y) < 1e-9 and abs(end.theta - start.theta) * 0.056 < 1e-9


def test_pad_loads_refuse_a_centre_of_mass_outside_the_pads():
    with pytest.raises(ParameterError, match="outside the 3 pads"):
        pad_loads(np.array([(0.0, 0.0), (0.1, 0.0), (0.0, 0.1)]), np.array([0.2, 0.2]), 1.0)


# -- every disturbance ends a closed-loop run with a named reason ---------------


@pytest.mark.parametrize(
    "twin",
    [
        TwinParams(cable=CableParams.typical()),
        TwinParams(stick_slip=StickSlipParams.typical()),
        TwinParams(friction=dataclasses.replace(FrictionParams(), model="pads4")),
    ],
    ids=["cable", "stick_slip", "pads4"],
)
def test_closed_loop_run_with_a_disturbance_ends_with_a_reason(twin):
    r = run_move(MoveConfig(target=Pose(100e-6, 100e-6, 2 * DEG), max_time=3.0, twin=twin), seed=0)
    assert r.converged or r.reason
    assert np.all(np.isfinite(r.final_true))


# -- parameters ------------------------------------------------------------------


@pytest.mark.parametrize(
    "params, needle",
    [
        (TwinParams(cable=CableParams(stiffness=-1.0)), "cable.stiffness"),
        (TwinParams(cable=CableParams(preload=5e-3)), "cable.preload"),
        (TwinParams(cable=CableParams(stiffness=0.1, preload=0.5)), "cable.preload"),
        (TwinParams(cable=CableParams(damping=float("nan"))), "cable.damping is NaN"),
        (TwinParams(cable=CableParams(bracket_angle=0.0)), "cable.bracket_angle"),
        (TwinParams(cable=CableParams(attach_x=0.0, attach_y=0.0)), "cable.attach"),
        (TwinParams(stick_slip=StickSlipParams(step=-1e-9)), "stick_slip.step"),
        (TwinParams(stick_slip=StickSlipParams(dead_band=1.0)), "stick_slip.dead_band"),
        (TwinParams(stick_slip=StickSlipParams(slip_probability=0.1)), "stick_slip.slip_probability"),
        (TwinParams(stick_slip=StickSlipParams(settle_time=-1.0)), "stick_slip.settle_time"),
        (
            TwinParams(friction=dataclasses.replace(FrictionParams(), pad_mu=(0.1, 0.1, 0.1))),
            "friction.pad_mu",
        ),
        (TwinParams(friction=_pads("pads4", (0.1, 0.1, 0.1))), "friction.pad_mu"),
        (TwinParams(friction=_pads("pads3", (0.1, -0.1, 0.1))), r"friction.pad_mu\[1\]"),
        (TwinParams(friction=_pads("pads3", pad_spacing=0.06)), "friction.pad_spacing"),
        (TwinParams(friction=_pads("pads3", pad_radius=-1e-3)), "friction.pad_radius"),
        (TwinParams(friction=_pads("pads5")), "friction.model"),
    ],
)
def test_bad_disturbance_parameters_raise_one_line_errors(params, needle):
    with pytest.raises(ParameterError, match=needle) as exc:
        params.validate()
    assert len(str(exc.value).splitlines()) == 1


def test_sweep_sets_the_new_groups():
    twin = with_overrides(
        TwinParams(),
        {
            "cable.stiffness": 0.375,
            "cable.preload": 5e-3,
            "stick_slip.dead_band": 30e-9,
            "friction.pad_spacing": 0.04,
        },
    )
    assert (
        twin.cable.preload == 5e-3
        and twin.stick_slip.dead_band == 30e-9
        and twin.friction.pad_spacing == 0.04
    )
    assert parse_param("cable.bracket_stiffness=0,3000") == ("cable.bracket_stiffness", [0.0, 3000.0])
    with pytest.raises(ParameterError, match=r"cable\.preload"):
        parse_param("cable.preload=0.005")  # a preload needs a spring
