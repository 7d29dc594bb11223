"""Parameter sweeps: many closed-loop moves over a concurrent.futures Executor.

A sweep is a ``SweepSpec``: which experiments (or targets), which
controllers, which twin parameters to vary (a grid, or seeded random
samples over ranges), trials per point, the seed. It comes from a TOML file
(``load_sweep_spec``; ``experiments/sweep_*.toml``) or from ``--param``
flags (``spec_from_grid``). ``build_cases`` expands it into cases; a case is
a pure, picklable description of one move, so ``run_case`` runs on worker
processes (``ProcessPoolExecutor``, the default), a Dask cluster
(``Client(address).get_executor()``) or in this process. Seeds come from one
``SeedSequence(seed)``, one child per case, so a sweep is reproducible and
independent of the order in which workers finish.

The folder. ``sweep.json`` holds the resolved spec and its fingerprint;
each finished case is written at once, atomically, as
``part-<case_id>.parquet`` carrying its case fingerprint; ``.lock`` keeps a
second sweep out while one runs. Resuming (``resume=True``) runs only the
cases whose part is missing or does not carry the fingerprint of the same
case; a folder made by another sweep is refused. At most ``slots()`` cases
are handed out at once (the pool's workers, a cluster's worker threads), so
Ctrl-C stops handing out cases, waits for the ones running and keeps their
rows; an executor that loses cases it was given (a Dask scheduler gone, a
broken process pool) ends the sweep with ``ExecutorLost``, every finished
row kept (``stage_twin.study.robustness`` runs its suites on the same
``run_sweep``).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import hashlib
import itertools
import json
import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers import registry
from ..files import check_run_name, read_toml
from ..geometry import Pose
from ..loop import MoveConfig, run_move
from ..params import ParameterError, TwinParams, parse_override, whole_number_field, with_overrides
from .experiments import (
    experiment_names,
    load_experiment,
    profile_overrides,
    trial_config,
    twin_params,
    worker_pool,
)

__all__ = [
    "MAX_CASES",
    "ExecutorLost",
    "SweepCase",
    "SweepReport",
    "SweepSpec",
    "build_cases",
    "check_case_count",
    "check_sweep_folder",
    "count_cases",
    "format_rows",
    "load_sweep",
    "load_sweep_spec",
    "parse_param",
    "pending_cases",
    "run_case",
    "run_sweep",
    "spec_digest",
    "spec_from_grid",
]

SPEC_KEYS = {
    "name",
    "experiments",
    "targets",
    "controllers",
    "trials",
    "seed",
    "max_time",
    "grid",
    "random",
    "samples",
    "profile",
    "params",
}
"""The keys a sweep TOML may have (anything else is refused)."""


MAX_CASES = 10_000
"""The most cases a sweep may have unless raised (``--max-cases``): about a day
of cases on two cores, and a folder of as many part files."""


def count_cases(spec: SweepSpec) -> int:
    """The number of cases of ``spec`` (``build_cases``), from its sizes alone:
    (experiments + targets) x controllers x grid points x samples x trials."""
    points = math.prod(len(v) for _, v in spec.grid) * (spec.samples if spec.random else 1)
    return (len(spec.experiments) + len(spec.targets)) * len(spec.controllers) * points * spec.trials


def check_case_count(spec: SweepSpec, max_cases: int = MAX_CASES) -> int:
    """``count_cases(spec)``, refused (one line) above ``max_cases``; before anything is built."""
    n = count_cases(spec)
    if n > max_cases:
        sizes = [
            f"{len(spec.experiments) + len(spec.targets)} run(s)",
            f"{len(spec.controllers)} controller(s)",
        ]
        sizes += [f"{len(v)} {name}" for name, v in spec.grid]
        sizes += [f"{spec.samples} samples"] if spec.random else []
        sizes += [f"{spec.trials} trial(s)"]
        raise ParameterError(
            f"sweep {spec.name!r}: {n} cases ({' x '.join(sizes)}) is more than the cap of "
            f"{max_cases} (--max-cases N raises it)"
        )
    return n


class SweepFolderError(ParameterError):
    """The output folder holds another sweep, or is in use."""


class ExecutorLost(RuntimeError):
    """The executor lost cases it was given (a Dask cluster went away, a worker
    process pool broke); the finished rows are on disk (``ran`` of them in this run)."""

    def __init__(self, message: str, ran: int) -> None:
        super().__init__(message)
        self.ran = ran


@dataclass(frozen=True)
class SweepSpec:
    """A whole sweep (user units in targets: um, um, deg)."""

    name: str
    experiments: tuple[str, ...] = ()
    targets: tuple[tuple[float, float, float], ...] = ()
    """Further targets from home on the twin, [x_um, y_um, theta_deg], run like Exp 1-3."""
    controllers: tuple[str, ...] = (MoveConfig.controller,)
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    """(parameter, values): the full product is swept."""
    random: tuple[tuple[str, float, float], ...] = ()
    """(parameter, low, high): ``samples`` seeded uniform draws, on top of the grid."""
    samples: int = 0
    trials: int = 1
    seed: int = 0
    max_time: float = MoveConfig.max_time
    profile: str = "nominal"
    """The twin's parameter set (``experiments/profiles.toml``) under every case."""
    params: tuple[tuple[str, Any], ...] = ()
    """Fixed overrides on top of the profile, under the swept ones."""

    def validate(self, max_cases: int | None = None) -> SweepSpec:
        """Check everything before a case is built: first the case count against
        ``max_cases`` (default ``MAX_CASES``; ``count_cases``), then each value."""
        check_run_name(self.name, "sweep name")
        for key, count, least in (
            ("trials", self.trials, 1),
            ("seed", self.seed, 0),
            ("samples", self.samples, 0),
        ):
            if isinstance(count, bool) or not isinstance(count, int) or count < least:
                raise ParameterError(
                    f"sweep {self.name!r}: {key} = {count!r} must be a whole number >= {least}"
                )
        check_case_count(self, MAX_CASES if max_cases is None else max_cases)
        twin_params(self.profile, dict(self.params))  # names a bad profile or fixed parameter
        for key, items in (("experiments", self.experiments), ("controllers", self.controllers)):
            twice = [v for v in items if items.count(v) > 1]
            if twice:
                raise ParameterError(f"sweep {self.name!r}: {key} names {twice[0]!r} twice")
        if not self.experiments and not self.targets:
            raise ParameterError(f"sweep {self.name!r}: give experiments or targets")
        known = experiment_names()
        for e in self.experiments:
            if e not in known:
                raise ParameterError(
                    f"sweep {self.name!r}: experiment {e!r} must be one of {', '.join(known)}"
                )
        for c in self.controllers:
            registry.entry(c)
        if not self.controllers:
            raise ParameterError(f"sweep {self.name!r}: controllers is empty")
        for name, values in self.grid:
            if not values:
                raise ParameterError(f"sweep {self.name!r}: grid {name!r} is empty")
            seen: set[Any] = set()
            for v in values:
                with_overrides(TwinParams(), {name: v})  # names the bad parameter and value
                if v in seen:
                    raise ParameterError(f"sweep {self.name!r}: grid {name!r} gives {v!r} twice")
                seen.add(v)
        for name, lo, hi in self.random:
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ParameterError(
                    f"sweep {self.name!r}: random {name!r} = [{lo}, {hi}] must be low < high"
                )
            if whole_number_field(name):
                raise ParameterError(
                    f"sweep {self.name!r}: random {name!r}: a whole-number parameter cannot be drawn "
                    "from a range (give its values in [grid])"
                )
            with_overrides(TwinParams(), {name: lo})  # names a parameter the twin does not have, or lo
            with_overrides(TwinParams(), {name: hi})
        if self.random and self.samples < 1:
            raise ParameterError(f"sweep {self.name!r}: random ranges need samples >= 1")
        if self.samples and not self.random:
            raise ParameterError(f"sweep {self.name!r}: samples = {self.samples} needs [random] ranges")
        swept = {n for n, _ in self.grid} | {n for n, _, _ in self.random}
        both = sorted(swept & {n for n, _ in self.params})
        if both:
            raise ParameterError(f"sweep {self.name!r}: {both[0]!r} is both fixed (params) and swept")
        if len({n for n, _ in self.grid} | {n for n, _, _ in self.random}) < len(self.grid) + len(
            self.random
        ):
            raise ParameterError(f"sweep {self.name!r}: a parameter is given twice")
        hold = MoveConfig.hold_time
        if not hold < self.max_time <= 3600:
            raise ParameterError(
                f"sweep {self.name!r}: max_time = {self.max_time} s must be longer than the "
                f"{hold:g} s settle window and at most 3600 s"
            )
        for t in self.targets:
            MoveConfig(target=Pose.from_user(*t)).validate()
        return self

    @property
    def parameters(self) -> list[str]:
        """The swept parameter names, grid first."""
        return [n for n, _ in self.grid] + [n for n, _, _ in self.random]

    def fingerprint(self) -> str:
        return _digest(dataclasses.asdict(self))


