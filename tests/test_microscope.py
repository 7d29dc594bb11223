"""The simulated microscope: pixel scale, image axes, accuracy of the image measurement."""

import math

import mujoco
import numpy as np
import pytest

from stage_twin.geometry import Pose, body_to_world
from stage_twin.plant.twin import Twin
from stage_twin.sensing.microscope import (
    Microscope,
    camera_model,
    find_markers,
    fit_rigid,
    image_pose,
    measure_result,
    microscope_for,
    stage_point_pixel,
)

PAPER_TARGETS = [(-100.0, 100.0, 0.0), (100.0, 100.0, 10.0), (100.0, 100.0, -10.0)]


@pytest.fixture(scope="module")
def twin():
    return Twin()


@pytest.fixture(scope="module")
def scope(twin):
    return microscope_for(twin)


def test_pixel_scale_from_the_camera_model(twin, scope):
    m = twin.model
    cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "microscope")
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "sample")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    h = d.cam_xpos[cid][2] - d.site_xpos[sid][2]
    expected = 2 * h * math.tan(math.radians(m.cam_fovy[cid]) / 2) / 480
    cam = scope.camera
    assert cam.m_per_px == pytest.approx(expected, rel=1e-12)
    assert cam.um_per_px == pytest.approx(5.0, abs=0.01)  # h = 50 mm, fovy = 2.75 deg
    # The image agrees: the marks at (0.5, 0) and (0, 0.5) mm are 100 px from the centre.
    ref = scope.reference_markers
    centre = np.array([239.5, 239.5])
    dist_um = np.linalg.norm(ref - centre, axis=1) * cam.um_per_px
    assert sorted(dist_um)[:2] == pytest.approx([500.0, 500.0], abs=1.0)
    # The field of view keeps marks and core in view for a few hundred um and +-10 deg.
    assert min(cam.field_of_view) > 2 * (0.61e-3 + 0.3e-3 * math.sqrt(2))
    # pixel <-> world round trip
    pts = np.array([[1e-4, -2e-4], [-3e-4, 5e-4]])
    np.testing.assert_allclose(cam.pixel_to_world(cam.world_to_pixel(pts)), pts, atol=1e-15)


def test_image_axes_sign_convention(twin, scope):
    """+x moves the marks right (columns up), +y moves them up (rows down),
    +theta turns them counter-clockwise on screen."""
    twin.set_pose(Pose(0.0, 0.0, 0.0))
    ref = find_markers(scope.render(twin.data), scope.marker_radius_px)
    twin.set_pose(Pose.from_user(50.0, 0.0, 0.0))
    moved = find_markers(scope.render(twin.data), scope.marker_radius_px)
    d = np.sort(moved, axis=0) - np.sort(ref, axis=0)
    np.testing.assert_allclose(d[:, 0], 50.0 / scope.camera.um_per_px, atol=0.1)
    np.testing.assert_allclose(d[:, 1], 0.0, atol=0.1)
    twin.set_pose(Pose.from_user(0.0, 50.0, 0.0))
    up = find_markers(scope.render(twin.data), scope.marker_radius_px)
    np.testing.assert_allclose(
        np.sort(up, axis=0)[:, 1] - np.sort(ref, axis=0)[:, 1], -50.0 / scope.camera.um_per_px, atol=0.1
    )
    # mark a at (+0.5 mm, 0) goes up on screen (row decreases) for theta > 0
    twin.set_pose(Pose.from_user(0.0, 0.0, 5.0))
    turned = find_markers(scope.render(twin.data), scope.marker_radius_px)
    a_ref = ref[np.argmax(ref[:, 0])]
    a_new = turned[np.argmax(turned[:, 0])]
    assert a_new[1] < a_ref[1] - 5
    x, y, th = image_pose(twin)
    assert th == pytest.approx(5.0, abs=0.05) and abs(x) < 1 and abs(y) < 1
    twin.set_pose(Pose.from_user(40.0, 0.0, 0.0))
    x, y, th = image_pose(twin)
    assert x == pytest.approx(40.0, abs=0.5) and abs(y) < 0.5 and abs(th) < 0.01


def test_home_measures_zero(twin):
    twin.set_pose(Pose(0.0, 0.0, 0.0))
    x, y, th = image_pose(twin)
    assert abs(x) < 0.05 and abs(y) < 0.05 and abs(th) < 1e-3


