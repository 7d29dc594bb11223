"""The paper's experiments (Exp 1-3 of Table II, Fig. 7) as library code.

Each experiment is a TOML file in ``experiments/``; ``run_experiment`` runs
its trials on the twin (each trial its own seed from one SeedSequence:
different sensor noise and start-pose disturbance) and ``write_results``
stores them where a user can load them: ``trials.csv``, ``trials.parquet``
(one row per trial), ``paths.parquet`` (every tick of every trial) and
``summary.json`` (resolved configuration, versions, statistics).
``ResultsWriter`` rewrites those files after every trial, so an interrupted
run keeps the trials that finished.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import math
import platform
import signal
import threading
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_path, check_output_dir, deferred_interrupt, jsonable, read_toml, write_json
from ..geometry import Pose
from ..kinematics import MODEL_NAMES
from ..loop import PLANTS, MoveConfig, MoveResult, run_move
from ..params import ParameterError, TwinParams, with_overrides

__all__ = [
    "EXPERIMENTS_DIR",
    "MAX_TRIALS",
    "RESULT_FILES",
    "TABLE2",
    "ExperimentSpec",
    "ResultsWriter",
    "experiment_names",
    "format_table2",
    "load_experiment",
    "profile_names",
    "profile_overrides",
    "run_experiment",
    "run_fig7",
    "run_trial",
    "table2_rows",
    "trial_config",
    "trial_seeds",
    "twin_params",
    "versions",
    "write_results",
]

EXPERIMENTS_DIR = Path(str(files("stage_twin.experiments")))
"""``experiments/``, shipped as package data of ``stage_twin.experiments``."""

START_JITTER = (0.5e-6, math.radians(5e-4))
"""Seeded start-pose disturbance of each trial: std 0.5 um in x and y and
5e-4 deg in theta (chosen: the repeatability with which the real stage is
homed before a trial; the paper does not print it)."""


@dataclass(frozen=True)
class ExperimentSpec:
    name: str
    title: str
    target: Pose
    trials: int = 5
    plant: str = "twin"
    model: str = "physical"
    paper: dict[str, Any] = dataclasses.field(default_factory=dict)


PROFILES_FILE = "profiles.toml"
"""Named parameter sets in ``stage_twin.experiments`` (``profile_overrides``)."""


def profile_names() -> list[str]:
    return list(_profiles())


def _profiles() -> dict[str, dict[str, Any]]:
    raw = tomllib.loads((EXPERIMENTS_DIR / PROFILES_FILE).read_text())
    return {name: dict(values) for name, values in raw.items()}


def profile_overrides(name: str) -> dict[str, Any]:
    """The dotted overrides of profile ``name`` (``experiments/profiles.toml``)."""
    profiles = _profiles()
    if name not in profiles:
        raise ParameterError(f"profile {name!r} must be one of {', '.join(profiles)}")
    return profiles[name]


def twin_params(profile: str = "nominal", overrides: dict[str, Any] | None = None) -> TwinParams:
    """TwinParams of ``profile`` with ``overrides`` (dotted ``group.field``) on top, validated."""
    return with_overrides(TwinParams(), {**profile_overrides(profile), **(overrides or {})})


MAX_TRIALS = 1000
"""The most trials of one experiment a command runs unless raised (``--max-trials``):
hours of trials (the paper runs 5), and every one of them kept in memory and rewritten."""

TABLE2 = ("exp1", "exp2", "exp3")
"""The experiments of the paper's Table II, in its order."""


def experiment_names() -> list[str]:
    """The experiments shipped in ``stage_twin.experiments``: every TOML file with a ``target``."""
    names = []
    for path in sorted(EXPERIMENTS_DIR.glob("*.toml")):
        with contextlib.suppress(tomllib.TOMLDecodeError, OSError):
            if "target" in tomllib.loads(path.read_text()):
                names.append(path.stem)
    return names


