"""The numbers behind the paper's figures (study.paper) and their writers
(report.paper_figures): each test would fail if the computation were wrong."""

import dataclasses
import math

import numpy as np
import pytest

from stage_twin.geometry import Pose, centred_workspace, limit_excess
from stage_twin.kinematics import (
    PaperModel,
    PhysicalModel,
    integrate_pose,
    lie_bracket_ranks,
    node,
    spiral_invariant,
)
from stage_twin.loop import MoveConfig, run_move
from stage_twin.params import GEOMETRY as G
from stage_twin.params import TwinParams
from stage_twin.report import paper_figures as pf
from stage_twin.study import paper

DEG = math.pi / 180
FIG7 = Pose(1e-3, 2e-3, 1 * DEG)
EXP1 = Pose.from_user(-100.0, 100.0, 0.0)
EXP2 = Pose.from_user(100.0, 100.0, 10.0)


def _kinematic(
    target: Pose, controller: str = "sliding_mode", model: str = "physical", max_time: float = 5.0
):
    twin = TwinParams()
    twin = dataclasses.replace(twin, sensors=twin.sensors.ideal())
    config = MoveConfig(
        target=target,
        plant="kinematic",
        twin=twin,
        controller=controller,
        model=model,
        max_time=max_time,
        hold_time=0.3,
    )
    return run_move(config)


@pytest.fixture(scope="module")
def exp1_shooting():
    """Exp 1 on the kinematic plant with the shooting controller: settles in ~1 s."""
    r = _kinematic(EXP1, controller="shooting", max_time=10.0)
    assert r.converged
    return r


@pytest.fixture(scope="module")
def exp2_sliding():
    """Exp 2 on the kinematic plant with the three steps: a carriage reaches its guide end."""
    return _kinematic(EXP2, max_time=5.0)


# -- Fig. 8 -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fiber():
    return paper.fiber_calibration_data()


def test_fig8_curve_is_the_papers_fit_at_three_voltages(fiber):
    """y [mm] = 204.2 exp(-0.1763 x + 0.25) - 8.126 (Sec. V), by hand."""
    assert fiber.p == (204.2, -0.1763, 0.25, -8.126)
    for v in (7.5, 9.0, 12.5):
        i = int(np.argmin(np.abs(fiber.voltage - v)))
        x = float(fiber.voltage[i])
        assert abs(x - v) < 0.01
        by_hand = 204.2 * math.exp(-0.1763 * x + 0.25) - 8.126
        assert fiber.distance[i] * 1e3 == pytest.approx(by_hand, rel=1e-12)
    # e.g. 9.0 V -> 204.2 e^(-1.3367) - 8.126 = 204.2 x 0.26272 - 8.126 = 45.52 mm
    assert np.interp(9.0, fiber.voltage, fiber.distance) * 1e3 == pytest.approx(45.52, abs=0.01)
    # The table covers the guide travel: its ends are the curve at 64.41 and 19.08 mm.
    assert fiber.lut_distance[0] == pytest.approx(G.guide_travel[1], rel=1e-12)
    assert fiber.lut_distance[-1] == pytest.approx(G.guide_travel[0], rel=1e-12)


def test_fig8_lookup_table_error_is_within_the_linear_interpolation_bound(fiber):
    """Between entries the table (a chord of a convex curve) lies above the
    curve by at most h^2/8 max|y''|, under a nanometre with 4096 entries."""
    err = fiber.lut_error
    assert np.all(err >= -1e-15)
    assert err.max() <= fiber.lut_error_bound * (1 + 1e-6)
    assert err.max() >= 0.9 * fiber.lut_error_bound  # the bound is reached at the steep end
    h = (fiber.lut_voltage[-1] - fiber.lut_voltage[0]) / (len(fiber.lut_voltage) - 1)
    y2 = 204.2 * 0.1763**2 * math.exp(-0.1763 * fiber.lut_voltage[0] + 0.25) * 1e-3  # [m/V^2]
    assert fiber.lut_error_bound == pytest.approx(h * h / 8 * y2, rel=1e-9)
    assert fiber.lut_error_bound < 1e-9


