"""The ``stage-twin`` command (also ``python -m stage_twin``).

Every sub-command reads um and deg, works in SI inside, and exits with 2 and
a one-line message on bad input (``--debug`` adds the traceback). Each takes
only the flags it uses; their defaults come from the dataclasses that hold
them (``MoveConfig``, the controllers' configs), the controller choices from
the registry and the experiment names from the TOML files shipped in
``stage_twin.experiments``. Output folders and recording flags are checked
before the first trial; results are written as each trial finishes, so an
error or Ctrl-C in a later trial loses nothing already written (exit codes:
0 all converged, 1 some did not, 2 bad input, 3 the cluster went away (sweep,
robustness: finished cases kept, --resume finishes), 130 interrupted).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import re
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from .controllers import SlidingModeConfig, registry
from .files import atomic_write, check_output_dir, check_writable_target, jsonable
from .files import path_argument as _path
from .geometry import Pose
from .kinematics import MODEL_NAMES, SLIDING_LINES
from .loop import MoveConfig
from .mcs import cli as mcs_cli
from .params import ParameterError
from .plant.twin import ModelError
from .study.experiments import MAX_TRIALS, TABLE2, ResultsWriter, experiment_names, profile_names
from .study.sweep import MAX_CASES

__all__ = ["main"]


class UsageError(Exception):
    """Bad input: printed as one line, exit code 2."""


class Interrupted(Exception):
    """Ctrl-C during a run: the message says what was kept and where; exit code 130."""


_DIGITS = r"\d(?:_?\d)*"
NEGATIVE_NUMBER = re.compile(
    rf"^-(?:(?:{_DIGITS}(?:\.(?:{_DIGITS})?)?|\.{_DIGITS})(?:[eE][-+]?{_DIGITS})?|(?i:inf|infinity|nan))$"
)
"""A negative number in any form Python's ``float`` reads: ``-1e2``, ``-.5e2``,
``-1_000``, ``-1e-320``, ``-inf`` (argparse's own pattern knows only ``-1`` and
``-1.5`` and takes the rest for a flag: "expected 3 arguments")."""


class OneLineParser(argparse.ArgumentParser):
    """argparse with one-line errors (exit code 2), like every other input error,
    and negative numbers in every form as values (``NEGATIVE_NUMBER``)."""

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


class Once(argparse.Action):
    """An option that may be given once (a second ``--target`` replaced the first)."""

    def __call__(
        self, parser: argparse.ArgumentParser, namespace: Any, values: Any, option: Any = None
    ) -> None:
        if getattr(namespace, self.dest, None) is not self.default:
            parser.error(f"{option} is given twice (give it once)")
        setattr(namespace, self.dest, values)


def finite_number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def max_time_s(text: str) -> float:
    """--max-time [s]: longer than the settle window (``MoveConfig.hold_time``), at most an hour."""
    from .units import apart

    v = finite_number(text)
    if not MoveConfig.hold_time < v <= 3600:
        shown = f"{v:g}"
        if shown in ("3600", f"{MoveConfig.hold_time:g}"):  # just beyond a bound: show by how much
            shown = apart(v, 3600, MoveConfig.hold_time, decimals=0)[0]
        raise argparse.ArgumentTypeError(
            f"{shown} s must be longer than the {MoveConfig.hold_time:g} s settle window and at most 3600 s"
        )
    return v


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be >= 1")
    return v


def seed_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{v} must be >= 0 (a SeedSequence entropy)")
    return v


def _add_cap(p: argparse.ArgumentParser, flag: str, default: int, what: str) -> None:
    """--max-trials / --max-cases: the cap on the work a command is asked for, checked before it starts."""
    p.add_argument(
        flag,
        type=positive_int,
        default=default,
        metavar="N",
        help=f"refuse more than N {what} (default {default}), checked before anything starts",
    )


def _add_controller(p: argparse.ArgumentParser, model: bool = True, several: bool = False) -> None:
    """--controller (from the registry; ``several``: repeatable, default every one),
    --line (sliding mode only) and --model."""
    lines = "; ".join(f"'{e.name}': {e.description}" for e in registry.REGISTRY.values())
    if several:
        p.add_argument(
            "--controller",
            choices=registry.names(),
            action="append",
            default=None,
            help=f"control law, repeat for several (default: every one): {lines}",
        )
    else:
        p.add_argument(
            "--controller",
            choices=registry.names(),
            default=MoveConfig.controller,
            help=f"control law (default {MoveConfig.controller}): {lines}",
        )
    p.add_argument(
        "--line",
        choices=SLIDING_LINES,
        default=None,
        help="sliding_mode only: sliding line of steps 2-3, the J_c = J_d contour of Eq. 24 "
        f"as the paper defines it ('contour', default {SlidingModeConfig.line!r}) or "
        "the thetadot = 0 direction J_d at the target ('tangent')",
    )
    if model:
        p.add_argument(
            "--model",
            choices=MODEL_NAMES,
            default=None,
            help="passive-DOF model inside the controller: Eq. 13 as printed ('paper') or "
            f"the zero-momentum model ('physical'); default {MoveConfig.model!r} "
            "(Fig. 7: the paper's, as its TOML says)",
        )


def _add_twin(p: argparse.ArgumentParser) -> None:
    """--profile NAME and --param GROUP.FIELD=V (repeatable): the twin's parameters."""
    p.add_argument(
        "--profile",
        choices=profile_names(),
        default="nominal",
        help="named parameter set of the twin (experiments/profiles.toml; default nominal)",
    )
    p.add_argument(
        "--param",
        action="append",
        default=None,
        metavar="GROUP.FIELD=V",
        help="set one twin parameter on top of the profile, e.g. cable.stiffness=0.375 "
        "(SI units; repeat for several)",
    )


def _add_max_time(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--max-time",
        type=max_time_s,
        default=MoveConfig.max_time,
        help=f"simulated-time limit [s] (default {MoveConfig.max_time:g})",
    )


def _add_recording(p: argparse.ArgumentParser) -> None:
    from .report.recording_args import add_recording_args

    add_recording_args(p)  # --save, --connect, --serve, --microscope-hz


