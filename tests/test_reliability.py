"""Reliability: bad input is one line and exit 2 before any work, results
survive Ctrl-C, files are written atomically and never through a symlink,
``--serve`` listens on this machine only, MuJoCo writes no MUJOCO_LOG.TXT.

Each bad-input test asserts exit code 2, one line on stderr naming the input,
no traceback, and nothing written outside ``--out`` (the ``sandbox`` fixture:
an empty working folder and a file beside it that must stay as it was). Work
that would start after the checks is replaced by a function that fails the
test, so "refused before any work" is checked too, and the tests stay fast.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

import stage_twin.loop
import stage_twin.report.figures
import stage_twin.study.experiments as experiments
import stage_twin.study.mismatch
import stage_twin.study.tour
from stage_twin.cli import _build_parser, main
from stage_twin.files import OutputError, atomic_write, check_output_dir, write_json
from stage_twin.geometry import Pose
from stage_twin.loop import MoveConfig
from stage_twin.params import (
    FrictionParams,
    ParameterError,
    SensorParams,
    ServoParams,
    StageGeometry,
    TwinParams,
)

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--trials", "1", "--max-time", "1.5"]
MOVE = ["move", "--target", "-20", "20", "0", "--max-time", "1.5"]
TOUR = ["tour", str(ROOT / "experiments" / "tour_tma.toml")]


class Sandbox:
    """tmp_path/cwd is the working folder (must stay empty); tmp_path/outside.txt must stay 'keep'."""

    def __init__(self, root: Path):
        self.root = root
        self.cwd = root / "cwd"
        self.cwd.mkdir()
        self.outside = root / "outside.txt"
        self.outside.write_text("keep")
        self.file = root / "afile"
        self.file.write_text("a file, not a folder")

    def check_untouched(self) -> None:
        assert sorted(os.listdir(self.cwd)) == [], "files written in the working folder"
        assert self.outside.read_bytes() == b"keep", "a file outside --out was overwritten"
        leftovers = [p for p in self.root.rglob("*.tmp") if p.is_file()]
        assert not leftovers, f"temporary files left: {leftovers}"


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    box = Sandbox(tmp_path)
    monkeypatch.chdir(box.cwd)
    yield box
    box.check_untouched()


def _no_work(*args, **kwargs):
    raise AssertionError("work started before the inputs were checked")


@pytest.fixture
def no_work(monkeypatch):
    """Every entry point of real work fails the test."""
    monkeypatch.setattr(experiments, "run_move", _no_work)
    monkeypatch.setattr(experiments, "run_fig7", _no_work)
    monkeypatch.setattr(stage_twin.loop, "run_move", _no_work)
    monkeypatch.setattr(stage_twin.study.mismatch, "mismatch_table", _no_work)
    monkeypatch.setattr(stage_twin.study.tour, "run_tour", _no_work)
    monkeypatch.setattr(stage_twin.report.figures, "draw_fig6", _no_work)
    monkeypatch.setattr(stage_twin.report.figures, "draw_fig4", _no_work)


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code if isinstance(exc.code, int) else 2
    out, err = capsys.readouterr()
    return rc, out, err


def assert_refused(rc: int, err: str, *needles: str) -> None:
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], lines[0]


# -- --out: a file, under a file, /proc, an unwritable folder ------------------------------

OUT_COMMANDS = {
    "experiment": ["experiment", "fig7", *FAST],
    "experiment_exp1": ["experiment", "exp1", "--trials", "4"],
    "mismatch": ["mismatch"],
    "fig6": ["reproduce", "fig6"],
    "fig4": ["reproduce", "fig4"],
    "fig7": ["reproduce", "fig7"],
    "table2": ["reproduce", "table2", *FAST],
    "tour": TOUR,
}


def _bad_out(kind: str, box: Sandbox) -> tuple[Path, str]:
    if kind == "file":
        return box.file, "exists and is not a folder"
    if kind == "under_file":
        return box.file / "sub", "is a file, not a folder"
    if kind == "proc":
        return Path("/proc/stage_twin_out"), "cannot create this folder"
    ro = box.root / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    return ro / "x", "Permission denied"


@pytest.mark.parametrize("kind", ["file", "under_file", "proc"])
@pytest.mark.parametrize("command", list(OUT_COMMANDS))
def test_bad_out_is_refused_before_any_work(command, kind, sandbox, no_work, capsys):
    out, why = _bad_out(kind, sandbox)
    rc, _, err = run([*OUT_COMMANDS[command], "--out", str(out)], capsys)
    assert_refused(rc, err, "--out", str(out), why)


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["experiment", "exp1", "--out", ""], ["--out", "an empty path"]),
        (["mismatch", "--out", " "], ["--out", "an empty path"]),
        ([*MOVE, "--save", ""], ["--save", "an empty path"]),
        ([*MOVE, "--connect", ""], ["--connect ''", "an empty URL"]),
        (["sweep-plot", ""], ["an empty path"]),
        (["experiment", "exp1", "--max-time", "0.5"], ["--max-time", "0.5 s", "1 s settle window"]),
        (["reproduce", "table2", "--max-time", "1"], ["--max-time", "1 s settle window"]),
        (["reproduce", "fig7", "--line", "tangent"], ["--line applies to --controller sliding_mode"]),
    ],
)
def test_bad_flag_values_are_refused_before_any_work(argv, needles, sandbox, no_work, capsys):
    rc, out, err = run(argv, capsys)
    assert_refused(rc, err, *needles)
    assert out == ""


@pytest.mark.parametrize("taken", ["fig7", "fig8", "fig12"])
def test_reproduce_all_checks_every_folder_before_table_ii(taken, sandbox, no_work, capsys):
    out = sandbox.root / "out"
    out.mkdir()
    (out / taken).write_text("a file where a figure's folder goes")
    rc, _, err = run(["reproduce", "all", "--trials", "1", "--out", str(out)], capsys)
    assert_refused(rc, err, str(out / taken), "not a folder")
    assert not (out / "table2").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere (see the subprocess test)")
@pytest.mark.parametrize("command", ["experiment", "mismatch", "fig4", "table2"])
def test_unwritable_out_is_refused(command, sandbox, no_work, capsys):
    out, why = _bad_out("unwritable", sandbox)
    rc, _, err = run([*OUT_COMMANDS[command], "--out", str(out)], capsys)
    assert_refused(rc, err, "--out", str(out), why)


def _unprivileged() -> list[str]:
    """A command prefix that runs without the power to write into read-only folders."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: cannot make a folder unwritable")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search"]