@pytest.mark.parametrize("target", PAPER_TARGETS)
def test_accuracy_on_the_paper_targets(twin, target):
    twin.set_pose(Pose.from_user(*target))
    truth = twin.pose().to_user()
    meas = image_pose(twin)
    err = np.subtract(meas, truth)
    assert abs(err[0]) < 1.0 and abs(err[1]) < 1.0, err
    assert abs(err[2]) < 0.05, err


def test_sample_point_pixel_tracks_the_core(twin, scope):
    """Eq. 29 pixel of the sample (O) sits on the centre of the tissue core."""
    pose = Pose.from_user(100.0, 100.0, 10.0)
    twin.set_pose(pose)
    img = scope.render(twin.data).astype(float)
    col, row = stage_point_pixel(scope.camera, pose)
    # the tissue core is pink: red >> green; its centroid is the sample point
    pink = (img[..., 0] - img[..., 1]) > 60
    rr, cc = np.nonzero(pink)
    assert cc.mean() == pytest.approx(col, abs=0.3) and rr.mean() == pytest.approx(row, abs=0.3)
    assert col == pytest.approx(239.5 + 100 / scope.camera.um_per_px, abs=1e-9)
    assert row == pytest.approx(239.5 - 100 / scope.camera.um_per_px, abs=1e-9)
    # a point of {B} (mirrored frame): x_B = +0.5 mm is at -x_W at theta = 0
    np.testing.assert_allclose(
        stage_point_pixel(scope.camera, Pose(0, 0, 0), (0.5e-3, 0)),
        [239.5 - 500 / scope.camera.um_per_px, 239.5],
        atol=1e-9,
    )
    np.testing.assert_allclose(body_to_world(Pose(0, 0, 0), (0.5e-3, 0)), [-0.5e-3, 0])


def test_out_of_view_is_nan_not_a_guess(twin):
    twin.set_pose(Pose.from_user(-2000.0, 2000.0, 0.0))
    assert all(math.isnan(v) for v in image_pose(twin))


def test_grey_is_the_channel_mean(twin, scope):
    """``_grey`` (summed channel by channel) gives exactly sum(R, G, B) / 765 as
    ``sum(axis=-1, dtype=uint16)`` does: on rendered frames, random RGB and RGBA."""
    from stage_twin.sensing.microscope import _grey

    rng = np.random.default_rng(0)
    twin.set_pose(Pose.from_user(60, -40, 5))
    images = [scope.render(twin.data), scope.reference_image]
    images += [rng.integers(0, 256, (37, 53, c), dtype=np.uint8) for c in (3, 4)]
    images.append(np.full((8, 8, 3), 255, np.uint8))
    for img in images:
        g = _grey(img)
        assert g.dtype == np.float64
        np.testing.assert_array_equal(g, img[..., :3].sum(axis=-1, dtype=np.uint16) * (1.0 / 765.0))


def _find_markers_whole_image(image, marker_radius_px=None, threshold=0.3):
    """``find_markers`` as first written: the whole image labelled, grey in float."""
    from scipy.ndimage import binary_dilation
    from skimage.measure import label, regionprops
    from skimage.morphology import disk

    img = np.asarray(image)
    if img.ndim == 3:
        g = img[..., :3].sum(axis=-1, dtype=np.uint16) * (1.0 / 765.0) if img.dtype == np.uint8 else None
        g = img[..., :3].mean(axis=-1, dtype=np.float64) if g is None else g
    else:
        g = img * (1.0 / 255.0) if img.dtype == np.uint8 else img.astype(np.float64)
    h, w = g.shape
    lab = label(g < threshold, connectivity=2)
    out = []
    for reg in regionprops(lab):
        r0, c0, r1, c1 = reg.bbox
        if r0 == 0 or c0 == 0 or r1 == h or c1 == w:
            continue
        if marker_radius_px is not None and not (
            math.pi * marker_radius_px**2 / 2 <= reg.area <= math.pi * marker_radius_px**2 * 2
        ):
            continue
        ra, ca, rb, cb = max(r0 - 3, 0), max(c0 - 3, 0), min(r1 + 3, h), min(c1 + 3, w)
        win = g[ra:rb, ca:cb]
        grown = binary_dilation(lab[ra:rb, ca:cb] == reg.label, structure=disk(2))
        ring = binary_dilation(grown, structure=disk(1)) & ~grown
        bg = float(np.median(win[ring])) if ring.any() else float(np.median(g))
        wts = np.clip(bg - win, 0.0, None) * grown
        if wts.sum() <= 0:
            continue
        rr, cc = np.mgrid[ra:rb, ca:cb]
        out.append(((wts * cc).sum() / wts.sum(), (wts * rr).sum() / wts.sum()))
    return np.array(out, float).reshape(-1, 2)