def _add_workers(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--workers",
        type=positive_int,
        default=os.cpu_count() or 1,
        help="trials run at once in worker processes (default: the number of cores; "
        "1 with recording flags); the results do not depend on it",
    )


def scheduler_address(text: str) -> str:
    """--scheduler: a non-empty address ('' would silently start a local cluster)."""
    from .study.executors import check_scheduler

    try:
        return check_scheduler(text)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--scheduler ")) from None


def _add_executor_args(p: argparse.ArgumentParser) -> None:
    """--workers, --executor, --scheduler of sweep and robustness."""
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="worker processes (default: the number of cores; at most one per case); "
        "not with --executor serial, nor with --scheduler, whose cluster has its own workers",
    )
    p.add_argument(
        "--executor",
        choices=("process", "dask", "serial"),
        default="process",
        help="a process pool (default), a Dask cluster (--scheduler, else a local one) or this process",
    )
    p.add_argument(
        "--scheduler",
        type=scheduler_address,
        default=None,
        metavar="ADDRESS",
        help="with --executor dask: the scheduler, e.g. tcp://10.0.0.5:8786 (one case per worker thread; "
        "exit code 3 if it goes away: the finished cases are kept, --resume runs the rest)",
    )


def _add_trial_args(p: argparse.ArgumentParser, controllers: bool = False) -> None:
    """Flags shared by the commands that run the paper's experiments."""
    p.add_argument("--trials", type=positive_int, default=None, help="default: the experiment's (paper: 5)")
    _add_cap(p, "--max-trials", MAX_TRIALS, "trials per experiment")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--out", type=_path, default=Path("runs"))
    _add_controller(p, several=controllers)
    _add_twin(p)
    _add_max_time(p)
    _add_recording(p)


def _build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="stage-twin",
        description="MuJoCo digital twin of the Park & Desai (2016) underactuated XY-theta stage. "
        "Exit codes: 0 all converged, 1 some did not, 2 bad input, 3 the cluster went away "
        "(sweep, robustness: finished cases kept, --resume finishes), 130 interrupted.",
    )
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of an error that is otherwise reported in one line",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    mv = sub.add_parser("move", help="one closed-loop move on the twin (from home or --start)")
    mv.add_argument(
        "--target",
        nargs=3,
        action=Once,
        type=finite_number,
        required=True,
        metavar=("X_UM", "Y_UM", "THETA_DEG"),
        help="target pose of O in um, um, deg",
    )
    mv.add_argument(
        "--start",
        nargs=3,
        action=Once,
        type=finite_number,
        default=None,
        metavar=("X_UM", "Y_UM", "THETA_DEG"),
        help="start pose of O in um, um, deg (default: home, 0 0 0); the twin starts there at rest",
    )
    mv.add_argument("--seed", type=seed_int, default=0)
    _add_controller(mv)
    _add_twin(mv)
    _add_max_time(mv)
    mv.add_argument("--json", action="store_true", help="print one JSON object")
    _add_recording(mv)
    mcs_cli.add_plant_arg(mv)

    ex = sub.add_parser("experiment", help="one of the paper's experiments (Table II) on the twin")
    ex.add_argument("name", choices=experiment_names())
    _add_trial_args(ex)
    _add_workers(ex)
    mcs_cli.add_plant_arg(ex)

    rp = sub.add_parser("reproduce", help="reproduce a table or figure of the paper (or all of them)")
    what = rp.add_subparsers(dest="what", required=True, parser_class=OneLineParser)

    def add_strict(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--strict",
            action="store_true",
            help="exit 1 when a trial or run did not converge (default: 0 once it ran)",
        )

    t2 = what.add_parser(
        "table2", help="Table II: Exp 1-3 on the twin with every controller, beside the paper's rows"
    )
    _add_trial_args(t2, controllers=True)
    _add_workers(t2)
    add_strict(t2)
    f7 = what.add_parser(
        "fig7", help="Fig. 7: kinematic simulation to [1 mm, 2 mm, 1 deg], the slope a, with every controller"
    )
    f7.add_argument("--out", type=_path, default=Path("runs"))
    _add_controller(f7, model=False, several=True)
    add_strict(f7)
    for name, text in FIGURES.items():
        what.add_parser(name, help=text).add_argument("--out", type=_path, default=Path("runs"))
    for name, text in RUN_FIGURES.items():
        p = what.add_parser(name, help=f"{text} (reads <out>/table2, runs it first if missing)")
        p.add_argument("--out", type=_path, default=Path("runs"))
        _add_workers(p)
    al = what.add_parser("all", help="every figure and table above into --out, one line each")
    al.add_argument("--out", type=_path, default=Path("runs") / "paper")
    al.add_argument(
        "--trials", type=positive_int, default=None, help="Table II trials (default: the paper's 5)"
    )
    _add_cap(al, "--max-trials", MAX_TRIALS, "trials per experiment")
    al.add_argument("--seed", type=seed_int, default=0)
    _add_workers(al)
    add_strict(al)

    sw = sub.add_parser("sweep", help="parameter sweep from a TOML file or of one experiment; resumable")
    sw.add_argument(
        "what",
        metavar="CONFIG.toml|EXPERIMENT",
        help=f"a sweep TOML (experiments/sweep_*.toml) or one of {', '.join(experiment_names())}",
    )
    sw.add_argument(
        "--param",
        action="append",
        default=None,
        metavar="GROUP.FIELD=V1,V2,...",
        help="with an EXPERIMENT: e.g. friction.stage_base_mu=0.05,0.15,0.5 (repeat for a grid)",
    )
    sw.add_argument(
        "--trials", type=positive_int, default=None, help="with an EXPERIMENT: trials per point (default 1)"
    )
    sw.add_argument("--seed", type=seed_int, default=None, help="with an EXPERIMENT (default 0)")
    sw.add_argument(
        "--max-time",
        type=max_time_s,
        default=None,
        help=f"with an EXPERIMENT: simulated-time limit [s] (default {MoveConfig.max_time:g})",
    )
    sw.add_argument(
        "--controller",
        choices=registry.names(),
        default=None,
        help=f"with an EXPERIMENT (default {MoveConfig.controller})",
    )
    sw.add_argument("--out", type=_path, default=None, help="results folder (default runs/sweep/<name>)")
    _add_cap(sw, "--max-cases", MAX_CASES, "cases")
    _add_executor_args(sw)
    sw.add_argument("--resume", action="store_true", help="finish the sweep already in --out")
    sw.add_argument("--no-maps", action="store_true", help="do not draw the robustness maps at the end")

    _add_robustness_parser(sub)

    sp = sub.add_parser("sweep-plot", help="robustness maps (heat maps) of a finished or partial sweep")
    sp.add_argument("folder", type=_path, help="a sweep's --out folder")

    _add_tour_parser(sub)
    mcs_cli.add_serve_parser(sub, _add_twin, seed_type=seed_int, path_type=_path)

    mm = sub.add_parser("mismatch", help="twin theta_dot vs the paper and physical models")
    mm.add_argument(
        "--out",
        type=_path,
        default=Path("runs") / "mismatch",
        help="directory for mismatch.csv and mismatch.md",
    )
    return parser