def test_fig8_adc_count_is_3_um_at_home_and_saturates_below_36_85_mm(fiber):
    """One count 20 V / 2^16 times |dy/dx| = 0.1763 (y - p4): 2.993 um at 47.5 mm."""
    lsb = 20.0 / 2**16
    assert fiber.lsb == pytest.approx(lsb)
    assert fiber.home_resolution == pytest.approx(0.1763 * (47.5 + 8.126) * lsb * 1e-3, rel=1e-12)
    assert fiber.home_resolution == pytest.approx(3.0e-6, abs=0.01e-6)
    # linear in y along the travel
    np.testing.assert_allclose(
        fiber.resolution, 0.1763 * (fiber.travel * 1e3 + 8.126) * lsb * 1e-3, rtol=1e-12
    )
    # +10 V is y = 204.2 e^(-1.513) - 8.126 = 36.85 mm
    assert fiber.saturation_distance * 1e3 == pytest.approx(
        204.2 * math.exp(-1.763 + 0.25) - 8.126, rel=1e-12
    )
    assert fiber.saturation_distance == pytest.approx(36.85e-3, abs=0.01e-3)


# -- workspace ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def workspace():
    return paper.workspace_data(n=71)


def test_workspace_extents_against_the_papers(workspace):
    """Sec. V: 63 x 63 mm at 0 deg is the PZT strokes alone; with the guide
    travel [19.08, 64.41] mm the region at 0 deg is x_O in [D_x + 19.08,
    D_x + 64.41] = [-28.42, 16.91] mm, y_O in [D_y - 64.41, D_y - 19.08]
    (by hand: x_P^B = X_O, y_Q^B = Y_O at theta = 0); at +-10 deg the
    largest centred square is 31.9 mm against the paper's 32."""
    lo, hi = G.guide_travel
    zero = workspace.slice(0.0)
    assert zero.centred_side["strokes"] == pytest.approx(63e-3, abs=1e-9)
    assert zero.extent["strokes"] == pytest.approx((-31.5e-3, 31.5e-3, -31.5e-3, 31.5e-3), abs=1e-9)
    assert zero.extent["mechanism"] == pytest.approx(
        (G.d_x + lo, G.d_x + hi, G.d_y - hi, G.d_y - lo), abs=1e-9
    )
    assert zero.centred_side["mechanism"] == pytest.approx(2 * (G.d_x + hi), abs=1e-9)
    for deg in (10.0, -10.0):
        side = workspace.slice(deg * DEG).centred_side["mechanism"]
        assert side == pytest.approx(32e-3, abs=0.5e-3)
        # geometry.centred_workspace grows a grid-checked square in 0.1 mm steps
        assert 0 <= side - centred_workspace(deg * DEG) < 0.2e-3 + 1e-9
    # The ADC cuts the top: y_Q^B = (D_y - y_O) >= 36.85 mm at 0 deg.
    assert zero.extent["sensed"][3] == pytest.approx(G.d_y - 36.849e-3, abs=0.01e-3)


def test_workspace_grid_is_geometry_limit_excess(workspace):
    rng = np.random.default_rng(3)
    for sl in workspace.slices:
        for _ in range(20):
            iy, ix = rng.integers(0, len(sl.x), 2)
            pose = Pose(float(sl.x[ix]), float(sl.y[iy]), sl.theta)
            np.testing.assert_allclose(sl.excess[:4, iy, ix], limit_excess(pose), atol=1e-12)
        inside = sl.reachable("mechanism")
        assert inside.any() and not inside.all()
        assert np.all(sl.reachable("sensed") <= inside)