def test_find_markers_is_the_whole_image_labelling(twin, scope):
    """Labelling only the rectangle around the dark pixels, and thresholding the
    integer channel sums, finds exactly (bit for bit, in the same order) the
    marks of labelling the whole float image: on frames with all marks, marks
    cut by the border, none, the realistic image, and random dark blobs."""
    from stage_twin.params import MicroscopeParams

    rng = np.random.default_rng(2)
    images = []
    for pose in [(0, 0, 0), (60, -40, 5), (-700, 650, 20), (900, 0, -30), (3000, 3000, 0)]:
        twin.set_pose(Pose.from_user(*pose))
        images.append(scope.render(twin.data))
    with Microscope(twin.model, params=MicroscopeParams.typical(), seed=1) as real:
        images.append(real.render(twin.data))
        twin.set_pose(Pose.from_user(-300, 200, 10))
        images.append(real.render(twin.data))
    for _ in range(20):
        img = rng.integers(0, 256, (40, 50, 3)).astype(np.uint8)
        img[rng.random((40, 50)) < 0.6] = 255
        images.append(img)
    found = 0
    for img in images:
        for x in (img, img[..., 0], img / 255.0):
            for radius in (None, scope.marker_radius_px):
                expected = _find_markers_whole_image(x, radius)
                got = find_markers(x, radius)
                assert got.shape == expected.shape and np.array_equal(got, expected)
                found += len(got)
    assert found > 50


def test_roi_view_is_mask_outside(twin):
    """The measured view of a microscope with a roi (its mask made once) is ``mask_outside``."""
    from stage_twin.sensing.microscope import mask_outside

    with Microscope(twin.model, roi=0.7e-3) as roi:
        for pose in [(0, 0, 0), (100, -50, 8)]:
            twin.set_pose(Pose.from_user(*pose))
            img = roi.render(twin.data)
            for x in (img, img / 255.0):
                np.testing.assert_array_equal(roi._view(x), mask_outside(x, roi.camera, 0.7e-3))


def test_the_microscope_renders_the_pixels_of_a_plain_renderer(twin, monkeypatch):
    """The microscope's offscreen buffer is the image's size (less to clear and
    resolve), not the model's 640 px, and it does not draw the geoms a box hides
    from the whole image (``drop_hidden``): the same pixels as a renderer on the
    model's buffer drawing everything, at poses with the glass slide over the
    whole view, across it (its edges and corners in view, where nothing under it
    may be dropped) and away; the model's offwidth is left as it was."""
    from stage_twin.sensing import microscope

    dropped = []
    real = microscope.drop_hidden
    monkeypatch.setattr(microscope, "drop_hidden", lambda s, a: dropped.append(real(s, a)) or dropped[-1])
    vis = twin.model.vis.global_
    before = (vis.offwidth, vis.offheight)
    rng = np.random.default_rng(4)
    poses = [(0, 0, 0), (60, -40, 5), (-700, 650, 20), (4000, -3000, 12), (-7000, -8000, 10)]
    for _ in range(30):  # the slide (10 mm square) edge across the 2.4 mm view
        r, a = rng.uniform(3300, 4700), rng.uniform(0, 2 * math.pi)
        poses.append((r * math.cos(a), r * math.sin(a), rng.uniform(-30, 30)))
    with Microscope(twin.model) as scope, mujoco.Renderer(twin.model, 480, 480) as plain:
        assert (vis.offwidth, vis.offheight) == before == (640, 640)
        assert scope._renderer._mjr_context.offWidth == 480
        assert plain._mjr_context.offWidth == 640
        for pose in poses:
            twin.set_pose(Pose.from_user(*pose))
            plain.update_scene(twin.data, camera="microscope", scene_option=scope._option)
            plain.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            plain.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            np.testing.assert_array_equal(scope.render_ideal(twin.data), plain.render(), err_msg=str(pose))
    assert dropped[0] >= 6  # at home the slide hides the plates, rails, carriages
    assert dropped[3] >= 1  # off the slide the stage plate hides the base plate
    assert len(set(dropped)) >= 3