@pytest.mark.parametrize(
    "command",
    [
        "experiment",
        *(pytest.param(c, marks=pytest.mark.slow) for c in ("mismatch", "fig6", "fig7", "table2")),
    ],
)
def test_unwritable_out_is_refused_in_a_real_process(command, tmp_path):
    """The command as a user runs it, in a folder it may not write (as root: without CAP_DAC_OVERRIDE)."""
    box = Sandbox(tmp_path)
    out, why = _bad_out("unwritable", box)
    argv = [*OUT_COMMANDS[command], "--out", str(out)]
    r = subprocess.run(
        [*_unprivileged(), sys.executable, "-m", "stage_twin", *argv],
        cwd=box.cwd,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert_refused(r.returncode, r.stderr, "--out", str(out), why)
    assert r.stdout == ""  # refused before the first progress line
    box.check_untouched()


def test_unwritable_folder_is_refused_by_the_helper(tmp_path):
    """check_output_dir proves the folder writable by writing in it (not by its mode bits)."""
    if os.geteuid() == 0:
        pytest.skip("root writes anywhere")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    with pytest.raises(OutputError, match="is not writable"):
        check_output_dir(ro)


# -- --save ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "where, why",
    [
        ("afile/m.rrd", "exists and is not a folder"),
        ("afile/d/m.rrd", "is a file, not a folder"),
        ("afile/d", "is a file, not a folder"),
        ("/proc/stage_twin/m.rrd", "cannot create this folder"),
        ("/proc/stage_twin", "cannot create this folder"),
    ],
)
@pytest.mark.parametrize("command", ["move", "experiment", "table2"])
def test_bad_save_is_refused_before_any_work(command, where, why, sandbox, no_work, capsys):
    save = Path(where) if where.startswith("/") else sandbox.root / where
    argv = {
        "move": MOVE,
        "experiment": ["experiment", "fig7", *FAST, "--out", str(sandbox.root / "o")],
        "table2": ["reproduce", "table2", *FAST, "--out", str(sandbox.root / "o")],
    }[command]
    rc, _, err = run([*argv, "--save", str(save)], capsys)
    assert_refused(rc, err, "--save", why)
    assert not (sandbox.root / "o").exists()  # recording flags are checked before --out is made