def _twin_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """--param GROUP.FIELD=V flags as {name: value}; each name once."""
    from .params import parse_override

    out: dict[str, Any] = {}
    for text in getattr(args, "param", None) or []:
        name, sep, value = text.partition("=")
        name = name.strip()
        if not sep or not name or not value.strip():
            raise UsageError(f"--param {text!r} must look like group.field=value")
        if name in out:
            raise UsageError(f"--param {name} is given twice")
        out[name] = parse_override(name, value)
    return out


def _controller_options(args: argparse.Namespace) -> dict[str, Any]:
    """MoveConfig fields from --controller, --line, --model, --profile and --param;
    refuses a flag the chosen controller would ignore."""
    from .study.experiments import twin_params

    options: dict[str, Any] = {"controller": args.controller}
    if getattr(args, "plant", None):
        options["plant"] = args.plant  # mcs://HOST:PORT
    if hasattr(args, "profile"):
        options["twin"] = twin_params(args.profile, _twin_overrides(args))
    if getattr(args, "line", None) is not None:
        if args.controller != "sliding_mode":
            raise UsageError(f"--line applies to --controller sliding_mode, not {args.controller}")
        options["controller_config"] = SlidingModeConfig(line=args.line)
    if getattr(args, "model", None) is not None:
        options["model"] = args.model
    return options


def _describe(options: dict[str, Any]) -> str:
    """'sliding_mode (contour line)' or 'shooting', for progress lines."""
    name = options["controller"]
    config = options.get("controller_config") or registry.entry(name).config_type()
    line = getattr(config, "line", None)
    return f"{name} ({line} line)" if line else name


def _print_move(result: Any, as_json: bool) -> None:
    s = result.summary()
    if as_json:
        print(json.dumps(jsonable(s), allow_nan=False))
        return
    fmt = lambda p: f"[{p[0]:.3f} um, {p[1]:.3f} um, {p[2]:.5f} deg]"
    print(f"target   {fmt(s['target'])}")
    print(f"true     {fmt(s['true'])}")
    print(f"measured {fmt(s['measured'])}")
    print(
        f"{'converged' if s['converged'] else 'NOT converged'}: {s['reason']}; "
        f"settled at {s['settle_time_s']:.2f} s of {s['sim_time_s']:.2f} s simulated "
        f"({s['wall_time_s']:.1f} s wall)"
    )


def _start_pose(args: argparse.Namespace) -> Pose:
    """--start (default home), refused like a target when outside the mechanism's reach."""
    from .geometry import check_reachable

    if args.start is None:
        return MoveConfig.start
    start = Pose.from_user(*args.start)
    check_reachable(start, margin=MoveConfig.limit_margin, what="--start")
    return start


def _cmd_move(args: argparse.Namespace) -> int:
    from .loop import run_move
    from .report.recording_args import check_recording_args, recorder_from_args

    options = _controller_options(args)
    check_recording_args(args, [("move", None)])
    config = MoveConfig(
        target=Pose.from_user(*args.target), start=_start_pose(args), max_time=args.max_time, **options
    ).validate()
    from .report.recorder import RecordingIncomplete

    rec = recorder_from_args(args, "move")
    result = None
    try:
        with rec if rec is not None else contextlib.nullcontext():  # closes the recording on error
            result = run_move(config, seed=args.seed, recorder=rec)
    except RecordingIncomplete:
        if result is not None:
            _print_move(result, args.json)  # the move ran: its result, then the recording's failure
        raise
    _print_move(result, args.json)
    return 0 if result.converged else 1


def _prepare(
    names: Sequence[str],
    args: argparse.Namespace,
    out_root: Path,
    several_runs: bool = False,
    prefix: str = "",
) -> list[ResultsWriter]:
    """Before any trial: load the experiments, check the recording flags and
    every ``--save`` file, check ``out_root`` and create one results folder per
    experiment (``ResultsWriter``). Returns the writers. ``prefix``: of the
    recordings' run names (the controller, when a command runs several)."""
    from .report.recording_args import check_recording_args
    from .study.experiments import load_experiment

    specs = [load_experiment(name) for name in names]
    _controller_options(args)  # refuses a flag the controller would ignore, before any folder is made
    planned = [args.trials or spec.trials for spec in specs]
    cap = getattr(args, "max_trials", MAX_TRIALS)
    if max(planned) > cap:
        raise UsageError(
            f"--trials {max(planned)} is more than the cap of {cap} trials per experiment "
            "(--max-trials N raises it)"
        )
    check_recording_args(args, [(prefix + spec.name, n) for spec, n in zip(specs, planned)], several_runs)
    check_output_dir(out_root, "--out")
    extra = {"seed": args.seed}  # the run's --seed: trial i's seed is the i-th child of it
    return [ResultsWriter(out_root / spec.name, spec, n, extra) for spec, n in zip(specs, planned)]


def _announce(writer: ResultsWriter, options: dict[str, Any]) -> None:
    spec = writer.spec
    print(
        f"{spec.title}: {writer.planned} trial(s), controller {_describe(options)}, model "
        f"'{options.get('model', spec.model)}', results in {writer.out_dir}/",
        flush=True,
    )