def test_hand_rotation_range(workspace):
    """PZTs at home: y_Q^B = PQ sin(45 deg - theta) must stay in [19.08, 64.41] mm,
    which is +-28.5 deg by construction of the guide travel (params); the ADC
    (y_Q^B >= 36.85 mm) allows theta <= 45 - asin(36.85 / 67.18) = 11.7 deg."""
    lo, hi = workspace.hand_range
    assert (math.degrees(lo), math.degrees(hi)) == pytest.approx((-28.5, 28.5), abs=1e-9)
    pq = math.hypot(G.d_x, G.d_y)
    s_lo, s_hi = workspace.hand_range_sensed
    assert math.degrees(s_lo) == pytest.approx(-28.5, abs=1e-9)
    assert s_hi == pytest.approx(math.pi / 4 - math.asin(workspace.saturation_distance / pq), abs=1e-12)
    assert math.degrees(s_hi) == pytest.approx(11.73, abs=0.01)


def test_angle_reach_names_the_limit_that_stopped_a_run(exp2_sliding, exp1_shooting):
    reach = paper.angle_reach([exp2_sliding, exp1_shooting])
    stopped, settled = reach
    assert not stopped.converged and "hardware limit" in exp2_sliding.reason
    # the limit named in the reason, found again from the final pose
    assert stopped.stopped_by in paper.LIMIT_NAMES[:4]
    assert stopped.stopped_by in exp2_sliding.reason
    theta = exp2_sliding.samples["theta"]
    assert abs(stopped.largest_theta) == pytest.approx(np.abs(theta).max())
    assert stopped.target_theta == pytest.approx(10 * DEG)
    assert settled.converged and settled.stopped_by is None
    assert abs(settled.largest_theta) < 1e-5  # the shooting plan's loop of the tips turns it a little


# -- controllability -----------------------------------------------------------------------------
def test_lie_bracket_ranks_are_2_3_3_over_the_workspace():
    """Eq. 17 claims rank(G3) = 4; at every grid point and for both models it
    is 3, with a gap of > 1e4 between the third singular value of G2 and the
    fourth of G3, and the same as ``kinematics.lie_bracket_ranks``."""
    for model in ("paper", "physical"):
        m = paper.rank_map(model, thetas_deg=(-10.0, 5.0), half_span=10e-3, n=3)
        ok = m.ranks[..., 0] >= 0
        assert ok.all()
        assert np.all(m.ranks[ok] == [2, 3, 3])
        assert np.nanmin(m.smallest_sv[..., 1]) > 1e-2
        assert np.nanmax(m.smallest_sv[..., 2]) < 1e-6
        pose = Pose(float(m.x[0]), float(m.y[2]), float(m.thetas[1]))
        state = [pose.x, pose.y, pose.theta, math.atan2(G.d_y - pose.y, pose.x - G.d_x)]
        model_obj = PaperModel() if model == "paper" else PhysicalModel()
        assert lie_bracket_ranks(model_obj, state, rtol=paper.RANK_RTOL) == list(m.ranks[1, 2, 0])


def test_first_integral_is_constant_along_an_integrated_kinematic_path(exp2_sliding):
    """Eq. 13 with alpha a state of its own, driven by a run's inputs: alpha
    changes by tenths of a radian while alpha - atan(Y_O / X_O) stays put."""
    fi = paper.first_integral_trace(exp2_sliding)
    assert fi.alpha_range > 0.05
    for phi in fi.phi_model.values():
        assert np.abs(phi).max() < 1e-12
    # On the kinematic plant the carriage is where the pose puts it.
    assert np.abs(fi.phi_mechanism).max() < 1e-12
    # Off the manifold too: start with alpha 0.1 rad away from Eq. 11.
    s = exp2_sliding.samples
    u = np.stack([s["u1"], s["u2"]], axis=1)[:-1]
    start = [0.0, 0.0, 0.0, math.pi / 4 + 0.1]
    states = paper.integrate_state(PaperModel(), start, u, np.diff(s["t"]))
    phi = paper.phi_of_states(states)
    assert np.ptp(states[:, 3]) > 0.05
    np.testing.assert_allclose(phi, 0.1, atol=1e-12)
    # ...and the integration did follow the run (the plant used the physical model).
    states = paper.integrate_state(PhysicalModel(), [0.0, 0.0, 0.0, math.pi / 4], u, np.diff(s["t"]))
    np.testing.assert_allclose(states[:, 0], s["x"], atol=1e-9)
    np.testing.assert_allclose(states[:, 2], s["theta"], atol=1e-9)


