"""Rerun recordings: read the .rrd back and check it against the run's results."""

import argparse
import collections
import json
import math
import os
import signal
import time

import numpy as np
import pyarrow as pa
import pytest

from stage_twin.geometry import Pose, points_of_pose
from stage_twin.loop import MoveConfig, run_move
from stage_twin.report.recorder import RerunRecorder
from stage_twin.report.recording_args import (
    TrialRecorders,
    add_recording_args,
    recorder_from_args,
    recording_path,
)

pytest.importorskip("rerun")
from rerun.chunk import RrdReader


def read_rrd(path):
    """{entity: {"tick": [...], "sim_time": [...], "<component>": [...]}} for
    temporal data and {entity: {component: [...]}} for static data."""
    temporal = collections.defaultdict(lambda: collections.defaultdict(list))
    static = collections.defaultdict(lambda: collections.defaultdict(list))
    reader = RrdReader(path)
    assert reader.recordings(), "no recording store in the file"
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        target = static if chunk.is_static else temporal
        for name, col in zip(batch.schema.names, batch.columns):
            if name == "rerun.controls.RowId":
                continue
            if pa.types.is_duration(col.type):  # sim_time: nanoseconds -> seconds
                vals = [v / 1e9 for v in col.cast(pa.int64()).to_pylist()]
            else:
                vals = col.to_pylist()
            target[chunk.entity_path][name].extend(vals)
    return temporal, static, reader


def series(temporal, entity):
    """(ticks, values) of a scalar entity, sorted by tick."""
    d = temporal[entity]
    ticks = np.asarray(d["tick"])
    vals = np.asarray([v[0] for v in d["Scalars:scalars"]], float)
    order = np.argsort(ticks, kind="stable")
    return ticks[order], vals[order]


def texts(temporal, entity="/run/log"):
    d = temporal[entity]
    return [(lv[0], tx[0]) for lv, tx in zip(d["TextLog:level"], d["TextLog:text"])]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "short.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=3.0)
    with RerunRecorder(path, microscope_every=25) as rec:
        result = run_move(config, seed=3, recorder=rec)
    return path, result, rec, read_rrd(path)


def test_entities_and_blueprint(short_run):
    _path, _result, _rec, (temporal, static, reader) = short_run
    assert reader.blueprints(), "the file carries a default blueprint"
    for e in (
        "/state/x_um",
        "/state/y_um",
        "/state/theta_deg",
        "/state/alpha_deg",
        "/target/x_um",
        "/errors/e_x_um",
        "/errors/e_y_um",
        "/errors/e_theta_deg",
        "/controller/s1_deg",
        "/controller/s2_um",
        "/controller/s3_um",
        "/inputs/u1_um_s",
        "/inputs/u2_um_s",
        "/controller/phase",
        "/sensors/x_q/meas_um",
        "/sensors/x_q/true_um",
        "/sensors/y_p/meas_um",
        "/sensors/y_qb/meas_um",
        "/sensors/y_qb/true_um",
        "/plant/loop_residual_nm",
        "/scene/stage",
        "/scene/tips",
        "/scene/hinges",
        "/scene/cor_A",
        "/scene/T",
        "/scene/circle_pq",
        "/microscope/image",
        "/microscope/sample",
        "/microscope/x_um",
        "/run/log",
        "/run/summary",
    ):
        assert e in temporal, e
    for e in (
        "/run/config",
        "/scene/base_plate",
        "/scene/stage/rail_x",
        "/scene/stage/rail_y",
        "/scene/stage/tissue_core",
        "/scene/stage/fiducial_a",
        "/scene/stage/stage_plate",
        "/state/x_um",
    ):
        assert e in static, e  # /state/x_um: its SeriesLines styling
    config = json.loads(static["/run/config"]["TextDocument:text"][0][0].strip("`\njson"))
    assert config["seed"] == 3
    assert config["config"]["max_time"] == 3.0


