"""The realistic microscope (``MicroscopeParams``): off by default and then
bit-identical to the ideal image and I rows; each step of image formation
does what it says; the image measurement's error grows with noise and blur;
a pixel-scale error e gives an I-row error of e times the displacement; the
fiducials are still found at typical settings, and where they are not the
frame is rejected with a reason."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from stage_twin.geometry import Pose
from stage_twin.loop import MoveConfig
from stage_twin.params import MicroscopeParams, ParameterError, TwinParams, with_overrides
from stage_twin.plant.twin import Twin
from stage_twin.sensing.microscope import (
    Microscope,
    TissueTexture,
    form_image,
    frame_seed,
    measure_result,
    microscope_for,
)

PAPER_TARGETS = [(-100.0, 100.0, 0.0), (100.0, 100.0, 10.0), (100.0, 100.0, -10.0)]

IDEAL_I_ROWS = {
    (-100.0, 100.0, 0.0): (-100.00321356659236, 99.99663712260195, 0.002172936164191807),
    (100.0, 100.0, 10.0): (99.93379699003528, 99.9539562786914, 9.997655769606357),
    (100.0, 100.0, -10.0): (99.98937690085855, 100.03578743220598, -10.003592044713299),
}
"""Regression pin: ``measure_result`` (um, um, deg) at the paper's targets with
the default twin, measured at commit bf3ac4b, before the microscope had
parameters; compared within ``I_ROW_TOLERANCE`` (the image is rendered by
whatever OpenGL the machine has, and its floats by whatever SIMD kernels)."""

I_ROW_TOLERANCE = (0.01, 0.01, 1e-4)
"""(um, um, deg): a tenth of the 0.1 um settle band, a hundredth of the
paper's smallest I-row spread (Table II, 0.42 um)."""

SWITCHED_OFF = dataclasses.replace(MicroscopeParams(), tissue_feature=40e-6, texture_seed=7)
"""No texture, blur, noise or vignetting; the texture's own fields moved: off."""


@pytest.fixture(scope="module")
def twin():
    return Twin()


class _Result:
    """What ``measure_result`` reads of a MoveResult."""

    def __init__(self, pose, params: MicroscopeParams | None = None, seed: int = 0):
        self.final_true = Pose.from_user(*pose).as_array()
        self.seed = seed
        twin = TwinParams() if params is None else TwinParams(microscope=params)
        self.config = MoveConfig(target=Pose(0.0, 0.0, 0.0), twin=twin)


# -- off by default ----------------------------------------------------------------------------


def test_default_microscope_is_the_ideal_image(twin):
    assert not TwinParams().microscope.enabled and TwinParams().microscope.scale_error == 0
    assert MicroscopeParams.typical().enabled and not SWITCHED_OFF.enabled
    for target, pinned in IDEAL_I_ROWS.items():
        got = measure_result(_Result(target))
        assert measure_result(_Result(target, SWITCHED_OFF)) == got
        assert np.all(np.abs(np.subtract(got, pinned)) <= I_ROW_TOLERANCE), (got, pinned)
    scope = microscope_for(twin)
    twin.set_pose(Pose.from_user(100.0, 100.0, 10.0))
    img = scope.render(twin.data)
    assert form_image(img, MicroscopeParams()) is img
    off = Twin(TwinParams(microscope=SWITCHED_OFF))
    off.set_pose(Pose.from_user(100.0, 100.0, 10.0))
    assert np.array_equal(microscope_for(off).render(off.data), img)


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"microscope.blur": -1.0}, "microscope.blur = -1.0 must be >= 0"),
        ({"microscope.photons": 0.5}, "microscope.photons = 0.5 must be >= 1"),
        ({"microscope.vignetting": 1.0}, "microscope.vignetting = 1.0 must be <= 0.9"),
        ({"microscope.scale_error": 0.6}, "microscope.scale_error = 0.6 must be <= 0.5"),
        ({"microscope.tissue_contrast": -0.1}, "microscope.tissue_contrast = -0.1 must be >= 0"),
        ({"microscope.tissue_feature": 0.0}, "microscope.tissue_feature = 0.0 must be >= 1e-06"),
        ({"microscope.texture_seed": 1.5}, "must be a whole number"),
    ],
)
def test_bad_microscope_parameters_raise_one_line_errors(overrides, needle):
    with pytest.raises(ParameterError, match=r"^[^\n]*$") as info:
        with_overrides(TwinParams(), overrides)
    assert needle in str(info.value)


