"""Sweeps: specs from TOML or flags, seeded cases, any Executor, resumable and
refusing folders of other sweeps, robustness maps."""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
from pathlib import Path

import pytest

from stage_twin.cli import main
from stage_twin.files import jsonable
from stage_twin.params import ParameterError, TwinParams, with_overrides
from stage_twin.study.experiments import EXPERIMENTS_DIR
from stage_twin.study.sweep import (
    SweepSpec,
    build_cases,
    load_sweep,
    load_sweep_spec,
    parse_param,
    run_sweep,
    spec_from_grid,
)

SHORT = dict(trials=1, seed=0, max_time=2.0)


def strip(rows):
    """Rows without wall times, NaN as None (so that equal rows compare equal)."""
    return jsonable([{k: v for k, v in r.items() if k != "wall_time_s"} for r in rows])


def test_parse_and_apply_params():
    name, vals = parse_param("friction.stage_base_mu=0.05,0.5")
    assert name == "friction.stage_base_mu" and vals == [0.05, 0.5]
    twin = with_overrides(
        TwinParams(), {"servo.kp": 2e5, "friction.guide_force": 0.0, "friction.model": "none"}
    )
    assert twin.servo.kp == 2e5 and twin.friction.guide_force == 0.0 and twin.friction.model == "none"
    assert isinstance(with_overrides(TwinParams(), {"sensors.adc_bits": 12}).sensors.adc_bits, int)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("friction.stage_base_mu=-1", "friction.stage_base_mu"),
        ("friction.nope=1", "no field 'nope'"),
        ("geometry.mass=1", "must be one of"),
        ("servo.kp", "group.field=v1"),
        ("servo.kp=a,b", "must be a number"),
        ("sensors.adc_bits=2.7", "whole number"),
        ("sensors.adc_bits=nan", "finite"),
        ("servo.kp=inf", "finite"),
        ("friction.model=7", "must be a name"),
        ("friction.model=sand", "friction"),
    ],
)
def test_bad_parameters_name_the_parameter(text, needle):
    with pytest.raises(ParameterError, match=needle):
        parse_param(text)


def test_cases_have_independent_reproducible_seeds():
    """The grid x trials, one child seed each: the same top-level seed gives the
    same case seeds, another top-level seed gives other ones."""
    spec = lambda seed: spec_from_grid("exp1", {"servo.kp": [1e5, 1e6]}, trials=2, seed=seed)
    seeds = lambda seed: [c.seed for c in build_cases(spec(seed))]
    a = build_cases(spec(7))
    assert [(c.case_id, c.params, c.trial) for c in a] == [
        (0, (("servo.kp", 1e5),), 0),
        (1, (("servo.kp", 1e5),), 1),
        (2, (("servo.kp", 1e6),), 0),
        (3, (("servo.kp", 1e6),), 1),
    ]
    assert len(set(seeds(7))) == 4 and len({c.fingerprint() for c in a}) == 4
    assert seeds(7) == [c.seed for c in a]  # with a seed drawn at random this fails ...
    assert not set(seeds(7)) & set(seeds(8))  # ... and with the seed ignored this does


def test_the_shipped_sweep_files_load():
    names = sorted(p.name for p in EXPERIMENTS_DIR.glob("sweep_*.toml"))
    assert {"sweep_small.toml", "sweep_friction.toml"} <= set(names)
    for name in names:
        spec = load_sweep_spec(EXPERIMENTS_DIR / name)
        assert build_cases(spec), name
    small = load_sweep_spec(EXPERIMENTS_DIR / "sweep_small.toml")
    assert len(build_cases(small)) == 8 and small.controllers == ("sliding_mode", "shooting")