def test_scalars_equal_the_run(short_run):
    _path, result, _rec, (temporal, _static, _reader) = short_run
    s = result.samples
    n = len(s["t"])
    for entity, key, scale in (
        ("/state/x_um", "x", 1e6),
        ("/state/y_um", "y", 1e6),
        ("/state/theta_deg", "theta", 180 / math.pi),
        ("/inputs/u1_um_s", "u1", 1e6),
        ("/controller/s3_um", "ctl_s3", 1e6),
        ("/controller/phase", "phase", 1.0),
        ("/sensors/y_qb/meas_um", "y_qb_meas", 1e6),
    ):
        ticks, vals = series(temporal, entity)
        assert len(vals) == n, entity
        np.testing.assert_array_equal(ticks, np.arange(n))
        np.testing.assert_allclose(vals, s[key] * scale, rtol=1e-12, atol=1e-9, err_msg=entity)
    # sim_time timeline matches the run's clock.
    t = np.asarray(temporal["/state/x_um"]["sim_time"])
    np.testing.assert_allclose(np.sort(t), s["t"], atol=1e-6)
    _, ex = series(temporal, "/errors/e_x_um")
    np.testing.assert_allclose(ex, (result.config.target.x - s["x_meas"]) * 1e6, atol=1e-9)


MOVING = ("stage", "tips", "hinges", "cor_A", "T", "points", "circle_pq", "pq", "pzt1", "pzt2", "carriages")
"""The scene entities logged at every scene tick."""


def test_scene_has_one_row_per_scene_tick_at_the_logged_state(short_run):
    """Every moving scene entity: one row per scene tick (every 5 ticks, and the
    last), on the scalars' sim_time; the positions drawn (mm) are those of the
    logged state; what never changes (labels, colours, radii, sizes) is static."""
    _path, result, _rec, (temporal, static, _reader) = short_run
    s = result.samples
    n = len(s["t"])
    scene_ticks = sorted({*range(0, n, 5), n - 1})
    for name in MOVING:
        d = temporal[f"/scene/{name}"]
        assert d["tick"] == scene_ticks, name
        np.testing.assert_allclose(d["sim_time"], s["t"][scene_ticks], atol=1e-9, err_msg=name)
        # the same tick at the same nanosecond as the scalars (both rounded, not one truncated)
        scalar_time = dict(zip(temporal["/state/x_um"]["tick"], temporal["/state/x_um"]["sim_time"]))
        assert d["sim_time"] == [scalar_time[k] for k in scene_ticks], name
        assert not any(
            k.endswith((":labels", ":colors", ":radii", ":half_sizes", ":fill_mode")) for k in d
        ), name
    assert static["/scene/tips"]["Points3D:labels"] == [["P", "Q"]]
    assert static["/scene/pzt1"]["Boxes3D:half_sizes"] == [[[12.0, 6.0, 3.0]]]
    mm = 1e3
    tips = temporal["/scene/tips"]["Points3D:positions"]
    stage = temporal["/scene/stage"]
    carriages = temporal["/scene/carriages"]["Boxes3D:centers"]
    circles = temporal["/scene/circle_pq"]["LineStrips3D:strips"]
    g = result.config.twin.geometry
    for row, tick in enumerate(scene_ticks):
        pose = Pose(s["x"][tick], s["y"][tick], s["theta"][tick])
        pts = points_of_pose(pose, g)
        want = [[*(pts["P"] * mm), 12.0], [*(pts["Q"] * mm), 12.0]]
        np.testing.assert_allclose(tips[row], want, rtol=1e-6, atol=1e-6, err_msg=f"tips at tick {tick}")
        np.testing.assert_allclose(carriages[row], [[*w[:2], 6.0] for w in want], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(
            stage["Transform3D:translation"][row], [[pose.x * mm, pose.y * mm, 0.0]], atol=1e-6
        )
        assert stage["Transform3D:rotation_axis_angle"][row][0]["angle"] == pytest.approx(
            pose.theta, abs=1e-7
        )
        (circle,) = circles[row]
        radius = np.hypot(*(np.asarray(circle)[:, :2] - pts["M"] * mm).T)
        np.testing.assert_allclose(radius, float(pts["r"]) * mm, rtol=1e-5)
    # The overlay of each microscope image: the sample point, at the image's tick.
    assert temporal["/microscope/sample"]["tick"] == temporal["/microscope/image"]["tick"]


def test_summary_microscope_and_outcome_logged(short_run):
    _path, result, rec, (temporal, _static, _reader) = short_run
    summary = json.loads(temporal["/run/summary"]["TextDocument:text"][-1][0].strip("`\njson"))
    assert summary["converged"] == result.converged and summary["reason"] == result.reason
    assert summary["true"] == pytest.approx(result.summary()["true"])
    n = len(result.samples["t"])
    images = temporal["/microscope/image"]
    assert len(images["tick"]) == len(range(0, n, 25)) + 1  # every 25 ticks and the final state
    # Image measurement of the final state agrees with the truth.
    assert rec.final_image_pose is not None and rec.final_image_pose.valid
    np.testing.assert_allclose(rec.final_image_pose.to_user()[:2], result.summary()["true"][:2], atol=1.0)
    # 3 s is too short for this move to settle (the stage is still ~70 um away): a timeout, a WARN.
    assert not result.converged and result.reason == "timeout"
    assert ("WARN", "NOT converged: timeout") in texts(temporal)


@pytest.mark.parametrize(
    "target_um_deg, controller, level, outcome",
    [
        ((-20, 20, 0), "shooting", "INFO", "converged: settled at t = "),
        ((100, 100, 10), "sliding_mode", "ERROR", "NOT converged: stopped at a hardware limit: carriage"),
    ],
    ids=["settled", "stopped"],
)
def test_the_outcome_is_logged_at_its_level(tmp_path, target_um_deg, controller, level, outcome):
    """Kinematic plant: a settled move is logged at INFO, a move stopped at a
    hardware limit (Exp 2, step 1 drives carriage Q to its guide end) at ERROR."""
    path = tmp_path / "outcome.rrd"
    config = MoveConfig(
        target=Pose.from_user(*target_um_deg), controller=controller, plant="kinematic", max_time=10.0
    )
    with RerunRecorder(path, microscope_every=0) as rec:
        result = run_move(config, recorder=rec)
    assert result.converged == (level == "INFO")
    temporal, _static, _ = read_rrd(path)
    final = [(lv, tx) for lv, tx in texts(temporal) if "converged" in tx]
    assert len(final) == 1 and final[0][0] == level and final[0][1].startswith(outcome), final


def test_failed_run_is_still_complete(tmp_path):
    """A run that times out at once: WARN with the reason, and the file is complete."""
    path = tmp_path / "timeout.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=0.05, hold_time=0.0)
    with RerunRecorder(path, microscope_every=0) as rec:
        result = run_move(config, recorder=rec)
    assert not result.converged
    temporal, _static, _ = read_rrd(path)
    _, x = series(temporal, "/state/x_um")
    assert len(x) == len(result.samples["t"])
    assert ("WARN", f"NOT converged: {result.reason}") in texts(temporal)
    assert "/microscope/image" not in temporal


class _Boom(RerunRecorder):
    error: type[BaseException] = RuntimeError

    def tick(self, sample, plant):
        super().tick(sample, plant)
        if self._tick == 40:
            raise self.error("sensor cable pulled")


class _CtrlC(_Boom):
    error = KeyboardInterrupt


def _run_until_boom(path, microscope_every, recorder=_Boom):
    """A 3 s move whose recorder raises at tick 40 (``_Boom``, or ``_CtrlC``): the
    recording read back, and whether the recorder was closed."""
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=3.0)
    with (
        pytest.raises(recorder.error, match="cable"),
        recorder(path, microscope_every=microscope_every, flush_every=1000) as rec,
    ):
        run_move(config, recorder=rec)
    return (*read_rrd(path)[:2], rec._closed)


