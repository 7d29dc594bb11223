"""DissipationModel (the passive DoF with the guides' dry friction) and its fit."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from stage_twin.controllers.friction_fit import RATIOS, GuideFrictionFit, nominal_guide_ratio
from stage_twin.geometry import Pose, guide_positions, points_of_pose
from stage_twin.kinematics import (
    DissipationModel,
    PhysicalModel,
    integrate_path,
    pose_rate,
    rk4_step_jacobians,
    tip_map,
)
from stage_twin.params import GEOMETRY, CableParams, FrictionParams, TwinParams
from stage_twin.plant.twin import Twin

SPIN = FrictionParams().spin_radius


def _poses_and_directions(n: int, seed: int = 5):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x, y = rng.uniform(-4e-3, 4e-3, 2)
        th = rng.uniform(-0.2, 0.2)
        yield Pose(float(x), float(y), float(th)), rng.normal(size=2)


def _power(pose: Pose, u: np.ndarray, k_g: float, k_h: float):
    """The power of the motion with thetadot w (units of mu N), with v_C and the
    carriages' rates by central differences of the geometry (an independent
    route to the same principle)."""
    a_mat, b = tip_map(pose)
    p = pose.as_array()

    def observed(q: np.ndarray) -> np.ndarray:
        qq = Pose(*q)
        return np.concatenate([points_of_pose(qq)["C"], guide_positions(qq)])

    def power(w: float) -> float:
        pd = np.concatenate([a_mat @ u + b * w, [w]])
        h = 1e-7
        r = (observed(p + h * pd) - observed(p - h * pd)) / (2 * h)
        return (
            math.sqrt(r[0] ** 2 + r[1] ** 2 + SPIN**2 * w * w) + k_g * (abs(r[2]) + abs(r[3])) + k_h * abs(w)
        )

    return power


def _brute_thetadot(power, scale: float) -> float:
    """Golden section on the convex power over +-1000 scale."""
    lo, hi = -1e3 * scale, 1e3 * scale
    for _ in range(200):
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        if power(m1) < power(m2):
            hi = m2
        else:
            lo = m1
    return 0.5 * (lo + hi)


def test_without_guide_or_hinge_friction_it_is_the_physical_model_at_the_spin_radius():
    plain, physical = DissipationModel(spin_radius=SPIN), PhysicalModel(rho=SPIN)
    for pose, u in _poses_and_directions(20):
        assert np.allclose(plain.theta_gains(pose, u=u), physical.theta_gains(pose), rtol=1e-12, atol=0)


@pytest.mark.parametrize("k_g, k_h", [(0.05, 0.0), (0.3, 0.0), (1.0, 0.0), (0.1, 0.01)])
def test_thetadot_is_the_least_dissipation_found_by_brute_force(k_g, k_h):
    model = DissipationModel(guide_ratio=k_g, spin_radius=SPIN, hinge_ratio=k_h)
    for pose, u in _poses_and_directions(12, seed=int(100 * k_g)):
        w = float(model.theta_gains(pose, u=u) @ u)
        power = _power(pose, u, k_g, k_h)
        brute = _brute_thetadot(power, float(np.abs(u).max()))
        # The power is flat at its least (rounding of 1e-9 in it moves w by up to 1e-4):
        # no w dissipates less than the model's, and the two w agree to 1e-3.
        assert power(w) <= power(brute) * (1 + 1e-9)
        assert math.isclose(w, brute, rel_tol=1e-3, abs_tol=1e-6 * float(np.abs(u).max()))


def test_the_gains_are_the_gradient_of_thetadot_and_one_float_equals_the_batch():
    model = DissipationModel(guide_ratio=0.2, spin_radius=SPIN)
    for pose, u in _poses_and_directions(20, seed=9):
        grad = model.theta_gains(pose, u=u)

        def w(v: np.ndarray, at: Pose = pose) -> float:
            return float(model.theta_gains(at, u=v) @ v)

        fd = [(w(u + 1e-7 * e) - w(u - 1e-7 * e)) / 2e-7 for e in np.eye(2)]
        assert np.allclose(grad, fd, rtol=1e-5, atol=1e-6)
        one = model.gain_terms(
            pose.x, pose.y, pose.theta, math.cos(pose.theta), None, (float(u[0]), float(u[1]))
        )
        assert one == pytest.approx(tuple(grad), rel=1e-12, abs=0)


def test_thetadot_depends_on_the_tips_direction_so_a_loop_reversed_is_not_undone():
    """A carriage that stops sliding costs nothing: with guide friction thetadot
    is not odd-linear in u along a path, so the same loop reversed lands
    elsewhere than the loop's mirror image (the physical model: linear)."""
    model = DissipationModel(guide_ratio=0.3, spin_radius=SPIN)
    pose = Pose.from_user(100, 100, 10)
    u_a, u_b = np.array([1e-3, 0.0]), np.array([1e-3, 1e-3])
    w_a = model.theta_gains(pose, u=u_a) @ u_a
    w_b = model.theta_gains(pose, u=u_b) @ u_b
    linear = model.theta_gains(pose, u=u_a) @ u_b
    assert abs(w_b - linear) > 0.1 * abs(w_b)  # not one linear map for both directions
    assert math.isclose(model.theta_gains(pose, u=3 * u_a) @ (3 * u_a), 3 * w_a, rel_tol=1e-12)