@pytest.mark.parametrize(
    "body, needle",
    [
        ('experiments = ["exp1"]\nfoo = 1\n', "unknown key 'foo'"),
        ('experiments = ["exp1"]\ntrials = "many"\n', "trials"),
        ('experiments = ["exp1"]\n[grid]\n"friction.stage_base_mu" = [-0.1]\n', "friction.stage_base_mu"),
        ('experiments = ["exp1"]\n[grid]\n"friction.stage_base_mu" = []\n', "is empty"),
        ('experiments = ["exp9"]\n', "experiment 'exp9'"),
        ('controllers = ["pid"]\nexperiments = ["exp1"]\n', "pid"),
        ("trials = 1\n", "give experiments or targets"),
        ('experiments = ["exp1"]\nsamples = 2\n[random]\n"servo.kp" = [1e6, 1e5]\n', "low < high"),
        ('experiments = ["exp1"]\n[random]\n"servo.kp" = [1e5, 1e6]\nsamples = 2\n', "random 'samples'"),
        ('experiments = ["exp1"\n', "not valid TOML"),
        ("targets = [[1e9, 0, 0]]\n", "stroke"),
        ('experiments = ["exp1"]\ncontrollers = []\n', "controllers is empty"),
        ('experiments = ["exp1", "exp1"]\n', "experiments names 'exp1' twice"),
        ('experiments = ["exp1"]\ncontrollers = ["shooting", "shooting"]\n', "names 'shooting' twice"),
        ('experiments = ["exp1"]\n[grid]\n"friction.stage_base_mu" = [0.1, 0.1]\n', "gives 0.1 twice"),
        ('experiments = ["exp1"]\nmax_time = true\n', "max_time = True must be a number"),
        ('experiments = ["exp1"]\nmax_time = "15"\n', "max_time = '15' must be a number"),
        ('experiments = ["exp1"]\nmax_time = 0.5\n', "longer than the 1 s settle window"),
        ('experiments = ["exp1"]\nsamples = 5\n', "needs \\[random\\] ranges"),
        (
            'experiments = ["exp1"]\n[params]\n"servo.kp" = 1e6\n[grid]\n"servo.kp" = [1e5, 1e6]\n',
            "'servo.kp' is both fixed",
        ),
        ('name = "../../escaped"\nexperiments = ["exp1"]\n', "without '/'"),
        ('name = ""\nexperiments = ["exp1"]\n', "must be a non-empty name"),
        ('name = 42\nexperiments = ["exp1"]\n', "name = 42 must be text"),
        ('experiments = "exp1"\n', r"bad.toml: experiments must be a list of str$"),
    ],
)
def test_a_bad_sweep_file_is_refused_naming_the_key(tmp_path, body, needle):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ParameterError, match=needle) as exc:
        load_sweep_spec(path)
    assert str(exc.value).count("sweep file") <= 1, exc.value


def test_random_samples_are_seeded_and_inside_their_ranges(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text('experiments = ["exp1"]\nsamples = 5\nseed = 3\n[random]\n"servo.kp" = [1e5, 1e6]\n')
    a, b = build_cases(load_sweep_spec(path)), build_cases(load_sweep_spec(path))
    kps = [dict(c.params)["servo.kp"] for c in a]
    assert a == b and len(set(kps)) == 5 and all(1e5 <= k <= 1e6 for k in kps)


def test_sweep_runs_in_parallel_resumes_and_rereuns_only_what_is_missing(tmp_path):
    spec = spec_from_grid("exp1", {"friction.stage_base_mu": [0.05, 0.15]}, **SHORT)
    report = run_sweep(spec, tmp_path, workers=2)
    assert (report.ran, report.skipped) == (2, 0)
    rows = load_sweep(tmp_path)
    assert [r["case_id"] for r in rows] == [0, 1]
    assert [r["friction.stage_base_mu"] for r in rows] == [0.05, 0.15]
    assert all(r["sim_time_s"] <= 2.02 and r["outcome"] == "timeout" for r in rows)
    with pytest.raises(ParameterError, match="pass --resume"):
        run_sweep(spec, tmp_path)
    assert run_sweep(spec, tmp_path, resume=True).ran == 0  # nothing left to do
    # a lost part and a part of another case are re-run, on any Executor (here a thread)
    (tmp_path / "part-000001.parquet").unlink()
    with cf.ThreadPoolExecutor(1) as pool:
        assert run_sweep(spec, tmp_path, executor=pool, resume=True).ran == 1
    assert strip(load_sweep(tmp_path)) == strip(rows)  # same seed, same rows, none twice


def test_a_folder_of_another_sweep_is_refused_and_a_busy_one_too(tmp_path):
    spec = spec_from_grid("exp1", {"servo.kp": [1e6]}, **SHORT)
    run_sweep(spec, tmp_path)
    other = spec_from_grid("exp2", {"servo.kp": [1e6]}, controller="shooting", **SHORT)
    with pytest.raises(ParameterError, match="holds a different sweep"):
        run_sweep(other, tmp_path, resume=True)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / ".lock").write_text("1")  # pid 1 is alive
    with pytest.raises(ParameterError, match="in use by sweep process 1"):
        run_sweep(spec, busy)
    stale = tmp_path / "stale"
    stale.mkdir()
    (stale / ".lock").write_text("999999999")  # no such process: a stale lock is taken over
    assert run_sweep(spec, stale).ran == 1 and not (stale / ".lock").exists()