def test_exception_midway_closes_the_file_and_logs_it(tmp_path):
    temporal, _static, closed = _run_until_boom(tmp_path / "boom.rrd", microscope_every=0)
    ticks, x = series(temporal, "/state/x_um")  # buffered scalars were flushed on close
    assert len(x) == 40 and ticks[-1] == 39
    assert temporal["/scene/tips"]["tick"] == list(range(0, 40, 5))  # and so was the scene
    logs = texts(temporal)
    assert any(lv == "ERROR" and "sensor cable pulled" in tx for lv, tx in logs)
    assert closed


def _values(a):
    return (a.cast(pa.int64()) if pa.types.is_duration(a.type) else a).to_pylist()


def test_columns_given_to_rerun_are_not_written_afterwards(tmp_path):
    """rerun-sdk 0.41 takes the numpy buffers of ``send_columns`` without copying and
    encodes them later: every array the recorder sends must keep its values (the
    recorder reuses its tick buffer; a view of it once made ticks of the file wrong)."""
    rec = RerunRecorder(tmp_path / "spy.rrd", microscope_every=20, flush_every=7)
    send, sent = rec.stream.send_columns, []

    def spy(entity, indexes, columns, **kw):
        indexes, columns = list(indexes), list(columns)
        arrays = [c.as_arrow_array() for c in [*indexes, *columns]]
        sent.append((entity, arrays, [_values(a) for a in arrays]))
        return send(entity, indexes=indexes, columns=columns, **kw)

    rec.stream.send_columns = spy  # type: ignore[method-assign]
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=0.6, hold_time=0.2)
    with rec:
        run_move(config, recorder=rec)
    assert {"/state/x_um", "/scene/tips", "/microscope/sample"} <= {"/" + e for e, _, _ in sent}
    for entity, arrays, values in sent:
        assert [_values(a) for a in arrays] == values, entity