@dataclass(frozen=True)
class SweepCase:
    """One move of a sweep: a pure, picklable description."""

    case_id: int
    experiment: str
    """An experiment name, or ``target<i>`` for the i-th of the spec's targets."""
    target: tuple[float, float, float] | None
    """[x_um, y_um, theta_deg] for a target case (None: the experiment's)."""
    controller: str
    params: tuple[tuple[str, Any], ...]
    trial: int
    seed: int
    max_time: float = MoveConfig.max_time
    base: tuple[tuple[str, Any], ...] = ()
    """The profile's and the spec's fixed overrides, resolved (``params`` go on top)."""

    def fingerprint(self) -> str:
        return _digest(dataclasses.asdict(self))


@dataclass(frozen=True)
class SweepReport:
    """What ``run_sweep`` did."""

    ran: int
    skipped: int
    """Cases already on disk with the right fingerprint."""
    interrupted: bool = False


def spec_digest(spec: dict[str, Any]) -> str:
    """The fingerprint of a spec as ``sweep.json`` holds it (JSON lists for tuples:
    the same text, so the same digest as ``SweepSpec.fingerprint``)."""
    return _digest(spec)


def _digest(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, default=str, allow_nan=False)  # a fingerprint, not a file
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def parse_param(text: str) -> tuple[str, list[Any]]:
    """'friction.stage_base_mu=0.05,0.15' -> ('friction.stage_base_mu', [0.05, 0.15])."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not values or not name:
        raise ParameterError(f"--param {text!r} must look like group.field=v1,v2,...")
    vals = [parse_override(name, v) for v in values.split(",")]
    for v in vals:
        if isinstance(v, str) and not v:
            raise ParameterError(f"--param {text!r}: an empty value")
        with_overrides(TwinParams(), {name: v})  # names the bad parameter and value early
    return name, vals


def spec_from_grid(
    experiment: str,
    grid: dict[str, list[Any]],
    trials: int = 1,
    seed: int = 0,
    max_time: float = MoveConfig.max_time,
    controller: str = MoveConfig.controller,
    profile: str = "nominal",
    max_cases: int | None = None,
) -> SweepSpec:
    """The sweep of ``stage-twin sweep EXPERIMENT --param ...`` (``validate(max_cases)``)."""
    return SweepSpec(
        name=experiment,
        experiments=(experiment,),
        controllers=(controller,),
        grid=tuple((k, tuple(grid[k])) for k in sorted(grid)),
        trials=trials,
        seed=seed,
        max_time=max_time,
        profile=profile,
    ).validate(max_cases)


def _number(x: Any) -> bool:
    """A TOML number (TOML's true and false are not numbers, though Python's bool is an int)."""
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def load_sweep_spec(path: Path, max_cases: int | None = None) -> SweepSpec:
    """A sweep from TOML; refuses unknown keys, wrong types, bad values and more
    than ``max_cases`` cases (``SweepSpec.validate``) before any case is built."""
    path = Path(path)
    raw = read_toml(path, "sweep file")
    unknown = sorted(set(raw) - SPEC_KEYS)
    if unknown:
        raise ParameterError(
            f"sweep file {path}: unknown key {unknown[0]!r} (known: {', '.join(sorted(SPEC_KEYS))})"
        )

    def seq(key: str, kind: type) -> tuple:
        v = raw.get(key, [])
        if not isinstance(v, list) or not all(isinstance(x, kind) for x in v):
            raise ParameterError(f"sweep file {path}: {key} must be a list of {kind.__name__}")
        return tuple(v)

    grid = raw.get("grid", {})
    rand = raw.get("random", {})
    fixed = raw.get("params", {})
    if not isinstance(fixed, dict) or not isinstance(raw.get("profile", "nominal"), str):
        raise ParameterError(f"sweep file {path}: params must be a table and profile a name")
    if not isinstance(grid, dict) or not isinstance(rand, dict):
        raise ParameterError(f"sweep file {path}: grid and random must be tables")
    for k, v in grid.items():
        if not isinstance(v, list):
            raise ParameterError(f"sweep file {path}: grid {k!r} must be a list of values")
    for k, v in rand.items():
        if not (isinstance(v, list) and len(v) == 2 and all(_number(x) for x in v)):
            raise ParameterError(f"sweep file {path}: random {k!r} must be [low, high] (two numbers)")
    max_time = raw.get("max_time", MoveConfig.max_time)
    if isinstance(max_time, bool) or not isinstance(max_time, (int, float)):
        raise ParameterError(f"sweep file {path}: max_time = {max_time!r} must be a number [s]")
    if not isinstance(raw.get("name", ""), str):
        raise ParameterError(f"sweep file {path}: name = {raw['name']!r} must be text")
    targets = seq("targets", list)
    for t in targets:
        if len(t) != 3 or not all(_number(x) for x in t):
            raise ParameterError(f"sweep file {path}: each target must be [x_um, y_um, theta_deg]")
    try:
        spec = SweepSpec(
            name=str(raw.get("name", path.stem)),
            experiments=seq("experiments", str),
            targets=tuple(tuple(float(x) for x in t) for t in targets),  # type: ignore[misc]
            controllers=seq("controllers", str) if "controllers" in raw else (MoveConfig.controller,),
            grid=tuple((k, tuple(v)) for k, v in grid.items()),
            random=tuple((k, float(v[0]), float(v[1])) for k, v in rand.items()),
            samples=raw.get("samples", 0),
            trials=raw.get("trials", 1),
            seed=raw.get("seed", 0),
            max_time=float(max_time),
            profile=raw.get("profile", "nominal"),
            params=tuple(fixed.items()),
        )
    except ParameterError:
        raise  # names the file already
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"sweep file {path}: {exc}") from None
    return spec.validate(max_cases)


def _points(spec: SweepSpec) -> list[tuple[tuple[str, Any], ...]]:
    """Every parameter point: the grid product, then (if any) the random samples."""
    names = [n for n, _ in spec.grid]
    grid = [tuple(zip(names, combo)) for combo in itertools.product(*(v for _, v in spec.grid))]
    if not spec.random:
        return grid
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, 1]))
    draws = [tuple((n, float(rng.uniform(lo, hi))) for n, lo, hi in spec.random) for _ in range(spec.samples)]
    return [g + d for g in grid for d in draws]


def build_cases(spec: SweepSpec) -> list[SweepCase]:
    """Experiments (and targets) x controllers x points x trials, each case with its own child seed."""
    runs: list[tuple[str, tuple[float, float, float] | None]] = [(e, None) for e in spec.experiments]
    runs += [(f"target{i}", t) for i, t in enumerate(spec.targets)]
    combos = list(itertools.product(runs, spec.controllers, _points(spec), range(spec.trials)))
    seeds = [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(spec.seed).spawn(len(combos))]
    base = tuple({**profile_overrides(spec.profile), **dict(spec.params)}.items())
    return [
        SweepCase(i, exp, target, ctl, point, trial, seeds[i], spec.max_time, base)
        for i, (((exp, target), ctl, point, trial)) in enumerate(combos)
    ]


def run_case(case: SweepCase) -> dict[str, Any]:
    """One closed-loop move of the sweep; returns a flat result row (um, deg, s)."""
    spec = load_experiment("exp1" if case.target is not None else case.experiment)
    if case.target is not None:
        spec = dataclasses.replace(spec, name=case.experiment, target=Pose.from_user(*case.target))
    twin = with_overrides(TwinParams(), {**dict(case.base), **dict(case.params)})
    result = run_move(
        trial_config(spec, twin=twin, max_time=case.max_time, controller=case.controller), seed=case.seed
    )
    s = result.summary()
    row: dict[str, Any] = {
        "case_id": case.case_id,
        "fingerprint": case.fingerprint(),
        "experiment": case.experiment,
        "controller": case.controller,
        "trial": case.trial,
        "seed": case.seed,
    }
    row.update(dict(case.params))
    row.update(result.outcome_fields())
    for key in ("error_true", "measured"):
        for axis, v in zip(("x_um", "y_um", "theta_deg"), s[key]):
            row[f"{key}_{axis}"] = v
    return row


def _part(out_dir: Path, case_id: int) -> Path:
    return out_dir / f"part-{case_id:06d}.parquet"


def _done(out_dir: Path, case: SweepCase) -> bool:
    """A part of ``case`` is on disk and carries its fingerprint."""
    import pyarrow.parquet as pq

    path = _part(out_dir, case.case_id)
    if not path.is_file():
        return False
    try:
        return pq.read_table(path, columns=["fingerprint"]).column(0).to_pylist() == [case.fingerprint()]
    except Exception:  # an unreadable part is re-run
        return False


def check_sweep_folder(out_dir: Path, spec: Any, resume: bool) -> None:
    """Refuse ``out_dir`` (``SweepFolderError``, one line) unless it can take ``spec``:
    a new or empty folder without ``resume``, or this sweep's folder with it.
    ``spec``: a ``SweepSpec`` or any dataclass with a ``fingerprint()`` (a suite)."""
    from ..files import check_output_dir

    check_output_dir(out_dir, "--out")
    meta = out_dir / "sweep.json"
    mine = spec.fingerprint()
    if resume and not meta.is_file():
        raise SweepFolderError(
            f"--resume: --out {out_dir} holds no sweep to finish (no sweep.json): check the folder, "
            "or start the sweep without --resume"
        )
    if meta.is_file():
        try:
            theirs = json.loads(meta.read_text()).get("fingerprint")
        except (OSError, ValueError, RecursionError, AttributeError):  # not the JSON object of a sweep
            theirs = None
        if theirs != mine:
            raise SweepFolderError(
                f"--out {out_dir} holds a different sweep (sweep.json fingerprint "
                f"{theirs}, this one {mine}): choose another folder"
            )
        if not resume:
            raise SweepFolderError(f"--out {out_dir} holds this sweep already: pass --resume to finish it")
    elif any(out_dir.glob("part-*.parquet")):
        raise SweepFolderError(
            f"--out {out_dir} holds parts of a sweep without sweep.json: choose another folder"
        )
    else:
        other = sorted(n for n in OTHER_RESULTS if (out_dir / n).exists())
        if other:
            raise SweepFolderError(
                f"--out {out_dir} holds the results of another command ({', '.join(other)}): "
                "choose another folder"
            )
    pid = _lock_holder(out_dir / ".lock")
    if pid is not None:
        raise SweepFolderError(f"--out {out_dir} is in use by sweep process {pid}")


OTHER_RESULTS = ("summary.json", "trials.csv", "trials.parquet", "paths.parquet", "cores.csv", "table2.txt")
"""Files of an experiment's, a tour's or Table II's folder: a sweep is not written among them."""


