"""The Micro-Manager devices (``stage_twin.mm``, extra ``[mm]``), with the real
pymmcore-plus UniMMCore and useq-schema (no Micro-Manager install)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymmcore_plus")
useq = pytest.importorskip("useq")

from pymmcore_plus import DeviceType  # noqa: E402
from pymmcore_plus.experimental.unicore import UniMMCore  # noqa: E402

from stage_twin import mm  # noqa: E402
from stage_twin.geometry import Pose  # noqa: E402
from stage_twin.loop import MoveConfig, run_move  # noqa: E402
from stage_twin.params import ParameterError  # noqa: E402

BAND_UM, BAND_DEG = 0.1, 1e-3  # the paper's settle band (MoveConfig.settle_band)
TOUR = Path(__file__).resolve().parents[1] / "experiments" / "tour_tma.toml"


@pytest.fixture
def core():
    c = UniMMCore()
    yield c
    c.unloadAllDevices()


def run_mda(core, devices, sequence):
    """Run ``sequence``; per frame (image, event, true pose in um/deg at the frame)."""
    frames = []

    def on_frame(img, event, meta):
        frames.append((np.array(img), event, devices.true_pose().to_user()))

    core.mda.events.frameReady.connect(on_frame)
    try:
        core.mda.run(sequence)
    finally:
        core.mda.events.frameReady.disconnect(on_frame)
    return frames


def assert_in_band(true_pose, x_um, y_um, theta_deg=0.0):
    assert abs(true_pose[0] - x_um) < BAND_UM and abs(true_pose[1] - y_um) < BAND_UM
    assert abs(true_pose[2] - theta_deg) < BAND_DEG


def test_load_devices_makes_them_current(core):
    devices = mm.load_devices(core, plant="kinematic")
    assert core.getXYStageDevice() == "TwinXY" and core.getCameraDevice() == "TwinCamera"
    assert core.getDeviceType("TwinXY") == DeviceType.XYStage
    assert core.getDeviceType("TwinTheta") == DeviceType.Stage
    assert core.getDeviceType("TwinCamera") == DeviceType.Camera
    assert core.getPixelSizeUm() == pytest.approx(devices.camera.um_per_px())
    assert core.getXYPosition() == pytest.approx((0.0, 0.0))


def test_mda_positions_one_image_each_within_the_band(core):
    devices = mm.load_devices(core, plant="kinematic", controller="shooting_path")
    positions = [(-100.0, 100.0), (100.0, 100.0), (250.0, -150.0)]
    frames = run_mda(core, devices, useq.MDASequence(stage_positions=positions))
    assert len(frames) == len(positions)
    for (img, event, true_pose), (x, y) in zip(frames, positions):
        assert (event.x_pos, event.y_pos) == (x, y)
        assert img.shape == (480, 480) and img.dtype == np.uint8
        assert_in_band(true_pose, x, y)
    assert not np.array_equal(frames[0][0], frames[2][0])  # the sample moved in the view


@pytest.mark.slow
def test_mda_on_the_mujoco_twin_within_the_band(core):
    """The twin itself (the physics), Table II's two (x, y) targets."""
    devices = mm.load_devices(core, plant="twin")
    positions = [(-100.0, 100.0), (100.0, 100.0)]
    frames = run_mda(core, devices, useq.MDASequence(stage_positions=positions))
    assert len(frames) == 2
    for (_, _, true_pose), (x, y) in zip(frames, positions):
        assert_in_band(true_pose, x, y)


def test_grid_plan_uses_the_field_of_view(core):
    devices = mm.load_devices(core, plant="kinematic", camera_size=64)
    fov = 64 * devices.camera.um_per_px()
    seq = useq.MDASequence(grid_plan=useq.GridRowsColumns(rows=1, columns=2, overlap=90))
    frames = run_mda(core, devices, seq)
    assert len(frames) == 2
    xs = sorted(ev.x_pos for _, ev, _ in frames)
    assert xs[1] - xs[0] == pytest.approx(fov / 10)  # 90 % overlap
    for _, ev, true_pose in frames:
        assert_in_band(true_pose, ev.x_pos, ev.y_pos)