def _trial_progress(writer: ResultsWriter, label: str = "") -> Callable[[Any], None]:
    """Writes each result into ``writer`` (all four files, atomically) and prints
    one line for it (``label`` in front, when experiments run side by side)."""

    def progress(r: Any) -> None:
        writer.add(r)  # all four files rewritten (atomically) before the next result is taken
        s = r.summary()
        e = s["error_true"]
        print(
            f"  {label}seed {r.seed}: {'converged' if r.converged else 'NOT converged'} ({r.reason}); "
            f"true error [{e[0]:+.3f} um, {e[1]:+.3f} um, {e[2]:+.5f} deg], "
            f"settled {s['settle_time_s']:.2f} s, {s['wall_time_s']:.1f} s wall",
            flush=True,
        )

    return progress


def _run_named(
    writer: ResultsWriter, args: argparse.Namespace, several_runs: bool = False, prefix: str = ""
) -> dict:
    """Run the trials of ``writer.spec``; each trial's result is written as it finishes
    (in trial order, also with ``--workers``)."""
    from .report.recording_args import TrialRecorders
    from .study.experiments import run_experiment

    spec = writer.spec
    options = _controller_options(args)
    _announce(writer, options)
    recording = _recording(args)
    try:
        # One .rrd per trial, each closed (with the exception logged) if a trial raises.
        with TrialRecorders(args, prefix + spec.name, several_runs) as recorders:
            run_experiment(
                spec,
                trials=writer.planned,
                seed=args.seed,
                max_time=args.max_time,
                recorder_factory=recorders if recording else None,
                progress=_trial_progress(writer),
                workers=1 if recording or "plant" in options else getattr(args, "workers", 1),
                **options,
            )
    except KeyboardInterrupt:
        raise Interrupted(writer.where()) from None
    if writer.summary is None:  # pragma: no cover - run_experiment runs >= 1 trial
        raise UsageError(f"{spec.name}: no trial ran")
    return writer.summary


def _recording(args: argparse.Namespace) -> bool:
    return getattr(args, "save", None) is not None or bool(getattr(args, "connect", None)) or args.serve


def _run_side_by_side(
    runs: list[tuple[argparse.Namespace, list[ResultsWriter]]], workers: int, table: Callable[[], None]
) -> list[dict[str, Any]]:
    """The trials of every experiment of ``runs`` (per controller: its flags and
    writers) in one pool of ``workers`` processes: the results and files are
    those of running them one experiment after another (``run_batches``).
    ``table`` is called whenever an experiment has all its trials."""
    from .study.experiments import Batch, run_batches, trial_config, trial_seeds

    batches, writers = [], []
    for one, ws in runs:
        options = _controller_options(one)
        for w in ws:
            _announce(w, options)
            write = _trial_progress(w, f"{w.spec.name} {one.controller}: ")

            def progress(r: Any, w: ResultsWriter = w, write: Callable[[Any], None] = write) -> None:
                write(r)
                if w.summary is not None and w.summary["trials"] == w.planned:
                    table()

            config = trial_config(w.spec, max_time=one.max_time, **options)
            batches.append(Batch(config, trial_seeds(one.seed, w.planned), progress))
            writers.append(w)
    try:
        run_batches(batches, workers)
    except KeyboardInterrupt:
        kept = [w.where() for w in writers if w.summary is not None]
        raise Interrupted("; ".join(kept) or "no trial finished") from None
    return [w.summary for w in writers if w.summary is not None]


def _cmd_experiment(args: argparse.Namespace) -> int:
    from .study.experiments import format_table2

    (writer,) = _prepare([args.name], args, args.out)
    summary = _run_named(writer, args)
    print(format_table2([summary]))
    return 0 if summary["converged"] == summary["trials"] else 1


FIGURES = {
    "fig4": "Fig. 4: the centre of rotation (the paper's A and the twin's T)",
    "fig6": "Fig. 6: J_c contours at 0 and 10 deg, both models",
    "fig8": "Fig. 8: the fiber-optic calibration, the twin's lookup table and ADC resolution",
    "workspace": "the reachable x-y region at 0, +-5, +-10 deg and the angular range",
    "controllability": "Lie-bracket ranks over the workspace and the first integral along a twin run",
    "mismatch": "thetadot of the twin against the paper's and the physical model, as maps",
    "spirals": "the thetadot = 0 paths as logarithmic spirals, with the paper's sliding line",
}
"""Figures that need no closed-loop run (``reproduce NAME``)."""

RUN_FIGURES = {
    "fig10": "Fig. 10: microscope images at the start and end of Exp 1-3",
    "fig11": "Fig. 11: the trace of the tissue core in the image during Exp 1-3",
    "fig12": "Fig. 12: tracking errors and inputs against time during Exp 1-3",
}
"""Figures drawn from Table II's runs (``<out>/table2/<controller>/<exp>``)."""


def _controllers(args: argparse.Namespace) -> list[str]:
    """The --controller list (default: every registered controller)."""
    return list(dict.fromkeys(args.controller)) if args.controller else list(registry.names())


def _ran(converged: bool, args: argparse.Namespace) -> int:
    """Exit code of a reproduction: 0 once it ran, 1 with --strict if something did not converge."""
    return 1 if getattr(args, "strict", False) and not converged else 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    if args.what == "table2":
        summaries = _reproduce_table2(args, args.out / "table2")
        return _ran(all(s["converged"] == s["trials"] for s in summaries), args)
    if args.what == "fig7":
        return _ran(all(r.converged for r in _reproduce_fig7(args, args.out / "fig7")), args)
    if args.what == "all":
        return _reproduce_all(args)
    print(_reproduce_figure(args.what, args.out, args))
    return 0