def test_kinematic_plant_has_no_images(tmp_path):
    path = tmp_path / "kin.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), plant="kinematic", max_time=0.5, hold_time=0.0)
    with RerunRecorder(path) as rec:
        result = run_move(config, recorder=rec)
    temporal, _static, _ = read_rrd(path)
    assert "/microscope/image" not in temporal and "/scene/hinges" in temporal
    assert len(series(temporal, "/state/y_um")[1]) == len(result.samples["t"])


def test_cli_paths_and_args(tmp_path):
    assert recording_path(tmp_path / "a.rrd", "move") == tmp_path / "a.rrd"
    assert recording_path(tmp_path / "a.rrd", "exp1", 2) == tmp_path / "a_trial2.rrd"
    assert recording_path(tmp_path / "a.rrd", "exp1", 2, several_runs=True) == tmp_path / "a_exp1_trial2.rrd"
    assert recording_path(tmp_path / "runs", "exp1", 0) == tmp_path / "runs" / "exp1_trial0.rrd"
    assert recording_path(tmp_path / "runs", "move") == tmp_path / "runs" / "move.rrd"
    p = argparse.ArgumentParser()
    add_recording_args(p)
    assert recorder_from_args(p.parse_args([]), "move") is None
    args = p.parse_args(["--save", str(tmp_path / "d"), "--microscope-hz", "0"])
    with TrialRecorders(args, "exp9") as factory:
        rec = factory(1)
    assert rec.path == tmp_path / "d" / "exp9_trial1.rrd" and rec.microscope_every == 0 and rec._closed
    assert (tmp_path / "d" / "exp9_trial1.rrd").is_file()


def test_cli_move_save(tmp_path, capsys):
    from stage_twin.cli import main

    path = tmp_path / "m.rrd"
    rc = main(
        [
            "move",
            "--target",
            "-20",
            "20",
            "0",
            "--max-time",
            "1.5",
            "--json",
            "--save",
            str(path),
            "--microscope-hz",
            "5",
        ]
    )
    obj = json.loads(capsys.readouterr().out)
    # 1.5 s is less than the 2 x hold_time the settle test needs: a timeout, exit code 1.
    assert not obj["converged"] and obj["reason"] == "timeout" and rc == 1
    temporal, _static, _ = read_rrd(path)
    assert len(temporal["/microscope/image"]["tick"]) == 8 + 1  # 5 Hz over 1.5 s, plus the final state
    assert len(series(temporal, "/state/x_um")[1]) == 151


def test_scalar_columns_are_those_of_rr_scalars(tmp_path):
    """``ScalarColumns`` (the Arrow array built directly) sends exactly what
    ``rr.Scalars.columns`` would: the same descriptor, Arrow type and values
    (NaN and -0.0 included), one scalar a row."""
    import rerun as rr

    from stage_twin.report.scene import ScalarColumns, time_columns

    values = np.array([1.5, -0.0, math.nan, 1e-300, -7.25, math.inf])
    idx = time_columns(np.arange(len(values)), np.arange(len(values)) * 0.01)
    stream = rr.RecordingStream("test")
    stream.save(tmp_path / "cols.rrd")
    sent = []
    stream.send_columns = lambda entity, indexes, columns: sent.append(list(columns))  # type: ignore[method-assign]
    ScalarColumns(stream, idx).send("a", values)
    (mine,) = sent[0]
    (theirs,) = list(rr.Scalars.columns(scalars=values))
    assert mine.component_descriptor() == theirs.component_descriptor()
    a, b = mine.as_arrow_array(), theirs.as_arrow_array()
    assert a.type == b.type and a.offsets.equals(b.offsets)
    assert np.array_equal(a.values.to_numpy(), b.values.to_numpy(), equal_nan=True)
    assert np.array_equal(np.signbit(a.values.to_numpy()), np.signbit(values))