def test_save_at_a_folder_named_rrd_is_refused(sandbox, no_work, capsys):
    (sandbox.root / "folder.rrd").mkdir()
    rc, _, err = run([*MOVE, "--save", str(sandbox.root / "folder.rrd")], capsys)
    assert_refused(rc, err, "--save file", "folder.rrd", "is a folder, not a file")


@pytest.mark.slow
def test_unwritable_save_is_refused_in_a_real_process(tmp_path):
    box = Sandbox(tmp_path)
    ro = box.root / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    r = subprocess.run(
        [*_unprivileged(), sys.executable, "-m", "stage_twin", *MOVE, "--save", str(ro / "m.rrd")],
        cwd=box.cwd,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert_refused(r.returncode, r.stderr, "--save", str(ro), "not writable")
    box.check_untouched()


# -- recording flags: --connect, --serve, --bind, --port, --microscope-hz -------------------


@pytest.mark.parametrize(
    "flags, needles",
    [
        (["--connect", "notaurl"], ["--connect 'notaurl'", "scheme"]),
        (["--connect", "http://127.0.0.1:9876"], ["--connect", "scheme"]),
        (["--connect", "rerun+http://127.0.0.1:99999/proxy"], ["--connect", "port"]),
        (["--serve", "--save", "SAVE"], ["--serve cannot be combined with --save"]),
        (["--serve", "--connect"], ["--serve cannot be combined with --save or --connect"]),
        (["--bind", "0.0.0.0"], ["--bind applies to --serve"]),
        (["--port", "9999"], ["--port applies to --serve"]),
        (["--serve", "--bind", "notanip"], ["--bind 'notanip' is not an IP address"]),
        (["--serve", "--bind", "203.0.113.7"], ["--serve", "203.0.113.7", "not an address of this machine"]),
        (["--serve", "--port", "0"], ["--port", "[1, 65535]"]),
        (["--serve", "--port", "http"], ["--port", "not a whole number"]),
        (["--microscope-hz", "-3"], ["--microscope-hz", "-3", "[0, 100]"]),
        (["--microscope-hz", "nan", "--save", "SAVE"], ["--microscope-hz", "nan"]),
        (["--microscope-hz", "500", "--save", "SAVE"], ["--microscope-hz", "500"]),
        (["--microscope-hz", "5"], ["--microscope-hz applies to a recording"]),
    ],
)
@pytest.mark.parametrize("command", [MOVE, TOUR], ids=["move", "tour"])
def test_bad_recording_flags_are_refused(command, flags, needles, sandbox, no_work, capsys):
    flags = [str(sandbox.root / "s.rrd") if f == "SAVE" else f for f in flags]
    rc, _, err = run([*command, *flags], capsys)
    assert_refused(rc, err, *needles)
    assert not (sandbox.root / "s.rrd").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def no_server():
    """No gRPC server of an earlier test in this process; none left for the next."""
    from stage_twin.report.recorder import _served

    assert "url" not in _served
    yield
    stream = _served.pop("stream", None)
    _served.clear()
    if stream is not None:
        stream.disconnect()


@pytest.mark.parametrize("command", ["move", "experiment"])
def test_serve_on_a_taken_port_is_refused(command, sandbox, no_work, no_server, capsys):
    port = _free_port()
    with socket.socket() as squatter:
        squatter.bind(("0.0.0.0", port))
        squatter.listen()
        argv = MOVE if command == "move" else ["experiment", "fig7", *FAST, "--out", str(sandbox.root / "o")]
        rc, out, err = run([*argv, "--serve", "--port", str(port)], capsys)
    assert_refused(rc, err, "--serve", f"127.0.0.1:{port}", "port is taken")
    assert "serving at" not in out


def _listening(port: int) -> list[str]:
    psutil = pytest.importorskip("psutil")
    conns = psutil.Process().net_connections(kind="inet")
    return sorted(c.laddr.ip for c in conns if c.status == psutil.CONN_LISTEN and c.laddr.port == port)


def test_serve_listens_on_localhost_only(no_server, capsys):
    """--serve (no --bind) listens on 127.0.0.1 only and says so; a viewer on this
    machine reaches it, another address of this machine does not."""
    from stage_twin.report.recording_args import check_recording_args, recorder_from_args

    port = _free_port()
    args = _build_parser().parse_args([*MOVE, "--serve", "--port", str(port)])
    check_recording_args(args, [("move", None)])
    rec = recorder_from_args(args, "move")
    assert rec is not None
    try:
        assert _listening(port) == ["127.0.0.1"]
        assert rec.url == f"rerun+http://127.0.0.1:{port}/proxy"
        assert f"serving at rerun+http://127.0.0.1:{port}/proxy" in capsys.readouterr().out
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            pass
        other = _other_local_address()
        if other is not None:
            with pytest.raises(OSError), socket.create_connection((other, port), timeout=2):
                pass
    finally:
        rec.close()


def _other_local_address() -> str | None:
    """An IPv4 address of this machine that is not loopback, if it has one."""
    psutil = pytest.importorskip("psutil")
    for addrs in psutil.net_if_addrs().values():
        for a in addrs:
            if a.family == socket.AF_INET and not a.address.startswith("127."):
                return a.address
    return None


def test_bind_beyond_localhost_warns(no_server, capsys):
    from stage_twin.report.recording_args import check_recording_args

    port = _free_port()
    args = _build_parser().parse_args([*MOVE, "--serve", "--bind", "0.0.0.0", "--port", str(port)])
    check_recording_args(args, [("move", None)])
    err = capsys.readouterr().err
    assert "warning: --bind 0.0.0.0" in err and "no authentication" in err
    args = _build_parser().parse_args([*MOVE, "--serve", "--bind", "127.0.0.1", "--port", str(port)])
    check_recording_args(args, [("move", None)])
    assert capsys.readouterr().err == ""


# -- symbolic links planted in the output folder ------------------------------------------


def _plant(box: Sandbox, link: Path, folder: bool = False) -> Path:
    link.parent.mkdir(parents=True, exist_ok=True)
    target = box.root / "elsewhere" if folder else box.outside
    if folder:
        target.mkdir(exist_ok=True)
    link.symlink_to(target)
    return link


@pytest.mark.parametrize(
    "argv, link",
    [
        (["experiment", "fig7", *FAST], "fig7/trials.csv"),
        (["experiment", "fig7", *FAST], "fig7/summary.json"),
        (["experiment", "fig7", *FAST], "fig7/"),
        (["experiment", "exp1", "--trials", "4"], "exp1/paths.parquet"),
        (["reproduce", "table2", *FAST], "table2/table2.txt"),
        (["reproduce", "table2", *FAST], "table2/shooting/exp3/trials.parquet"),
        (["reproduce", "fig4"], "fig4/fig4.png"),
        (["reproduce", "fig6"], "fig6/"),
        (["reproduce", "fig7"], "fig7/fig7.json"),
        (["mismatch"], "mismatch.csv"),
        (["mismatch"], "mismatch.md"),
        (TOUR, "cores.csv"),
        (TOUR, "tour.png"),
    ],
)
def test_symlink_in_the_output_folder_is_refused(argv, link, sandbox, no_work, capsys):
    out = sandbox.root / "out"
    planted = _plant(sandbox, out / link.rstrip("/"), folder=link.endswith("/"))
    rc, _, err = run([*argv, "--out", str(out)], capsys)
    assert_refused(rc, err, str(planted), "symbolic link")
    if link.endswith("/"):
        assert list((sandbox.root / "elsewhere").iterdir()) == []


def test_symlinked_save_file_is_refused(sandbox, no_work, capsys):
    rec = sandbox.root / "rec"
    _plant(sandbox, rec / "fig7_trial0.rrd")
    argv = ["experiment", "fig7", *FAST, "--out", str(sandbox.root / "o"), "--save", str(rec)]
    rc, _, err = run(argv, capsys)
    assert_refused(rc, err, "--save file", "fig7_trial0.rrd", "symbolic link")


def test_atomic_write_never_follows_a_link_and_keeps_the_old_file(tmp_path):
    outside = tmp_path / "outside.txt"
    outside.write_text("keep")
    (tmp_path / "link.txt").symlink_to(outside)
    with pytest.raises(OutputError, match="symbolic link"):
        atomic_write(tmp_path / "link.txt", "new")
    assert outside.read_text() == "keep"
    target = tmp_path / "result.json"
    write_json(target, {"a": 1})
    with pytest.raises(TypeError):  # a writer that fails midway: the old file stays whole
        write_json(target, {"a": object()})
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.txt", "outside.txt", "result.json"]


# -- Ctrl-C keeps the finished trials -----------------------------------------------------


@pytest.fixture
def quick_trials(monkeypatch):
    """run_move on the kinematic plant for 0.2 s (fast), raising KeyboardInterrupt
    on the given call numbers (1-based, counted over the whole command)."""
    real = stage_twin.loop.run_move
    calls = {"n": 0, "interrupt": set()}

    def run_move(config, seed=0, recorder=None):
        calls["n"] += 1
        if calls["n"] in calls["interrupt"]:
            raise KeyboardInterrupt
        quick = MoveConfig(
            target=Pose.from_user(-50, 50, 0),
            plant="kinematic",
            twin=config.twin,
            max_time=0.2,
            hold_time=0.0,
            controller=config.controller,
        )
        return real(quick, seed=seed, recorder=recorder)

    monkeypatch.setattr(experiments, "run_move", run_move)
    import stage_twin.sensing.microscope as microscope

    monkeypatch.setattr(microscope, "measure_result", lambda r: (1.0, 2.0, 3.0))
    return calls


def _trials_on_disk(folder: Path) -> tuple[int, list[int], dict]:
    import pyarrow.parquet as pq

    csv_rows = len((folder / "trials.csv").read_text().strip().splitlines()) - 1
    assert pq.read_table(folder / "trials.parquet").num_rows == csv_rows
    paths = sorted(set(pq.read_table(folder / "paths.parquet").column("trial").to_pylist()))
    summary = json.loads((folder / "summary.json").read_text())
    return csv_rows, paths, summary


@pytest.mark.parametrize("name", ["exp1", "fig7"])
def test_interrupted_experiment_keeps_its_finished_trials(name, quick_trials, sandbox, capsys):
    """experiment --trials 4, Ctrl-C in trial 3: trials 0 and 1 are on disk, exit 130, where is said."""
    quick_trials["interrupt"] = {3}
    out = sandbox.root / "runs"
    rc, stdout, err = run(["experiment", name, "--trials", "4", "--workers", "1", "--out", str(out)], capsys)
    assert rc == 130
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert "interrupted" in lines[0] and f"2 of 4 trial(s) of {name}" in lines[0]
    assert str(out / name) in lines[0]
    rows, paths, summary = _trials_on_disk(out / name)
    assert rows == 2 and paths == [0, 1]
    assert summary["trials"] == 2 and summary["trials_planned"] == 4 and summary["complete"] is False
    assert stdout.count("  seed ") == 2


def test_interrupt_before_the_first_trial_says_nothing_finished(quick_trials, sandbox, capsys):
    quick_trials["interrupt"] = {1}
    argv = ["experiment", "fig7", "--trials", "2", "--workers", "1", "--out", str(sandbox.root / "r")]
    rc, _, err = run(argv, capsys)
    assert rc == 130 and "no trial of fig7 had finished" in err
    assert sorted(os.listdir(sandbox.root / "r" / "fig7")) == []


def test_interrupted_table2_keeps_the_finished_experiments(quick_trials, sandbox, capsys):
    quick_trials["interrupt"] = {4}  # exp1: trials 1-2, exp2: trial 3 finishes, Ctrl-C in its second
    out = sandbox.root / "runs"
    argv = ["reproduce", "table2", "--trials", "2", "--workers", "1", "--out", str(out)]
    rc, _, err = run(argv, capsys)
    assert rc == 130 and len(err.strip().splitlines()) == 1
    assert "complete: exp1 sliding_mode" in err and "1 of 2 trial(s) of exp2" in err
    first = out / "table2" / "sliding_mode"
    assert _trials_on_disk(first / "exp1")[0] == 2 and _trials_on_disk(first / "exp2")[0] == 1
    table = (out / "table2" / "table2.txt").read_text()
    assert "exp1" in table and "exp2" not in table
    for folder in (first / "exp3", out / "table2" / "shooting" / "exp1"):
        assert sorted(os.listdir(folder)) == []  # made (checked) before the first trial, never written


def test_results_are_on_disk_after_each_trial(quick_trials, sandbox, monkeypatch):
    """The progress callback sees the files of every trial so far (written before it is called)."""
    spec = experiments.load_experiment("fig7")
    writer = experiments.ResultsWriter(sandbox.root / "w", spec, planned=3)
    seen = []

    def progress(r):
        writer.add(r)
        seen.append(_trials_on_disk(writer.out_dir)[0])

    experiments.run_experiment(spec, trials=3, progress=progress)
    assert seen == [1, 2, 3]
    assert writer.summary is not None and writer.summary["complete"] is True


# -- parameters and experiment files -------------------------------------------------------


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda: SensorParams(adc_bits=2.5), "sensors.adc_bits must be a whole number"),
        (lambda: SensorParams(adc_bits=16.0), "sensors.adc_bits must be a whole number"),
        (lambda: SensorParams(adc_bits=True), "sensors.adc_bits must be a whole number"),
        (lambda: SensorParams(lut_points=100.0), "sensors.lut_points"),
        (lambda: SensorParams(fiber_oversampling=1.5), "sensors.fiber_oversampling"),
        (lambda: SensorParams(fiber_noise=math.inf), "sensors.fiber_noise = inf is not a finite number"),
        (lambda: SensorParams(fiber_calibration=(204.2, 0.0, 0.25, -8.126)), "(p2) = 0"),
        (lambda: SensorParams(fiber_calibration=(0.0, -0.1763, 0.25, -8.126)), "(p1) = 0"),
        (lambda: SensorParams(fiber_calibration=(204.2, -0.1763, math.nan, -8.126)), "fiber_calibration[2]"),
        (lambda: SensorParams(fiber_calibration=(-204.2, -0.1763, 0.25, -8.126)), "never reads y_Q^B"),
        (lambda: SensorParams(fiber_calibration=(1.0, 2.0)), "four numbers"),
        (lambda: ServoParams(kp=math.inf), "servo.kp = inf"),
        (lambda: ServoParams(max_speed=math.nan), "servo.max_speed is NaN"),
        (lambda: FrictionParams(stage_base_mu=math.nan), "friction.stage_base_mu is NaN"),
        (lambda: FrictionParams(model=3), "friction.model"),
        (lambda: StageGeometry(d_x=math.nan), "geometry.d_x is NaN"),
        (lambda: StageGeometry(pzt_stroke=math.inf), "geometry.pzt_stroke"),
        (lambda: StageGeometry(hand_rotation_limit=math.pi / 4), "geometry.hand_rotation_limit"),
        (lambda: StageGeometry(com_body=(0.0, math.nan)), "geometry.com_body[1]"),
    ],
)
def test_bad_parameters_are_refused_naming_the_field(make, needle):
    group = make()
    params = {
        SensorParams: lambda g: TwinParams(sensors=g),
        ServoParams: lambda g: TwinParams(servo=g),
        FrictionParams: lambda g: TwinParams(friction=g),
        StageGeometry: lambda g: TwinParams(geometry=g),
    }[type(group)](group)
    with pytest.raises(ParameterError) as exc:
        params.validate()
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_sensors_refuse_a_calibration_they_cannot_invert():
    from stage_twin.sensing.sensors import Sensors

    with pytest.raises(ParameterError, match=r"\(p2\) = 0"):
        Sensors(SensorParams(fiber_calibration=(204.2, 0.0, 0.25, -8.126)))


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("max_time", math.nan, "max_time"),
        ("max_time", 0.5, "max_time = 0.5 s"),
        ("limit_margin", math.inf, "limit_margin = inf"),
        ("divergence", math.nan, "divergence"),
        ("settle_band", (math.nan, 1e-5), "settle_band"),
        ("start_jitter", (-1e-6, 0.0), "start_jitter"),
        ("start", Pose(math.inf, 0.0, 0.0), "start.x"),
    ],
)
def test_bad_move_config_is_refused(field, value, needle):
    with pytest.raises(ParameterError) as exc:
        MoveConfig(target=Pose(0.0, 0.0, 0.0), **{field: value}).validate()
    assert needle in str(exc.value)