def test_fit_rigid_recovers_a_transform():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(5, 2))
    phi, t = 0.3, np.array([0.2, -0.1])
    c, s = math.cos(phi), math.sin(phi)
    dst = src @ np.array([[c, -s], [s, c]]).T + t
    p, tt, res = fit_rigid(src, dst)
    assert p == pytest.approx(phi) and tt == pytest.approx(t) and res < 1e-12


def test_measure_result_and_microscope_lifecycle(twin):
    class R:
        final_true = np.array([100e-6, 100e-6, math.radians(-10)])

    meas = measure_result(R())
    assert np.all(np.abs(np.subtract(meas, [100, 100, -10])) < [1.0, 1.0, 0.05]), meas
    with Microscope(twin.model, 240) as small:
        assert small.camera.um_per_px == pytest.approx(10.0, abs=0.02)
        twin.set_pose(Pose.from_user(-100, 100, 0))
        m, img = small.measure(twin.data)
        assert img.shape == (240, 240, 3) and m.valid
        assert m.to_user()[:2] == pytest.approx([-100, 100], abs=1.0)
    with pytest.raises(RuntimeError, match="closed"):
        small.render(twin.data)
    assert camera_model(twin.model).height == pytest.approx(0.05, abs=1e-6)


def test_mujoco_imported_first_without_a_display_is_a_python_error():
    """mujoco imported before stage_twin picks GLFW; with no display the
    renderer would abort the process from C. It is refused as a RuntimeError."""
    import os
    import subprocess
    import sys

    code = (
        "import mujoco\n"
        "from stage_twin.plant.twin import Twin\n"
        "from stage_twin.sensing.microscope import Microscope\n"
        "try:\n"
        "    Microscope(Twin().model)\n"
        "except RuntimeError as e:\n"
        "    print('refused:', e)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "MUJOCO_GL")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-500:]
    assert "refused: MuJoCo chose GLFW" in out.stdout


def test_a_frame_of_the_scene_state_is_the_frame_of_the_data():
    """What a recording hands its microscope process (``scene_state``, a few arrays
    of the stepped MjData, read back by ``scene_data``) renders and measures as the
    MjData itself: mid-move (the poses a step leaves, before its last integration),
    with the cable's tendons in the model and the stain texture on, which reads the
    core's pose; cameras and lights included (without them the image differs)."""
    from stage_twin.params import CableParams, MicroscopeParams, TwinParams
    from stage_twin.sensing.microscope import SCENE_FIELDS, scene_data, scene_state

    twin = Twin(TwinParams(cable=CableParams.typical(), microscope=MicroscopeParams.typical()))
    m = twin.model
    assert m.ntendon > 0
    rng = np.random.default_rng(7)
    with Microscope(m, params=twin.params.microscope) as scope:
        out = None
        for _ in range(4):
            for _ in range(40):
                twin.step(tuple(rng.uniform(-40e-6, 40e-6, 2)))
            state = scene_state(twin.data)
            assert len(state) < 10_000
            out = scene_data(m, state, out)
            seed = int(rng.integers(1 << 30))
            a = scope.render(twin.data, np.random.default_rng(seed))
            b = scope.render(out, np.random.default_rng(seed))
            np.testing.assert_array_equal(a, b)
            assert scope.measure_image(a) == scope.measure_image(b)
        partial = mujoco.MjData(m)  # the geoms' poses alone are not enough
        for name in SCENE_FIELDS:
            if name.startswith("geom_"):
                getattr(partial, name)[...] = getattr(out, name)
        assert not np.array_equal(scope.render_ideal(partial), scope.render_ideal(twin.data))
        for short in (Twin().model, m):  # another model's state, or a cut one
            with pytest.raises(ValueError, match="not one of this model"):
                scene_data(short, state if short is not m else state[:-8])
