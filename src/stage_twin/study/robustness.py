"""Robustness suites: named conditions x runs x every registered controller x seeded trials.

A suite (``experiments/suite_*.toml``) names conditions, each a set of twin
parameters on top of a profile (``experiments/profiles.toml``) and
optionally a grid of swept ones, and the runs of each: the paper's
experiments and the suite's fixed targets (``target<i>``, from home, like
Exp 1-3). Every condition runs with every controller of the registry
(``controllers.registry``; a suite may name a subset), ``trials`` seeded
trials per cell. A cell is one (condition, grid point, run, controller).

It runs on the sweep machinery (``study.sweep.run_sweep``): one folder, one
``sweep.json`` with the suite's fingerprint, one atomic part per case with
the case's fingerprint, ``--resume``, the same executors. Seeds: trial i of
run r has the same seed under every condition and controller
(``SeedSequence([seed, r, i])``, r hashed from the run's name), so the
controllers and the conditions are compared on the same start jitter and
sensor noise, and a controller added to the registry leaves the rows of the
others unchanged. Reports (``stage_twin.report.leaderboard``) read the rows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers import registry
from ..files import check_run_name, read_toml
from ..loop import MoveConfig
from ..params import ParameterError
from .sweep import SweepCase, SweepSpec, _digest, run_case

__all__ = [
    "Condition",
    "SuiteCase",
    "SuiteSpec",
    "build_suite_cases",
    "load_suite",
    "run_suite_case",
    "select_conditions",
]

SUITE_KEYS = {"name", "seed", "trials", "max_time", "controllers", "targets", "conditions"}
CONDITION_KEYS = {"name", "runs", "profile", "params", "grid"}
TARGETS = "targets"
"""In a condition's ``runs``: every fixed target of the suite."""


@dataclass(frozen=True)
class Condition:
    """One named condition: the twin's parameters and the runs made under it."""

    name: str
    runs: tuple[str, ...]
    """Experiment names and ``target<i>`` (``targets`` in the file: all of them)."""
    profile: str = "nominal"
    params: tuple[tuple[str, Any], ...] = ()
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()


@dataclass(frozen=True)
class SuiteSpec:
    """A whole suite, its controllers resolved (the registry's when the file names none)."""

    name: str
    conditions: tuple[Condition, ...]
    controllers: tuple[str, ...]
    targets: tuple[tuple[float, float, float], ...] = ()
    """Fixed targets from home [x_um, y_um, theta_deg], ``target<i>``."""
    trials: int = 5
    seed: int = 0
    max_time: float = MoveConfig.max_time

    def fingerprint(self) -> str:
        return _digest(dataclasses.asdict(self))

    def sweep(self, condition: Condition) -> SweepSpec:
        """The condition as a ``SweepSpec`` (how it is checked and how its cases expand)."""
        exps = tuple(r for r in condition.runs if not r.startswith("target"))
        idx = [int(r[len("target") :]) for r in condition.runs if r.startswith("target")]
        return SweepSpec(
            name=condition.name,
            experiments=exps,
            targets=tuple(self.targets[i] for i in idx),
            controllers=self.controllers,
            grid=condition.grid,
            trials=self.trials,
            seed=self.seed,
            max_time=self.max_time,
            profile=condition.profile,
            params=condition.params,
        )


@dataclass(frozen=True)
class SuiteCase(SweepCase):
    """A sweep case that knows its condition (the rows carry it)."""

    condition: str = ""


def _bad(path: Path, text: str) -> ParameterError:
    return ParameterError(f"suite file {path}: {text}")


def _condition(path: Path, i: int, raw: Any, n_targets: int) -> Condition:
    if not isinstance(raw, dict):
        raise _bad(path, f"conditions[{i}] must be a table ([[conditions]])")
    name = raw.get("name")
    if not isinstance(name, str):
        raise _bad(path, f"conditions[{i}] needs a name (text)")
    where = f"condition {name!r}"
    unknown = sorted(set(raw) - CONDITION_KEYS)
    if unknown:
        raise _bad(path, f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(CONDITION_KEYS))})")
    runs = raw.get("runs", [])
    if not isinstance(runs, list) or not all(isinstance(r, str) for r in runs) or not runs:
        raise _bad(
            path, f"{where}: runs must be a non-empty list of experiment names, 'targets' or 'target<i>'"
        )
    expanded: list[str] = []
    for r in runs:
        if r == TARGETS:
            if not n_targets:
                raise _bad(path, f"{where}: runs names 'targets' but the suite has no targets")
            expanded += [f"target{k}" for k in range(n_targets)]
        elif r.startswith("target"):
            k = r[len("target") :]
            if not (k.isdigit() and int(k) < n_targets):
                raise _bad(path, f"{where}: run {r!r} must be target0 ... target{n_targets - 1}")
            expanded.append(f"target{int(k)}")
        else:
            expanded.append(r)
    twice = [r for r in expanded if expanded.count(r) > 1]
    if twice:
        raise _bad(path, f"{where}: runs names {twice[0]!r} twice")
    for key in ("params", "grid"):
        if not isinstance(raw.get(key, {}), dict):
            raise _bad(path, f"{where}: {key} must be a table")
    grid = raw.get("grid", {})
    for k, v in grid.items():
        if not isinstance(v, list):
            raise _bad(path, f"{where}: grid {k!r} must be a list of values")
    profile = raw.get("profile", "nominal")
    if not isinstance(profile, str):
        raise _bad(path, f"{where}: profile must be a name")
    return Condition(
        name=name,
        runs=tuple(expanded),
        profile=profile,
        params=tuple(raw.get("params", {}).items()),
        grid=tuple((k, tuple(v)) for k, v in grid.items()),
    )