@pytest.mark.parametrize(
    "toml, needle",
    [
        ('target = [0, 0, 0]\ntrials = "many"\n', "trials = 'many' must be a whole number >= 1"),
        ("target = [0, 0, 0]\ntrials = 2.5\n", "trials = 2.5"),
        ("target = [0, 0, 0]\ntrials = 0\n", "trials = 0"),
        ("target = [0, 0, 0]\ntrials = true\n", "trials = True"),
        ('target = [0, "x", 0]\n', "target"),
        ("target = [0, 0, nan]\n", "target"),
        ("target = [0, 0]\n", "target"),
        ("trials = 1\n", "target = None"),
        ('target = [0, 0, 0]\nplant = "real"\n', "plant = 'real' must be one of twin, kinematic"),
        ("target = [0, 0, 0]\nplant = 3\n", "plant = 3 must be a string"),
        ('target = [0, 0, 0]\nmodel = "exact"\n', "model = 'exact'"),
        ("target = [0, 0, 0\n", "is not valid TOML"),
    ],
)
def test_bad_experiment_file_is_a_parameter_error_naming_the_key(toml, needle, tmp_path):
    path = tmp_path / "e.toml"
    path.write_text(toml)
    with pytest.raises(ParameterError) as exc:
        experiments.load_experiment(str(path))
    assert str(path) in str(exc.value) and needle in str(exc.value)