def test_xy_move_is_busy_and_is_run_move(core):
    """The first move is ``run_move`` of the same config and seed, bit for bit."""
    devices = mm.load_devices(core, plant="kinematic", controller="shooting", seed=4)
    with devices.stage.lock:  # the move's first tick waits for it: the move cannot end before the check
        core.setXYPosition(120.0, -80.0)
        assert core.deviceBusy("TwinXY")
    core.waitForDevice("TwinXY")
    assert not core.deviceBusy("TwinXY")
    ref = run_move(
        MoveConfig(target=Pose.from_user(120.0, -80.0, 0.0), plant="kinematic", controller="shooting"), seed=4
    )
    res = devices.stage.result
    assert res.outcome == ref.outcome == "settled"
    np.testing.assert_array_equal(res.final_true, ref.final_true)
    x, y = core.getXYPosition()  # what the sensors say, averaged over the settle window
    assert (x, y) == pytest.approx((120.0, -80.0), abs=BAND_UM)


def test_theta_device_turns_the_stage_in_degrees(core):
    devices = mm.load_devices(core, plant="kinematic")
    core.setXYPosition(50.0, 0.0)
    core.waitForDevice("TwinXY")
    core.setPosition("TwinTheta", 0.5)
    core.waitForDevice("TwinTheta")
    assert core.getPosition("TwinTheta") == pytest.approx(0.5, abs=BAND_DEG)
    assert_in_band(devices.true_pose().to_user(), 50.0, 0.0, 0.5)


def test_tma_tour_as_an_mda(core, tmp_path):
    """The tour's TMA (two of its cores, to stay short) on the kinematic plant: each
    core at its own angle, one move per core, the image of the core in view."""
    text = TOUR.read_text().replace('plant = "twin"', 'plant = "kinematic"')
    tour = tmp_path / "tma2.toml"
    tour.write_text(text + '\nvisit = ["B3", "A1"]\n')
    seq = mm.tour_sequence(tour)
    assert [p.name for p in seq.stage_positions] == ["B3", "A1"]
    devices = mm.load_devices(core, plant="kinematic", tour=tour)
    frames = run_mda(core, devices, seq)
    assert len(frames) == 2
    for (img, ev, true_pose), pos in zip(frames, seq.stage_positions):
        theta = pos.properties[0][2]
        assert_in_band(true_pose, pos.x, pos.y, theta)
        assert ev.pos_name == pos.name
        assert img.min() < 100  # dark fiducial marks of the core in view
    # one move per core: the angle went with the (x, y)
    assert devices.stage.result.start_time > 0


def test_camera_image_is_the_twins_microscope_image(core):
    from stage_twin.sensing.microscope import Microscope

    devices = mm.load_devices(core, plant="twin", camera_size=96)
    core.snapImage()
    img = core.getImage()
    model, data = devices.stage.render_target()
    with Microscope(model, 96) as scope:
        ref = scope.render(data).astype(float).mean(axis=2)
    np.testing.assert_array_equal(img, np.round(ref).astype(np.uint8))


def test_camera_exposure_roi_binning(core):
    mm.load_devices(core, plant="kinematic", camera_size=96)
    core.snapImage()
    full = core.getImage().astype(float)
    core.setExposure(5.0)
    core.snapImage()
    half = core.getImage().astype(float)
    assert half.mean() == pytest.approx(full.mean() / 2, rel=0.02)  # half the light
    core.setExposure(mm.REFERENCE_EXPOSURE_MS)
    core.setProperty("TwinCamera", "Binning", 2)
    core.snapImage()
    binned = core.getImage()
    assert binned.shape == (48, 48)
    assert core.getPixelSizeUm() == pytest.approx(2 * core.getPixelSizeUmByID(mm.PIXEL_CONFIG))
    core.setROI(4, 8, 20, 10)
    core.snapImage()
    roi = core.getImage()
    assert roi.shape == (10, 20)
    np.testing.assert_array_equal(roi, binned[8:18, 4:24])
    with pytest.raises(Exception, match=r"Binning|allowed"):
        core.setProperty("TwinCamera", "Binning", 3)