def _reproduce_fig7(args: argparse.Namespace, out: Path) -> list[Any]:
    from .report import figures
    from .study.experiments import run_fig7

    stems = {n: "fig7" if n == MoveConfig.controller else f"fig7_{n}" for n in _controllers(args)}
    options_of = {  # every controller's flags before the first run
        name: _controller_options(argparse.Namespace(**{**vars(args), "controller": name}))
        for name in _controllers(args)
    }
    check_output_dir(out.parent, "--out")
    check_output_dir(
        out,
        "--out",
        allow_symlink=False,
        targets=[f"{s}.{ext}" for s in stems.values() for ext in ("png", "json")],
    )
    results = []
    for name, options in options_of.items():
        spec, result = run_fig7(**options)
        s = result.summary()
        e = s["error_true"]
        slope = ""
        if "slope_a" in s:
            slope = f"slope a = {s['slope_a']:.4f} (paper {spec.paper.get('paper_slope')}), "
        paths = figures.write_fig7(result, out, stem=stems[name])
        print(
            f"fig7 {name}: {slope}final error [{e[0]:+.4f} um, {e[1]:+.4f} um, {e[2]:+.6f} deg], "
            f"{s['outcome']}; {paths[0]}",
            flush=True,
        )
        results.append(result)
    return results


def _reproduce_table2(args: argparse.Namespace, out: Path) -> list[dict[str, Any]]:
    """Exp 1-3 with each controller into ``out/<controller>/<exp>``, the table in ``out/table2.txt``."""
    from .report.recording_args import check_recording_args
    from .study.experiments import format_table2, load_experiment

    several = len(_controllers(args)) > 1
    plans = []
    for name in _controllers(args):  # flags and recordings first, then the folders, then the trials
        one = argparse.Namespace(**{**vars(args), "controller": name})
        prefix = f"{name}_" if several else ""
        _controller_options(one)
        check_recording_args(
            one, [(prefix + e, args.trials or load_experiment(e).trials) for e in TABLE2], True
        )
        plans.append((name, one, prefix))
    check_output_dir(args.out, "--out")
    runs = [
        (one, prefix, _prepare(TABLE2, one, out / name, several_runs=True, prefix=prefix))
        for name, one, prefix in plans
    ]
    table_path = check_writable_target(out / "table2.txt", "--out file")
    summaries: list[dict[str, Any]] = []
    if args.workers > 1 and not _recording(args):
        written = [w for _, _, ws in runs for w in ws]

        def table() -> None:  # every experiment that has all its trials, in the serial order
            done = [w.summary for w in written if w.summary and w.summary["trials"] == w.planned]
            atomic_write(table_path, format_table2(done) + "\n", "--out file")

        summaries = _run_side_by_side([(one, ws) for one, _, ws in runs], args.workers, table)
        runs = []
    for one, prefix, writers in runs:
        for writer in writers:
            try:
                summaries.append(_run_named(writer, one, several_runs=True, prefix=prefix))
            except Interrupted as exc:
                done = ", ".join(f"{s['experiment']} {s['controller']}" for s in summaries)
                before = f"complete: {done}, in {table_path}; " if summaries else ""
                raise Interrupted(f"{before}{exc}") from None
            # Rewrite the table after each experiment: nothing already run is lost.
            atomic_write(table_path, format_table2(summaries) + "\n", "--out file")
    print()
    print(format_table2(summaries))
    print(f"\nwritten: {table_path}")
    return summaries


def _paper_runs() -> dict[str, Any]:
    """The trial flags of the runs ``reproduce all`` and the run figures make: every
    controller with its defaults, the nominal twin, no recording."""
    return {
        "controller": None,
        "line": None,
        "model": None,
        "max_time": MoveConfig.max_time,
        "save": None,
        "connect": None,
        "serve": False,
        "microscope_hz": None,
        "profile": "nominal",
        "param": None,
    }


def _table2_runs(args: argparse.Namespace, out: Path) -> dict[str, list[Path]]:
    """Result folders of Table II per controller, running what is missing."""
    folders = {c: [out / "table2" / c / e for e in TABLE2] for c in registry.names()}
    if not all((f / "paths.parquet").is_file() for fs in folders.values() for f in fs):
        print(f"no Table II runs in {out / 'table2'}: running them first", flush=True)
        defaults = {"trials": None, "seed": 0}
        _reproduce_table2(argparse.Namespace(**{**defaults, **vars(args), **_paper_runs()}), out / "table2")
    return folders


def _reproduce_figure(name: str, out: Path, args: argparse.Namespace) -> str:
    """Draw figure ``name`` into ``out/name``; one line: its file and its number."""
    from .report import figures
    from .report import paper_figures as pf
    from .study import paper

    check_output_dir(out, "--out")
    where = check_output_dir(out / name, "--out", allow_symlink=False, targets=[f"{name}.png"])
    if name in ("fig4", "fig6"):
        png = {"fig4": figures.draw_fig4, "fig6": figures.draw_fig6}[name](where)[0]
        return f"{name}: {png}"
    if name in RUN_FIGURES:
        # Trial 0 of each experiment and controller: one trace each keeps the pictures readable.
        firsts = {
            c: [paper.load_runs(f, label=c)[0] for f in fs] for c, fs in _table2_runs(args, out).items()
        }
        if name == "fig10":
            result = pf.write_fig10(paper.microscope_frames([r for rs in firsts.values() for r in rs]), where)
        elif name == "fig11":
            result = pf.write_fig11(paper.core_traces([r for rs in firsts.values() for r in rs]), where)
        else:  # one figure per experiment, the controllers side by side (the paper's Fig. 12 layout)
            outputs = [
                pf.write_fig12(
                    paper.error_traces(*(rs[k] for rs in firsts.values()), labels=list(firsts)), where / exp
                )
                for k, exp in enumerate(TABLE2)
            ]
            result = outputs[0]
            return f"{name}: {', '.join(str(o.png) for o in outputs)}; {result.headline}"
    else:
        compute: dict[str, Callable[[], Any]] = {
            "fig8": paper.fiber_calibration_data,
            "workspace": paper.workspace_data,
            "controllability": paper.controllability_data,
            "mismatch": paper.mismatch_map_data,
            "spirals": paper.spiral_data,
        }
        write: Any = pf.FIGURE_WRITERS[name]
        result = write(compute[name](), where)
    return f"{name}: {result.png}; {result.headline}"