def _content(path):
    """The recording's rows per entity and kind (temporal or static), each entity's
    rows in tick order (the file's order of entities and chunks aside), without
    what differs between two runs of the same move (its wall time, the start time)."""
    temporal, static, _ = read_rrd(path)
    out = {}
    for kind, data in (("temporal", temporal), ("static", static)):
        for entity, columns in data.items():
            if entity == "/__properties":
                columns = {k: v for k, v in columns.items() if k != "RecordingInfo:start_time"}
            rows = [dict(zip(columns, values)) for values in zip(*columns.values())]
            if entity == "/run/summary":
                for row in rows:
                    doc = json.loads(row["TextDocument:text"][0].strip("`\njson"))
                    doc.pop("wall_time_s")
                    row["TextDocument:text"] = doc
            out[kind, entity] = sorted(rows, key=lambda r: r.get("tick", -1))  # stable: same-tick order kept
    return repr(sorted(out.items()))  # repr: NaN equals NaN


def test_microscope_process_records_what_the_synchronous_recorder_does(tmp_path):
    """Frames rendered, measured and encoded in the microscope's process (the
    default) give the recording of taking each at its tick in this process, entity
    by entity: the images (JPEG bytes), marks, measured poses at their ticks, with
    shot noise, texture and a roi, the final frame's image pose too. The process
    outlives the recording, idle, and the next recording (another seed) takes it
    and its Microscope, reseeded."""
    from stage_twin.params import MicroscopeParams, TwinParams
    from stage_twin.report import frames

    config = MoveConfig(
        target=Pose.from_user(-60, 40, 3),
        controller="shooting",
        max_time=2.0,
        twin=TwinParams(microscope=MicroscopeParams.typical()),
    )
    content, poses, children = [], [], []
    for background, seed in ((True, 5), (False, 5), (True, 6), (False, 6)):
        path = tmp_path / f"background_{background}_{seed}.rrd"
        rec = RerunRecorder(
            path,
            microscope_every=3,
            flush_every=23,
            microscope_roi=1.0e-3,
            microscope_background=background,
            name="frames",
        )
        with rec:
            run_move(config, seed=seed, recorder=rec)
        assert rec._frames is not None and rec._frames.background == background
        if background:
            children.append(frames._idle[-1])
            assert children[-1].alive() and rec._frames._child is None
        content.append(_content(path))
        poses.append(rec.final_image_pose)
    assert content[0] == content[1] and content[2] == content[3] and content[0] != content[2]
    assert repr(poses[0]) == repr(poses[1]) and repr(poses[2]) == repr(poses[3]) and poses[0] is not None
    assert children[0] is children[1]  # whose Microscope the second recording reseeded
    temporal, _, _ = read_rrd(tmp_path / "background_True_5.rrd")
    assert len(temporal["/microscope/x_um"]["tick"]) > 10  # valid frames (the roi's marks in view)
    ticks = temporal["/microscope/image"]["tick"]
    assert ticks == sorted(ticks) and len(ticks) == len(range(0, 201, 3)) + 1  # and the final frame
    assert len(set(map(bytes, (b[0] for b in temporal["/microscope/image"]["EncodedImage:blob"])))) > 10


def test_a_microscope_that_fails_is_disabled_once(tmp_path, monkeypatch):
    """No GL (the renderer raises): one WARN at the first frame's tick, no images,
    the run recorded to the end."""
    from stage_twin.sensing import microscope

    def broken(*args, **kwargs):
        raise RuntimeError("no EGL device")

    monkeypatch.setattr(microscope, "Microscope", broken)
    path = tmp_path / "nogl.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=0.5, hold_time=0.2)
    with RerunRecorder(path, microscope_every=4, microscope_background=False) as rec:
        result = run_move(config, recorder=rec)
    assert rec.final_image_pose is None
    temporal, _, _ = read_rrd(path)
    assert "/microscope/image" not in temporal
    warnings = [tx for lv, tx in texts(temporal) if "microscope disabled" in tx]
    assert warnings == ["microscope disabled: RuntimeError: no EGL device"]
    log = temporal["/run/log"]
    assert log["tick"][[tx[0] for tx in log["TextLog:text"]].index(warnings[0])] == 0
    _, x = series(temporal, "/state/x_um")
    assert len(x) == len(result.samples["t"])