def test_the_planners_step_jacobians_are_the_derivatives_of_its_steps():
    model = DissipationModel(guide_ratio=0.1, spin_radius=SPIN)
    start = np.array([1e-3, -2e-3, 0.1])
    u = np.array([0.4e-3, -0.9e-3])
    jac = rk4_step_jacobians(model, start[:, None], u[:, None], 0.5)[0]
    step = lambda z: integrate_path(model, z[:3], z[3:], 0.5, 1)[-1]
    z = np.concatenate([start, u])
    fd = np.array([(step(z + h * e) - step(z - h * e)) / (2 * h) for e, h in zip(np.eye(5), [1e-7] * 5)]).T
    assert np.allclose(jac, fd, rtol=1e-4, atol=1e-6)


def _twin_move(friction: FrictionParams, pose: Pose, path, speed: float = 2e-3):
    params = dataclasses.replace(TwinParams(), friction=friction)
    twin = Twin(params)
    twin.set_pose(pose)
    period = params.substeps * params.timestep
    for _ in range(round(0.5 / period)):
        twin.step((0.0, 0.0))
    p0 = twin.pose().as_array()
    for d in path:
        n = max(1, round(math.hypot(*d) / speed / period))
        for _ in range(n):
            twin.step((d[0] / (n * period), d[1] / (n * period)))
    for _ in range(round(1.0 / period)):
        twin.step((0.0, 0.0))
    return p0, twin.pose().as_array()


def _model_move(model, p0: np.ndarray, path) -> np.ndarray:
    pose = p0
    for d in path:
        pose = integrate_path(model, pose, np.asarray(d, float), 1.0, 20)[-1]
    return pose


@pytest.mark.parametrize("mu, guide", [(0.15, 0.02), (0.05, 0.03)])
def test_the_twin_follows_least_dissipation_with_its_guide_friction(mu, guide):
    """0.5 mm of both tips together at Exp 2's angle: the twin turns the stage
    -0.41 deg (mu 0.15, 0.02 N) and -0.49 deg (mu 0.05, 0.03 N), the
    dissipation model at the twin's ratio within 0.02 deg of it (measured:
    0.019 and 0.0001 deg), the physical model -0.23 deg."""
    friction = dataclasses.replace(FrictionParams(), stage_base_mu=mu, guide_force=guide)
    k_g = guide / (mu * GEOMETRY.mass * 9.81)
    k_h = 2 * friction.hinge_torque / (mu * GEOMETRY.mass * 9.81)
    path = [(0.5e-3, 0.5e-3)]
    p0, twin = _twin_move(friction, Pose.from_user(100, 100, 10), path)
    dissipation = _model_move(DissipationModel(guide_ratio=k_g, spin_radius=SPIN, hinge_ratio=k_h), p0, path)
    physical = _model_move(PhysicalModel(), p0, path)
    miss_physical = abs(physical[2] - twin[2])
    assert miss_physical > math.radians(0.15)
    assert abs(dissipation[2] - twin[2]) < math.radians(0.03)


def _fed(fit: GuideFrictionFit, model, start: Pose, moves) -> None:
    pose = start.as_array()
    for d in moves:
        for p in integrate_path(model, pose, np.asarray(d, float), 1.0, 40):
            fit.observe(Pose(*p), moving=True)
        pose = p
    fit.observe(Pose(*pose), moving=False)


@pytest.mark.parametrize("true_ratio", [0.0, 0.04, 0.12, 0.4])
def test_the_fit_recovers_the_ratio_of_a_dissipation_stage(true_ratio):
    """Poses of a stage that is the model at ``true_ratio``, a tick each 0.05
    mm of tip travel: the fit lands within 15 % (the grid's neighbours are
    30-50 % apart, so a fit that only picked the nearest point would miss)."""
    stage = DissipationModel(guide_ratio=true_ratio, spin_radius=SPIN)
    fit = GuideFrictionFit()
    assert fit.ratio() is None
    _fed(fit, stage, Pose.from_user(0, 0, 0), [(2e-3, 2e-3), (2e-3, -1e-3), (-3e-3, 1e-3), (0, 2e-3)])
    k = fit.ratio()
    assert k is not None
    assert abs(k - true_ratio) <= 0.15 * true_ratio + 0.003