def _lock_holder(lock: Path) -> int | None:
    """The pid in the sweep lock ``lock`` if that process is alive, else None."""
    try:
        pid = lock.read_text().strip()
    except OSError:
        return None
    return int(pid) if pid.isdigit() and _alive(int(pid)) else None


@contextlib.contextmanager
def _folder(out_dir: Path, spec: Any, n_cases: int, resume: bool) -> Iterator[None]:
    """Claim ``out_dir`` for ``spec``: check what it holds, lock it, write sweep.json."""
    from ..files import write_json

    check_sweep_folder(out_dir, spec, resume)
    meta = out_dir / "sweep.json"
    mine = spec.fingerprint()
    lock = out_dir / ".lock"
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        pid = lock.read_text().strip()
        if pid.isdigit() and _alive(int(pid)):
            raise SweepFolderError(f"--out {out_dir} is in use by sweep process {pid}") from None
        lock.unlink(missing_ok=True)  # left by a process that died
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    with os.fdopen(fd, "w") as fh:
        fh.write(str(os.getpid()))
    try:
        write_json(meta, {"fingerprint": mine, "cases": n_cases, "spec": dataclasses.asdict(spec)})
        yield
    finally:
        lock.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def pending_cases(out_dir: Path, cases: Sequence[SweepCase]) -> list[SweepCase]:
    """The cases of ``cases`` whose part in ``out_dir`` is missing or not theirs."""
    return [c for c in cases if not _done(Path(out_dir), c)]