def test_a_microscope_process_without_gl_is_disabled_once(tmp_path, monkeypatch):
    """The microscope's process cannot render (here: a MUJOCO_GL MuJoCo refuses): one
    WARN with MuJoCo's reason at the first frame's tick, no images, the run
    recorded to the end."""
    from stage_twin.report import frames

    frames._end_idle()  # a new process, with this environment
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    path = tmp_path / "nogl.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=0.5, hold_time=0.2)
    with RerunRecorder(path, microscope_every=4) as rec:
        result = run_move(config, recorder=rec)
    frames._end_idle()
    assert rec.final_image_pose is None
    temporal, _, _ = read_rrd(path)
    assert "/microscope/image" not in temporal
    warnings = [tx for lv, tx in texts(temporal) if "microscope disabled" in tx]
    assert len(warnings) == 1 and "MUJOCO_GL" in warnings[0], warnings
    log = temporal["/run/log"]
    assert log["tick"][[tx[0] for tx in log["TextLog:text"]].index(warnings[0])] == 0
    _, x = series(temporal, "/state/x_um")
    assert len(x) == len(result.samples["t"])


class _KillsTheMicroscope(RerunRecorder):
    def tick(self, sample, plant):
        super().tick(sample, plant)
        if self._tick == 30:
            self._log_frames(wait=True)  # the frames of ticks 0, 4, ..., 28 are back
            self._frames._child.proc.kill()


def test_a_microscope_process_that_dies_midway_is_disabled_once(tmp_path):
    """The microscope's process is killed at tick 30: the frames it had finished are
    logged, one WARN says the process ended, the run is recorded to the end."""
    path = tmp_path / "killed.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=1.0, hold_time=0.2)
    with _KillsTheMicroscope(path, microscope_every=4, flush_every=1000) as rec:
        result = run_move(config, recorder=rec)
    _assert_frames_to_tick_30_then_disabled(path, result, "microscope process ended")


def _assert_frames_to_tick_30_then_disabled(path, result, reason):
    """The file has the frames of ticks 0, 4, ..., 28, one WARN with ``reason``, and
    the scalars of every tick of ``result``."""
    temporal, _, _ = read_rrd(path)
    assert temporal["/microscope/image"]["tick"] == list(range(0, 30, 4))
    warnings = [tx for lv, tx in texts(temporal) if "microscope disabled" in tx]
    assert len(warnings) == 1 and reason in warnings[0], warnings
    _, x = series(temporal, "/state/x_um")
    assert len(x) == len(result.samples["t"])


def test_exception_midway_keeps_the_frames_taken(tmp_path):
    """A run that raises with the microscope's process at work: the file is
    complete, with every frame taken before the exception, in order."""
    temporal, _static, _ = _run_until_boom(tmp_path / "boom_frames.rrd", microscope_every=3)
    assert temporal["/microscope/image"]["tick"] == list(range(0, 40, 3))
    assert temporal["/microscope/sample"]["tick"] == list(range(0, 40, 3))
    assert any(lv == "ERROR" and "sensor cable pulled" in tx for lv, tx in texts(temporal))


def test_ctrl_c_keeps_every_frame_handed_to_the_microscope_process(tmp_path):
    """Ctrl-C at tick 40, the microscope's process still at work on the latest frames
    (it ignores the SIGINT a terminal sends it too): closing the recording waits for
    them, so every frame taken is in the file, and the process is idle again."""
    from stage_twin.report import frames

    temporal, _static, _ = _run_until_boom(tmp_path / "ctrl_c_frames.rrd", 3, recorder=_CtrlC)
    assert temporal["/microscope/image"]["tick"] == list(range(0, 40, 3))
    assert temporal["/microscope/sample"]["tick"] == list(range(0, 40, 3))
    assert frames._idle and frames._idle[-1].alive()


@pytest.mark.slow
def test_sigint_to_the_command_keeps_every_frame_and_ends_the_microscope_process(tmp_path):
    """A terminal's Ctrl-C (SIGINT to the command's process group; the microscope's
    process has a group of its own) during ``move --save``: exit 130 with one line,
    the file readable with every frame up to the last tick recorded, and the
    microscope's process ended with the command."""
    import subprocess
    import sys

    def microscope_processes(parent):
        found = []
        for d in filter(str.isdigit, os.listdir("/proc")):
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                with open(f"/proc/{d}/cmdline", "rb") as f:
                    cmdline = f.read()
            except OSError:
                continue
            if ppid == parent and b"stage_twin.report.frames" in cmdline:
                found.append(int(d))
        return found

    path = tmp_path / "sigint.rrd"
    # The paper's controller never settles on this target (the step-3 corrections balance
    # 7 um off: docs/controller.md) and meets no limit, so the move runs its whole 300 s
    # (20 s of wall at the fastest); Exp 2's target stops at 59.7 s (the fiber leaves its
    # range), which a Ctrl-C after the start could miss on a fast host.
    cmd = [sys.executable, "-m", "stage_twin", "move", "--target", "100", "-50", "1"]
    cmd += ["--max-time", "300", "--save", str(path)]
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 30
    while not microscope_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)  # the start (~1.5 s) ends with the microscope's process
    time.sleep(2.0)  # two seconds of recording: 80-150 ticks here, 81 under a load of 10
    children = microscope_processes(proc.pid)
    assert len(children) == 1 and os.getpgid(children[0]) != proc.pid
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert (proc.returncode, err, out) == (130, "stage-twin: interrupted\n", ""), out[-500:]
    temporal, _static, _ = read_rrd(path)
    ticks, _x = series(temporal, "/state/x_um")
    # At least two frames (ticks 0 and 10) before the Ctrl-C: 5.5 ticks a second, a
    # machine 15 times slower than this one under a load of 10, still gives them.
    assert len(ticks) > 10, len(ticks)
    assert temporal["/microscope/image"]["tick"] == list(range(0, ticks[-1] + 1, 10))
    with pytest.raises(ProcessLookupError):
        os.kill(children[0], 0)  # ended (and reaped) before the command exited