def test_the_prior_is_the_nominal_twins_ratio_and_in_the_grid_span():
    k = nominal_guide_ratio()
    f = FrictionParams()
    assert math.isclose(k, f.guide_force / (f.stage_base_mu * GEOMETRY.mass * 9.81), rel_tol=1e-12)
    assert RATIOS[0] == 0.0 and RATIOS[0] < k < RATIOS[-1]


def test_pose_rate_takes_a_direction_apart_from_the_velocity():
    model = DissipationModel(guide_ratio=0.3, spin_radius=SPIN)
    pose = Pose.from_user(50, -20, 3)
    u = np.array([1e-3, -0.5e-3])
    at_u = pose_rate(model, pose, u)
    unit = (
        pose_rate(model, pose, np.array([1.0, 0.0]), direction=u) * u[0]
        + pose_rate(model, pose, np.array([0.0, 1.0]), direction=u) * u[1]
    )
    assert np.allclose(at_u, unit, rtol=1e-12, atol=0)


def _cable_line() -> tuple[tuple[float, float], tuple[float, float]]:
    """The cable's clamp in {B} [m] and the unit direction in {W} from it to the
    anchor at home (``CableParams``' routing): where and along what it pulls."""
    cable = CableParams()
    ax, ay = cable.attach_home()
    dx, dy = cable.anchor_x - ax, cable.anchor_y - ay
    n = math.hypot(dx, dy)
    return (cable.attach_x, cable.attach_y), (dx / n, dy / n)


def _strokes(model, start: np.ndarray, stroke: float, n: int) -> np.ndarray:
    pose = start
    for _ in range(n):
        for d in ((stroke, 0.0), (-stroke, 0.0)):
            pose = integrate_path(model, pose, np.array(d), 1.0, 40)[-1]
    return pose


def test_a_pull_on_the_stage_makes_a_back_and_forth_creep_towards_it_and_none_without():
    """Without a force w is odd in u: a stroke and its return cancel. With the
    typical cable's 5 mN preload along its line (0.024 mu N at mu 0.15) the
    same five strokes creep the stage, and the creep reverses with the force."""
    point, (dx, dy) = _cable_line()
    pull = 5e-3 / (0.15 * GEOMETRY.mass * 9.81)
    home = np.zeros(3)
    free = DissipationModel(guide_ratio=0.048, spin_radius=SPIN)
    assert np.abs(_strokes(free, home, 0.5e-3, 5)).max() < 1e-9
    pulled = _strokes(
        DissipationModel(
            guide_ratio=0.048, spin_radius=SPIN, force=(pull * dx, pull * dy), force_point=point
        ),
        home,
        0.5e-3,
        5,
    )
    pushed = _strokes(
        DissipationModel(
            guide_ratio=0.048, spin_radius=SPIN, force=(-pull * dx, -pull * dy), force_point=point
        ),
        home,
        0.5e-3,
        5,
    )
    assert np.hypot(*pulled[:2]) > 20e-6
    assert np.allclose(pulled, -pushed, rtol=0.1, atol=1e-7)


@pytest.mark.slow
def test_the_twins_creep_under_the_cable_preload_is_least_dissipation_with_the_pull():
    """The twin with the typical cable, five strokes of +0.5 mm and back on the
    x_Q tip at 1 mm/s from home: -41 um in x and y (``tests/test_creep.py``).
    The dissipation model with the preload as a constant force along the
    cable's line at its clamp: -46 um; within 20 % of the twin's."""
    params = dataclasses.replace(TwinParams(), cable=CableParams.typical())
    twin = Twin(params)
    twin.set_pose(Pose(0.0, 0.0, 0.0))
    period = params.substeps * params.timestep
    for _ in range(round(0.5 / period)):
        twin.step((0.0, 0.0))
    p0 = twin.pose().as_array()
    n = round(0.5e-3 / 1e-3 / period)
    for _ in range(5):
        for v in (1e-3, -1e-3):
            for _ in range(n):
                twin.step((v, 0.0))
    for _ in range(round(1.0 / period)):
        twin.step((0.0, 0.0))
    creep_twin = twin.pose().as_array() - p0
    f = params.friction
    mu_n = f.stage_base_mu * GEOMETRY.mass * 9.81
    point, (dx, dy) = _cable_line()
    pull = params.cable.preload / mu_n
    model = DissipationModel(
        guide_ratio=f.guide_force / mu_n,
        spin_radius=SPIN,
        hinge_ratio=2 * f.hinge_torque / mu_n,
        force=(pull * dx, pull * dy),
        force_point=point,
    )
    creep_model = _strokes(model, p0, 0.5e-3, 5) - p0
    assert creep_twin[0] < -30e-6 and creep_twin[1] < -30e-6
    assert np.allclose(creep_model[:2], creep_twin[:2], rtol=0.2, atol=0)