# -- files scripts trip on: MUJOCO_LOG.TXT, bare NaN in JSON ------------------------------


def test_mujoco_warnings_go_to_the_run_not_to_mujoco_log_txt(sandbox, caplog):
    from stage_twin.plant.base import SimulationError
    from stage_twin.plant.twin import Twin

    twin = Twin()
    twin.data.qvel[0] = math.nan
    with pytest.raises(SimulationError, match="Nan, Inf or huge value in QVEL"):
        twin.step((0.0, 0.0))
    assert not (sandbox.cwd / "MUJOCO_LOG.TXT").exists()
    assert any("Nan, Inf or huge value" in r.getMessage() for r in caplog.records)


def test_results_json_has_no_bare_nan(quick_trials, sandbox, capsys):
    """A run that does not settle has NaN settle times: JSON says null, strict parsers read it."""
    out = sandbox.root / "runs"
    assert run(["experiment", "fig7", "--trials", "1", "--out", str(out)], capsys)[0] in (0, 1)

    def refuse(token):
        raise AssertionError(f"bare {token} in JSON")

    summary = json.loads((out / "fig7" / "summary.json").read_text(), parse_constant=refuse)
    assert summary["trials"] == 1


def test_every_json_writer_is_strict():
    """Every json.dumps in the package goes through files.dumps_json (jsonable, allow_nan=False)."""
    offenders = []
    for path in (ROOT / "src" / "stage_twin").rglob("*.py"):
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if "json.dump" in line and "allow_nan=False" not in line:
                offenders.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not [o for o in offenders if "files.py" not in o], offenders


