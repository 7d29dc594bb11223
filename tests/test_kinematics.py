"""Kinematic models: Eq. 10 against Eq. 6, the physical model's defining
properties, H > 0, the Lie bracket ranks and the sliding slope."""

import math

import numpy as np
import pytest

from stage_twin.geometry import Pose, alpha_of_pose, cross2, points_of_pose, tips_from_pose
from stage_twin.kinematics import (
    PaperModel,
    PhysicalModel,
    _bracket,
    jc,
    lie_bracket_ranks,
    make_model,
    node,
    paper_eq6_theta_rate,
    pose_rate,
    sliding_slope,
    spiral_invariant,
    state_rate,
    tip_map,
    vector_fields,
)
from stage_twin.params import GEOMETRY as G

DEG = math.pi / 180
DIRS = [(math.cos(a), math.sin(a)) for a in np.radians([0, 45, 90, 135, 180, 270, 17])]


@pytest.mark.workspace_poses(every=2)
def test_eq10_closed_form_equals_direct_solution_of_eq6(pose):
    model = PaperModel()
    for u in DIRS:
        closed = pose_rate(model, pose, u)[2]
        direct = paper_eq6_theta_rate(pose, u)
        scale = np.linalg.norm(model.theta_gains(pose))
        assert abs(closed - direct) <= 1e-12 * scale


@pytest.mark.workspace_poses()
def test_h_positive_across_workspace(pose):
    h, k1, k2 = PaperModel().h_k1_k2(pose)
    assert h > 0
    assert np.isfinite([k1, k2]).all()


def _kinetic_energy(pose, u, w):
    """Stage kinetic energy for tip velocities u and thetadot w (Eq. 5 for v_O)."""
    a, b = tip_map(pose)
    v_o = a @ u + b * w
    c_rel = points_of_pose(pose)["C"] - [pose.x, pose.y]
    v_c = v_o + w * np.array([-c_rel[1], c_rel[0]])
    return 0.5 * G.mass * v_c @ v_c + 0.5 * G.inertia_c * w * w


@pytest.mark.workspace_poses(every=3)
def test_physical_model_is_zero_momentum_about_t_and_least_kinetic_energy(pose):
    model = PhysicalModel()
    pts = points_of_pose(pose)
    for u in DIRS:
        u = np.asarray(u)
        xd, yd, w = pose_rate(model, pose, u)
        c_rel = pts["C"] - [pose.x, pose.y]
        v_c = np.array([xd, yd]) + w * np.array([-c_rel[1], c_rel[0]])
        l_t = G.inertia_c * w + G.mass * cross2(pts["C"] - pts["T"], v_c)
        assert abs(l_t) <= 1e-12 * G.inertia_c * np.linalg.norm(model.theta_gains(pose))
        # KE is a parabola in w: its vertex, from three samples, is the model's w.
        k = [_kinetic_energy(pose, u, w + dw) for dw in (-1.0, 0.0, 1.0)]
        vertex = w - 0.5 * (k[2] - k[0]) / (k[2] - 2 * k[1] + k[0])
        assert vertex == pytest.approx(w, abs=1e-9 * np.linalg.norm(model.theta_gains(pose)))


def test_physical_rho_defaults_to_radius_of_gyration():
    """The stage mass is that of a uniform square lamina of side 112 mm with the
    printed I_C: its radius of gyration sqrt(I_C/m) equals the RMS distance of
    the plate from its centre (computed here on a midpoint grid), and it is
    the physical model's default rho."""
    n = 400
    s = ((np.arange(n) + 0.5) / n - 0.5) * G.stage_side
    rms = math.sqrt(2 * np.mean(s**2))  # mean of x^2 + y^2 over the square
    rho = math.sqrt(G.inertia_c / G.mass)
    assert rho == pytest.approx(rms, rel=1e-5)
    pose = Pose(1e-3, -2e-3, 3 * DEG)
    np.testing.assert_allclose(
        PhysicalModel(rho=rho).theta_gains(pose), PhysicalModel().theta_gains(pose), rtol=1e-13
    )
    # The friction radius 0.3826 a is smaller than the radius of gyration 0.4082 a: rotation costs
    # less against translation, so the stage turns more, in the same direction, by the ratio
    # (rho^2 + |C - T|^2) of the two radii (zero momentum about T).
    friction = PhysicalModel(rho=0.3826 * 112e-3).theta_gains(pose)
    pts = points_of_pose(pose)
    ct2 = float(np.sum((pts["C"] - pts["T"]) ** 2))
    ratio = (rho**2 + ct2) / ((0.3826 * 112e-3) ** 2 + ct2)
    assert ratio > 1.05
    np.testing.assert_allclose(friction, ratio * PhysicalModel().theta_gains(pose), rtol=1e-12)


