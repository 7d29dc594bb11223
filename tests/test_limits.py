"""Bounded work and crafted input: every command checks the size of what it is
asked before it allocates (case and trial caps, a flag to raise them), refuses
inputs that are not regular files, and turns crafted input (deep nesting,
long or non-UTF-8 names, odd numbers) into the one-line exit 2. Long tours
plan in about a second (PyVRP beyond the exact order's reach).

Fixtures and helpers from ``test_reliability.py`` (``sandbox``, ``no_work``, ``run``, ``assert_refused``)."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import test_reliability as rel
from test_reliability import ROOT, assert_refused, run
from test_reliability import no_work as no_work  # the fixtures: work fails the test
from test_reliability import sandbox as sandbox  # an empty working folder that must stay empty

from stage_twin.params import ParameterError
from stage_twin.study import sweep, tour

EXP = ["experiment", "exp1", "--max-time", "1.5"]


# -- caps on cases and trials ---------------------------------------------------------------


def _grid_toml(path: Path, params: int, values: int, extra: str = "") -> Path:
    names = [
        "friction.stage_base_mu",
        "friction.guide_force",
        "friction.hinge_torque",
        "cable.stiffness",
        "sensors.fiber_noise",
        "sensors.encoder_noise",
        "cable.damping",
    ][:params]
    lines = ['name = "big"', 'experiments = ["exp1"]', extra, "[grid]"]
    for k, name in enumerate(names):
        lines.append(f'"{name}" = [{", ".join(repr(1e-3 * (k + 1) * (i + 1)) for i in range(values))}]')
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_sweep_of_ten_million_cases_is_refused_at_once(sandbox, no_work, capsys):
    path = _grid_toml(sandbox.root / "big.toml", 7, 10)
    t = time.process_time()
    rc, out, err = run(["sweep", str(path), "--out", str(sandbox.root / "o")], capsys)
    assert_refused(rc, err, "10000000 cases", "cap of 10000", "--max-cases")
    assert out == "" and time.process_time() - t < 30  # no 10^7 cases built first
    assert not (sandbox.root / "o").exists()


@pytest.mark.parametrize(
    "extra, needle",
    [
        ("trials = 10000000", "10000000 trial(s)"),
        ("samples = 1000000000\n[random]\n'friction.guide_force' = [0.0, 0.01]", "1000000000 samples"),
    ],
)
def test_huge_trials_or_samples_in_a_sweep_file_are_refused(extra, needle, sandbox, no_work, capsys):
    body = f'name = "big"\nexperiments = ["exp1"]\n{extra}\n'
    path = sandbox.root / "big.toml"
    path.write_text(body)
    rc, out, err = run(["sweep", str(path), "--out", str(sandbox.root / "o")], capsys)
    assert_refused(rc, err, needle, "cap of 10000")
    assert out == ""


def test_the_case_cap_is_raised_by_its_flag(sandbox, no_work, capsys, monkeypatch):
    path = _grid_toml(sandbox.root / "g.toml", 2, 101)  # 10201 cases
    rc, _, err = run(["sweep", str(path), "--out", str(sandbox.root / "o")], capsys)
    assert_refused(rc, err, "10201 cases")
    monkeypatch.setattr(sweep, "run_sweep", lambda *a, **k: (_ for _ in ()).throw(KeyboardInterrupt))
    argv = ["sweep", str(path), "--max-cases", "20000", "--executor", "serial", "--no-maps"]
    rc, out, err = run([*argv, "--out", str(sandbox.root / "o")], capsys)
    assert rc == 130 and "10201 case(s)" in out  # accepted, and then (here) interrupted
    assert sweep.count_cases(sweep.load_sweep_spec(path, max_cases=20000)) == 10201


def test_an_experiment_of_a_hundred_million_trials_is_refused_before_its_header(sandbox, no_work, capsys):
    rc, out, err = run([*EXP, "--trials", "100000000", "--out", str(sandbox.root / "o")], capsys)
    assert_refused(rc, err, "--trials 100000000", "cap of 1000", "--max-trials")
    assert out == "" and not (sandbox.root / "o").exists()
    rc, _, err = run(["reproduce", "table2", "--trials", "5000", "--out", str(sandbox.root / "o")], capsys)
    assert_refused(rc, err, "--trials 5000", "cap of 1000")


def test_the_trial_cap_is_raised_by_its_flag(sandbox, capsys, monkeypatch):
    import stage_twin.cli as cli
    import stage_twin.study.experiments as experiments

    seen = []

    def ran(writer, args, **kwargs):
        seen.append(writer.planned)
        return {"converged": writer.planned, "trials": writer.planned}

    monkeypatch.setattr(cli, "_run_named", ran)
    monkeypatch.setattr(experiments, "format_table2", lambda summaries: "")
    argv = [*EXP, "--trials", "1500", "--max-trials", "2000", "--out", str(sandbox.root / "o")]
    assert run(argv, capsys)[0] == 0
    assert seen == [1500]


# -- input files that are not regular files, or too large ------------------------------------


@pytest.mark.parametrize("command", ["sweep", "tour"])
def test_a_fifo_as_toml_is_refused_without_waiting(command, sandbox, no_work, capsys):
    fifo = sandbox.root / "f.toml"
    os.mkfifo(fifo)
    result: dict = {}
    worker = threading.Thread(target=lambda: result.update(r=run([command, str(fifo)], capsys)), daemon=True)
    worker.start()
    worker.join(20)
    if worker.is_alive():  # unblock the reader, then fail
        with open(fifo, "w"):
            pass
        worker.join(5)
        pytest.fail("reading the FIFO blocked")
    rc, _, err = result["r"]
    assert_refused(rc, err, str(fifo), "is a FIFO, not a regular file")


@pytest.mark.parametrize("command", ["sweep", "tour"])
def test_a_toml_linked_to_dev_zero_is_refused(command, sandbox, no_work, capsys):
    link = sandbox.root / "z.toml"
    link.symlink_to("/dev/zero")
    rc, _, err = run([command, str(link)], capsys)
    assert_refused(rc, err, str(link), "is a device or socket, not a regular file")


def test_an_oversized_toml_is_refused_without_reading_it_all(sandbox, no_work, capsys, monkeypatch):
    import stage_twin.files as files

    monkeypatch.setattr(files, "MAX_INPUT_BYTES", 1000)
    path = sandbox.root / "long.toml"
    path.write_text('name = "x"\n' + "# padding\n" * 200)
    rc, _, err = run(["sweep", str(path)], capsys)
    assert_refused(rc, err, str(path), "larger than 1000 bytes")


def test_a_toml_with_a_byte_order_mark_reads(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + (ROOT / "experiments" / "sweep_small.toml").read_bytes())
    assert sweep.load_sweep_spec(path) == sweep.load_sweep_spec(ROOT / "experiments" / "sweep_small.toml")


# -- tours of many cores ------------------------------------------------------------------


def _tma(path: Path, rows: int, cols: int, plant: str = "twin", extra: str = "") -> Path:
    angles = [[round(((r * cols + c) * 37 % 160) / 10 - 8, 1) for c in range(cols)] for r in range(rows)]
    path.write_text(
        f'name = "tma"\nrows = {rows}\ncols = {cols}\npitch_um = 1500.0\nangles_deg = {angles}\n'
        f'plant = "{plant}"\nmax_time = 60.0\n{extra}\n'
    )
    return path


def test_a_ten_by_ten_tma_plans_within_memory_and_beats_the_given_order(tmp_path):
    """100 cores (Held-Karp would need 2^100 states): PyVRP's order visits each core
    once, is the same on a second run, and predicts far less time than row by row."""
    import dataclasses
    import tracemalloc

    spec = tour.load_tour(_tma(tmp_path / "t.toml", 10, 10))
    tracemalloc.start()  # the 6 x 6 slide asked for 18 TiB, the 5 x 5 one for 6.25 GiB
    try:
        order, total = tour.tour_order(spec)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 200 * 2**20
    again, total_again = tour.tour_order(spec)
    _, given = tour.tour_order(dataclasses.replace(spec, order="given"))
    names = [c.name for c in order]
    assert sorted(names) == sorted(c.name for c in spec.cores()) and len(set(names)) == 100
    assert names == [c.name for c in again] and total == total_again
    assert total < 0.5 * given


def test_the_first_plan_times_are_the_planners_start(tmp_path):
    """first_plan_times (all legs from a pose at once) equals plan_moves with no
    Gauss-Newton step, leg by leg."""
    from stage_twin.controllers.shooting import plan_moves
    from stage_twin.kinematics import make_model

    spec = tour.load_tour(_tma(tmp_path / "t.toml", 3, 4))
    config = spec.move_config(spec.cores()[0])
    model = make_model(config.model, config.twin.geometry)
    poses = [spec.start, *(c.target() for c in spec.cores())]
    fast = tour.first_plan_times(poses, model, 2e-3)
    for i, j in [(0, 3), (5, 1), (12, 7), (4, 4)]:
        moves, _ = plan_moves(model, poses[i], poses[j], iterations=0)
        slow = 0.0 if i == j else float(np.abs(moves).max(axis=1).sum()) / 2e-3
        assert fast[i, j] == pytest.approx(slow, rel=1e-9, abs=1e-12)


def test_heuristic_order_finds_the_optimum_of_a_small_problem():
    rng = np.random.default_rng(7)
    for n in (5, 9):
        times = rng.uniform(1.0, 10.0, (n, n))
        _, exact = tour.best_order(times)
        order, total = tour.heuristic_order(times)
        assert sorted(order) == list(range(1, n))
        assert total == pytest.approx(exact, rel=1e-3)  # legs in 0.1 ms integers inside


def test_best_order_refuses_more_nodes_than_it_can_hold():
    with pytest.raises(ValueError, match="at most 10"):
        tour.best_order(np.ones((37, 37)))


def test_a_tour_of_more_cores_than_the_exact_order_runs(tmp_path, capsys):
    """12 of the 100 cores on the kinematic plant: the heuristic order, and every move ends."""
    visit = ", ".join(f'"{r}{c}"' for r in "ABC" for c in (1, 5, 9, 10))
    path = _tma(tmp_path / "t.toml", 10, 10, plant="kinematic", extra=f"visit = [{visit}]")
    rc, out, err = run(["tour", str(path), "--out", str(tmp_path / "out")], capsys)
    assert rc == 0, err
    assert "12/12 cores settled" in out and (tmp_path / "out" / "summary.json").is_file()


@pytest.mark.slow
def test_a_ten_by_ten_tour_runs(tmp_path, capsys):
    """Every one of 100 cores on the kinematic plant (about a minute)."""
    path = _tma(tmp_path / "t.toml", 10, 10, plant="kinematic")
    rc, out, _ = run(["tour", str(path), "--out", str(tmp_path / "out")], capsys)
    assert rc == 0 and "100/100 cores settled" in out


def test_a_tour_beyond_the_letters_is_refused(tmp_path):
    with pytest.raises(ParameterError, match=r"rows = 27, cols = 2 must each be in 1..26"):
        tour.load_tour(_tma(tmp_path / "t.toml", 27, 2))


# -- crafted input that raised a traceback --------------------------------------------------


def _nested(depth: int) -> str:
    return (
        'name = "deep"\nexperiments = ["exp1"]\n[grid]\n"friction.stage_base_mu" = '
        + "[" * depth
        + "]" * depth
    )


@pytest.mark.parametrize("depth", [100, 20_000, 100_000])
@pytest.mark.parametrize("command", ["sweep", "tour"])
def test_a_deeply_nested_toml_is_one_line(command, depth, sandbox, no_work, capsys):
    path = sandbox.root / "deep.toml"
    path.write_text(_nested(depth) + "\n")
    rc, _, err = run([command, str(path), "--out", str(sandbox.root / "o")], capsys)
    assert_refused(rc, err, str(path), "more than 32 deep")


LONG = "a" * 300  # over NAME_MAX (255 bytes) of every common file system


@pytest.mark.parametrize(
    "argv",
    [
        [*EXP, "--out", "ROOT/LONG"],
        ["mismatch", "--out", "ROOT/LONG/x"],
        ["reproduce", "fig4", "--out", "ROOT/LONG"],
        ["sweep", "exp1", "--param", "servo.kp=1e5", "--out", "ROOT/LONG"],
        ["move", "--target", "10", "10", "0", "--save", "ROOT/LONG.rrd"],
        ["sweep-plot", "ROOT/LONG"],
        ["tour", "ROOT/LONG.toml"],
    ],
    ids=["experiment", "mismatch", "reproduce", "sweep", "save", "sweep-plot", "tour"],
)
def test_a_name_too_long_is_one_line_before_any_work(argv, sandbox, no_work, capsys):
    argv = [a.replace("ROOT", str(sandbox.root)).replace("LONG", LONG) for a in argv]
    rc, out, err = run(argv, capsys)
    assert_refused(rc, err, "File name too long")
    assert out == ""


@pytest.mark.parametrize("flag", ["--out", "--save"])
def test_a_path_that_is_not_utf8_is_refused_before_the_first_trial(flag, sandbox, no_work, capsys):
    """Bytes 0xff in a command-line path (Python reads them as the surrogate
    U+DCFF): the Parquet and CSV writers would fail after the trial ran."""
    bad = str(sandbox.root) + "/caf\udcff"
    argv = [*EXP, "--trials", "1", flag, bad] + (
        [] if flag == "--out" else ["--out", str(sandbox.root / "o")]
    )
    rc, out, err = run(argv, capsys)
    assert_refused(rc, err, flag, "caf\\udcff", "is not UTF-8")
    assert out == "" and not any(sandbox.root.glob("caf*"))


def test_a_newline_in_a_path_is_shown_escaped(sandbox, no_work, capsys):
    rc, _, err = run([*EXP, "--out", str(sandbox.root / "two\nlines")], capsys)
    assert_refused(rc, err, "two\\nlines", "control character")


@pytest.mark.parametrize("name", ['"a\\u001b[31mred"', '"new\\nline"', '"tab\\there"'])
def test_a_sweep_name_with_control_characters_is_refused(name, sandbox, no_work, capsys):
    path = sandbox.root / "s.toml"
    path.write_text(f'name = {name}\nexperiments = ["exp1"]\n')
    rc, _, err = run(["sweep", str(path), "--out", str(sandbox.root / "o")], capsys)
    assert_refused(rc, err, "holds a control character")
    assert "\x1b" not in err


def _stdout_command(tmp_path: Path, stdout) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "stage_twin", "reproduce", "fig4", "--out", str(tmp_path / "o")],
        cwd=tmp_path,
        stdout=stdout,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        timeout=120,
    )


def test_a_full_stdout_is_one_line_and_exit_2(tmp_path):
    with open("/dev/full", "w") as full:
        r = _stdout_command(tmp_path, full)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == [
        "stage-twin: error: cannot write to standard output (No space left on device); "
        "results already written stay"
    ]
    assert (tmp_path / "o" / "fig4" / "fig4.png").is_file()  # the result came before the line


def test_a_stdout_closed_early_is_one_line_and_exit_2(tmp_path):
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the command writes: `stage-twin ... | head -0`
    with os.fdopen(write, "w") as closed:
        r = _stdout_command(tmp_path, closed)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == [
        "stage-twin: error: cannot write to standard output (the reader closed it early); "
        "results already written stay"
    ]


@pytest.mark.parametrize("bind, host", [("localhost", "127.0.0.1"), ("::1", "[::1]")])
def test_serve_binds_a_host_name_and_ipv6(bind, host, capsys):
    """--bind localhost and --bind ::1 serve (Rerun wants an IP literal, IPv6 in brackets)."""
    import socket

    from stage_twin.cli import _build_parser
    from stage_twin.report.recorder import _served
    from stage_twin.report.recording_args import check_recording_args, recorder_from_args

    if bind == "::1":
        try:
            with socket.socket(socket.AF_INET6) as s:
                s.bind(("::1", 0))
        except OSError:
            pytest.skip("no IPv6 loopback here")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert "url" not in _served
    args = _build_parser().parse_args(
        ["move", "--target", "10", "10", "0", "--serve", "--bind", bind, "--port", str(port)]
    )
    check_recording_args(args, [("move", None)])
    rec = recorder_from_args(args, "move")
    try:
        assert rec is not None and rec.url == f"rerun+http://{host}:{port}/proxy"
        family = socket.AF_INET6 if bind == "::1" else socket.AF_INET
        deadline = time.monotonic() + 10
        while True:
            try:
                with socket.socket(family) as c:
                    c.settimeout(2)
                    c.connect((host.strip("[]"), port))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
    finally:
        assert rec is not None
        rec.close()
        stream = _served.pop("stream", None)
        _served.clear()
        if stream is not None:
            stream.disconnect()


# -- negative numbers in every form -------------------------------------------------------


@pytest.mark.parametrize(
    "argv, flag, expected",
    [
        (["--target", "-1e2", "100", "1"], "target", [-100.0, 100.0, 1.0]),
        (["--target", "100", "-1e2", "1"], "target", [100.0, -100.0, 1.0]),
        (["--target", "-.5e2", "10", "-1E1"], "target", [-50.0, 10.0, -10.0]),
        (["--target", "-1_000", "1_0", "-0.5"], "target", [-1000.0, 10.0, -0.5]),
        (["--target", "-\uff11\uff10", "10", "0"], "target", [-10.0, 10.0, 0.0]),  # full-width digits
        (["--target", "10", "10", "0", "--start", "-0", "1e-400", "-1e-320"], "start", [-0.0, 0.0, -1e-320]),
    ],
)
def test_negative_numbers_in_scientific_notation_are_values(argv, flag, expected):
    from stage_twin.cli import _build_parser

    args = _build_parser().parse_args(["move", *(argv if "--target" in argv else ["--target", *argv])])
    assert getattr(args, flag) == expected


@pytest.mark.parametrize("value, needle", [("-inf", "'-inf' is not a finite number"), ("-1e999", "finite")])
def test_a_negative_infinity_is_refused_as_a_value_not_taken_for_a_flag(value, needle, capsys):
    rc, _, err = run(["move", "--target", value, "0", "0"], capsys)
    assert_refused(rc, err, needle)


# -- checks that came late, or not at all ---------------------------------------------------


@pytest.mark.parametrize(
    "body, needle",
    [
        ("samples = 4\n[random]\n'sensors.adc_bits' = [8, 16]", "a whole-number parameter cannot be drawn"),
        ("targets = [[true, 0, 0]]", "each target must be [x_um, y_um, theta_deg]"),
        ("samples = 2\n[random]\n'friction.stage_base_mu' = [false, true]", "must be [low, high]"),
    ],
)
def test_a_sweep_file_is_refused_before_its_header(body, needle, sandbox, no_work, capsys):
    path = sandbox.root / "s.toml"
    path.write_text(f'name = "s"\nexperiments = ["exp1"]\n{body}\n')
    out_dir = sandbox.root / "o"
    rc, out, err = run(["sweep", str(path), "--out", str(out_dir)], capsys)
    assert_refused(rc, err, needle)
    assert out == "" and not (out_dir / "sweep.json").exists()  # nothing blocks the corrected file


@pytest.mark.parametrize("value", ["16.0", "1e1"])
@pytest.mark.parametrize("command", ["move", "sweep"])
def test_a_float_for_a_whole_number_parameter_is_refused(command, value, sandbox, no_work, capsys):
    head = ["move", "--target", "10", "10", "0"] if command == "move" else ["sweep", "exp1", "--out", "o"]
    rc, _, err = run([*head, "--param", f"sensors.adc_bits={value}"], capsys)
    assert_refused(rc, err, f"sensors.adc_bits = {value} must be a whole number")


def test_visit_of_no_core_is_refused(tmp_path):
    with pytest.raises(ParameterError, match=r"visit = \[\] names no core"):
        tour.load_tour(_tma(tmp_path / "t.toml", 2, 2, extra="visit = []"))


def test_a_tour_name_with_a_newline_is_refused(tmp_path):
    path = _tma(tmp_path / "t.toml", 2, 2)
    path.write_text(path.read_text().replace('name = "tma"', 'name = "two\\nlines"'))
    with pytest.raises(ParameterError, match="control character"):
        tour.load_tour(path)


def test_workers_with_the_serial_executor_is_refused(sandbox, no_work, capsys):
    argv = ["sweep", "exp1", "--param", "servo.kp=1e5", "--executor", "serial", "--workers", "4"]
    rc, out, err = run([*argv, "--out", str(sandbox.root / "o")], capsys)
    assert_refused(rc, err, "--workers goes with --executor process or dask")
    assert out == ""


@pytest.mark.parametrize("flag", ["--target", "--start"])
def test_an_option_given_twice_is_refused(flag, capsys):
    argv = ["move", "--target", "10", "10", "0", flag, "20", "20", "0"]
    if flag == "--start":
        argv += ["--start", "0", "0", "0"]
    rc, _, err = run(argv, capsys)
    assert_refused(rc, err, f"{flag} is given twice")


@pytest.mark.parametrize("name", ["summary.json", "trials.csv", "cores.csv"])
def test_a_sweep_into_another_commands_results_is_refused(name, sandbox, no_work, capsys):
    out_dir = sandbox.root / "exp1"
    out_dir.mkdir()
    (out_dir / name).write_text("{}")
    rc, out, err = run(["sweep", "exp1", "--param", "servo.kp=1e5", "--out", str(out_dir)], capsys)
    assert_refused(rc, err, "holds the results of another command", name)
    assert out == "" and not (out_dir / "sweep.json").exists()


def test_a_busy_sweep_folder_is_refused_before_the_header(sandbox, no_work, capsys):
    out_dir = sandbox.root / "o"
    out_dir.mkdir()
    (out_dir / ".lock").write_text(str(os.getpid()))  # a live process holds it
    rc, out, err = run(["sweep", "exp1", "--param", "servo.kp=1e5", "--out", str(out_dir)], capsys)
    assert_refused(rc, err, "is in use by sweep process")
    assert out == ""


def test_sweep_plot_refuses_an_altered_fingerprint(tmp_path, capsys):
    import dataclasses
    import json

    from stage_twin.files import jsonable

    spec = sweep.spec_from_grid("exp1", {"friction.stage_base_mu": [0.05, 0.15]}, trials=1, max_time=2.0)
    meta = {"fingerprint": spec.fingerprint(), "cases": 2, "spec": jsonable(dataclasses.asdict(spec))}
    assert sweep.spec_digest(meta["spec"]) == spec.fingerprint()
    meta["spec"]["grid"][0][1] = [0.05, 0.5]  # a value changed by hand
    (tmp_path / "sweep.json").write_text(json.dumps(meta))
    rc, _, err = run(["sweep-plot", str(tmp_path)], capsys)
    assert_refused(rc, err, "fingerprint does not match its spec")


# -- a recording cut short ------------------------------------------------------------------


def test_a_recording_cut_short_says_so_in_one_line_with_exit_2(tmp_path):
    """A file-size limit of 200 kB stands in for a full disk: Rerun cannot write the
    .rrd to its end (no footer); the move's result is printed, then one line of
    stage-twin's names the file, and the exit code is 2, not the convergence code."""

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    argv = ["move", "--target", "-20", "20", "0", "--max-time", "1.5", "--save", "m.rrd"]
    r = subprocess.run(
        [sys.executable, "-m", "stage_twin", *argv],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
        preexec_fn=small_files,
    )
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "target" in r.stdout
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("stage-twin: error: recording m.rrd is incomplete"), r.stderr
    from stage_twin.report.recorder import rrd_complete

    assert not rrd_complete(tmp_path / "m.rrd")