def test_shot_noise_from_the_microscope_group(core):
    mm.load_devices(core, plant="kinematic", camera_size=64, params={"microscope.photons": 200.0})
    core.snapImage()
    a = core.getImage().astype(int)
    core.snapImage()
    b = core.getImage().astype(int)
    assert np.abs(a - b).max() > 0  # two frames, two draws of the noise
    assert abs((a - b).mean()) < 2


def test_bad_input_is_refused_and_the_devices_stay_usable(core):
    with pytest.raises(ParameterError, match="controller = 'pid'"):
        mm.load_devices(core, controller="pid")
    assert "TwinXY" not in core.getLoadedDevices()
    devices = mm.load_devices(core, plant="kinematic")
    with pytest.raises(ValueError, match=r"TwinXY target needs .* outside the (stroke|guide)"):
        core.setXYPosition(40000.0, 0.0)
    with pytest.raises(ValueError, match="angular range"):
        core.setPosition("TwinTheta", 40.0)
    assert not core.deviceBusy("TwinXY")
    # a position list beyond the stroke: refused before the first move, nothing acquired
    seq = useq.MDASequence(stage_positions=[(100.0, 0.0), (0.0, 40000.0)])
    with pytest.raises(ParameterError, match="position 1"):
        run_mda(core, devices, seq)
    assert devices.stage.result is None  # nothing moved
    frames = run_mda(core, devices, useq.MDASequence(stage_positions=[(80.0, 20.0)]))
    assert len(frames) == 1
    assert_in_band(frames[0][2], 80.0, 20.0)


def test_a_failed_move_is_a_device_error_not_a_hang(core):
    mm.load_devices(core, plant="kinematic", max_time=1.5)  # too short to settle
    core.setXYPosition(300.0, 300.0)
    with pytest.raises(RuntimeError, match="did not settle: timeout"):
        core.waitForDevice("TwinXY")
    assert not core.deviceBusy("TwinXY")  # raised once; a timeout leaves the stage usable
    core.setXYPosition(300.0, 300.0)
    with pytest.raises(RuntimeError, match="did not settle"):
        core.waitForDevice("TwinXY")


def test_a_stopped_stage_needs_homing(core):
    devices = mm.load_devices(
        core,
        plant="kinematic",
        params=["sensor_faults.dropout_probability=1", "sensor_faults.dropout_duration=1"],
    )
    core.setXYPosition(100.0, 0.0)
    with pytest.raises(RuntimeError, match="sensor_fault"):
        core.waitForDevice("TwinXY")
    with pytest.raises(RuntimeError, match="home it first"):
        core.setXYPosition(0.0, 0.0)
    with pytest.raises(RuntimeError, match="home it first"):
        run_mda(core, devices, useq.MDASequence(stage_positions=[(0.0, 0.0)]))
    core.home("TwinXY")
    assert devices.true_pose() == Pose(0.0, 0.0, 0.0)
    core.setXYPosition(10.0, 0.0)  # accepted again
    devices.stage.stop()
    assert math.isfinite(core.getXYPosition()[0])


def test_mda_on_its_own_thread(core):
    """``core.run_mda`` (the MDA on a thread of its own, as a GUI runs it): the camera
    renders on that thread (a GL context is current in one thread)."""
    devices = mm.load_devices(core, plant="kinematic", camera_size=96)
    core.snapImage()  # a renderer on this thread first
    frames = []
    core.mda.events.frameReady.connect(lambda img, ev, meta: frames.append((img.copy(), ev)))
    core.run_mda(useq.MDASequence(stage_positions=[(0.0, 0.0), (60.0, 20.0)])).join()
    assert len(frames) == 2 and frames[0][0].shape == (96, 96)
    assert_in_band(devices.true_pose().to_user(), 60.0, 20.0)