# -- --debug, and the exit codes ----------------------------------------------------------


def test_debug_shows_the_traceback_of_a_one_line_error(sandbox, no_work, capsys):
    rc, _, err = run(["--debug", "experiment", "fig7", "--out", str(sandbox.file)], capsys)
    assert rc == 2 and "Traceback" in err and "OutputError" in err
    assert err.strip().splitlines()[-1].startswith("stage-twin: error: --out")
    rc, _, err = run(["experiment", "fig7", "--out", str(sandbox.file)], capsys)
    assert rc == 2 and "Traceback" not in err


def test_help_lists_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "2 bad input" in text and "130 interrupted" in text and "--debug" in text


def test_a_ctrl_c_while_the_command_still_imports_ends_in_one_line(tmp_path):
    """SIGINT once numpy is loaded, while ``stage-twin`` still imports MuJoCo and the
    rest: exit 130 and the one line a later Ctrl-C gives (before: a traceback, or
    MuJoCo's "initialization failed" and exit 1)."""
    import signal
    import time

    p = subprocess.Popen(
        [sys.executable, "-m", "stage_twin", "reproduce", "table2", "--out", str(tmp_path / "out")],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    maps, deadline = Path(f"/proc/{p.pid}/maps"), time.monotonic() + 60
    while "_multiarray_umath" not in maps.read_text() and time.monotonic() < deadline:
        time.sleep(0.001)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "initialization failed" not in err, err
    assert err.strip().splitlines()[-1].startswith("stage-twin: interrupted"), err


@pytest.mark.parametrize(
    "script, argv, needle",
    [
        ("angles.py", ["--step", "0"], "--step 0.0 deg must be in (0, 28.5]"),
        ("angles.py", ["--step", "nan"], "'nan' is not a finite number"),
        ("angles.py", ["--workers", "0"], "0 must be >= 1"),
        ("angles.py", ["--out", "FILE", "--max-time", "1.5"], "exists and is not a folder"),
        ("fit_hardware.py", ["--trials", "1"], "give 2 or more"),
        ("fit_hardware.py", ["--out", "FILE"], "exists and is not a folder"),
    ],
)
def test_the_study_scripts_refuse_bad_input_in_one_line_before_any_work(script, argv, needle, tmp_path):
    """experiments/angles.py and fit_hardware.py take their own flags: the same rule
    as the command (one line, exit 2, nothing run; ``--step 0`` looped forever before)."""
    box = Sandbox(tmp_path)
    argv = [str(box.file) if a == "FILE" else a for a in argv]
    r = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / script), *argv],
        cwd=box.cwd,
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    assert (r.returncode, r.stdout) == (2, ""), r.stderr
    assert r.stderr.startswith(f"{script}: error: ") and len(r.stderr.splitlines()) == 1, r.stderr
    assert needle in r.stderr
    box.check_untouched()