def load_experiment(name_or_path: str) -> ExperimentSpec:
    """The experiment named (a TOML file in ``experiments/``) or at a path;
    ParameterError naming the file and the key if a value is missing or of the wrong kind."""
    path = Path(name_or_path)
    if not path.suffix:
        path = EXPERIMENTS_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.toml")))
        raise ParameterError(f"experiment {name_or_path!r} not found (known: {known})")
    raw = read_toml(path, "experiment file")

    def bad(key: str, why: str) -> ParameterError:
        return ParameterError(f"experiment file {path}: {key} = {raw.get(key)!r} {why}")

    target = raw.get("target")
    if (
        not isinstance(target, list)
        or len(target) != 3
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in target)
        or not all(math.isfinite(v) for v in target)
    ):
        raise bad("target", "must be three finite numbers [x_um, y_um, theta_deg]")
    trials = raw.get("trials", 1)
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 1:
        raise bad("trials", "must be a whole number >= 1")
    for key in ("name", "title", "plant", "model"):
        if key in raw and not isinstance(raw[key], str):
            raise bad(key, "must be a string")
    plant, model = raw.get("plant", "twin"), raw.get("model", "physical")
    if plant not in PLANTS:
        raise bad("plant", f"must be one of {', '.join(PLANTS)}")
    if model not in MODEL_NAMES:
        raise bad("model", f"must be one of {', '.join(MODEL_NAMES)}")
    paper = {k: v for k, v in raw.items() if k.startswith("paper")}
    return ExperimentSpec(
        name=raw.get("name", path.stem),
        title=raw.get("title", path.stem),
        target=Pose.from_user(*(float(v) for v in target)),
        trials=trials,
        plant=plant,
        model=model,
        paper=paper,
    )


def trial_config(spec: ExperimentSpec, **options: Any) -> MoveConfig:
    """The MoveConfig of one trial of ``spec``; ``options`` are further
    MoveConfig fields (e.g. ``controller``, ``controller_config``, ``twin``,
    ``max_time``; ``model`` and ``twin`` default to the spec's and nominal)."""
    twin = options.pop("twin", None) or TwinParams()
    plant = options.pop("plant", None) or spec.plant  # a URL plant (mcs://) drives a twin elsewhere
    if spec.plant == "kinematic":
        if plant != "kinematic":
            raise ParameterError(f"{spec.name} runs on the kinematic plant, not on {plant}")
        twin = dataclasses.replace(twin, sensors=twin.sensors.ideal())
    if options.get("model") is None:
        options["model"] = spec.model
    return MoveConfig(
        target=spec.target,
        plant=plant,
        twin=twin,
        start_jitter=START_JITTER if plant != "kinematic" else (0.0, 0.0),
        **options,
    )


def trial_seeds(seed: int, n: int) -> list[int]:
    """Seed of each of ``n`` trials: the i-th child of SeedSequence(seed)."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]


def run_experiment(
    spec: ExperimentSpec,
    trials: int | None = None,
    seed: int = 0,
    recorder_factory: Callable[[int], Any] | None = None,
    progress: Callable[[MoveResult], None] | None = None,
    workers: int = 1,
    **options: Any,
) -> list[MoveResult]:
    """Run the trials of ``spec``; trial i uses the i-th child of SeedSequence(seed).
    ``options``: MoveConfig fields, as in ``trial_config``. On the twin each
    result also gets its microscope measurement (the I row). ``workers`` > 1
    runs trials in worker processes (not with recorders): the results are
    the same; ``progress`` sees them in trial order, each as soon as it and
    every earlier trial have finished (so a results writer keeps the order)."""
    n = spec.trials if trials is None else trials
    if n < 1:
        raise ParameterError(f"trials = {n} must be >= 1")
    batch = Batch(trial_config(spec, **options), trial_seeds(seed, n), progress)
    if recorder_factory is None:
        return run_batches([batch], workers)[0]
    out = []
    for i, s in enumerate(batch.seeds):
        r = run_trial(batch.config, s, recorder_factory(i))
        out.append(r)
        if progress:
            progress(r)
    return out


@dataclass(frozen=True)
class Batch:
    """The trials of one experiment: their config, their seeds, and what hears
    of each result (in trial order)."""

    config: MoveConfig
    seeds: list[int]
    progress: Callable[[MoveResult], None] | None = None


def ignore_sigint() -> None:
    """Worker initializer: Ctrl-C goes to the parent, which lets running trials finish."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


WORKER_MODULES = ("stage_twin.study.lifeline", "stage_twin.study.sweep")
"""What the fork server imports (``start_worker_server``): the watcher that
ends it with the command (``lifeline``), then what a worker needs to run a
trial or a sweep case (the loop, MuJoCo, the controllers)."""


SOCKET_PATH_MAX = 107
"""Bytes of an AF_UNIX socket path on Linux (108 with its NUL)."""

SOCKET_TAIL = len("/pymp-XXXXXXXX/listener-XXXXXXXX")
"""What multiprocessing adds to the temporary folder for the fork server's socket."""