def test_overrides_set_the_microscope():
    p = with_overrides(TwinParams(), {"microscope.blur": 1, "microscope.texture_seed": 3.0})
    assert p.microscope.blur == 1.0 and p.microscope.texture_seed == 3


# -- the steps of image formation ---------------------------------------------------------------


def test_texture_is_fixed_to_the_stage_seeded_and_only_on_the_core(twin):
    params = MicroscopeParams(tissue_contrast=0.25)
    with Microscope(twin.model, params=params) as scope, Microscope(twin.model) as ideal:
        twin.set_pose(Pose.from_user(50.0, -30.0, 10.0))
        factor = scope.texture_factor(twin.data)
        img, flat = scope.render(twin.data), ideal.render(twin.data)
        camera, texture = scope.camera, scope.texture
    assert factor is not None and texture is not None
    off_core = factor == 1.0
    np.testing.assert_array_equal(img[off_core], flat[off_core])  # texture only: the rest is ideal
    # inside the core each pixel shows the stain of its point of the stage (O and theta of the pose)
    p = twin.pose()
    rr, cc = np.mgrid[0:480, 0:480]
    world = camera.pixel_to_world(np.stack([cc, rr], axis=-1))
    c, s = math.cos(p.theta), math.sin(p.theta)
    local = (world - [p.x, p.y]) @ np.array([[c, -s], [s, c]])  # R(theta)^T (w - O_W)
    inside = np.hypot(local[..., 0], local[..., 1]) < 300e-6 - camera.m_per_px
    np.testing.assert_allclose(factor[inside], texture.factor(local[inside]), rtol=1e-9)
    # log-normal, mean 1, relative std about the contrast
    assert factor[inside].mean() == pytest.approx(1.0, abs=0.05)
    assert factor[inside].std() == pytest.approx(0.25, rel=0.3)
    other = TissueTexture(dataclasses.replace(params, texture_seed=1))
    pts = local[inside][:50]
    np.testing.assert_array_equal(TissueTexture(params).factor(pts), texture.factor(pts))
    assert not np.allclose(other.factor(pts), texture.factor(pts))


def test_vignetting_blur_and_shot_noise_do_what_they_say():
    white = np.full((101, 121, 3), 255, np.uint8)
    v = form_image(white, MicroscopeParams(vignetting=0.2))
    assert v[50, 60, 0] == 255 and v[0, 0, 0] == round(255 * 0.8) and v[0, 60, 0] > v[0, 0, 0]
    edge = np.zeros((60, 60, 3), np.uint8)
    edge[:, 30:] = 255
    b = form_image(edge, MicroscopeParams(blur=2.0)).astype(float)
    assert b[:, 28:32, 0].min() > 0 and b[:, 28:32, 0].max() < 255  # the edge spreads...
    assert b.sum() == pytest.approx(edge.astype(float).sum(), rel=0.01)  # ...keeping the light
    grey = np.full((101, 121, 3), 128, np.uint8)  # half scale, 2510 photons: no clipping at 255
    shot = MicroscopeParams(photons=5000)
    n = form_image(grey, shot, np.random.default_rng(1))
    assert n.astype(float).std() == pytest.approx(255 * math.sqrt(128 / 255 / 5000), rel=0.1)  # Poisson
    np.testing.assert_array_equal(form_image(grey, shot, np.random.default_rng(1)), n)
    assert not np.array_equal(form_image(grey, shot, np.random.default_rng(2)), n)
    with pytest.raises(ValueError, match="rng"):
        form_image(white, MicroscopeParams(photons=100))


def _spread(twin, params: MicroscopeParams, frames: int = 6) -> float:
    """RMS over frames of the measured (x, y) about its mean [um]: the
    noise-driven part of the image measurement's error."""
    with Microscope(twin.model, params=params) as scope:
        ideal = scope.render_ideal(twin.data)
        xy = np.array(
            [
                scope.measure_image(form_image(ideal, params, np.random.default_rng(i))).to_user()[:2]
                for i in range(frames)
            ]
        )
    assert np.all(np.isfinite(xy))
    return float(np.sqrt(np.mean(np.sum((xy - xy.mean(axis=0)) ** 2, axis=1))))