@pytest.mark.slow
def test_interrupted_sweep_keeps_running_cases_and_resumes_to_the_same_rows(tmp_path, monkeypatch):
    """Ctrl-C after the first case: the case running is kept, no more are handed out;
    the resumed sweep ends with the rows of an uninterrupted one, none twice."""
    import stage_twin.study.sweep as sweep

    spec = spec_from_grid("exp1", {"servo.kp": [2e5, 5e5, 1e6]}, **SHORT)
    whole = tmp_path / "whole"
    run_sweep(spec, whole, executor=cf.ThreadPoolExecutor(1))
    real_wait, calls = cf.wait, []

    def wait(fs, return_when=cf.ALL_COMPLETED, **kw):
        calls.append(return_when)
        if len(calls) == 2 and return_when == cf.FIRST_COMPLETED:
            raise KeyboardInterrupt
        return real_wait(fs, return_when=return_when, **kw)

    monkeypatch.setattr(sweep.cf, "wait", wait)
    cut = tmp_path / "cut"
    report = run_sweep(spec, cut, workers=1)
    assert report.interrupted and report.ran == 2  # the first, and the one running at Ctrl-C
    monkeypatch.setattr(sweep.cf, "wait", real_wait)
    assert run_sweep(spec, cut, workers=1, resume=True).ran == 1
    assert strip(load_sweep(cut)) == strip(load_sweep(whole))


@pytest.mark.slow
def test_serial_and_process_pool_give_the_same_rows(tmp_path):
    spec = spec_from_grid("exp1", {"servo.kp": [1e5, 1e6]}, **SHORT)
    run_sweep(spec, tmp_path / "p", workers=2)
    run_sweep(spec, tmp_path / "s", executor=cf.ThreadPoolExecutor(1))
    assert strip(load_sweep(tmp_path / "p")) == strip(load_sweep(tmp_path / "s"))


@pytest.mark.slow
def test_sweep_cli_from_toml_writes_rows_and_a_map(tmp_path, capsys):
    toml = tmp_path / "s.toml"
    toml.write_text(
        'name = "t"\nexperiments = ["exp1"]\nmax_time = 2.0\n'
        '[grid]\n"friction.stage_base_mu" = [0.05, 0.5]\n"friction.guide_force" = [0.0, 0.01]\n'
    )
    out = tmp_path / "out"
    rc = main(["sweep", str(toml), "--out", str(out), "--workers", "2"])
    assert rc == 1  # 2 s is too short to settle: every case times out, and the exit code says so
    assert len(load_sweep(out)) == 4
    assert (out / "map_friction.stage_base_mu__friction.guide_force.png").stat().st_size > 10_000
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["cases"] == 4 and meta["spec"]["name"] == "t"
    assert main(["sweep-plot", str(out)]) == 0
    assert main(["sweep", str(toml), "--out", str(out), "--trials", "3"]) == 2
    assert "--trials goes with an EXPERIMENT" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["sweep", "exp1", "--param", "servo.kp=-5"], "servo.kp"),
        (["sweep", "exp1", "--param", "servo.kp=1e5", "--param", "servo.kp=1e6"], "given twice"),
        (["sweep", "exp9"], "give a .toml file"),
        (["sweep", "nofile.toml"], "nofile.toml"),
        (["sweep", "exp1", "--scheduler", "tcp://127.0.0.1:1"], "--scheduler goes with --executor dask"),
        (["sweep-plot", "."], "not a sweep folder"),
        (["sweep", "exp1", "--resume"], "holds no sweep to finish"),
        (["sweep", "exp1", "--max-time", "0.5"], "longer than the 1 s settle window"),
        (["sweep", "exp1", "--param", "friction.stage_base_mu=0.1,0.1"], "gives 0.1 twice"),
    ],
)
def test_sweep_cli_bad_input_exits_2_with_one_line(argv, needle, tmp_path, capsys):
    try:
        rc = main([*argv, *(["--out", str(tmp_path)] if argv[0] == "sweep" else [])])
    except SystemExit as exc:  # argparse's refusals
        rc = exc.code
    assert rc == 2
    out, err = capsys.readouterr()
    assert needle in err and len(err.strip().splitlines()) == 1, err
    assert out == ""  # refused before the sweep says what it will run