def test_a_complete_recording_has_its_footer(tmp_path):
    from stage_twin.geometry import Pose
    from stage_twin.loop import MoveConfig, run_move
    from stage_twin.report.recorder import RerunRecorder, rrd_complete

    path = tmp_path / "ok.rrd"
    config = MoveConfig(target=Pose.from_user(-20, 20, 0), plant="kinematic", max_time=1.5)
    with RerunRecorder(path, microscope_every=0) as rec:
        run_move(config, recorder=rec)
    assert rrd_complete(path)
    path.write_bytes(path.read_bytes()[:-40])  # cut: the footer is gone
    assert not rrd_complete(path)


# -- smaller things -------------------------------------------------------------------------


def test_a_limit_message_shows_the_digits_that_differ():
    from stage_twin.geometry import Tips, limit_violation
    from stage_twin.params import GEOMETRY

    lo, hi = GEOMETRY.guide_travel
    text = limit_violation(Tips(0.0, 0.0), 0.5 * (lo + hi), hi + 1e-10)
    assert text is not None
    shown, bound = text.split(" = ")[1].split(" mm")[0], text.split(", ")[-1].split("]")[0]
    assert shown != bound and float(shown) > float(bound), text


def test_max_time_just_over_an_hour_says_how_much(capsys):
    rc, _, err = run(["move", "--target", "10", "10", "0", "--max-time", "3600.0000000000005"], capsys)
    assert_refused(rc, err, "3600.0000000000005 s must be", "at most 3600 s")