def test_first_integral_on_the_twin_is_at_the_loop_residual():
    r = run_move(MoveConfig(target=EXP2, plant="twin", max_time=0.3, hold_time=0.1))
    fi = paper.first_integral_trace(r)
    assert np.ptp(r.samples["theta"]) > 1e-3  # the twin turned
    assert np.abs(fi.phi_mechanism).max() < 1e-6
    assert all(np.abs(v).max() < 1e-12 for v in fi.phi_model.values())


# -- mismatch ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mismatch():
    return paper.mismatch_map_data(
        thetas_deg=(0.0, 10.0), half_span=3e-3, n=2, directions_deg=(0.0, 90.0), frictions=("off", "patch")
    )


def test_mismatch_map_axes_match_mismatch_table(mismatch):
    from stage_twin.study.mismatch import mismatch_table

    assert mismatch.twin.shape == (2, 2, 2, 2, 2)
    # friction "patch", theta 10 deg, y = -3 mm, x = +3 mm, direction 90 deg
    pose = Pose(3e-3, -3e-3, 10 * DEG)
    (row,) = mismatch_table([pose], (90.0,), ("patch",))
    assert mismatch.twin[1, 1, 0, 1, 1] == pytest.approx(row.twin, rel=1e-9)
    for m in ("paper", "physical", "friction"):
        assert mismatch.predictions[m][1, 1, 0, 1, 1] == pytest.approx(row.predictions[m], rel=1e-9)


def test_mismatch_ratios(mismatch):
    """docs/model_mismatch.md: with friction off the physical model is the
    twin within 0.1 % and Eq. 10 has the wrong sign (-1.07 at home); with the
    stage-base patch only the friction-radius model is the twin."""
    phys, pap, fric = (mismatch.ratio(m) for m in ("physical", "paper", "friction"))
    ok = np.isfinite(phys[0])
    assert ok.sum() >= 12
    np.testing.assert_allclose(phys[0][ok], 1.0, atol=2e-3)
    assert np.all(pap[0][ok] < 0)
    np.testing.assert_allclose(fric[1][np.isfinite(fric[1])], 1.0, atol=2e-3)
    assert 0.85 < np.nanmedian(phys[1]) < 0.92
    assert mismatch.sign_wrong("paper") == pytest.approx(1.0)
    assert mismatch.sign_wrong("physical") == 0.0


# -- spirals ----------------------------------------------------------------------------------------
def test_spiral_invariant_is_constant_along_thetadot_zero_paths():
    model = PhysicalModel()
    for deg in (1.0, 10.0, -10.0):
        th = deg * DEG
        x_star = node(th)
        seed = Pose(x_star[0] + 10e-3, x_star[1] - 4e-3, th)
        path = paper.null_path(model, seed, -15e-3, 100e-6)
        assert len(path) > 50
        assert np.all(path[:, 2] == th)  # the field has no theta component
        inv = np.unwrap([spiral_invariant(Pose(*map(float, p))) for p in path])
        assert np.ptp(inv) < 1e-7
        r = np.hypot(path[:, 0] - x_star[0], path[:, 1] - x_star[1])
        assert r.max() / r.min() > 1.5  # a real stretch of spiral, not a point