def test_a_batch_of_any_shape_is_its_poses_one_by_one():
    """``gain_terms`` on arrays that broadcast (poses 3 x 1 x 7, tip velocities
    1 x 5 x 1) gives, entry by entry, what one pose of floats gives: the compiled
    kernel sees the batch flattened in order, and the shape comes back."""
    model = DissipationModel(
        guide_ratio=0.2, spin_radius=SPIN, hinge_ratio=0.01, force=(0.03, -0.02), force_point=(0.01, 0.02)
    )
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-2e-3, 2e-3, (2, 3, 1, 7))
    theta = rng.uniform(-0.2, 0.2, (3, 1, 7))
    u1, u2 = rng.normal(0.0, 1e-3, (2, 1, 5, 1))
    u1[0, 0, 0] = u2[0, 0, 0] = 0.0  # no tip motion: the smooth part's gains
    g0, g1 = model.gain_terms(x, y, theta, np.cos(theta), None, (u1, u2))
    assert g0.shape == g1.shape == (3, 5, 7)
    for i, j, k in np.ndindex(3, 5, 7):
        one = model.gain_terms(
            float(x[i, 0, k]),
            float(y[i, 0, k]),
            float(theta[i, 0, k]),
            float(np.cos(theta[i, 0, k])),
            None,
            (float(u1[0, j, 0]), float(u2[0, j, 0])),
        )
        assert one == pytest.approx((g0[i, j, k], g1[i, j, k]), rel=1e-12, abs=1e-300)
    smooth = model.gain_terms(x, y, theta, np.cos(theta))  # without u: the smooth part alone
    assert np.allclose(np.broadcast_to(smooth[0], (3, 5, 7))[:, 0], g0[:, 0], rtol=1e-12, atol=0)


def test_where_thetadot_passes_through_zero_the_gains_are_still_its_gradient():
    """Along the tip direction where thetadot changes sign (found by bisection)
    w = 0 is no kink without hinge friction, so the gains are the gradient of
    thetadot there, for one pose and for a batch (the numpy batch this replaced
    took w = 0 as a candidate and returned (0, 0) at every such direction)."""
    model = DissipationModel(guide_ratio=0.2, spin_radius=SPIN)
    rng = np.random.default_rng(11)
    for _ in range(10):
        pose = Pose(*rng.uniform(-2e-3, 2e-3, 2), rng.uniform(-0.2, 0.2))

        def w(v: np.ndarray, at: Pose = pose) -> float:
            return float(model.theta_gains(at, u=v) @ v)

        unit = lambda phi: np.array([math.cos(phi), math.sin(phi)])
        phis = np.linspace(0.0, 2 * math.pi, 73)
        a, b = next((p, q) for p, q in itertools.pairwise(phis) if w(unit(p)) * w(unit(q)) < 0)
        for _ in range(100):
            mid = 0.5 * (a + b)
            a, b = (mid, b) if w(unit(mid)) * w(unit(a)) > 0 else (a, mid)
        u = unit(0.5 * (a + b))
        fd = np.array([(w(u + 1e-7 * e) - w(u - 1e-7 * e)) / 2e-7 for e in np.eye(2)])
        assert np.linalg.norm(fd) > 1.0  # [rad/m]: a gradient far from 0
        one = model.theta_gains(pose, u=u)
        batch = np.array(
            model.gain_terms(
                np.array([pose.x]),
                np.array([pose.y]),
                np.array([pose.theta]),
                np.cos([pose.theta]),
                None,
                u[:, None],
            )
        )[:, 0]
        assert np.allclose(one, fd, rtol=1e-5, atol=1e-6) and np.allclose(batch, fd, rtol=1e-5, atol=1e-6)


def test_where_no_cache_can_be_written_the_kernel_compiles_in_memory():
    """numba refuses ``cache=True`` where it can write its cache nowhere (a
    read-only install and home: no cache locator); ``least_dissipation`` then
    compiles without it and gives the same gains."""
    import subprocess
    import sys

    from stage_twin import least_dissipation

    params = DissipationModel(guide_ratio=0.05, spin_radius=SPIN)._kernel
    call = f"gains(1e-3, -2e-3, 0.995, 0.0998, 1e-3, -2e-3, {params}, True)"
    code = (
        "import numba.core.caching as caching\n"
        "caching.CacheImpl._locator_classes = []\n"
        "from stage_twin.least_dissipation import gains\n"
        f"print(repr({call}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == repr(eval(call, {"gains": least_dissipation.gains}))