def _reproduce_all(args: argparse.Namespace) -> int:
    """Table II (every controller), Fig. 7 (every controller), then every figure."""
    full = argparse.Namespace(**{**vars(args), **_paper_runs()})
    check_output_dir(args.out, "--out", targets=["reproduce_all.txt"])  # every folder before Table II
    for name in ["fig7", *FIGURES, *RUN_FIGURES]:
        check_output_dir(args.out / name, "--out", allow_symlink=False, targets=[f"{name}.png"])
    summaries = _reproduce_table2(full, args.out / "table2")
    fig7 = _reproduce_fig7(full, args.out / "fig7")
    lines = [
        f"table2: {args.out / 'table2' / 'table2.txt'}; "
        + ", ".join(f"{s['experiment']} {s['controller']} {s['converged']}/{s['trials']}" for s in summaries)
    ]
    for name in [*FIGURES, *RUN_FIGURES]:
        lines.append(_reproduce_figure(name, args.out, full))
        print(lines[-1], flush=True)
    atomic_write(args.out / "reproduce_all.txt", "\n".join(lines) + "\n", "--out file")
    print(f"\nwritten: {args.out / 'reproduce_all.txt'}")
    ok = all(s["converged"] == s["trials"] for s in summaries) and all(r.converged for r in fig7)
    return _ran(ok, args)


def _sweep_spec(args: argparse.Namespace) -> Any:
    from .study.sweep import load_sweep_spec, parse_param, spec_from_grid

    if args.what.endswith(".toml"):
        given = [
            f for f in ("param", "trials", "seed", "max_time", "controller") if getattr(args, f) is not None
        ]
        if given:
            flag = "--" + given[0].replace("_", "-")
            raise UsageError(f"{flag} goes with an EXPERIMENT; a sweep TOML sets it itself")
        return load_sweep_spec(Path(args.what), args.max_cases)
    if args.what not in experiment_names():
        raise UsageError(f"sweep {args.what!r}: give a .toml file or one of {', '.join(experiment_names())}")
    params = [parse_param(p) for p in args.param or []]
    names = [n for n, _ in params]
    if len(set(names)) < len(names):
        raise UsageError(f"--param {next(n for n in names if names.count(n) > 1)} is given twice")
    return spec_from_grid(
        args.what,
        dict(params),
        trials=args.trials or 1,
        seed=args.seed or 0,
        max_time=args.max_time if args.max_time is not None else MoveConfig.max_time,
        controller=args.controller or MoveConfig.controller,
        max_cases=args.max_cases,
    )


def _import_matplotlib_meanwhile() -> None:
    """Import matplotlib for the maps (~0.4 s) on a thread while this one goes on;
    a failure shows when the maps are drawn."""
    import threading

    from .report.figures import _pyplot

    def load() -> None:
        with contextlib.suppress(Exception):
            _pyplot()

    threading.Thread(target=load, name="import matplotlib", daemon=True).start()  # an exit does not wait


def _check_executor_args(args: argparse.Namespace) -> None:
    """--workers, --executor and --scheduler of sweep and robustness: the flags that go together."""
    if args.scheduler and args.executor != "dask":
        raise UsageError("--scheduler goes with --executor dask")
    if args.scheduler and args.workers is not None:
        raise UsageError(
            "--workers does not go with --scheduler: the cluster runs on the workers started on it"
        )
    if args.executor == "serial" and args.workers is not None:
        raise UsageError("--workers goes with --executor process or dask (serial runs one case at a time)")


class _EndsItsLine:
    """The progress bar's stream: on leaving its ``with``, ends the line the bar left
    open (tqdm's close writes no line end for a bar that ``reset`` or ``set_postfix``
    drew before its ``delay``), so that the next message starts a line of its own."""

    def __init__(self, stream: Any) -> None:
        self.stream, self.open = stream, False

    def write(self, text: str) -> int:
        if text:
            self.open = not text.endswith("\n")
        return self.stream.write(text)

    def __getattr__(self, name: str) -> Any:  # flush, fileno, encoding, isatty
        return getattr(self.stream, name)

    def __enter__(self) -> _EndsItsLine:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.open:
            self.write("\n")
            self.stream.flush()


def _run_cases(args: argparse.Namespace, spec: Any, out: Path, label: str, n: int, **kw: Any) -> Any:
    """Run the cases of ``spec`` (a sweep, or a suite with its ``cases`` and ``run``)
    on --executor with a progress bar; returns the ``SweepReport``, or None when
    the executor lost cases (printed in one line: exit code 3)."""
    from tqdm import tqdm

    from .study.executors import open_executor
    from .study.sweep import ExecutorLost, run_sweep

    if args.executor == "process":
        from .study.experiments import start_worker_server

        start_worker_server()  # the workers' imports go on beside this process's
    failed = 0
    bars: list[Any] = []  # the progress bar, once the executor is there (a refusal is one line)
    stream = _EndsItsLine(sys.stderr)

    def say(text: str) -> None:
        if bars:
            bars[0].write(text, file=stream)
        else:
            print(text, file=sys.stderr, flush=True)

    with open_executor(args.executor, n, args.workers, args.scheduler, warn=say) as runner:
        print(f"{label}: {n} case(s) on {runner.where}, results in {out}/", flush=True)
        for w in runner.warnings:
            say(w)
        bar = tqdm(total=None, desc="cases", unit="case", file=stream, dynamic_ncols=True, delay=0.5)
        bars.append(bar)

        def on_start(todo: int, on_disk: int) -> None:
            bar.reset(total=todo)  # what is left to run, not what is on disk already
            if on_disk:
                say(f"{on_disk} case(s) already on disk, {todo} to run")

        def progress(row: dict[str, Any]) -> None:
            nonlocal failed
            failed += not row["converged"]
            bar.set_postfix(failed=failed)
            bar.update(1)

        try:
            with stream, bar:
                return run_sweep(
                    spec,
                    out,
                    executor=runner.executor,
                    workers=runner.workers,
                    resume=args.resume,
                    progress=progress,
                    slots=runner.slots,
                    poll=runner.poll,
                    on_start=on_start,
                    **kw,
                )
        except KeyboardInterrupt:  # before the cases were handed out (a resume checking its parts)
            kept = len(list(out.glob("part-*.parquet")))
            raise Interrupted(
                f"{kept} of {n} case(s) on disk in {out}/ (run again with --resume to finish)"
            ) from None
        except ExecutorLost as exc:
            bar.close()
            where = (
                f"the Dask scheduler {args.scheduler}" if args.scheduler else f"the {args.executor} executor"
            )
            print(
                f"stage-twin: error: {where} went away ({exc}); {exc.ran} case(s) finished in this run, "
                f"every finished case kept in {out}/ (run again with --resume to finish)",
                file=sys.stderr,
            )
            return None