@pytest.mark.slow
def test_image_error_grows_with_shot_noise_and_with_blur(twin):
    twin.set_pose(Pose.from_user(100.0, 100.0, 10.0))
    by_photons = [_spread(twin, MicroscopeParams(photons=p)) for p in (1e4, 1e3, 100)]
    assert by_photons[0] < by_photons[1] < by_photons[2]
    assert by_photons[2] / by_photons[0] > 3  # ~ 1/sqrt(photons): 10x the photons, ~3x less
    sharp, blurred = (_spread(twin, MicroscopeParams(photons=300, blur=b)) for b in (0.0, 2.0))
    assert blurred > 1.5 * sharp  # the mark's darkness spreads over more noisy pixels


# -- pixel-scale error ----------------------------------------------------------------------------


@pytest.mark.parametrize("e", [5e-3, -0.01])
def test_pixel_scale_error_gives_e_times_the_displacement(e):
    for target in PAPER_TARGETS:
        ideal = np.array(measure_result(_Result(target)))
        scaled = np.array(measure_result(_Result(target, MicroscopeParams(scale_error=e))))
        # same pixels, read with (1 + e) times the scale: O_W scales, theta does not
        np.testing.assert_allclose(scaled[:2], (1 + e) * ideal[:2], rtol=0, atol=1e-9)
        assert scaled[2] == pytest.approx(ideal[2], abs=1e-9)
        truth = np.array(target)
        np.testing.assert_allclose(scaled[:2] - truth[:2], e * truth[:2], atol=0.1)  # the ideal error


# -- detection --------------------------------------------------------------------------------


def test_fiducials_are_found_with_typical_settings():
    typical = MicroscopeParams.typical()
    for target in PAPER_TARGETS:
        for seed in (0, 1):
            meas = np.array(measure_result(_Result(target, typical, seed)))
            err = meas - np.array(target)
            assert np.all(np.abs(err[:2] - typical.scale_error * np.array(target[:2])) < 0.2), err
            assert abs(err[2]) < 0.01, err


def test_measure_result_seeds_the_shot_noise_from_the_run():
    noisy = MicroscopeParams(photons=300)
    a, b, c = (measure_result(_Result(PAPER_TARGETS[1], noisy, s)) for s in (4, 4, 5))
    assert a == b and a != c
    assert frame_seed(4).spawn_key == (4,)


@pytest.mark.parametrize(
    ("params", "reason"),
    [
        # the blurred marks' thresholded area drops below half a mark's: not taken for marks
        (MicroscopeParams(blur=3.0), "reference image shows 0 marks"),
        # dark stain the size of a mark inside the core: more marks than the sample has
        (MicroscopeParams(tissue_contrast=1.0), "marks, the sample has 3"),
    ],
)
def test_where_detection_breaks_the_frame_is_rejected_with_a_reason(twin, params, reason):
    twin.set_pose(Pose.from_user(*PAPER_TARGETS[0]))
    with Microscope(twin.model, params=params) as scope:
        meas, _ = scope.measure(twin.data)
    assert not meas.valid and reason in meas.reason
    assert all(math.isnan(v) for v in meas.to_user())


def test_a_reseeded_microscope_is_a_new_microscope_of_that_seed(twin):
    """``reseed`` (a recording's microscope process reuses its renderer): the reference
    image and the frames' shot noise then follow the new seed as a new Microscope's
    do, frame after frame."""
    params = MicroscopeParams.typical()
    with (
        Microscope(twin.model, params=params, seed=1) as used,
        Microscope(twin.model, params=params, seed=2) as new,
    ):
        twin.set_pose(Pose.from_user(30, -20, 2))
        used.measure(twin.data)  # its reference and one frame of seed 1
        used.reseed(2)
        np.testing.assert_array_equal(used.reference_image, new.reference_image)
        for _ in range(3):
            a, b = used.measure(twin.data), new.measure(twin.data)
            np.testing.assert_array_equal(a[1], b[1])
            assert a[0] == b[0]