@pytest.mark.slow
def test_a_command_started_with_sigint_ignored_keeps_ignoring_it(tmp_path):
    """A background job of a script starts with SIGINT ignored; a recorded move so
    started runs to its end through SIGINTs (before, one that landed while a frame
    was handed over was held and raised: exit 130 in 1 of 3)."""
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "stage_twin", "move", "--target", "100", "-50", "1"]
    cmd += ["--max-time", "6", "--save", str(tmp_path / "bg.rrd")]
    proc = subprocess.Popen(
        cmd,
        start_new_session=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    time.sleep(1.5)
    while proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        time.sleep(0.05)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "timeout" in out and "interrupted" not in err, (out, err)


def test_an_ignored_sigint_stays_ignored_in_a_held_block():
    from stage_twin.files import deferred_interrupt

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with deferred_interrupt():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_an_interrupt_while_a_scene_row_is_built_leaves_the_recording_whole(tmp_path, monkeypatch):
    """Ctrl-C lands anywhere in a tick. Landing while the scene's row is built
    (here: reading the hinges at the 9th scene tick, tick 40) must leave the
    buffers whole: the file closes with the eight earlier scene rows and
    every scalar row up to the tick, and the KeyboardInterrupt goes on (the
    CLI turns it into exit 130), not an error of the half-added row."""
    from stage_twin.plant.twin import Twin

    real, calls = Twin.hinge_points, []

    class Interrupted:
        def __array__(self, *args, **kwargs):
            raise KeyboardInterrupt

    def hinge_points(self):
        calls.append(1)
        return Interrupted() if len(calls) == 9 else real(self)

    monkeypatch.setattr(Twin, "hinge_points", hinge_points)
    path = tmp_path / "ctrl_c.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=3.0)
    with pytest.raises(KeyboardInterrupt), RerunRecorder(path, microscope_every=0, flush_every=1000) as rec:
        run_move(config, recorder=rec)
    temporal, _static, _ = read_rrd(path)
    assert temporal["/scene/tips"]["tick"] == list(range(0, 40, 5))
    ticks, _x = series(temporal, "/state/x_um")
    assert list(ticks) == list(range(41))


def test_raw_microscope_images_from_the_process_are_those_taken_in_process(tmp_path):
    """``jpeg_quality=0`` logs the raw RGB frames (691 kB each, more than a socket
    buffer holds): from the microscope's process they are the frames taken in this
    process, entity by entity."""
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=0.5, hold_time=0.2)
    content = []
    for background in (True, False):
        path = tmp_path / f"raw_{background}.rrd"
        rec = RerunRecorder(
            path, microscope_every=5, jpeg_quality=0, microscope_background=background, name="raw"
        )
        with rec:
            run_move(config, recorder=rec)
        content.append(_content(path))
    temporal, _, _ = read_rrd(tmp_path / "raw_True.rrd")
    images = temporal["/microscope/image"]
    assert not any(k.startswith("EncodedImage") for k in images)
    assert len(images["tick"]) == len(range(0, 51, 5)) + 1
    assert content[0] == content[1]