def _cases_exit(report: Any, rows: list[dict[str, Any]], out: Path) -> int:
    """Exit code of a sweep or suite that ran: 130 after a Ctrl-C (saying what it
    kept), else 0 when every case on disk converged and 1 when some did not."""
    if report.interrupted:
        print(
            f"stage-twin: interrupted; {report.ran} finished case(s) kept in {out}/ "
            "(run again with --resume to finish)",
            file=sys.stderr,
        )
        return 130
    return 0 if all(r["converged"] for r in rows) else 1


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .study.executors import EXIT_EXECUTOR_LOST
    from .study.sweep import check_sweep_folder, count_cases, format_rows, load_sweep

    _check_executor_args(args)
    spec = _sweep_spec(args)
    out = args.out or Path("runs") / "sweep" / spec.name
    n = count_cases(spec)  # within --max-cases (checked with the spec)
    check_sweep_folder(out, spec, args.resume)  # before anything is printed or started
    if spec.parameters and not args.no_maps:
        _import_matplotlib_meanwhile()  # while the cases run
    report = _run_cases(args, spec, out, f"sweep {spec.name!r}", n)
    if report is None:
        return EXIT_EXECUTOR_LOST
    rows = load_sweep(out)
    print(f"ran {report.ran} case(s), {report.skipped} already on disk")
    print(format_rows(rows, spec.parameters))
    if spec.parameters and not args.no_maps and rows:
        from .report.maps import draw_maps

        paths = draw_maps(rows, spec.parameters, out, grid=not spec.random)
        print(f"maps: {', '.join(map(str, paths))}")
    return _cases_exit(report, rows, out)


def _cmd_sweep_plot(args: argparse.Namespace) -> int:
    from .report.maps import draw_maps
    from .study.sweep import load_sweep

    meta = args.folder / "sweep.json"
    try:
        found = meta.is_file()
    except OSError as exc:  # a name too long
        raise UsageError(f"{args.folder}: {exc.strerror}") from None
    if not found:
        raise UsageError(f"{args.folder} is not a sweep folder (no sweep.json)")
    from .study.sweep import spec_digest

    try:
        doc = json.loads(meta.read_text(encoding="utf-8"))
        spec = doc["spec"]
        params = [g[0] for g in spec["grid"]] + [r[0] for r in spec["random"]]
        altered = spec_digest(spec) != doc.get("fingerprint")
    except (ValueError, KeyError, TypeError, IndexError, RecursionError, AttributeError):  # bad JSON/UTF-8
        raise UsageError(f"{meta} is not the sweep.json of a sweep (written by stage-twin sweep)") from None
    if altered:
        raise UsageError(
            f"{meta}: its fingerprint does not match its spec (the file was changed): run the sweep "
            "again into a new folder"
        )
    rows = load_sweep(args.folder)
    if not params or not rows:
        raise UsageError(
            f"{args.folder}: {'no swept parameter' if not params else 'no finished case'} to map"
        )
    paths = draw_maps(rows, params, args.folder, grid=not spec["random"])
    print(f"written: {', '.join(map(str, paths))}")
    return 0


def _add_robustness_parser(sub: Any) -> None:
    rb = sub.add_parser(
        "robustness",
        help="the robustness benchmark: a suite of named conditions x runs x every registered "
        "controller, then its leaderboard; resumable",
    )
    rb.add_argument("suite", type=_path, metavar="SUITE.toml", help="a suite (experiments/suite_*.toml)")
    rb.add_argument("--out", type=_path, default=None, help="results folder (default runs/robustness/<name>)")
    _add_executor_args(rb)
    rb.add_argument("--resume", action="store_true", help="finish the suite already in --out")
    _add_cap(rb, "--max-cases", MAX_CASES, "cases")
    rb.add_argument(
        "--condition",
        action="append",
        default=None,
        metavar="NAME",
        help="run only this condition of the suite (repeat for several; --resume runs the rest later)",
    )
    rb.add_argument("--no-maps", action="store_true", help="do not draw the maps at the end")


def _cmd_robustness(args: argparse.Namespace) -> int:
    from .study.executors import EXIT_EXECUTOR_LOST
    from .study.robustness import build_suite_cases, load_suite, run_suite_case, select_conditions
    from .study.sweep import check_sweep_folder, load_sweep

    _check_executor_args(args)
    suite = load_suite(args.suite)
    cases = build_suite_cases(suite, select_conditions(suite, args.condition))
    if len(cases) > args.max_cases:
        raise UsageError(
            f"suite {suite.name!r}: {len(cases)} cases exceed --max-cases {args.max_cases} "
            "(raise --max-cases, or run some conditions with --condition)"
        )
    out = args.out or Path("runs") / "robustness" / suite.name
    check_sweep_folder(out, suite, args.resume)  # before anything is printed or started
    if not args.no_maps:
        _import_matplotlib_meanwhile()  # while the cases run
    label = (
        f"robustness {suite.name!r} ({len(suite.controllers)} controller(s): {', '.join(suite.controllers)})"
    )
    report = _run_cases(args, suite, out, label, len(cases), cases=cases, run=run_suite_case)
    if report is None:
        return EXIT_EXECUTOR_LOST
    rows = load_sweep(out)
    print(f"ran {report.ran} case(s), {report.skipped} already on disk")
    if rows:
        print(_suite_report(rows, out, suite.name, maps=not args.no_maps))
    return _cases_exit(report, rows, out)


def _suite_report(rows: list[dict[str, Any]], out: Path, title: str, maps: bool = True) -> str:
    """Write the leaderboard (and maps) of ``rows`` into ``out``; the text to print."""
    from .report.leaderboard import condition_map, format_leaderboard, leaderboard, write_leaderboard

    paths = list(write_leaderboard(rows, out, title).values())
    if maps:
        from .report.maps import draw_maps

        paths.append(condition_map(rows, out / "map_conditions.png"))
        for cond in dict.fromkeys(r["condition"] for r in rows):
            sel = [r for r in rows if r["condition"] == cond]
            params = [k for k in sel[0] if "." in k]  # the swept group.field columns
            if params:
                paths += draw_maps(sel, params, out, prefix=f"map_{cond}_")
    return f"{format_leaderboard(leaderboard(rows))}\nwritten: {', '.join(map(str, paths))}"