def test_spiral_invariant_with_integrate_pose_and_u2_from_g1_g2():
    """Holding u2 = -(G1/G2) u1 over each step with ``kinematics.integrate_pose``
    (what the controller does for a tick): the invariant and theta drift by
    O(step), halving with the step, so they are constant in the limit."""
    model = PhysicalModel()
    th = 10 * DEG
    x_star = node(th)

    def drift(step: float) -> tuple[float, float]:
        p = np.array([x_star[0] + 12e-3, x_star[1], th])
        inv = [spiral_invariant(Pose(*p))]
        for _ in range(round(6e-3 / step)):
            g1, g2 = model.theta_gains(Pose(*p))
            u = np.array([1.0, -g1 / g2])
            speed = np.linalg.norm(integrate_pose(model, p, u, 1e-6, 1)[:2] - p[:2]) / 1e-6
            p = integrate_pose(model, p, u * step / speed, 1.0, 1)
            inv.append(spiral_invariant(Pose(*p)))
        return float(np.ptp(np.unwrap(inv))), abs(p[2] - th)

    coarse, fine = drift(200e-6), drift(100e-6)
    assert fine[0] < 3e-3 and fine[1] < 1e-4
    assert coarse[0] / fine[0] == pytest.approx(2.0, rel=0.1)
    assert coarse[1] / fine[1] == pytest.approx(2.0, rel=0.1)


@pytest.fixture(scope="module")
def fig7_run():
    r = _kinematic(FIG7, model="paper", max_time=8.0)
    assert np.any(r.samples["phase"] >= 2)  # step 2 starts at 6.8 s
    return r


@pytest.fixture(scope="module")
def spirals(fig7_run):
    return paper.spiral_data(targets=(FIG7, EXP1, EXP2), run=fig7_run, seeds=6)


@pytest.mark.slow
def test_spiral_panels_slopes_nodes_and_line_angles(spirals):
    fig7, exp1, exp2 = spirals.panels
    assert round(fig7.slopes["paper"], 4) == -0.7414  # Sec. IV-D
    np.testing.assert_allclose(fig7.node, node(FIG7.theta))
    np.testing.assert_allclose(fig7.nodes["physical"], node(FIG7.theta), atol=1e-9)
    nx, ny = (float(v) for v in fig7.nodes["paper"])
    assert np.linalg.norm(PaperModel().theta_gains(Pose(nx, ny, FIG7.theta))) < 1e-9
    # The sliding line is a ray from the model's node: it passes through it.
    for pn in (fig7, exp2):
        for m in ("paper", "physical"):
            nx, ny = pn.nodes[m]
            assert ny - pn.target.y == pytest.approx(pn.slopes[m] * (nx - pn.target.x), abs=1e-7)
    # Line to path angle: theta (physical), theta / 2 (Eq. 10), 0 at theta = 0.
    for pn in (fig7, exp1, exp2):
        th = pn.target.theta
        np.testing.assert_allclose(pn.line_angle["physical"], th, atol=1e-6)
        np.testing.assert_allclose(pn.line_angle["paper"], th / 2, atol=1e-6)
    for inv in fig7.invariants + exp2.invariants:
        assert np.ptp(inv) < 1e-4
    # Step 2 meets the line only at the node (within 1e-60 m at 1 deg, 0.1 um at 10 deg).
    assert fig7.meeting_radius < 1e-60 and exp2.meeting_radius < 1e-7
    assert math.isnan(exp1.meeting_radius)


def test_step1_end_is_where_the_fig7_run_started_step_2(spirals, fig7_run):
    s = fig7_run.samples
    j = int(np.argmax(s["phase"] >= 2))
    # the run's own start of step 2 is kept for its model...
    np.testing.assert_allclose(spirals.panels[0].step2_start["paper"], [s[k][j] for k in ("x", "y", "theta")])
    # ...and the integrated step 1 lands within the run's rotation tolerance of it
    end = paper.step1_end(PaperModel(), FIG7)
    assert end[2] == pytest.approx(FIG7.theta, abs=1e-12)
    assert np.hypot(end[0] - s["x"][j], end[1] - s["y"][j]) < 20e-6
    assert np.hypot(end[0], end[1]) > 4e-3  # step 1 moves O by millimetres