def run_sweep(
    spec: Any,
    out_dir: Path,
    executor: cf.Executor | None = None,
    workers: int = 2,
    resume: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
    cases: Sequence[SweepCase] | None = None,
    run: Callable[[Any], dict[str, Any]] = run_case,
    slots: Callable[[], int] | None = None,
    on_start: Callable[[int, int], None] | None = None,
    poll: Callable[[], None] | None = None,
) -> SweepReport:
    """Run the cases of ``spec`` not yet in ``out_dir``; write each row as it finishes.

    ``executor`` defaults to a process pool of ``workers`` (at most one per case).
    ``cases`` (default ``build_cases(spec)``) and ``run`` (default ``run_case``)
    let a suite run its own cases under its own fingerprint. ``slots()``: how
    many cases to keep handed out (default: the pool's workers; with a given
    executor, every case); ``on_start(to_run, on_disk)`` is called once the
    folder is claimed; ``poll()`` about once a second while cases run."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..files import atomic_path, deferred_interrupt

    cases = build_cases(spec) if cases is None else list(cases)
    with _folder(Path(out_dir), spec, len(cases), resume):
        todo = pending_cases(out_dir, cases)
        if on_start:
            on_start(len(todo), len(cases) - len(todo))
        if not todo:
            return SweepReport(0, len(cases))
        own = executor is None
        pool = worker_pool(max(1, min(workers, len(todo)))) if executor is None else executor
        if slots is None:
            fixed = max(1, min(workers, len(todo))) if own else len(todo)
            slots = lambda: fixed
        pending = iter(todo)
        running: set[cf.Future] = set()
        ran, interrupted = 0, False

        def submit() -> None:
            # A Ctrl-C is taken once the cases are handed over: inside a worker's start
            # it can leave the pool waiting for a process that never comes.
            with deferred_interrupt():
                free = max(1, slots()) - len(running)
                for case in itertools.islice(pending, max(0, free)):
                    running.add(pool.submit(run, case))

        def write(row: dict[str, Any]) -> None:
            with atomic_path(_part(out_dir, row["case_id"])) as tmp:  # a part on disk is always whole
                pq.write_table(pa.Table.from_pylist([row]), tmp)
            if progress:
                progress(row)

        def lost(exc: BaseException) -> ExecutorLost:
            if isinstance(exc, cf.CancelledError):
                return ExecutorLost("a case it was given came back cancelled", ran)
            return ExecutorLost(f"its workers broke: {' '.join(str(exc).split()) or type(exc).__name__}", ran)

        try:
            while True:
                try:
                    submit()
                    if not running:
                        break
                    # with a poll (a cluster's worker count), wake up once a second for it
                    done, _ = cf.wait(running, timeout=1.0 if poll else None, return_when=cf.FIRST_COMPLETED)
                    if poll:
                        poll()
                except KeyboardInterrupt:
                    interrupted = True  # hand out no more; let the running ones finish and keep them
                    pending = iter(())
                    done, _ = cf.wait(running)
                gone: BaseException | None = None
                for fut in done:
                    running.discard(fut)
                    try:
                        row = fut.result()
                    except (cf.CancelledError, cf.BrokenExecutor) as exc:
                        gone = exc  # the others of this batch are written first
                        continue
                    write(row)
                    ran += 1
                if gone is not None:
                    raise lost(gone) from gone
        finally:
            if own:
                pool.shutdown(cancel_futures=True)
        return SweepReport(ran, len(cases) - len(todo), interrupted)


def load_sweep(out_dir: Path) -> list[dict[str, Any]]:
    """All rows of a sweep folder, sorted by case id; an unreadable part is a
    ``SweepFolderError`` naming it (``--resume`` runs its case again)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = []
    for path in sorted(Path(out_dir).glob("part-*.parquet")):
        try:
            rows += pq.read_table(path).to_pylist()
        except (OSError, pa.ArrowException) as exc:
            raise SweepFolderError(
                f"{path} is not a readable part ({' '.join(str(exc).split())}): remove it, or run the "
                "sweep again with --resume"
            ) from None
    return sorted(rows, key=lambda r: r["case_id"])


def format_rows(rows: list[dict[str, Any]], names: list[str]) -> str:
    head = [
        *names,
        "experiment",
        "controller",
        "trial",
        "converged",
        "e_x_um",
        "e_y_um",
        "e_theta_deg",
        "settle_s",
    ]
    lines = ["  ".join(f"{h:>14s}" for h in head) + "  reason"]
    for r in rows:
        vals = [
            f"{r[n]:14.4g}" if isinstance(r.get(n), (int, float)) else f"{r.get(n)!s:>14s}" for n in names
        ]
        vals += [
            f"{r['experiment']:>14s}",
            f"{r['controller']:>14s}",
            f"{r['trial']:14d}",
            f"{r['converged']!s:>14s}",
        ]
        vals += [f"{r[k]:14.4f}" for k in ("error_true_x_um", "error_true_y_um", "error_true_theta_deg")]
        st = r["settle_time_s"]
        vals += [f"{st:14.2f}" if st is not None and math.isfinite(st) else f"{'-':>14s}"]
        lines.append("  ".join(vals) + "  " + r["reason"])
    return "\n".join(lines)