def test_paper_and_physical_have_opposite_sign_at_home():
    """At home both models turn the stage for every input direction but one,
    the same null direction for both (135 deg, u1 = -u2: the home pose is
    symmetric about the diagonal), and in opposite senses elsewhere."""
    home = Pose(0, 0, 0)
    paper, physical = PaperModel().theta_gains(home), PhysicalModel().theta_gains(home)
    compared = 0
    for u in DIRS:
        p, q = paper @ u, physical @ u
        if abs(q) > 1e-3 * np.linalg.norm(physical):
            assert p * q < 0
            # regression pin (measured 2026-12: -1.0657 in every direction); physical bound: the
            # opposite sign, above (an independent reconstruction of Eq. 13 gave -1.06).
            assert -1.2 < p / q < -1.0
            compared += 1
        else:
            assert u == pytest.approx((-math.sqrt(0.5), math.sqrt(0.5)))
            assert abs(p) < 1e-12 * np.linalg.norm(paper)
    assert compared == len(DIRS) - 1


def test_make_model_names():
    assert isinstance(make_model("paper"), PaperModel)
    assert isinstance(make_model("physical"), PhysicalModel)
    with pytest.raises(ValueError, match="model"):
        make_model("bogus")


STATES = [
    [0, 0, 0, math.pi / 4],  # home, on the manifold
    [1e-3, 2e-3, 1 * DEG, alpha_of_pose(Pose(1e-3, 2e-3, 1 * DEG))],
    [-5e-3, 4e-3, -8 * DEG, alpha_of_pose(Pose(-5e-3, 4e-3, -8 * DEG))],
    [0, 0, 0, math.pi / 4 + 0.1],  # off the manifold alpha = Eq. 11
    [3e-3, -3e-3, 5 * DEG, 0.6],
]


@pytest.mark.parametrize("model", [PaperModel(), PhysicalModel()], ids=["paper", "physical"])
@pytest.mark.parametrize("state", STATES)
def test_lie_bracket_ranks_are_2_3_3(model, state):
    """The paper claims rank(G3) = 4 (Eq. 17). It cannot: phi(X) = alpha -
    atan2(Y_O, X_O) has dphi . g1 = dphi . g2 = 0 everywhere (alphadot of
    Eq. 13 is the time derivative of Eq. 11), so phi is a first integral and
    dphi annihilates every bracket too. The distribution has rank 3 = the
    dimension of the configuration space (x_O, y_O, theta): the stage is
    controllable on the 3-manifold alpha = atan2(Y_O, X_O), and alpha is a
    redundant state. This holds for both models and off the manifold."""
    assert lie_bracket_ranks(model, state) == [2, 3, 3]


@pytest.mark.parametrize("model", [PaperModel(), PhysicalModel()], ids=["paper", "physical"])
@pytest.mark.parametrize("state", STATES)
def test_first_integral_annihilates_g1_to_g5(model, state):
    s = np.asarray(state, float)
    big_x, big_y = s[0] - G.d_x, G.d_y - s[1]
    r2 = big_x**2 + big_y**2
    grad = np.array([big_y / r2, big_x / r2, 0.0, 1.0])  # d/dX of alpha - atan2(Y_O, X_O)
    scale = np.array([G.d_y, G.d_y, 1.0, 1.0])
    h = 1e-4 * scale
    g1, g2 = vector_fields(model)
    g3 = _bracket(g1, g2, h)
    fields = [g1, g2, g3, _bracket(g1, g3, h), _bracket(g2, g3, h)]
    for i, f in enumerate(fields):
        v = f(s)
        # Compare with the same vector field's size in dimensionless units.
        assert abs(grad @ v) <= 1e-6 * np.linalg.norm(v / scale) * (1 + np.linalg.norm(grad * scale)), i
    # The bracket g3 is not in span{g1, g2}: the rank 3 is real.
    m = np.array([f(s) / scale for f in fields[:3]]).T
    sv = np.linalg.svd(m / np.linalg.norm(m, axis=0), compute_uv=False)
    assert sv[2] > 1e-3