# -- Fig. 10-12 -------------------------------------------------------------------------------------
def test_load_runs_from_a_results_folder_is_the_move_results(tmp_path, exp1_shooting, exp2_sliding):
    from stage_twin.study.experiments import load_experiment, write_results

    write_results(tmp_path, load_experiment("exp1"), [exp1_shooting, exp1_shooting])
    runs = paper.load_runs(tmp_path)
    assert len(runs) == 2
    direct = paper.load_runs(exp1_shooting)[0]
    for r in runs:
        assert r.controller == "shooting" and r.converged
        assert r.target.as_array() == pytest.approx(direct.target.as_array())
        np.testing.assert_allclose(r.final, direct.final, atol=1e-12)
        for k in ("t", "x", "theta", "u1", "y_qb"):
            np.testing.assert_array_equal(r.samples[k], direct.samples[k])
    assert paper.load_runs([exp2_sliding])[0].end.as_array() == pytest.approx(exp2_sliding.final_true)


def test_fig10_frames_image_pose_and_centre_lines(exp1_shooting):
    frames = paper.microscope_frames(exp1_shooting, height_px=240)
    (run,) = frames.runs
    cam = frames.camera
    assert cam.height_px == 240
    assert run.paper is not None and run.paper["experiment"] == "exp1"
    for fr in (run.start, run.end):
        assert fr.image.shape == (240, 240, 3)
        assert fr.measured.valid
        x, y, th = fr.measured.to_user()
        tx, ty, tth = fr.pose.to_user()
        assert abs(x - tx) < 2.0 and abs(y - ty) < 2.0 and abs(th - tth) < 0.02
        np.testing.assert_allclose(fr.core_px, cam.world_to_pixel([fr.pose.x, fr.pose.y]), atol=1e-9)
        # the two centre lines cross at the core and are perpendicular
        mids = fr.centre_lines_px.mean(axis=1)
        np.testing.assert_allclose(mids, [fr.core_px, fr.core_px], atol=1e-9)
        d0, d1 = (line[1] - line[0] for line in fr.centre_lines_px)
        assert abs(d0 @ d1) < 1e-9 * (d0 @ d0)
    # from home the core moved by the target: -100 um in x is 20 px left, +100 um in y 20 px up
    assert run.start.pose == Pose(0.0, 0.0, 0.0)
    shift = (run.end.core_px - run.start.core_px) * cam.um_per_px
    assert shift == pytest.approx([-100.0, -100.0], abs=0.01)


def test_fig11_core_trace_in_pixels(exp1_shooting, exp2_sliding):
    traces = paper.core_traces([exp1_shooting, exp2_sliding])
    cam = traces.camera
    t1, t2 = traces.traces
    s = exp1_shooting.samples
    np.testing.assert_allclose(t1.px, cam.world_to_pixel(np.stack([s["x"], s["y"]], axis=1)), atol=1e-9)
    # home is the image centre; the target is 20 px left and 20 px up
    centre = ((cam.width_px - 1) / 2, (cam.height_px - 1) / 2)
    np.testing.assert_allclose(t1.target_px, [centre[0] - 20.0, centre[1] - 20.0], atol=0.01)
    assert t1.in_view.all()
    assert np.hypot(*t1.final_error) < 1e-8
    assert 0 < t2.in_view.mean() < 1  # Exp 2 leaves the 2.4 mm field on its way


def test_fig12_error_traces(exp1_shooting, exp2_sliding):
    et = paper.error_traces(exp2_sliding, [exp1_shooting])
    assert list(et.sets) == ["sliding_mode", "shooting"]
    (tr,) = et.sets["sliding_mode"]
    s = exp2_sliding.samples
    np.testing.assert_allclose(tr.error[:, 0], EXP2.x - s["x_meas"])
    np.testing.assert_allclose(tr.error[:, 2], EXP2.theta - s["theta_meas"])
    np.testing.assert_allclose(tr.u[:, 1], s["u2"])
    np.testing.assert_allclose(tr.final_error, EXP2.as_array() - exp2_sliding.final_true)
    assert tr.paper is not None and tr.paper["experiment"] == "exp2"
    (sh,) = et.sets["shooting"]
    assert np.abs(sh.final_error[:2]).max() < 1e-8