def _add_tour_parser(sub: Any) -> None:
    to = sub.add_parser("tour", help="visit the cores of a tissue microarray one after the other on one twin")
    to.add_argument("config", type=_path, metavar="CONFIG.toml", help="a tour (experiments/tour_tma.toml)")
    to.add_argument("--out", type=_path, default=None, help="results folder (default runs/<tour name>)")
    _add_recording(to)
    mcs_cli.add_plant_arg(to)


def _cmd_tour(args: argparse.Namespace) -> int:
    from .report.recording_args import check_recording_args, recorder_from_args
    from .study.tour import ROI, TOUR_FILES, format_tour, load_tour, run_tour, write_tour

    spec = load_tour(args.config)
    if args.plant:  # mcs://HOST:PORT instead of the tour's own plant
        spec = dataclasses.replace(spec, plant=args.plant)
    out = args.out or Path("runs") / spec.name
    check_recording_args(args, [(spec.name, None)])  # flags and folders before the first move
    check_output_dir(out, "--out", targets=TOUR_FILES.values())
    rec = recorder_from_args(args, spec.name, microscope_roi=ROI)
    print(f"{spec.title}: controller {spec.controller}, plant {spec.plant}, results in {out}/", flush=True)

    def progress(c: Any) -> None:
        e, i = c.true_error, c.image_error
        print(
            f"  {c.visit}. {c.core}: {c.outcome}; true error [{e[0]:+.3f} um, {e[1]:+.3f} um, "
            f"{e[2]:+.5f} deg], image [{i[0]:+.3f} um, {i[1]:+.3f} um, {i[2]:+.5f} deg], "
            f"{c.time:.1f} s ({c.wall_time:.0f} s wall)",
            flush=True,
        )

    with rec if rec is not None else contextlib.nullcontext():  # closes the recording on error
        result = run_tour(spec, recorder=rec, progress=progress)
    paths = write_tour(result, out)
    print(format_tour(result))
    print(f"written: {', '.join(str(v) for v in paths.values())}")
    return 0 if result.complete else 1


def _cmd_mismatch(args: argparse.Namespace) -> int:
    from .study.mismatch import REPORT_FILES, format_text, mismatch_table, write_report

    check_output_dir(args.out, "--out", targets=REPORT_FILES)

    rows = mismatch_table()
    print(format_text(rows))
    csv_path, md_path = write_report(rows, args.out)
    print(f"\nwritten: {csv_path}, {md_path}")
    return 0


class StdoutError(UsageError):
    """Standard output cannot be written (a reader that closed it early, ``| head -1``;
    a full device, ``> /dev/full``): one line on stderr, exit code 2."""


class _GuardedStdout:
    """``sys.stdout`` whose first failed write or flush raises ``StdoutError``
    (later ones are dropped: the command is already ending on it)."""

    def __init__(self, stream: Any):
        self._stream = stream
        self.failed: StdoutError | None = None

    def _guard(self, call: Callable[[], Any]) -> Any:
        if self.failed is not None:
            return None
        try:
            return call()
        except OSError as exc:
            why = "the reader closed it early" if isinstance(exc, BrokenPipeError) else exc.strerror
            self.failed = StdoutError(
                f"cannot write to standard output ({why}); results already written stay"
            )
            raise self.failed from None

    def write(self, text: str) -> Any:
        return self._guard(lambda: self._stream.write(text))

    def flush(self) -> None:
        self._guard(self._stream.flush)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def main(argv: Sequence[str] | None = None) -> int:
    """The command (module doc). Standard output that cannot be written ends it
    in one line and exit code 2 (``StdoutError``), never a traceback."""
    real = sys.stdout
    guarded = _GuardedStdout(real)
    sys.stdout = guarded
    try:
        code = _main(argv)
        sys.stdout.flush()
    except StdoutError as exc:
        print(f"stage-twin: error: {exc}", file=sys.stderr)
        code = 2
    finally:
        sys.stdout = real
    if guarded.failed is not None:
        code = 2
        if real is sys.__stdout__:  # the exit's flush of it would print a traceback
            with contextlib.suppress(OSError, ValueError, AttributeError):
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, real.fileno())  # type: ignore[union-attr]
                os.close(devnull)
    return code


def _main(argv: Sequence[str] | None) -> int:
    parser = _build_parser()
    args = parser.parse_args(argv)
    handlers = {
        "move": _cmd_move,
        "experiment": _cmd_experiment,
        "reproduce": _cmd_reproduce,
        "mismatch": _cmd_mismatch,
        "sweep": _cmd_sweep,
        "sweep-plot": _cmd_sweep_plot,
        "robustness": _cmd_robustness,
        "tour": _cmd_tour,
        "serve-mcs": lambda a: mcs_cli.cmd_serve(a, UsageError),
    }
    try:
        return handlers[args.command](args)
    except (ParameterError, ModelError, UsageError) as exc:
        if args.debug:
            traceback.print_exc()
        print(f"stage-twin: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        if args.debug:
            traceback.print_exc()
        print(f"stage-twin: interrupted: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        if args.debug:
            traceback.print_exc()
        print("stage-twin: interrupted", file=sys.stderr)
        return 130


def run_script(main: Callable[[list[str]], int], argv: list[str]) -> int:
    """A script's ``main(argv)`` (``experiments/*.py``) ended as the command ends its
    subcommands: bad input one line and exit 2, Ctrl-C one line and exit 130."""
    prog = Path(sys.argv[0]).name
    try:
        return main(argv)
    except (ParameterError, ModelError, UsageError) as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line: a newline, an escape or another control
    character in it (in a path or a name the user gave) shown escaped, as Python
    writes it, so it neither breaks the line nor drives the terminal."""
    text = str(exc).strip()
    shown = "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)
    return shown or type(exc).__name__


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