@pytest.mark.parametrize("at", ["recv", "send"])
def test_a_real_sigint_while_a_frame_crosses_loses_no_frame(tmp_path, monkeypatch, at):
    """A terminal's SIGINT lands while a frame crosses the socket (here: sent to this
    process just as the 5th frame is read from, or handed to, the microscope's
    process; rerun's own threads, which do not block SIGINT, are running). It is held
    until the frame is the recorder's: the file has every frame taken, none skipped;
    and the process, reused, gives the next recording its own frames only."""
    from multiprocessing.connection import Connection

    real = getattr(Connection, at)
    count = [0]

    def crossing(self, *args):
        out = real(self, *args)
        is_frame = at == "recv" or args[0][0] == "frame"
        count[0] += is_frame
        if is_frame and count[0] == 5:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.02)  # long enough for another thread to take the signal, as it may
        return out

    monkeypatch.setattr(Connection, at, crossing)
    path = tmp_path / f"sigint_{at}.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=3.0)
    with pytest.raises(KeyboardInterrupt), RerunRecorder(path, microscope_every=3, flush_every=1000) as rec:
        run_move(config, recorder=rec)
    assert count[0] > 5 if at == "recv" else count[0] == 5  # close received the rest; nothing more was sent
    temporal, _static, _ = read_rrd(path)
    ticks = temporal["/microscope/image"]["tick"]
    last, _x = series(temporal, "/state/x_um")
    assert ticks == list(range(0, ticks[-1] + 1, 3)) and ticks[-1] >= last[-1] - 3
    monkeypatch.setattr(Connection, at, real)
    again = tmp_path / "after.rrd"
    short = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=0.5, hold_time=0.2)
    with RerunRecorder(again, microscope_every=3) as rec:
        run_move(short, recorder=rec)
    temporal, _static, _ = read_rrd(again)
    assert temporal["/microscope/image"]["tick"] == [*range(0, 51, 3), 50]  # and the final frame


def test_a_real_sigint_while_waiting_for_room_for_a_frame_keeps_that_frame(tmp_path, monkeypatch):
    """A SIGINT lands while the recorder waits for the microscope's process to give a
    frame back before it can hand over the next (here: with one frame in the works at
    most, sent to this process at the 5th such wait). The tick's row is in the file
    and so is its frame: the Ctrl-C waits for the frame to be handed over."""
    from stage_twin.report import frames

    monkeypatch.setattr(frames.Frames, "DEPTH", 1)
    real = frames.Frames._receive
    waits = [0]

    def receive(self, timeout):
        if timeout == self.WAIT_TIMEOUT:  # before close, only a submit waits this long
            waits[0] += 1
            if waits[0] == 5:
                os.kill(os.getpid(), signal.SIGINT)
        return real(self, timeout)

    monkeypatch.setattr(frames.Frames, "_receive", receive)
    path = tmp_path / "sigint_wait.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=3.0)
    with pytest.raises(KeyboardInterrupt), RerunRecorder(path, microscope_every=3, flush_every=1000) as rec:
        run_move(config, recorder=rec)
    assert waits[0] >= 5
    temporal, _static, _ = read_rrd(path)
    last, _x = series(temporal, "/state/x_um")
    assert temporal["/microscope/image"]["tick"] == list(range(0, last[-1] + 1, 3))
    assert last[-1] % 3 == 0  # the interrupt came in a tick with a frame


class _StopsTheMicroscope(RerunRecorder):
    def tick(self, sample, plant):
        super().tick(sample, plant)
        if self._tick == 30:
            self._log_frames(wait=True)  # the frames of ticks 0, 4, ..., 28 are back
            os.kill(self._frames._child.proc.pid, signal.SIGSTOP)  # stuck: it answers no more
            # Only now the short wait: up to here a loaded machine may take seconds a frame.
            self._frames.WAIT_TIMEOUT = 1.0


def test_a_microscope_process_that_stops_answering_is_given_up_once(tmp_path, monkeypatch):
    """The microscope's process stops at tick 30 (SIGSTOP): the recorder waits for
    the oldest frame ``WAIT_TIMEOUT`` (here 1 s from then on) once the queue is full,
    then gives the process up (killed), logs one WARN and records the run to the end
    without images; it starts no other process."""
    from stage_twin.report import frames

    frames._end_idle()
    started = []
    real_init = frames._Child.__init__

    def init(self):
        started.append(self)
        real_init(self)

    monkeypatch.setattr(frames._Child, "__init__", init)
    path = tmp_path / "stopped.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), max_time=1.5, hold_time=0.2)
    with _StopsTheMicroscope(path, microscope_every=4, flush_every=1000) as rec:
        result = run_move(config, recorder=rec)
    assert len(started) == 1 and started[0].proc.poll() is not None
    _assert_frames_to_tick_30_then_disabled(path, result, "gave no frame in 1 s")