# -- writers ------------------------------------------------------------------------------------------
def _read_csv(path):
    import pyarrow.csv as pacsv

    return pacsv.read_csv(path).to_pydict()


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("paper_figures")


def _written(out, name: str, out_dir) -> None:
    """A PNG of some size and CSVs with rows, named after the figure."""
    assert out.name == name and name in pf.FIGURE_WRITERS
    assert out.png == out_dir / f"{name}.png" and out.png.stat().st_size > 10_000
    assert out.png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.csv
    for c in out.csv:
        assert c.parent == out_dir and c.name.startswith(name)
        assert len(next(iter(_read_csv(c).values()))) > 0
    assert math.isfinite(out.headline.value) and str(out.headline)


def test_write_fig8(fiber, out_dir):
    out = pf.write_fig8(fiber, out_dir)
    _written(out, "fig8", out_dir)
    assert out.headline.value == pytest.approx(2.993, abs=1e-3) and out.headline.paper is None
    res = _read_csv(out_dir / "fig8_resolution.csv")
    assert np.interp(47.5, res["y_qb_mm"], res["count_um"]) == pytest.approx(2.993, abs=1e-3)
    curve = _read_csv(out_dir / "fig8_curve.csv")
    v = np.array(curve["voltage_V"])
    np.testing.assert_allclose(curve["distance_mm"], 204.2 * np.exp(-0.1763 * v + 0.25) - 8.126, rtol=1e-12)


@pytest.mark.parametrize("planted", ["fig8.png", "fig8_curve.csv"])
def test_a_figure_is_never_written_through_a_symbolic_link(fiber, tmp_path, planted):
    """A link planted where a figure or its data goes is refused (``OutputError``,
    naming it) and the file it points to stays as it was; no temporary file is left."""
    from stage_twin.files import OutputError

    outside = tmp_path / "outside.txt"
    outside.write_text("keep")
    out = tmp_path / "out"
    out.mkdir()
    (out / planted).symlink_to(outside)
    with pytest.raises(OutputError, match=f"{planted}.*symbolic link"):
        pf.write_fig8(fiber, out)
    assert outside.read_text() == "keep"
    assert not list(out.glob(".*.tmp"))


def test_write_workspace(workspace, out_dir, exp2_sliding, exp1_shooting):
    reach = paper.angle_reach([exp2_sliding, exp1_shooting])
    out = pf.write_workspace(workspace, out_dir, reach)
    _written(out, "workspace", out_dir)
    assert out.headline.value == pytest.approx(31.86, abs=0.01) and out.headline.paper == 32.0
    ext = _read_csv(out_dir / "workspace_extents.csv")
    rows = {(t, r): i for i, (t, r) in enumerate(zip(ext["theta_deg"], ext["region"]))}
    assert ext["centred_side_mm"][rows[(0.0, "strokes")]] == pytest.approx(63.0)
    assert ext["paper_side_mm"][rows[(0.0, "strokes")]] == 63.0
    assert ext["x_lo_mm"][rows[(0.0, "mechanism")]] == pytest.approx(-47.5 + 19.079, abs=1e-3)
    got = _read_csv(out_dir / "workspace_reach.csv")
    assert got["stopped_by"] == [reach[0].stopped_by, ""]


@pytest.mark.slow
def test_write_controllability(exp2_sliding, out_dir):
    data = paper.controllability_data(thetas_deg=(0.0, 10.0), n=3, run=exp2_sliding)
    out = pf.write_controllability(data, out_dir)
    _written(out, "controllability", out_dir)
    assert (out.headline.value, out.headline.paper) == (3, 4)
    ranks = _read_csv(out_dir / "controllability_ranks.csv")
    assert len(ranks["model"]) == 2 * 2 * 9
    assert set(ranks["rank_g3"]) == {3} and set(ranks["rank_g2"]) == {3} and set(ranks["rank_g1"]) == {2}
    phi = _read_csv(out_dir / "controllability_first_integral.csv")
    assert len(phi["t_s"]) == len(exp2_sliding.samples["t"])
    assert max(abs(v) for v in phi["phi_eq13_paper_rad"]) < 1e-12