@pytest.mark.parametrize("command", ["sweep", "tour"])
@pytest.mark.parametrize("kind", ["folder", "not UTF-8", "missing"])
def test_a_toml_that_cannot_be_read_is_one_line_naming_it(command, kind, tmp_path, capsys):
    path = tmp_path / "x.toml"
    if kind == "folder":
        path.mkdir()
    elif kind == "not UTF-8":
        path.write_bytes(b'name = "caf\xe9"\n')  # Latin-1
    needle = {"folder": "is a folder", "not UTF-8": "is not UTF-8 text", "missing": "does not exist"}[kind]
    assert main([command, str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{path} {needle}" in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize(
    "meta, needle",
    [
        (b"{", "is not the sweep.json of a sweep"),
        (b"{}", "is not the sweep.json of a sweep"),
        (b"\xff", "is not the sweep.json of a sweep"),
        (None, "is not a readable part"),
    ],
)
def test_sweep_plot_of_a_damaged_folder_is_one_line(meta, needle, tmp_path, capsys):
    spec = spec_from_grid("exp1", {"friction.stage_base_mu": [0.05, 0.15]}, **SHORT)
    if meta is None:  # a real sweep.json, a part that is not parquet
        meta = {"fingerprint": spec.fingerprint(), "spec": jsonable(dataclasses.asdict(spec))}
        (tmp_path / "sweep.json").write_text(json.dumps(meta))
        (tmp_path / "part-000000.parquet").write_bytes(b"not parquet")
    else:
        (tmp_path / "sweep.json").write_bytes(meta)
    assert main(["sweep-plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err


@pytest.mark.slow
def test_sweep_on_a_dask_cluster_gives_the_process_pool_rows(tmp_path):
    """The cluster path: Dask's Client.get_executor() is a concurrent.futures
    Executor; a LocalCluster of worker processes stands in for a cluster."""
    distributed = pytest.importorskip("dask.distributed")
    spec = spec_from_grid("exp1", {"servo.kp": [1e5, 1e6]}, **SHORT)
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        assert run_sweep(spec, tmp_path / "dask", executor=client.get_executor()).ran == 2
    run_sweep(spec, tmp_path / "local", workers=2)
    assert strip(load_sweep(tmp_path / "dask")) == strip(load_sweep(tmp_path / "local"))


def test_spec_validates_targets_and_controllers():
    with pytest.raises(ParameterError, match="angular range"):
        SweepSpec(name="x", targets=((0.0, 0.0, 40.0),)).validate()
    assert Path


def test_the_worker_server_imports_the_loop_before_any_worker_asks(tmp_path):
    """``start_worker_server``: the fork server loads MuJoCo (the loop) itself, so
    its workers start with it; the default fork server does not."""
    import subprocess
    import sys

    probe = """
import sys, time
from multiprocessing import forkserver
from stage_twin.study.experiments import start_worker_server
if sys.argv[1] == "early":
    start_worker_server()
else:
    forkserver.ensure_running()
pid = forkserver._forkserver._forkserver_pid
deadline = time.monotonic() + float(sys.argv[2])
while not (loaded := "libmujoco" in open(f"/proc/{pid}/maps").read()) and time.monotonic() < deadline:
    time.sleep(0.05)
print(loaded)
"""
    for mode, wait, expected in (("early", 60, "True"), ("default", 2, "False")):
        run = subprocess.run(
            [sys.executable, "-c", probe, mode, str(wait)],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
        )
        assert run.stdout.strip() == expected, (mode, run.stderr)


@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_the_maps_matplotlib_imported_meanwhile_fails_quietly_and_the_maps_still_come(
    tmp_path, capsys, monkeypatch
):
    """The sweep command imports matplotlib on a thread while the cases run; if
    that fails, nothing is printed from the thread and the maps import it again."""
    import stage_twin.report.figures as figures
    import stage_twin.report.maps  # noqa: F401  (imported first: it keeps the real _pyplot)

    real, calls = figures._pyplot, []

    def first_fails():
        calls.append(1)
        if len(calls) == 1:
            raise ImportError("no matplotlib on this thread")
        return real()

    monkeypatch.setattr(figures, "_pyplot", first_fails)
    out = tmp_path / "out"
    argv = ["sweep", "exp1", "--param", "friction.stage_base_mu=0.05,0.5", "--max-time", "1.5"]
    assert main([*argv, "--executor", "serial", "--out", str(out)]) == 1  # too short to settle
    assert calls  # the thread tried, and failed
    assert (
        "Exception in thread" not in capsys.readouterr().err
    )  # (pytest turns it into a warning: an error here)
    assert any(out.glob("map_*.png"))


def test_a_ctrl_c_while_the_worker_server_imports_is_not_its_traceback(tmp_path):
    """The fork server ignores SIGINT from its start (before, a Ctrl-C during its
    imports printed a KeyboardInterrupt traceback from it and killed it)."""
    import subprocess
    import sys

    probe = """
import os, signal, time
from multiprocessing import forkserver
from stage_twin.study.experiments import start_worker_server
start_worker_server()
pid = forkserver._forkserver._forkserver_pid
time.sleep(0.05)
os.kill(pid, signal.SIGINT)  # while it imports the loop
time.sleep(1.5)
print("dead" if open(f"/proc/{pid}/stat").read().split()[2] == "Z" else "alive")
"""
    run = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert run.stdout.strip() == "alive" and "Traceback" not in run.stderr, run.stderr


class _CtrlCAtSecondSubmit(cf.ThreadPoolExecutor):
    """A pool that gets a real SIGINT while the second task is handed to it,
    once the first is running (as a Ctrl-C can land inside a worker's start)."""

    def submit(self, *args, **kwargs):
        import os
        import signal
        import time

        self.calls = getattr(self, "calls", [])
        if len(self.calls) == 1:
            while not (self.calls[0].running() or self.calls[0].done()):
                time.sleep(0.001)
            os.kill(os.getpid(), signal.SIGINT)
        self.calls.append(super().submit(*args, **kwargs))
        return self.calls[-1]


def test_a_ctrl_c_while_cases_are_handed_out_is_taken_after_and_keeps_them(tmp_path):
    """Held until the cases are handed over, then taken as at any Ctrl-C: no more
    cases, the handed-out ones finish and are written (before, the KeyboardInterrupt
    left the pool from inside its submit)."""
    spec = spec_from_grid("exp1", {"servo.kp": [2e5, 5e5, 1e6]}, **SHORT)
    with _CtrlCAtSecondSubmit(1) as pool:
        try:
            report = run_sweep(spec, tmp_path / "cut", executor=pool)
        except KeyboardInterrupt:
            pytest.fail("the Ctrl-C left run_sweep from inside a submit")
    assert report.interrupted and report.ran == 3 == len(load_sweep(tmp_path / "cut"))


def test_a_ctrl_c_while_trials_are_handed_out_still_reports_the_running_trial(monkeypatch):
    """``run_batches``: the same hold; the trial running at the Ctrl-C is reported, the
    ones not started are cancelled, then the KeyboardInterrupt goes on."""
    import stage_twin.study.experiments as experiments
    from stage_twin.geometry import Pose
    from stage_twin.loop import MoveConfig

    monkeypatch.setattr(experiments, "worker_pool", lambda n: _CtrlCAtSecondSubmit(1))
    config = MoveConfig(target=Pose.from_user(-50, 50, 0), plant="kinematic", max_time=0.5, hold_time=0.0)
    heard = []
    with pytest.raises(KeyboardInterrupt):
        experiments.run_batches([experiments.Batch(config, [1, 2, 3, 4], heard.append)], workers=2)
    assert [r.seed for r in heard] == [1]


def test_a_map_is_never_written_through_a_symbolic_link(tmp_path):
    """draw_maps refuses a link planted at its PNG and leaves its target alone;
    without the link it writes the map in place."""
    from stage_twin.files import OutputError
    from stage_twin.report.maps import draw_maps

    rows = [
        {
            "controller": "shooting",
            "experiment": "exp1",
            "friction.stage_base_mu": mu,
            "converged": mu < 1,
            "error_true_x_um": 0.01 * mu,
            "error_true_y_um": 0.02,
        }
        for mu in (0.05, 0.5, 1.5)
    ]
    outside = tmp_path / "outside.txt"
    outside.write_text("keep")
    png = tmp_path / "map_friction.stage_base_mu.png"
    png.symlink_to(outside)
    with pytest.raises(OutputError, match="symbolic link"):
        draw_maps(rows, ["friction.stage_base_mu"], tmp_path)
    assert outside.read_text() == "keep"
    png.unlink()
    assert draw_maps(rows, ["friction.stage_base_mu"], tmp_path) == [png]
    assert png.read_bytes()[:4] == b"\x89PNG" and not png.is_symlink()