def socket_temp_dir() -> str:
    """``multiprocessing.util.get_temp_dir``, made in /tmp (``lifeline.SHORT_TMP``,
    whose ``pymp-*`` folders the lifeline also removes) when the temporary
    folder is too long for the fork server's socket under it (a TMPDIR of more
    than 75 characters: "OSError: AF_UNIX path too long" and a traceback
    before; Python 3.14 falls back to /tmp the same way, cpython gh-132124)."""
    import tempfile
    from multiprocessing import util

    from .lifeline import SHORT_TMP

    if len(tempfile.gettempdir()) + SOCKET_TAIL <= SOCKET_PATH_MAX:
        return util.get_temp_dir()
    saved = tempfile.tempdir
    tempfile.tempdir = SHORT_TMP
    try:
        return util.get_temp_dir()
    finally:
        tempfile.tempdir = saved


def start_worker_server() -> None:
    """Start the fork server of ``worker_pool`` if it is not running, with
    ``WORKER_MODULES`` imported in it while this process goes on, so that its
    workers start with them loaded (a command may call this first thing; every
    pool calls it). The server is started ignoring Ctrl-C, as its workers do
    (``ignore_sigint``): a Ctrl-C while it imports is the command's (it killed
    the server before: a broken pool and tracebacks). The server and every
    worker end when this process does, however it ends (``lifeline``)."""
    import multiprocessing
    import os
    from multiprocessing import forkserver

    from . import lifeline

    multiprocessing.get_context("forkserver").set_forkserver_preload(["__main__", *WORKER_MODULES])
    before = os.environ.get(lifeline.ENV)
    os.environ[lifeline.ENV] = lifeline.environment(os.getpid(), socket_temp_dir())  # for the server
    try:
        if threading.current_thread() is not threading.main_thread():  # signals are the main thread's
            forkserver.ensure_running()
            return
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the server
        try:
            forkserver.ensure_running()
        finally:
            signal.signal(signal.SIGINT, previous)
    finally:
        if before is None:
            os.environ.pop(lifeline.ENV, None)
        else:
            os.environ[lifeline.ENV] = before


def worker_pool(workers: int) -> cf.ProcessPoolExecutor:
    """A pool of ``workers`` processes started by a fork server: each is a fresh
    process, not a fork of this one (a forked copy of a process that has already
    rendered with OpenGL, e.g. the microscope, can hang), ignores Ctrl-C and
    ends with this process (``lifeline.worker_init``)."""
    import multiprocessing
    import os

    from .lifeline import worker_init

    context = multiprocessing.get_context("forkserver")
    start_worker_server()
    return cf.ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=worker_init, initargs=(os.getpid(),)
    )


def run_batches(batches: Sequence[Batch], workers: int = 1) -> list[list[MoveResult]]:
    """Every trial of every batch, the results per batch in trial order (the
    same, bit for bit, whatever ``workers`` is). With ``workers`` > 1 all
    trials share one process pool, so a long experiment does not leave a core
    idle while the next waits. Each batch's ``progress`` sees its results in
    trial order, each as soon as it and the batch's earlier trials have
    finished. On Ctrl-C no further trial starts, the running ones finish and
    are reported, then KeyboardInterrupt is raised again."""
    results: list[list[MoveResult | None]] = [[None] * len(b.seeds) for b in batches]
    told = [0] * len(batches)

    def finished(k: int, i: int, r: MoveResult) -> None:
        results[k][i] = r
        b = batches[k]
        while told[k] < len(b.seeds) and (ready := results[k][told[k]]) is not None:
            told[k] += 1  # first: a Ctrl-C inside progress must not hand the result on twice
            if b.progress:
                b.progress(ready)

    jobs = [(k, i) for k, b in enumerate(batches) for i in range(len(b.seeds))]
    if workers <= 1 or len(jobs) <= 1:
        for k, i in jobs:
            finished(k, i, run_trial(batches[k].config, batches[k].seeds[i]))
    else:
        with worker_pool(min(workers, len(jobs))) as pool:
            futures: dict[cf.Future[MoveResult], tuple[int, int]] = {}
            seen: set[cf.Future[MoveResult]] = set()
            try:
                # A Ctrl-C is taken once the trials are handed over: inside a worker's
                # start it can leave the pool waiting for a process that never comes.
                with deferred_interrupt():
                    for k, i in jobs:
                        futures[pool.submit(run_trial, batches[k].config, batches[k].seeds[i])] = (k, i)
                for fut in cf.as_completed(futures):
                    seen.add(fut)
                    finished(*futures[fut], fut.result())
            except KeyboardInterrupt:
                for fut in futures:
                    fut.cancel()
                for fut in cf.as_completed([f for f in futures if f not in seen and not f.cancelled()]):
                    finished(*futures[fut], fut.result())
                raise
    return [[r for r in rs if r is not None] for rs in results]