def test_summary_json_records_the_seed(sandbox, capsys, monkeypatch):
    import json

    from stage_twin.geometry import Pose
    from stage_twin.loop import MoveConfig

    real = rel.stage_twin.loop.run_move

    def quick(config, seed=0, recorder=None):
        short = MoveConfig(target=Pose.from_user(-50, 50, 0), plant="kinematic", max_time=0.2, hold_time=0.0)
        return real(short, seed=seed, recorder=recorder)

    monkeypatch.setattr(rel.experiments, "run_move", quick)
    monkeypatch.setattr("stage_twin.sensing.microscope.measure_result", lambda r: (1.0, 2.0, 3.0))
    argv = [
        "experiment",
        "fig7",
        "--trials",
        "1",
        "--seed",
        "42",
        "--workers",
        "1",
        "--out",
        str(sandbox.root / "r"),
    ]
    run(argv, capsys)
    assert json.loads((sandbox.root / "r" / "fig7" / "summary.json").read_text())["seed"] == 42


def test_connect_to_no_viewer_is_refused_before_the_run(sandbox, no_work, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # free once closed: nothing listens there
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    rc, out, err = run(["move", "--target", "10", "10", "0", "--connect", url], capsys)
    assert_refused(rc, err, f"--connect {url}", "no viewer answers")
    assert out == ""


def test_connect_to_a_listening_viewer_is_accepted():
    import socket

    from stage_twin.report.recording_args import check_viewer_listens

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        check_viewer_listens(f"rerun+http://127.0.0.1:{s.getsockname()[1]}/proxy")


def test_a_resumed_sweep_interrupted_again_says_what_it_kept(tmp_path, capsys, monkeypatch):
    out = tmp_path / "o"
    argv = ["sweep", "exp1", "--param", "servo.kp=1e5", "--max-time", "1.5", "--executor", "serial"]
    argv += ["--no-maps", "--out", str(out)]
    assert run(argv, capsys)[0] in (0, 1)

    def ctrl_c(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "_done", ctrl_c)  # Ctrl-C while the resume reads what is on disk
    rc, _, err = run([*argv, "--resume"], capsys)
    last = err.strip().splitlines()[-1]  # after the progress bar's
    assert rc == 130 and "Traceback" not in err, err
    assert last.startswith(f"stage-twin: interrupted: 1 of 1 case(s) on disk in {out}/"), err


def test_the_shipped_ten_by_ten_tour_loads_and_plans():
    spec = tour.load_tour(ROOT / "experiments" / "tour_tma100.toml")
    order, total = tour.tour_order(spec)
    assert spec.rows == spec.cols == 10 and len({c.name for c in order}) == 100 and total > 0