def load_suite(path: Path) -> SuiteSpec:
    """A suite from TOML; every condition checked (names, parameters, values,
    profiles, grids, controllers) before any case runs: one-line ``ParameterError``."""
    path = Path(path)
    raw = read_toml(path, "suite file")
    unknown = sorted(set(raw) - SUITE_KEYS)
    if unknown:
        raise _bad(path, f"unknown key {unknown[0]!r} (known: {', '.join(sorted(SUITE_KEYS))})")
    name = raw.get("name", path.stem)
    if not isinstance(name, str):
        raise _bad(path, f"name = {name!r} must be text")
    check_run_name(name, "suite name")
    for key, lo in (("trials", 1), ("seed", 0)):
        v = raw.get(key, 5 if key == "trials" else 0)
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise _bad(path, f"{key} = {v!r} must be a whole number >= {lo}")
    max_time = raw.get("max_time", MoveConfig.max_time)
    if isinstance(max_time, bool) or not isinstance(max_time, (int, float)):
        raise _bad(path, f"max_time = {max_time!r} must be a number [s]")
    if "controllers" in raw:
        ctl = raw["controllers"]
        if not isinstance(ctl, list) or not ctl or not all(isinstance(c, str) for c in ctl):
            raise _bad(
                path, "controllers must be a non-empty list of names (leave it out: every registered one)"
            )
        for c in ctl:
            if c not in registry.names():
                raise _bad(
                    path, f"controller {c!r} is not registered (registered: {', '.join(registry.names())})"
                )
        controllers = tuple(ctl)
    else:
        controllers = registry.names()
    targets = raw.get("targets", [])
    if not isinstance(targets, list) or not all(
        isinstance(t, list)
        and len(t) == 3
        and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in t)
        for t in targets
    ):
        raise _bad(path, "targets must be a list of [x_um, y_um, theta_deg]")
    conds = raw.get("conditions", [])
    if not isinstance(conds, list) or not conds:
        raise _bad(path, "give at least one [[conditions]] table")
    conditions = tuple(_condition(path, i, c, len(targets)) for i, c in enumerate(conds))
    names = [c.name for c in conditions]
    twice = [n for n in names if names.count(n) > 1]
    if twice:
        raise _bad(path, f"condition {twice[0]!r} is named twice")
    suite = SuiteSpec(
        name=name,
        conditions=conditions,
        controllers=controllers,
        targets=tuple(tuple(float(x) for x in t) for t in targets),  # type: ignore[misc]
        trials=raw.get("trials", 5),
        seed=raw.get("seed", 0),
        max_time=float(max_time),
    )
    for c in conditions:
        try:
            suite.sweep(c).validate()
        except ParameterError as exc:
            text = str(exc).replace(f"sweep {c.name!r}: ", "")
            raise _bad(path, f"condition {c.name!r}: {text}") from None
    return suite


def select_conditions(suite: SuiteSpec, names: list[str] | None) -> list[Condition]:
    """The conditions named (all when ``names`` is empty); an unknown one is refused."""
    if not names:
        return list(suite.conditions)
    known = {c.name: c for c in suite.conditions}
    for n in names:
        if n not in known:
            raise ParameterError(f"--condition {n!r} must be one of {', '.join(known)}")
    return [c for c in suite.conditions if c.name in names]


def _stable(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


def trial_seed(seed: int, run: str, trial: int) -> int:
    """Trial ``trial`` of run ``run``: the same under every condition and controller."""
    return int(np.random.SeedSequence([seed, _stable(run), trial]).generate_state(1)[0])


def build_suite_cases(suite: SuiteSpec, conditions: list[Condition] | None = None) -> list[SuiteCase]:
    """Conditions x runs x controllers x grid points x trials, numbered over the
    whole suite (a subset of ``conditions`` keeps the suite's numbers)."""
    from .experiments import profile_overrides

    chosen = {c.name for c in (conditions if conditions is not None else suite.conditions)}
    out: list[SuiteCase] = []
    case_id = 0
    for cond in suite.conditions:
        spec = suite.sweep(cond)
        base = tuple({**profile_overrides(cond.profile), **dict(cond.params)}.items())
        names = [n for n, _ in cond.grid]
        points = [tuple(zip(names, combo)) for combo in itertools.product(*(v for _, v in cond.grid))]
        runs = [(r, None if not r.startswith("target") else suite.targets[int(r[6:])]) for r in cond.runs]
        for (run, target), ctl, point, trial in itertools.product(
            runs, spec.controllers, points, range(suite.trials)
        ):
            if cond.name in chosen:
                out.append(
                    SuiteCase(
                        case_id,
                        run,
                        target,
                        ctl,
                        point,
                        trial,
                        trial_seed(suite.seed, run, trial),
                        suite.max_time,
                        base,
                        condition=cond.name,
                    )
                )
            case_id += 1
    return out


def count_cases(suite: SuiteSpec) -> int:
    return len(build_suite_cases(suite))


def run_suite_case(case: SuiteCase) -> dict[str, Any]:
    """One move of a suite: the sweep row plus its condition, its target [um, um, deg]
    and the CPU time of the thread that ran it [s] (``cpu_time_s``: what a case costs a
    core, however loaded the machine; it sizes suites, as ``wall_time_s`` cannot)."""
    import time

    cpu0 = time.thread_time()
    row = run_case(case)
    row["cpu_time_s"] = time.thread_time() - cpu0
    row["condition"] = case.condition
    if case.target is not None:
        row["target_x_um"], row["target_y_um"], row["target_theta_deg"] = case.target
    return row