def test_state_rate_alpha_dot_is_eq11_derivative():
    model = PhysicalModel()
    pose = Pose(2e-3, -1e-3, 4 * DEG)
    u = np.array([3e-4, -1e-4])
    rate = state_rate(model, [pose.x, pose.y, pose.theta, alpha_of_pose(pose)], u)
    h = 1e-3
    later = Pose(*(pose.as_array() + h * rate[:3]))
    earlier = Pose(*(pose.as_array() - h * rate[:3]))
    assert rate[3] == pytest.approx((alpha_of_pose(later) - alpha_of_pose(earlier)) / (2 * h), rel=1e-6)


def test_sliding_slope_for_fig7_target():
    """The paper prints a = -0.7414 for [1 mm, 2 mm, 1 deg], read "from the
    contour plot for J_c": the slope of the J_c = J_d contour (Eq. 24) with the
    reconstructed Eq. 10 is -0.7414 too. J_d itself (Eq. 23, the direction of
    thetadot = 0 motion at the target) is -0.7279: the line is not tangent to
    the path. The physical model gives -0.6773 and -0.6521."""
    target = Pose(1e-3, 2e-3, 1 * DEG)
    assert sliding_slope(PaperModel(), target) == pytest.approx(-0.7414, abs=5e-4)  # printed in the paper
    # regression pins (measured 2026-12: -0.72793, -0.67728, -0.65212); no printed value or physical
    # bound: they follow from the reconstructed models (J_d is checked against the geometry below).
    assert sliding_slope(PaperModel(), target, line="tangent") == pytest.approx(-0.7279, abs=5e-4)
    assert sliding_slope(PhysicalModel(), target) == pytest.approx(-0.6773, abs=5e-4)
    assert sliding_slope(PhysicalModel(), target, line="tangent") == pytest.approx(-0.6521, abs=5e-4)


@pytest.mark.parametrize("model", [PaperModel(), PhysicalModel()], ids=["paper", "physical"])
def test_contour_slope_is_constant_along_the_contour(model):
    """The "contour" slope is that of the level set of J_c: J_c at a point a
    small step along the line differs from J_d by O(step^2) only, and the
    two readings coincide at theta = 0, where the paths are straight."""
    target = Pose(1e-3, 2e-3, 1 * DEG)
    a = sliding_slope(model, target)
    step = 1e-4
    along = Pose(target.x + step, target.y + a * step, target.theta)
    across = Pose(target.x + step, target.y - step / a, target.theta)
    jd = jc(model, target)
    assert abs(jc(model, along) - jd) < 1e-3 * abs(jc(model, across) - jd)
    flat = Pose(-1e-4, 1e-4, 0.0)
    assert sliding_slope(model, flat) == pytest.approx(sliding_slope(model, flat, line="tangent"), rel=1e-6)


def test_unknown_sliding_line_is_refused():
    with pytest.raises(ValueError, match="line = 'straight' must be one of contour, tangent"):
        sliding_slope(PaperModel(), Pose(0.0, 0.0, 0.0), line="straight")


@pytest.mark.parametrize("model", [PaperModel(), PhysicalModel()], ids=["paper", "physical"])
def test_jc_is_the_slope_of_motion_with_theta_fixed(model):
    """Move O along the slope J_c with theta held, by the geometry alone
    (tips_from_pose, not Eq. 5): the tips move in the null space of G_theta,
    i.e. such a move is one the model makes with thetadot = 0. Across J_c it is not."""
    pose = Pose(-3e-3, 2e-3, -6 * DEG)
    gains = model.theta_gains(pose)

    def tip_step(slope, h=1e-7):
        d = np.array([1.0, slope]) / math.hypot(1.0, slope) * h
        tp = tips_from_pose(Pose(pose.x + d[0], pose.y + d[1], pose.theta))
        tm = tips_from_pose(Pose(pose.x - d[0], pose.y - d[1], pose.theta))
        return np.array([tp.x_q - tm.x_q, tp.y_p - tm.y_p])

    a = jc(model, pose)
    along, across = tip_step(a), tip_step(-1 / a)
    assert abs(gains @ along) < 1e-6 * np.linalg.norm(gains) * np.linalg.norm(along)
    assert abs(gains @ across) > 0.1 * np.linalg.norm(gains) * np.linalg.norm(across)