def run_trial(config: MoveConfig, seed: int, recorder: Any = None) -> MoveResult:
    """One trial: the move, and on the twin its microscope measurement (the I row)."""
    r = run_move(config, seed=seed, recorder=recorder)
    if config.plant != "kinematic" and np.all(np.isfinite(r.final_true)):  # the twin's, or a served twin's
        from ..sensing.microscope import measure_result  # rendering stack only when needed

        r.image = list(measure_result(r))
    return r


def run_fig7(**options: Any) -> tuple[ExperimentSpec, MoveResult]:
    """Fig. 7: the paper model on itself (kinematic plant) from home to
    [1 mm, 2 mm, 1 deg] at 100 Hz (``experiments/fig7.toml``); ``options``: MoveConfig fields."""
    spec = load_experiment("fig7")
    return spec, run_move(trial_config(spec, **options))


def versions() -> dict[str, str]:
    import mujoco

    from .. import __version__

    out = {
        "stage_twin": __version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
    try:
        import rerun

        out["rerun_sdk"] = rerun.__version__
    except ImportError:  # pragma: no cover
        pass
    return out


def _trial_rows(spec_name: str, results: list[MoveResult]) -> list[dict[str, Any]]:
    rows = []
    for i, r in enumerate(results):
        s = r.summary()
        rows.append(
            {
                "experiment": spec_name,
                "trial": i,
                "seed": r.seed,
                "model": s["model"],
                "controller": s["controller"],
                **r.outcome_fields(),
                **{f"target_{k}": v for k, v in zip(("x_um", "y_um", "theta_deg"), s["target"])},
                **{f"true_{k}": v for k, v in zip(("x_um", "y_um", "theta_deg"), s["true"])},
                **{f"meas_{k}": v for k, v in zip(("x_um", "y_um", "theta_deg"), s["measured"])},
                **{
                    f"image_{k}": v
                    for k, v in zip(("x_um", "y_um", "theta_deg"), s.get("image", [math.nan] * 3))
                },
            }
        )
    return rows


def _stats(results: list[MoveResult], key: str) -> dict[str, list[float]]:
    vals = np.array([r.summary()[key] for r in results], float)
    return {
        "mean": vals.mean(axis=0).tolist(),
        "std": (vals.std(axis=0, ddof=1) if len(vals) > 1 else np.zeros(3)).tolist(),
    }


RESULT_FILES = ("paths.parquet", "trials.parquet", "trials.csv", "summary.json")
"""The files of one experiment's folder, in the order ``write_results`` replaces them."""


def write_results(
    out_dir: Path,
    spec: ExperimentSpec,
    results: list[MoveResult],
    extra: dict[str, Any] | None = None,
    planned: int | None = None,
) -> dict[str, Any]:
    """Write CSV/Parquet/JSON for one experiment into ``out_dir``; returns the summary.

    Each file is written to a temporary file and renamed over the old one
    (``files.atomic_path``), in the order of ``RESULT_FILES``, summary.json
    last: a crash leaves every file complete, and summary.json's ``trials``
    never counts a trial the other files lack. ``planned``: the number of
    trials the run was asked for (``trials_planned`` and ``complete`` in the
    summary; default: ``len(results)``)."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    out_dir = check_output_dir(out_dir, "results folder", allow_symlink=False, targets=RESULT_FILES)
    rows = _trial_rows(spec.name, results)
    table = pa.Table.from_pylist(rows)
    paths = []
    for i, r in enumerate(results):
        cols = {k: v for k, v in r.samples.items()}
        n = len(cols["t"])
        paths.append(pa.table({"trial": np.full(n, i), **cols}))
    if paths:
        with atomic_path(out_dir / "paths.parquet") as tmp:
            pq.write_table(pa.concat_tables(paths), tmp)
    with atomic_path(out_dir / "trials.parquet") as tmp:
        pq.write_table(table, tmp)
    with atomic_path(out_dir / "trials.csv") as tmp:
        pacsv.write_csv(table, tmp)
    planned = len(results) if planned is None else planned
    summary = {
        "experiment": spec.name,
        "controller": results[0].config.controller if results else None,
        "title": spec.title,
        "target": spec.target.to_user(),
        "trials": len(results),
        "trials_planned": planned,
        "complete": len(results) >= planned,
        "converged": sum(r.converged for r in results),
        "measured": _stats(results, "measured"),
        "true": _stats(results, "true"),
        **({"image": _stats(results, "image")} if results and results[0].image is not None else {}),
        "paper": spec.paper,
        "config": jsonable(dataclasses.asdict(results[0].config)) if results else None,
        "versions": versions(),
        **(extra or {}),
    }
    write_json(out_dir / "summary.json", summary)
    return summary


class ResultsWriter:
    """Writes one experiment's results folder as its trials finish.

    Made before the first trial: it creates ``out_dir`` and proves it
    writable (``files.check_output_dir``; a symlinked folder or result file
    is refused), so a bad folder costs no compute. ``add(result)`` (also
    callable as ``writer(result)``, e.g. inside ``run_experiment``'s
    ``progress``) rewrites all four files with every trial so far, Ctrl-C held
    until they are consistent (``files.deferred_interrupt``). Rewriting keeps
    the folder in the one documented layout at every moment; its cost (all
    trials so far, a few MB for Table II) is small beside one trial's
    simulation."""

    def __init__(
        self, out_dir: Path, spec: ExperimentSpec, planned: int, extra: dict[str, Any] | None = None
    ):
        self.out_dir = check_output_dir(out_dir, "results folder", allow_symlink=False, targets=RESULT_FILES)
        self.spec, self.planned, self.extra = spec, planned, extra
        self.results: list[MoveResult] = []
        self.summary: dict[str, Any] | None = None

    def add(self, result: MoveResult) -> dict[str, Any]:
        self.results.append(result)
        with deferred_interrupt():
            self.summary = write_results(self.out_dir, self.spec, self.results, self.extra, self.planned)
        return self.summary

    __call__ = add

    def where(self) -> str:
        """Where the finished trials are, for a message after an interruption."""
        if not self.results:
            return f"no trial of {self.spec.name} had finished ({self.out_dir}/ unchanged)"
        return (
            f"{len(self.results)} of {self.planned} trial(s) of {self.spec.name} kept in "
            f"{self.out_dir}/ ({', '.join(RESULT_FILES)})"
        )


def table2_rows(summaries: list[dict[str, Any]]) -> list[list[str]]:
    """Rows of Table II beside the twin's, per experiment: D, then the paper's M
    row and each controller's, the I rows likewise, each controller's ground
    truth and its converged count ("NOT ALL" marks one where a trial did not
    settle). ``summaries``: those of ``write_results``, any controllers."""
    fmt = lambda m, s: "  ".join(f"{a:9.2f} +- {b:5.2f}" for a, b in zip(m, s))
    rows = []
    by_exp: dict[str, list[dict[str, Any]]] = {}
    for s in summaries:
        by_exp.setdefault(s["experiment"], []).append(s)
    for name, group in by_exp.items():
        first = group[0]
        rows.append([name, "D (target)", "  ".join(f"{v:9.2f}         " for v in first["target"])])
        for key, stat in (("M", "measured"), ("I", "image")):
            if f"paper_{key}" in first["paper"]:
                ref = first["paper"][f"paper_{key}"]
                rows.append([name, f"{key} paper", fmt(ref["mean"], ref["std"])])
            for s in group:
                if stat in s:
                    rows.append([name, f"{key} {s['controller']}", fmt(s[stat]["mean"], s[stat]["std"])])
        for s in group:
            rows.append([name, f"true {s['controller']}", fmt(s["true"]["mean"], s["true"]["std"])])
        for s in group:
            mark = "" if s["converged"] == s["trials"] else "   NOT ALL converged"
            rows.append([name, f"conv {s['controller']}", f"{s['converged']}/{s['trials']}{mark}"])
    return rows


def format_table2(summaries: list[dict[str, Any]]) -> str:
    rows = table2_rows(summaries)
    width = max([11, *(len(r[1]) for r in rows)])
    head = f"{'exp':5s} {'row':{width}s} {'x (um)':>18s}  {'y (um)':>18s}  {'theta (deg)':>18s}"
    lines = [head, "-" * len(head)]
    for exp, row, vals in rows:
        lines.append(f"{exp:5s} {row:{width}s} {vals}")
    return "\n".join(lines)
