"""Robustness suites: the shipped suites, bad input, seeds, the statistics and
leaderboard, the maps' rules, and the executors (serial, process, a Dask
cluster of separate processes that loses a worker, and one that loses its
scheduler)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from stage_twin.cli import main
from stage_twin.controllers import registry
from stage_twin.files import jsonable
from stage_twin.params import ParameterError
from stage_twin.report.leaderboard import condition_stats, format_leaderboard, leaderboard, wilson
from stage_twin.report.maps import _error_norm, map_data
from stage_twin.study.experiments import EXPERIMENTS_DIR
from stage_twin.study.robustness import build_suite_cases, load_suite, select_conditions, trial_seed
from stage_twin.study.sweep import load_sweep

CONDITIONS = [
    "nominal",
    "friction",
    "cable",
    "cable_nopreload",
    "cable_4x",
    "cable_4x_nopreload",
    "stick_slip_50nm",
    "stick_slip_200nm",
    "sensor_faults",
    "pads3",
    "pads4",
    "hardware",
]

TINY = """name = "tiny"
trials = 2
max_time = 1.5
targets = [[50.0, -50.0, 1.0]]
controllers = CONTROLLERS

[[conditions]]
name = "nominal"
runs = ["exp1", "targets"]

[[conditions]]
name = "friction"
runs = ["exp1"]
[conditions.grid]
"friction.stage_base_mu" = [0.05, 0.5]
"""


def tiny(tmp_path: Path, controllers: str = '["sliding_mode", "shooting"]', body: str = TINY) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(body.replace("CONTROLLERS", controllers))
    return path


def strip(rows):
    """Rows without wall times, NaN as None (so that equal rows compare equal)."""
    return jsonable([{k: v for k, v in r.items() if k not in ("wall_time_s", "cpu_time_s")} for r in rows])


def test_the_shipped_suites_name_every_condition_and_every_registered_controller():
    paper = load_suite(EXPERIMENTS_DIR / "suite_paper.toml")
    quick = load_suite(EXPERIMENTS_DIR / "suite_quick.toml")
    for suite in (paper, quick):
        assert [c.name for c in suite.conditions] == CONDITIONS
        assert suite.controllers == registry.names() and suite.trials >= 5
    grid = dict(next(c for c in paper.conditions if c.name == "friction").grid)
    assert len(grid["friction.stage_base_mu"]) >= 6 and len(grid["friction.guide_force"]) >= 5
    thetas = [t[2] for t in paper.targets]
    assert len(paper.targets) >= 10 and min(thetas) <= -10 and max(thetas) >= 10
    runs = {c.name: c.runs for c in paper.conditions}
    assert {"exp1", "exp2", "exp3"} <= set(runs["friction"]) and {"exp2", "exp3"} <= set(runs["cable"])
    assert {"exp2", "exp3"} <= set(runs["hardware"])
    assert len(build_suite_cases(quick)) < len(build_suite_cases(paper))


def test_every_cell_has_its_trials_and_seeds_are_shared_across_conditions_and_controllers(tmp_path):
    suite = load_suite(tiny(tmp_path))
    cases = build_suite_cases(suite)
    assert [c.case_id for c in cases] == list(range(len(cases))) == list(range(2 * (2 + 2) * 2))
    cells: dict[tuple, list[int]] = {}
    for c in cases:
        cells.setdefault((c.condition, c.experiment, c.controller, c.params), []).append(c.trial)
    assert all(sorted(t) == [0, 1] for t in cells.values()) and len(cells) == 8
    seeds = {(c.experiment, c.trial): set() for c in cases}
    for c in cases:
        seeds[(c.experiment, c.trial)].add(c.seed)
    assert all(len(s) == 1 for s in seeds.values())  # the same trial under every condition and controller
    assert len({next(iter(s)) for s in seeds.values()}) == len(seeds)  # and another one per trial and run
    assert trial_seed(0, "exp1", 0) != trial_seed(1, "exp1", 0)
    # a subset of conditions keeps the suite's case numbers
    sub = build_suite_cases(suite, select_conditions(suite, ["friction"]))
    assert [c.case_id for c in sub] == [c.case_id for c in cases if c.condition == "friction"]


def test_a_new_controller_joins_from_the_registry_and_leaves_the_others_rows_alone(tmp_path, monkeypatch):
    body = TINY.replace("controllers = CONTROLLERS\n", "")
    before = build_suite_cases(load_suite(tiny(tmp_path, body=body)))
    assert {c.controller for c in before} == set(registry.names())
    extra = registry.entry("shooting")
    import dataclasses

    monkeypatch.setitem(registry.REGISTRY, "newcomer", dataclasses.replace(extra, name="newcomer"))
    after = build_suite_cases(load_suite(tiny(tmp_path, body=body)))
    assert {c.controller for c in after} == {*registry.names()}
    assert "newcomer" in {c.controller for c in after}
    key = lambda c: (c.condition, c.experiment, c.controller, c.params, c.trial)
    old = {key(c): c.seed for c in before}
    assert all(old[key(c)] == c.seed for c in after if c.controller != "newcomer")


@pytest.mark.parametrize(
    "edit, needle",
    [
        (
            ('[[conditions]]\nname = "nominal"', '[[conditions]]\nname = "nominal"\nfoo = 1'),
            "unknown key 'foo'",
        ),
        (("trials = 2", "trials = 2\nbogus = 3"), "unknown key 'bogus'"),
        (('"friction.stage_base_mu" = [0.05, 0.5]', '"friction.nope" = [0.05]'), "no field 'nope'"),
        (('"friction.stage_base_mu" = [0.05, 0.5]', '"friction.stage_base_mu" = []'), "is empty"),
        (('"friction.stage_base_mu" = [0.05, 0.5]', '"friction.stage_base_mu" = [-1.0]'), "stage_base_mu"),
        (("controllers = CONTROLLERS", 'controllers = ["pid"]'), "controller 'pid' is not registered"),
        (('runs = ["exp1", "targets"]', 'runs = ["exp9"]'), "experiment 'exp9'"),
        (('runs = ["exp1", "targets"]', 'runs = ["target4"]'), "target0 ... target0"),
        (('runs = ["exp1", "targets"]', "runs = []"), "runs must be a non-empty list"),
        (('name = "friction"', 'name = "nominal"'), "condition 'nominal' is named twice"),
        (('name = "friction"', 'name = "friction"\nprofile = "moon"'), "profile 'moon'"),
    ],
)
def test_a_bad_suite_is_refused_naming_what_is_wrong(tmp_path, edit, needle):
    body = TINY.replace(*edit)
    with pytest.raises(ParameterError, match=needle) as exc:
        load_suite(tiny(tmp_path, body=body))
    assert "\n" not in str(exc.value) and "tiny.toml" in str(exc.value)


def test_bad_command_input_is_one_line_exit_2_and_loses_nothing(tmp_path, capsys):
    suite = tiny(tmp_path, controllers='["sliding_mode"]')
    out = tmp_path / "out"
    assert main(["robustness", str(suite), "--out", str(out), "--executor", "serial", "--no-maps"]) in (0, 1)
    parts = {p.name: p.read_bytes() for p in out.glob("part-*.parquet")}
    assert len(parts) == 8
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace("CONTROLLERS", '["sliding_mode"]').replace("[0.05, 0.5]", "[]"))
    for argv, needle in (
        ([str(suite), "--max-cases", "7"], "8 cases exceed --max-cases 7"),
        ([str(suite), "--condition", "moon"], "--condition 'moon' must be one of nominal, friction"),
        ([str(bad)], "grid 'friction.stage_base_mu' is empty"),
        ([str(suite), "--scheduler", ""], "is empty"),
        (
            [str(suite), "--scheduler", "tcp://127.0.0.1:1", "--executor", "dask", "--workers", "2"],
            "--workers",
        ),
        ([str(suite), "--scheduler", "tcp://127.0.0.1:1"], "--scheduler goes with --executor dask"),
        ([str(suite)], "pass --resume"),
    ):
        try:
            rc = main(["robustness", *argv, "--out", str(out)])
        except SystemExit as exc:  # argparse's refusals
            rc = exc.code
        std = capsys.readouterr()
        assert rc == 2 and needle in std.err and len(std.err.strip().splitlines()) == 1, (argv, std.err)
        assert std.out == ""
    assert {p.name: p.read_bytes() for p in out.glob("part-*.parquet")} == parts


def test_the_wilson_interval_is_the_score_interval():
    z = 1.959963984540054
    for k, n in ((0, 5), (5, 5), (3, 5), (47, 50), (0, 1)):
        p = k / n
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        lo, hi = wilson(k, n)
        assert lo == pytest.approx(centre - half, abs=1e-9) and hi == pytest.approx(centre + half, abs=1e-9)
    assert wilson(0, 5)[1] > 0.4  # five failures do not prove the controller never succeeds


def _row(i, ctl, cond, ok, err=0.05, outcome=None, settle=10.0, exp="exp1"):
    return {
        "case_id": i,
        "controller": ctl,
        "condition": cond,
        "experiment": exp,
        "converged": ok,
        "outcome": outcome or ("settled" if ok else "timeout"),
        "error_true_x_um": err,
        "error_true_y_um": 0.0,
        "error_true_theta_deg": -err / 100,
        "settle_time_s": settle if ok else math.nan,
    }


def test_the_leaderboard_ranks_pooled_success_and_names_each_worst_condition():
    rows, i = [], 0
    for ctl, rates in (("a", {"nominal": 5, "cable": 1}), ("b", {"nominal": 5, "cable": 4})):
        for cond, k in rates.items():
            for t in range(5):
                ok = t < k
                rows.append(_row(i, ctl, cond, ok, err=0.05 * (t + 1) if ok else 900.0 + t, settle=10.0 + t))
                i += 1
    rows[6]["outcome"] = "diverged"  # a's cable trial 1: a failure that ended otherwise
    board = leaderboard(rows)
    assert [b["controller"] for b in board] == ["b", "a"]
    b, a = board
    assert (b["converged"], b["trials"], a["converged"]) == (9, 10, 6)
    assert (a["worst_condition"], a["worst_converged"], b["worst_condition"]) == ("cable", 1, "cable")
    assert (a["ci_low"], a["ci_high"]) == pytest.approx(wilson(6, 10))
    stats = {(s["controller"], s["condition"]): s for s in condition_stats(rows)}
    cable = stats[("a", "cable")]
    assert cable["outcomes"] == {"timeout": 3, "diverged": 1, "settled": 1}
    assert cable["median_error_um"] == pytest.approx(902.0) and cable["median_settle_s"] == 10.0
    nominal = stats[("b", "nominal")]
    assert nominal["p95_error_um"] == pytest.approx(np.percentile([0.05, 0.1, 0.15, 0.2, 0.25], 95))
    text = format_leaderboard(board)
    assert "| 1 | b | 9/10 = 90.0 %" in text and "cable (1/5 = 20.0 %)" in text


def test_a_map_cell_where_nothing_converged_is_not_coloured_and_the_scale_is_a_decade_at_least():
    rows = [
        {
            "controller": "c",
            "experiment": "exp1",
            "friction.stage_base_mu": mu,
            "converged": ok,
            "error_true_x_um": err,
            "error_true_y_um": 0.0,
        }
        for mu, ok, err in (
            (0.05, False, 8621.0),
            (0.05, False, 8624.0),
            (0.5, True, 0.02),
            (0.5, False, 3.0),
        )
    ]
    d = map_data(rows, "friction.stage_base_mu", None)[("c", "exp1")]
    assert d["count"].tolist() == [[2, 2]] and d["none_converged"].tolist() == [[True, False]]
    assert math.isnan(d["error_shown_um"][0, 0]) and d["error_shown_um"][0, 1] == pytest.approx(1.51)
    norm = _error_norm(np.array([8621.0, 8624.0]))  # the narrow scale the issue names
    assert norm.vmax >= 10 * norm.vmin


def test_on_start_gets_only_the_cases_left_to_run_on_resume(tmp_path):
    from stage_twin.study.robustness import run_suite_case
    from stage_twin.study.sweep import run_sweep

    suite = load_suite(tiny(tmp_path, controllers='["sliding_mode"]'))
    cases = build_suite_cases(suite)
    import concurrent.futures as cf

    seen = []
    with cf.ThreadPoolExecutor(1) as pool:
        run_sweep(suite, tmp_path / "o", executor=pool, cases=cases[:3], run=run_suite_case)
        run_sweep(
            suite,
            tmp_path / "o",
            executor=pool,
            cases=cases,
            run=run_suite_case,
            resume=True,
            on_start=lambda todo, done: seen.append((todo, done)),
        )
    assert seen == [(len(cases) - 3, 3)]
    assert sorted(r["case_id"] for r in load_sweep(tmp_path / "o")) == list(range(len(cases)))


def _cli(*args: str, cwd: Path) -> subprocess.Popen:
    """The command in a session of its own: a Ctrl-C at a terminal is os.killpg(pid, SIGINT)."""
    return subprocess.Popen(
        [sys.executable, "-m", "stage_twin", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


@pytest.mark.slow
def test_serial_process_and_dask_runs_of_a_suite_give_the_same_rows(tmp_path):
    pytest.importorskip("dask.distributed")
    suite = tiny(tmp_path)
    for ex in ("serial", "process", "dask"):
        workers = [] if ex == "serial" else ["--workers", "2"]  # serial refuses --workers
        rc = main(["robustness", str(suite), "--out", str(tmp_path / ex), "--executor", ex, *workers])
        assert rc == 1  # 1.5 s is too short to settle
    rows = {ex: strip(load_sweep(tmp_path / ex)) for ex in ("serial", "process", "dask")}
    assert len(rows["serial"]) == 16 and rows["serial"] == rows["process"] == rows["dask"]
    board = (tmp_path / "serial" / "leaderboard.md").read_text()
    assert board.count("| sliding_mode | nominal |") == 1 and board.count("| shooting | friction |") == 1
    assert board.count(" | sliding_mode | ") == 1  # one leaderboard row a controller


def _serial_run_and_a_scheduler(tmp_path: Path) -> tuple[Path, Path, subprocess.Popen, str]:
    """The tiny suite run serially (its rows to compare with), and a `dask scheduler`
    started in another folder: (suite, that folder, the scheduler, its address)."""
    pytest.importorskip("dask.distributed")
    suite = tiny(tmp_path, controllers='["sliding_mode"]')
    assert main(["robustness", str(suite), "--out", str(tmp_path / "serial"), "--executor", "serial"]) == 1
    elsewhere = tmp_path / "cluster"
    elsewhere.mkdir()
    scheduler, address = _scheduler(elsewhere)
    return suite, elsewhere, scheduler, address


def _on_cluster(suite: Path, out: Path, address: str, cwd: Path) -> subprocess.Popen:
    """``robustness SUITE`` into ``out`` on the Dask scheduler at ``address``."""
    return _cli(
        "robustness", str(suite), "--out", str(out), "--executor", "dask", "--scheduler", address, cwd=cwd
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(*args: str, cwd: Path) -> subprocess.Popen:
    exe = str(Path(sys.executable).parent / "dask")
    return subprocess.Popen([exe, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _scheduler(tmp_path: Path) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    proc = _dask("scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard", cwd=tmp_path)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc, address
        time.sleep(0.2)
    proc.kill()
    pytest.fail("the dask scheduler did not start")


def _worker(address: str, cwd: Path) -> subprocess.Popen:
    return _dask("worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard", cwd=cwd)


def _wait_parts(out: Path, n: int, proc: subprocess.Popen, timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    while len(list(out.glob("part-*.parquet"))) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no part came"
        time.sleep(0.1)


def _stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.mark.slow
def test_a_dask_cluster_of_processes_that_loses_a_worker_runs_every_case_once(tmp_path):
    """`dask scheduler` and two `dask worker` processes started from another folder, as a
    user starts them: the command warns while there is no worker, then one worker is
    killed mid-run; every case ends once, with the rows of a serial run."""
    suite, elsewhere, scheduler, address = _serial_run_and_a_scheduler(tmp_path)
    workers: list[subprocess.Popen] = []
    out = tmp_path / "dask"
    run = None
    try:
        run = _on_cluster(suite, out, address, tmp_path)
        first = run.stdout.readline()  # its first line: connected, to a cluster with no worker
        workers = [_worker(address, elsewhere) for _ in range(2)]
        _wait_parts(out, 2, run)
        workers[0].kill()  # mid-run: the scheduler hands its case to the other worker
        stdout, stderr = run.communicate(timeout=300)
    finally:
        if run is not None and run.poll() is None:
            run.kill()
        _stop(*workers, scheduler)
    assert run.returncode == 1, stderr  # 1.5 s is too short to settle
    assert "no worker" in stderr and "0 worker thread(s)" in first, (first, stdout, stderr)
    rows = load_sweep(out)
    assert sorted(r["case_id"] for r in rows) == list(range(8))
    assert strip(rows) == strip(load_sweep(tmp_path / "serial"))


@pytest.mark.slow
def test_losing_the_scheduler_is_one_line_exit_3_and_resume_finishes_with_the_serial_rows(tmp_path):
    suite, elsewhere, scheduler, address = _serial_run_and_a_scheduler(tmp_path)
    worker = _worker(address, elsewhere)
    out = tmp_path / "dask"
    run = None
    try:
        run = _on_cluster(suite, out, address, tmp_path)
        _wait_parts(out, 1, run)
        scheduler.kill()
        _, stderr = run.communicate(timeout=120)
    finally:
        if run is not None and run.poll() is None:
            run.kill()
        _stop(worker, scheduler)
    lines = [  # without the progress bar and a warning while the worker was not there yet
        ln
        for ln in stderr.replace("\r", "\n").splitlines()
        if ln.strip() and not ln.startswith(("cases", "warning: the Dask scheduler"))
    ]
    assert run.returncode == 3, stderr
    assert len(lines) == 1 and "went away" in lines[0] and "--resume" in lines[0], stderr
    assert "Traceback" not in stderr
    kept = len(load_sweep(out))
    assert 1 <= kept < 8
    assert main(["robustness", str(suite), "--out", str(out), "--executor", "serial", "--resume"]) == 1
    assert strip(load_sweep(out)) == strip(load_sweep(tmp_path / "serial"))


def test_a_ctrl_c_on_the_serial_executor_runs_no_case_that_was_not_started(tmp_path, monkeypatch):
    """One case handed out at a time: a Ctrl-C while the second case runs keeps the
    two and starts none of the rest (before, the serial executor had every case queued)."""
    import concurrent.futures as cf

    import stage_twin.study.sweep as sweep
    from stage_twin.study.executors import open_executor
    from stage_twin.study.robustness import run_suite_case

    suite = load_suite(tiny(tmp_path, controllers='["sliding_mode"]'))
    cases = build_suite_cases(suite)
    real_wait, written = cf.wait, []

    def wait(fs, timeout=None, return_when=cf.ALL_COMPLETED):
        if return_when == cf.FIRST_COMPLETED and len(written) == 1 and not wait.fired:
            wait.fired = True
            raise KeyboardInterrupt  # the first row is written, the second case is running
        return real_wait(fs, timeout=timeout, return_when=return_when)

    wait.fired = False
    monkeypatch.setattr(sweep.cf, "wait", wait)
    with open_executor("serial", len(cases)) as runner:
        report = sweep.run_sweep(
            suite,
            tmp_path / "o",
            executor=runner.executor,
            slots=runner.slots,
            cases=cases,
            run=run_suite_case,
            progress=written.append,
        )
    assert wait.fired and report.interrupted
    assert report.ran == 2 == len(load_sweep(tmp_path / "o")) < len(cases)


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--executor", "dask", "--scheduler", ""], "is empty"),
        (["--executor", "dask", "--scheduler", "  "], "is empty"),
        (
            ["--executor", "dask", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"],
            "--workers does not go",
        ),
        (["--executor", "dask", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler tcp://127.0.0.1:1: "),
    ],
)
def test_sweep_refuses_what_robustness_refuses_about_the_cluster(tmp_path, capsys, extra, needle):
    try:
        rc = main(["sweep", "exp1", "--out", str(tmp_path / "o"), *extra])
    except SystemExit as exc:
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())  # nothing written


def test_the_dask_extra_is_declared_and_dev_keeps_it():
    import tomllib

    meta = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]
    extras = meta["optional-dependencies"]
    assert any(d.startswith("dask[distributed]") for d in extras["dask"])
    assert any(d.startswith("dask[distributed]") for d in extras["dev"])


@pytest.mark.slow
def test_a_ctrl_c_on_a_dask_cluster_starts_no_more_cases_and_keeps_the_running_ones(tmp_path):
    """Ctrl-C on a local cluster of two worker processes (the command's process group,
    as at a terminal): at most the two cases running when it came finish after it;
    exit 130, and --resume then finishes with the serial rows."""
    pytest.importorskip("dask.distributed")
    body = TINY.replace("max_time = 1.5", "max_time = 3.0")
    suite = tiny(tmp_path, controllers='["sliding_mode"]', body=body)
    out = tmp_path / "dask"
    run = _cli(
        "robustness", str(suite), "--out", str(out), "--executor", "dask", "--workers", "2", cwd=tmp_path
    )
    try:
        _wait_parts(out, 1, run)
        at_ctrl_c = len(list(out.glob("part-*.parquet")))
        os.killpg(run.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the local cluster's workers get it too
        _, stderr = run.communicate(timeout=180)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 130, stderr
    assert "--resume" in stderr and "Traceback" not in stderr, stderr
    kept = len(load_sweep(out))
    assert at_ctrl_c <= kept <= at_ctrl_c + 2 < 8  # the running ones at most; none queued behind them
    assert main(["robustness", str(suite), "--out", str(out), "--executor", "serial", "--resume"]) == 1
    assert main(["robustness", str(suite), "--out", str(tmp_path / "serial"), "--executor", "serial"]) == 1
    assert strip(load_sweep(out)) == strip(load_sweep(tmp_path / "serial"))