@pytest.mark.slow
def test_write_mismatch(mismatch, out_dir):
    with pytest.raises(ValueError, match="4 input directions"):
        pf.write_mismatch(mismatch, out_dir)
    # The picture splits each cell into four directions: add phi + 180 deg (thetadot is odd in u).
    four = dataclasses.replace(
        mismatch,
        directions_deg=np.array([0.0, 90.0, 180.0, 270.0]),
        twin=np.concatenate([mismatch.twin, -mismatch.twin], axis=-1),
        predictions={k: np.concatenate([v, -v], axis=-1) for k, v in mismatch.predictions.items()},
        near_null=np.concatenate([mismatch.near_null] * 2, axis=-1),
    )
    out = pf.write_mismatch(four, out_dir)
    _written(out, "mismatch", out_dir)
    assert out.headline.value == pytest.approx(-1.07, abs=0.01) and out.headline.paper == 1.0
    table = _read_csv(out_dir / "mismatch_map.csv")
    assert len(table["twin_rad_s"]) == four.twin.size


def test_write_spirals(spirals, out_dir):
    out = pf.write_spirals(spirals, out_dir)
    _written(out, "spirals", out_dir)
    assert round(out.headline.value, 4) == -0.7414 and out.headline.paper == -0.7414
    lines = _read_csv(out_dir / "spirals_lines.csv")
    by = {(t, m): i for i, (t, m) in enumerate(zip(lines["theta_deg"], lines["model"]))}
    assert lines["line_angle_deg_max"][by[(10.0, "physical")]] == pytest.approx(10.0, abs=1e-4)
    assert lines["line_angle_deg_max"][by[(10.0, "paper")]] == pytest.approx(5.0, abs=1e-4)


def test_write_fig10(exp1_shooting, out_dir):
    out = pf.write_fig10(paper.microscope_frames(exp1_shooting, height_px=240), out_dir)
    _written(out, "fig10", out_dir)
    assert out.headline.paper == 0.01  # Table II, Exp 1, row I, theta
    assert abs(out.headline.value) < 0.02
    frames = _read_csv(out_dir / "fig10_frames.csv")
    assert frames["frame"] == ["start", "end"]
    assert frames["image_x_um"][1] == pytest.approx(-100.0, abs=2.0)


def test_write_fig11(exp1_shooting, exp2_sliding, out_dir):
    out = pf.write_fig11(paper.core_traces([exp1_shooting, exp2_sliding]), out_dir)
    _written(out, "fig11", out_dir)
    assert out.headline.paper == pytest.approx(math.hypot(-100.22 + 100, 100.16 - 100))
    assert out.headline.value < 0.01  # um: the kinematic shooting run ends on the target
    trace = _read_csv(out_dir / "fig11_trace.csv")
    n = len(exp1_shooting.samples["t"]) + len(exp2_sliding.samples["t"])
    assert len(trace["col_px"]) == n


@pytest.mark.slow
def test_write_fig12(exp1_shooting, exp2_sliding, out_dir):
    out = pf.write_fig12(paper.error_traces([exp1_shooting], exp2_sliding), out_dir)
    _written(out, "fig12", out_dir)
    assert out.headline.paper == pytest.approx(math.hypot(-100 + 99.91, 100 - 99.97))
    traces = _read_csv(out_dir / "fig12_traces.csv")
    assert set(traces["set"]) == {"shooting", "sliding_mode"}
    s = exp1_shooting.samples
    k = len(s["t"])
    np.testing.assert_allclose(traces["e_x_um"][:k], (EXP1.x - s["x_meas"]) * 1e6)
    np.testing.assert_allclose(traces["u2_um_s"][:k], s["u2"] * 1e6)