def _node(theta):
    """X*(theta): where the CoM is over T (x_P^B = C_x, y_Q^B = C_y)."""
    c = math.cos(theta)
    return np.array([G.d_x + G.com_body[0] * c, G.d_y - G.com_body[1] * c])


@pytest.mark.parametrize("deg", [0.0, 1.0, 10.0, -10.0])
def test_thetadot_zero_paths_fan_out_of_the_node_where_the_com_is_over_T(deg):
    """Under thetadot = 0 the CoM moves along C - T, so at fixed theta every
    thetadot = 0 path passes through the node X* (C = T), where G_theta = 0.
    J_c is constant along each ray from X* (the contours of Fig. 6 are rays);
    at theta = 0 the motion is along the ray (straight paths, as the paper
    says), at theta != 0 it is not (the paths curve around the node)."""
    th = math.radians(deg)
    node = _node(th)
    model = PhysicalModel()
    assert np.allclose(model.theta_gains(Pose(*node, th)), 0.0, atol=1e-9)
    target = np.array([0.1e-3, 0.1e-3])
    d = target - node
    along = [jc(model, Pose(*(node + f * d), th)) for f in (0.3, 0.6, 1.0, 1.5)]
    assert np.ptp(along) < 1e-9
    ray_slope = d[1] / d[0]
    if deg == 0.0:
        assert along[0] == pytest.approx(ray_slope, abs=1e-9)
    else:
        assert abs(along[0] - ray_slope) > 0.02


@pytest.mark.parametrize("theta_deg", [-10.0, -1.0, 0.0, 3.0, 10.0])
def test_thetadot_zero_paths_of_the_physical_model_are_log_spirals(theta_deg):
    """Under thetadot = 0 O moves at the constant angle theta to the ray from the
    node X*(theta), and phi - tan(theta) ln r is constant along the path
    (RK4 over 10 mm of travel, kinematics.spiral_invariant)."""
    model = PhysicalModel()
    th = theta_deg * DEG

    def velocity(p):
        pose = Pose(p[0], p[1], th)
        k1, k2 = model.theta_gains(pose)
        v = pose_rate(model, pose, np.array([k2, -k1]))  # u in the null space of G_theta
        return v[:2] / np.linalg.norm(v[:2])

    p = np.array([3e-3, -2e-3])
    lam0 = spiral_invariant(Pose(p[0], p[1], th))
    h = 1e-4
    for _ in range(100):
        v = velocity(p)
        radial = p - node(th)
        angle = math.atan2(cross2(radial, v), radial @ v)
        assert abs(math.remainder(angle - th, math.pi)) < 1e-9  # out of or into the node
        k1 = velocity(p)
        k2 = velocity(p + h / 2 * k1)
        k3 = velocity(p + h / 2 * k2)
        k4 = velocity(p + h * k3)
        p = p + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert spiral_invariant(Pose(p[0], p[1], th)) == pytest.approx(lam0, abs=1e-9)
    assert np.hypot(*(p - [3e-3, -2e-3])) > 9e-3


@pytest.mark.parametrize("model", [PaperModel(), PhysicalModel()], ids=["paper", "physical"])
def test_the_path_of_one_pose_is_the_numpy_rk4_bit_for_bit(model):
    """``integrate_path`` of one pose takes its RK4 steps on floats (the planner's
    roll-outs); they are ``_rk4_step`` on numpy arrays of ``pose_rate``, the same
    numbers to the last bit, over random poses, tip moves and substep counts."""
    from stage_twin.kinematics import _rk4_step, integrate_path

    rng = np.random.default_rng(3)
    for _ in range(20):
        start = np.array([*rng.uniform(-300e-6, 300e-6, 2), math.radians(rng.uniform(-12, 12))])
        u = rng.uniform(-3e-3, 3e-3, 2)
        n = int(rng.integers(2, 12))
        f = lambda p: pose_rate(model, Pose(p[0], p[1], p[2]), u)  # noqa: B023
        path = [start]
        for _ in range(n):
            path.append(_rk4_step(f, path[-1], 1.0 / n))
        got = integrate_path(model, start, u, 1.0, n)
        assert got.shape == (n + 1, 3) and got.dtype == np.float64
        assert np.array_equal(got, np.array(path)), (start, u, n)
