"""Benchmark: speed of the twin, the closed loop, the planner, parallel runs, memory and recordings.

    python benchmarks/speed.py                     # every section (about 3.5 minutes on two cores)
    python benchmarks/speed.py --quick             # smoke run: short cases, no Table II / sweep timings
    python benchmarks/speed.py --only loop         # one section (or several)
    python benchmarks/speed.py --json speed.json   # also write the figures
    python benchmarks/speed.py --markdown          # also print them as the README's table

Sections (``SECTIONS``), all on the twin's model (``Twin()``: models/stage.xml
with the default ``TwinParams``, timestep 1e-4 s, 100 physics steps per 10 ms
control tick):

* physics: physics steps per second of bare ``mujoco.mj_step(m, d, nstep=100)``
  with a constant ctrl, and of ``mujoco.rollout`` (two trajectories, on the
  calling thread and on a pool of 2 threads with 2 MjData), interleaved
  chunks, medians;
* loop: ``Twin.step`` and the closed loop (``run_move``, Exp 2's target) with
  every registered controller, logging off and with a Rerun recording to a
  temporary .rrd (as ``--save`` makes it), as physics steps per second, their
  ratio to bare ``mj_step`` measured in chunks just before and after each case
  (median of those), real-time factors, and the time spent inside ``mj_step``
  over the wall time of the same runs (the physics' share on the very
  trajectory each case ran: what "the loop at 0.9x of bare MuJoCo" means);
* planner: wall time of one planning round of the shooting controller
  (``plan_moves``, ``benchmarks/planner.py``'s cases);
* tour: wall time and peak memory of planning the order of a tour of an
  n x n tissue microarray (``study.tour.tour_order``: exact Held-Karp up to
  10 cores, PyVRP beyond), each in a fresh process (``TOUR_PLANNER``): the
  growth of its peak resident memory over the process with everything imported
  (0 when planning needs less than the imports did), and the peak of Python's
  own allocations while it plans again (``tracemalloc``);
* memory: peak resident memory of a fresh ``stage-twin move`` per case
  (without and with a recording, default microscope rate and
  ``--microscope-hz 0``), all its processes together (a recording's microscope
  process included), and the recording's size per simulated second;
* parallel: wall time of ``stage-twin reproduce table2 --controller NAME`` with
  ``--workers 1`` and ``--workers 2`` and of ``stage-twin sweep
  benchmarks/sweep_scaling.toml`` (32 short moves) and of a sweep of eight whole moves
  (``SWEEP_MOVES``) with 1 and 2 workers, each a fresh process
  (fresh ``--out`` in a temporary folder), and the parallel efficiency
  serial / (2 x parallel); first the machine's own ceiling for it: the speed
  of each of two bare ``mj_step`` processes stepping at once over one alone;
  for a sweep also what its cases allow (``schedule_bound``);
* gym (extra ``[gym]``): steps per second of the Gymnasium environment
  (``gymnasium.make("stage_twin.gym:StageTwin-v0")`` and the kinematic id; one
  step = one 10 ms control period) driven by a registered controller as its
  policy (``ControllerPolicy``), from ``reset`` to the episode's end, per CPU
  second of the process (robust to a shared machine's load), against
  the closed loop's ticks per second of ``run_move`` on the same twin, target,
  seed and controller, best of 5 interleaved runs (and the medians), and
  their ratio (the target: >= 0.9); also the env alone, replaying the loop's own tip
  velocities (no controller in the step);
* mda (extra ``[mm]``): an MDA of stage positions through pymmcore-plus's
  ``UniMMCore`` on the twin's devices (``stage_twin.mm``): wall time per
  position, the move's own wall time (``MoveResult.wall_time``) and the
  overhead per position (engine, busy polling, the camera's frame), and the
  camera's snap alone.
* mcs: the virtual SmarAct MCS (``benchmarks/mcs_latency.py``): p50 and p99 of
  ``GP`` and ``MPA`` round trips on a realtime ``serve-mcs`` against the 10 ms
  control period, a realtime move through ``--plant mcs://``, and Exp 1
  through a lockstep server beside the same trials in this process.

A benchmark prints numbers; it asserts nothing about speed. The machine may be
shared: compare the ratios measured side by side in one run, and read the
load average printed at the top and bottom.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

# stage_twin first: it sets MUJOCO_GL=egl unless set, which must happen before mujoco is
# imported, or the recordings' microscope images try a window system (and abort without one).
import stage_twin  # noqa: F401

# isort: split
import mujoco
import numpy as np
from mujoco import rollout

from stage_twin.controllers import registry
from stage_twin.geometry import Pose
from stage_twin.kinematics import make_model
from stage_twin.loop import MoveConfig, run_move
from stage_twin.machine import cpu_model
from stage_twin.plant.twin import Twin
from stage_twin.report.recording_args import DEFAULT_MICROSCOPE_HZ, recorder_from_args
from stage_twin.study.experiments import load_experiment, trial_config, trial_seeds

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mcs_latency  # benchmarks/mcs_latency.py, beside this file
import planner  # benchmarks/planner.py, beside this file

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("physics", "loop", "planner", "tour", "memory", "parallel", "gym", "mda", "mcs")
U = (1e-4, 5e-5)
"""The constant tip velocities of the bare cases [m/s] (0.1 and 0.05 mm/s)."""
TARGET = Pose.from_user(100, 100, 10)
"""Target of the closed-loop cases: Exp 2's (all three steps of the paper's controller)."""
TARGET_ARGS = ("100", "100", "10")
TABLE2_DEFAULT = ("shooting",)
"""Controllers whose Table II is timed by default (every one: ``--table2 all``). Two
Table II runs (1 and 2 workers) of one controller fit the five minutes the whole
run should take on two cores: on this machine ``reproduce table2 --workers 1`` took
62 s of CPU with shooting (its 15 trials settle in 43-64 s simulated), 103 s with
sliding_mode (two Exp 1 trials run the whole 120 s) and 99 s with shooting_path."""
SWEEP = ROOT / "benchmarks" / "sweep_scaling.toml"
"""A sweep of many short cases (32 moves of about 1 s each, ``sweep_small.toml``'s
on a 4 x 4 grid): how the sweep scales when no one case decides when it ends."""
SWEEP_MOVES = (
    "exp2",
    "--controller",
    "shooting",
    "--param",
    "friction.stage_base_mu=0.05,0.1,0.15,0.2,0.3,0.5,0.8,1.0",
)
"""A sweep of whole moves (8 cases, Exp 2 with shooting, about 5 s each), as an
overnight sweep's cases are, but few: mu = 0.8 settles in 116 s simulated, twice
the others, and runs alone at the end (``schedule_bound`` 0.90)."""
WARM_UP = 0.6
"""Simulated seconds of the untimed first run of each physics and loop case."""


@dataclass
class Settings:
    """How long each section's cases are (``--quick`` shortens them)."""

    repeats: int = 3
    """Interleaved chunks per case (physics)."""
    loop_repeats: int = 2
    """Interleaved runs of each loop case."""
    plan_repeats: int = 5
    """Timed plans per planner case."""
    physics_seconds: float = 2.0
    """Simulated seconds per physics chunk (and per bare chunk of the loop section)."""
    loop_seconds: float = 8.0
    """Simulated seconds (``max_time``) of each closed-loop move (its first
    seconds: the shooting controller's first planning rounds weigh more than
    in a whole move)."""
    whole_moves: bool = True
    """Also time one whole Table II move per controller (``whole_move_case``)."""
    memory_seconds: float = 5.0
    """Simulated seconds of each ``stage-twin move`` of the memory section."""
    table2: tuple[str, ...] = TABLE2_DEFAULT
    parallel: bool = True


QUICK = Settings(
    repeats=1,
    loop_repeats=1,
    plan_repeats=1,
    physics_seconds=0.3,
    loop_seconds=1.5,
    memory_seconds=1.5,
    whole_moves=False,
    table2=(),
    parallel=False,
)


@dataclass
class Figure:
    """One measured figure, as a line of the report and a row of the JSON and markdown."""

    section: str
    name: str
    value: float
    unit: str
    ratio: float | None = None
    ratio_to: str = ""
    """What ``ratio`` divides by (e.g. "bare mj_step 118,000/s")."""
    real_time: float | None = None
    """Simulated seconds per wall second, where it applies."""
    note: str = ""
    """What else the line says (e.g. CPU time of a process)."""


@dataclass
class Report:
    figures: list[Figure] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    durations: dict[str, float] = field(default_factory=dict)
    """Wall time of each section [s]."""

    def add(self, fig: Figure) -> Figure:
        self.figures.append(fig)
        print(line(fig), flush=True)
        return fig


def fmt(v: float) -> str:
    if not math.isfinite(v):
        return str(v)
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    return f"{v:.3g}"


def ratio_text(fig: Figure) -> str:
    return "" if fig.ratio is None else f"{fig.ratio:.3g} x {fig.ratio_to}"


def rtf_text(fig: Figure) -> str:
    return "" if fig.real_time is None else f"{fig.real_time:.3g} x real time"


def line(fig: Figure) -> str:
    parts = [f"  {fig.name:58s} {fmt(fig.value):>10s} {fig.unit:22s}"]
    for text in (ratio_text(fig), rtf_text(fig)):
        if text:
            parts.append(f"{text:32s}")
    if fig.note:
        parts.append(fig.note)
    return " ".join(parts).rstrip()


# -- the machine ----------------------------------------------------------
def git_state() -> str:
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + (" (with uncommitted changes)" if dirty else "")


def machine() -> dict[str, Any]:
    import rerun

    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="minutes"),
        "nproc": len(os.sched_getaffinity(0)),
        "cpu_count": os.cpu_count(),
        "cpu": cpu_model(),
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "rerun_sdk": rerun.__version__,
        "commit": git_state(),
        "load_average_start": list(os.getloadavg()),
    }


def print_machine(m: dict[str, Any]) -> None:
    print(f"machine: {m['nproc']} cores usable (nproc; {m['cpu_count']} online), {m['cpu']}")
    print(
        f"python {m['python']}, mujoco {m['mujoco']}, numpy {m['numpy']}, rerun-sdk {m['rerun_sdk']}; "
        f"stage-twin commit {m['commit']}; {m['date']}"
    )
    print("load average at start: " + " ".join(f"{v:.2f}" for v in m["load_average_start"]))


# -- physics --------------------------------------------------------------
def bare_rate(twin: Twin, seconds: float) -> float:
    """Physics steps/s of ``mj_step(m, d, nstep=substeps)`` per tick, constant ctrl, from home."""
    twin.reset()
    m, d, n = twin.model, twin.data, twin.params.substeps
    d.ctrl[:] = U
    ticks = max(1, round(seconds / twin.params.control_period))
    t0 = time.perf_counter()
    for _ in range(ticks):
        mujoco.mj_step(m, d, nstep=n)
    return ticks * n / (time.perf_counter() - t0)


def rollout_rate(twin: Twin, seconds: float, *, nthread: int, nbatch: int = 2) -> float:
    """Physics steps/s of ``mujoco.rollout`` of ``nbatch`` trajectories from home with
    the constant ctrl: on the calling thread (``nthread`` 1: ``rollout.rollout``
    with one MjData) or on a pool of ``nthread`` threads with as many MjData
    (``rollout.Rollout``, made before the clock starts). Outputs preallocated."""
    twin.reset()
    m = twin.model
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m, spec)
    s0 = np.empty(nstate)
    mujoco.mj_getState(m, twin.data, s0, spec)
    nstep = max(1, round(seconds / m.opt.timestep))
    init = np.tile(s0, (nbatch, 1))
    control = np.tile(np.asarray(U, float), (nbatch, nstep, 1))
    state = np.empty((nbatch, nstep, nstate))
    sensordata = np.empty((nbatch, nstep, m.nsensordata))
    datas = [mujoco.MjData(m) for _ in range(nthread)]
    out = dict(nstep=nstep, state=state, sensordata=sensordata)
    if nthread == 1:
        t0 = time.perf_counter()
        rollout.rollout(m, datas[0], init, control, **out)
        wall = time.perf_counter() - t0
    else:
        with rollout.Rollout(nthread=nthread) as pool:
            t0 = time.perf_counter()
            pool.rollout(m, datas, init, control, **out)
            wall = time.perf_counter() - t0
    return nbatch * nstep / wall


def section_physics(s: Settings, rep: Report) -> None:
    twin = Twin()
    dt = twin.model.opt.timestep
    nstep = round(s.physics_seconds / dt)
    print(
        f"\n== physics: Twin().model (dt {dt:g} s, {twin.params.substeps} steps per tick), "
        f"u = {U[0] * 1e3:g}, {U[1] * 1e3:g} mm/s held, from home; {s.repeats} interleaved chunk(s) of "
        f"{s.physics_seconds:g} s simulated per case, median"
    )
    cases: dict[str, Callable[[float], float]] = {
        "bare": partial(bare_rate, twin),
        "rollout1": partial(rollout_rate, twin, nthread=1),
        "rollout2": partial(rollout_rate, twin, nthread=2),
    }
    for fn in cases.values():  # warm-up, not timed
        fn(WARM_UP)
    rates: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(s.repeats):
        for k, fn in cases.items():
            rates[k].append(fn(s.physics_seconds))
    med = {k: statistics.median(v) for k, v in rates.items()}
    bare = med["bare"]
    rep.add(Figure("physics", "bare mj_step(m, d, nstep=100)", bare, "physics steps/s", real_time=bare * dt))
    for k, nthread in (("rollout1", 1), ("rollout2", 2)):
        where = "calling thread, 1 MjData" if nthread == 1 else f"{nthread} threads, {nthread} MjData"
        rep.add(
            Figure(
                "physics",
                f"rollout, 2 x {nstep} steps, {where}",
                med[k],
                "physics steps/s",
                ratio=med[k] / bare,
                ratio_to="bare mj_step",
                real_time=med[k] * dt,
            )
        )
    rep.add(
        Figure(
            "physics",
            "rollout speed-up, 2 threads / 1",
            med["rollout2"] / med["rollout1"],
            "x",
        )
    )


# -- loop -----------------------------------------------------------------
def twin_step_case(twin: Twin, seconds: float) -> tuple[float, float]:
    """(physics steps, wall s) of ``Twin.step`` ticks with the constant u, from home."""
    twin.reset()
    u = np.asarray(U, float)
    ticks = max(1, round(seconds / twin.params.control_period))
    t0 = time.perf_counter()
    for _ in range(ticks):
        twin.step(u)
    return ticks * twin.params.substeps, time.perf_counter() - t0


class PhysicsClock:
    """Time spent inside ``mujoco.mj_step`` by the twin (``stage_twin.plant.twin``
    calls it through its module's ``mujoco``): installed around a case, it
    gives the physics' share of the case's wall time on the very trajectory
    the case ran, which a bare rate measured on another trajectory cannot."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def __enter__(self) -> PhysicsClock:
        import stage_twin.plant.twin as twin_module

        real = mujoco.mj_step

        def mj_step(m: Any, d: Any, nstep: int = 1) -> None:
            t0 = time.perf_counter()
            real(m, d, nstep=nstep)
            self.seconds += time.perf_counter() - t0

        proxy = type("TimedMujoco", (), {"__getattr__": lambda _self, name: getattr(mujoco, name)})()
        proxy.mj_step = mj_step
        self._module, twin_module.mujoco = twin_module, proxy
        return self

    def __exit__(self, *exc: object) -> None:
        self._module.mujoco = mujoco


def move_case(
    controller: str, seconds: float, rrd: Path | None, microscope_hz: float | None = None
) -> tuple[float, float]:
    """(physics steps, wall s) of one ``run_move`` to ``TARGET`` of at most
    ``seconds`` simulated, from building its plant to returning; with ``rrd`` a
    Rerun recording to that file, made as ``--save rrd --microscope-hz HZ``
    makes it, and closed inside the clock."""
    config = MoveConfig(target=TARGET, controller=controller, max_time=seconds, hold_time=0.5)
    t0 = time.perf_counter()
    result = recorded_move(config, 0, rrd, microscope_hz)
    return round(result.sim_time / config.twin.timestep), time.perf_counter() - t0


def recorded_move(config: MoveConfig, seed: int, rrd: Path | None, microscope_hz: float | None) -> Any:
    """``run_move(config, seed)``, with ``rrd``: recorded to it as ``--save rrd
    --microscope-hz HZ`` records (the recorder made, and closed, inside)."""
    if rrd is None:
        return run_move(config, seed=seed)
    flags = argparse.Namespace(save=rrd, connect=None, serve=False, microscope_hz=microscope_hz)
    rec = recorder_from_args(flags, "speed")
    assert rec is not None
    with rec:
        return run_move(config, seed=seed, recorder=rec)


def whole_move_case(controller: str, _seconds: float, rrd: Path | None = None) -> tuple[float, float]:
    """(physics steps, wall s) of trial 0 of Table II's Exp 2 with ``controller``, as
    ``reproduce table2`` runs it (its start jitter and seed; up to the trial's
    120 s, without the microscope's I row): the share of the plans and of the
    settle window in a whole move, not in its first seconds. With ``rrd``
    recorded as ``--save rrd`` makes it (images at the default rate), the
    recorder's set-up and its last frames counted."""
    spec = load_experiment("exp2")
    config = trial_config(spec, controller=controller)
    t0 = time.perf_counter()
    result = recorded_move(config, trial_seeds(0, 1)[0], rrd, DEFAULT_MICROSCOPE_HZ)
    return round(result.sim_time / config.twin.timestep), time.perf_counter() - t0


def section_loop(s: Settings, rep: Report, tmp: Path) -> None:
    twin = Twin()
    dt = twin.model.opt.timestep
    names = registry.names()
    print(
        f"\n== loop: Twin.step and run_move to Exp 2's target [100 um, 100 um, 10 deg], "
        f"{s.loop_seconds:g} s simulated (or until it stops), {s.loop_repeats} repeat(s), median; recording: "
        f"RerunRecorder to a .rrd as --save makes it, microscope images at {DEFAULT_MICROSCOPE_HZ:g} Hz "
        f"(the default) or none (--microscope-hz 0); ratio: to bare mj_step in {s.physics_seconds:g} s "
        "chunks just before and after each case (median); whole move: Table II Exp 2 trial 0 as "
        "reproduce table2 runs it, timed once (the loop targets are read on whole moves)"
    )
    cases: dict[str, Callable[[float], tuple[float, float]]] = {
        "Twin.step, constant u (plant only)": partial(twin_step_case, twin)
    }
    start = f"run_move, first {s.loop_seconds:g} s"  # the start of a move
    whole = "whole move (Table II Exp 2 trial 0)"  # what the loop's targets are read on
    for c in names:
        cases[f"{start}, {c}, logging off"] = partial(move_case, c, rrd=None)
    if s.whole_moves:
        for c in names:
            cases[f"{whole}, {c}, logging off"] = partial(whole_move_case, c)
    for c in names:
        rrd = tmp / f"loop_{c}.rrd"
        cases[f"{start}, {c}, recording .rrd"] = partial(
            move_case, c, rrd=rrd, microscope_hz=DEFAULT_MICROSCOPE_HZ
        )
    if s.whole_moves:
        for c in ("sliding_mode", "shooting"):
            rrd = tmp / f"loop_whole_{c}.rrd"
            cases[f"{whole}, {c}, recording .rrd"] = partial(whole_move_case, c, rrd=rrd)
    first = names[0]
    rrd = tmp / "loop_no_images.rrd"
    cases[f"{start}, {first}, recording .rrd, no images"] = partial(
        move_case, first, rrd=rrd, microscope_hz=0.0
    )
    for k, fn in cases.items():  # warm-up (first calls, lazy imports, the recorder's set-up), not timed
        if not k.startswith(whole):
            fn(WARM_UP)
    rates: dict[str, list[float]] = {k: [] for k in cases}
    sims: dict[str, list[float]] = {k: [] for k in cases}
    around: dict[str, list[float]] = {k: [] for k in cases}
    shares: dict[str, list[float]] = {k: [] for k in cases}  # time in mj_step / wall, per run
    last = bare_rate(twin, s.physics_seconds)
    for repeat in range(s.loop_repeats):
        for k, fn in cases.items():
            if repeat and k.startswith(whole):
                continue  # a whole move is long enough to time once
            before = last
            with PhysicsClock() as clock:
                steps, wall = fn(s.loop_seconds)
            shares[k].append(clock.seconds / wall)
            last = bare_rate(twin, s.physics_seconds)
            rates[k].append(steps / wall)
            sims[k].append(steps * dt)
            around[k] += [before, last]
    for k in cases:
        rate, bare = statistics.median(rates[k]), statistics.median(around[k])
        sim = statistics.median(sims[k])
        if k.startswith(whole):
            name = f"{k} (ran {sim:.1f} s)"
        elif k.startswith("Twin") or abs(sim - s.loop_seconds) < 0.05:
            name = k
        else:
            name = f"{k} (ran {sim:.2f} s)"
        rep.add(
            Figure(
                "loop",
                name,
                rate,
                "physics steps/s",
                ratio=rate / bare,
                ratio_to=f"bare mj_step {fmt(bare)}/s",
                real_time=rate * dt,
            )
        )
    for k, share in shares.items():
        rep.add(Figure("loop", f"{k}: time in mj_step / wall, same runs", statistics.median(share), "x"))


# -- gym ------------------------------------------------------------------
def env_episode(
    env: Any, policy: Any, seed: int, target: list[float], replay: Any = None
) -> tuple[int, float]:
    """(steps, CPU s of this process from reset to the episode's end) of ``policy`` on ``env``,
    or with ``policy`` None of the actions ``replay`` (the loop's own velocities over the speed limit)."""
    t0 = time.process_time()
    obs, info = env.reset(seed=seed, options={"target": target})
    n = 0
    if policy is None:
        for a in replay:
            obs, _, terminated, truncated, info = env.step(a)
            n += 1
            if terminated or truncated:
                break
    else:
        policy.reset(env)
        while True:
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            n += 1
            if terminated or truncated:
                break
    return n, time.process_time() - t0


def section_gym(s: Settings, rep: Report) -> None:
    try:
        import gymnasium

        from stage_twin.gym import ENV_IDS, ControllerPolicy
    except ImportError:
        rep.skipped.append("gym: gymnasium is not installed (pip install -e '.[gym]')")
        return
    seconds = s.loop_seconds
    print(
        f"\n== gym: environment steps/s vs the closed loop's ticks/s, Exp 2's target, {seconds:g} s "
        f"simulated per episode (or until it ends), seed 0, best of {2 * s.loop_repeats + 1} interleaved "
        "runs (and their median); "
        "both per CPU second of this process (a shared machine's load moves wall times by tens of %), "
        "from building the plant (run_move / reset) to the end; env through gymnasium.make's wrappers"
    )
    target = TARGET.to_user()
    for plant in ("twin", "kinematic"):
        model = MoveConfig.model
        env = gymnasium.make(f"stage_twin.gym:{ENV_IDS[plant]}", model=model, max_time=seconds)
        for controller in ("sliding_mode", "shooting"):
            config = MoveConfig(
                target=TARGET, plant=plant, model=model, controller=controller, max_time=seconds
            )
            policy = ControllerPolicy(controller)
            run_move(dataclasses.replace(config, max_time=1.5), 0)  # warm-up (lazy imports, first calls)
            env_episode(env, policy, 0, target)
            loop_rates, env_rates, replay_rates = [], [], []
            for _ in range(2 * s.loop_repeats + 1):
                t0 = time.process_time()
                r = run_move(config, 0)
                loop_rates.append(len(r.samples["t"]) / (time.process_time() - t0))
                n, wall = env_episode(env, policy, 0, target)
                env_rates.append((n + 1) / wall)
                speed = config.twin.servo.max_speed
                actions = np.stack([r.samples["u1"], r.samples["u2"]], axis=1)[:-1] / speed
                n, wall = env_episode(env, None, 0, target, actions)
                replay_rates.append((n + 1) / wall)
            # best of the runs: on a shared host the least disturbed run is nearest the code's own cost
            loop, stepped, replay = (max(v) for v in (loop_rates, env_rates, replay_rates))
            med = [statistics.median(v) for v in (loop_rates, env_rates, replay_rates)]
            dt = config.twin.control_period
            rep.add(
                Figure(
                    "gym",
                    f"{plant}: run_move, {controller}",
                    loop,
                    "ticks/CPU s",
                    real_time=loop * dt,
                    note=f"median {fmt(med[0])}",
                )
            )
            rep.add(
                Figure(
                    "gym",
                    f"{plant}: env steps, {controller} as its policy",
                    stepped,
                    "steps/CPU s",
                    ratio=stepped / loop,
                    ratio_to="the loop's ticks/s",
                    real_time=stepped * dt,
                    note=f"median {fmt(med[1])} ({med[1] / med[0]:.3g} x)",
                )
            )
            rep.add(
                Figure(
                    "gym",
                    f"{plant}: env steps, the loop's velocities replayed ({controller})",
                    replay,
                    "steps/CPU s",
                    ratio=replay / loop,
                    ratio_to="the loop's ticks/s",
                    real_time=replay * dt,
                    note=f"median {fmt(med[2])} ({med[2] / med[0]:.3g} x)",
                )
            )
        env.close()


# -- mda ------------------------------------------------------------------
MDA_POSITIONS = ((-100.0, 100.0), (100.0, 100.0), (100.0, -100.0))
"""Stage positions of the MDA section [um] (Table II's (x, y) targets and one more)."""


def _frame_move(moves: list[Any], stage: Any, *_: Any) -> None:
    """At each frame of the MDA, the result of the move that brought the stage there."""
    moves.append(stage.result)


def section_mda(s: Settings, rep: Report) -> None:
    try:
        import useq
        from pymmcore_plus.experimental.unicore import UniMMCore

        from stage_twin import mm
    except ImportError:
        rep.skipped.append("mda: pymmcore-plus / useq-schema are not installed (pip install -e '.[mm]')")
        return
    positions = MDA_POSITIONS[:2] if s is QUICK or not s.whole_moves else MDA_POSITIONS
    print(
        f"\n== mda: core.mda.run of {len(positions)} stage positions {list(positions)} um through "
        "pymmcore-plus's UniMMCore on stage_twin.mm's devices (shooting_path, 480 px camera), "
        "once per plant; overhead = (MDA wall - the moves' own wall) / positions"
    )
    for plant in ("twin", "kinematic"):
        core = UniMMCore()
        devices = mm.load_devices(core, plant=plant)
        moves: list[Any] = []
        core.mda.events.frameReady.connect(partial(_frame_move, moves, devices.stage))
        core.snapImage()  # the renderer's first frame, not timed
        t0 = time.perf_counter()
        core.mda.run(useq.MDASequence(stage_positions=tuple(useq.Position(x=x, y=y) for x, y in positions)))
        wall = time.perf_counter() - t0
        own = [m.wall_time for m in moves]
        n = len(positions)
        snaps = []
        for _ in range(5):
            t1 = time.perf_counter()
            core.snapImage()
            core.getImage()
            snaps.append(time.perf_counter() - t1)
        core.unloadAllDevices()
        settled = sum(m.converged for m in moves)
        rep.add(
            Figure("mda", f"{plant}: MDA wall per position", wall / n, "s", note=f"{settled}/{n} settled")
        )
        rep.add(Figure("mda", f"{plant}: the move's own wall per position", sum(own) / n, "s"))
        over = (wall - sum(own)) / n
        rep.add(
            Figure(
                "mda",
                f"{plant}: MDA overhead per position",
                over * 1e3,
                "ms",
                ratio=over / (sum(own) / n),
                ratio_to="the move's own time",
            )
        )
        rep.add(
            Figure(
                "mda", f"{plant}: camera snapImage + getImage (480 px)", statistics.median(snaps) * 1e3, "ms"
            )
        )


# -- planner --------------------------------------------------------------
def section_planner(s: Settings, rep: Report) -> None:
    repeats = s.plan_repeats
    print(
        f"\n== planner: one plan of the shooting controller (plan_moves with its defaults, as a round "
        f"tries it for 1-6 starting loops; benchmarks/planner.py's cases; the loop's model is "
        f"{MoveConfig.model!r}), median of {repeats}"
    )
    for model_name in ("physical", "paper"):
        model = make_model(model_name)
        for case, start, target in planner.CASES:
            times, _, steps = planner.time_case(model, start, target, repeats)
            rep.add(
                Figure(
                    "planner",
                    f"{model_name} model: {case} ({steps} Gauss-Newton steps)",
                    statistics.median(times) * 1e3,
                    "ms per plan",
                )
            )


# -- tour -------------------------------------------------------------------
TOUR_SIDES = (3, 10, 20)
"""Slides of n x n cores whose order is planned (3: the exact order; 10, 20: PyVRP)."""

TOUR_PLANNER = """
import json, math, resource, sys, time, tracemalloc
from stage_twin.study import tour
import pyvrp
n = int(sys.argv[1])
angles = [[math.radians(((r * n + c) * 37 % 160) / 10 - 8) for c in range(n)] for r in range(n)]
spec = tour.TourSpec(name="t", title="t", rows=n, cols=n, pitch=1.5e-3, angles=tuple(map(tuple, angles)))
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
order, total = tour.tour_order(spec)
wall = time.perf_counter() - t
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
tracemalloc.start()
tour.tour_order(spec)
python_peak = tracemalloc.get_traced_memory()[1]
print(json.dumps({"wall": wall, "peak_kb": after, "growth_kb": after - before, "cores": len(order),
                  "python_peak": python_peak}))
"""


def section_tour(s: Settings, rep: Report) -> None:
    print("\n== tour: planning the order of an n x n tissue microarray (fresh process each)")
    for n in TOUR_SIDES:
        run = subprocess.run(
            [sys.executable, "-c", TOUR_PLANNER, str(n)], capture_output=True, text=True, timeout=600
        )
        if run.returncode != 0:
            rep.skipped.append(f"tour {n} x {n}: {run.stderr.strip().splitlines()[-1:]}")
            continue
        got = json.loads(run.stdout.strip().splitlines()[-1])
        how = "exact" if got["cores"] <= 10 else "PyVRP"
        rep.add(Figure("tour", f"plan {n} x {n} cores ({how}): wall time", got["wall"], "s"))
        rep.add(
            Figure(
                "tour",
                f"plan {n} x {n} cores ({how}): peak memory growth",
                got["growth_kb"] / 1024,
                "MB",
                note=f"process peak {got['peak_kb'] / 1024:.0f} MB; Python allocations peak "
                f"{got['python_peak'] / 2**20:.1f} MB (tracemalloc, a second planning)",
            )
        )


# -- child processes --------------------------------------------------------
LAUNCHER = """
import ctypes, json, os, resource, sys, threading, time
out, sample, cmd = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
try:  # orphaned descendants (a fork server and its workers) come to this process to be reaped
    ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER
except (OSError, AttributeError):
    pass
tree_peak, done = [0], threading.Event()
def tree_rss():  # RSS [kB] of every descendant of this process, summed
    kids = {}
    for d in os.listdir("/proc"):
        try:
            with open(f"/proc/{d}/stat") as f:
                kids.setdefault(int(f.read().rsplit(")", 1)[1].split()[1]), []).append(int(d))
        except (OSError, ValueError, IndexError):
            pass
    total, todo = 0, list(kids.get(os.getpid(), []))
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)
        except (OSError, ValueError, IndexError):
            pass
        todo += kids.get(p, [])
    return total
def watch():
    while not done.wait(sample):
        tree_peak[0] = max(tree_peak[0], tree_rss())
t0 = time.perf_counter()
pid = os.fork()
if pid == 0:
    try:
        os.execvp(cmd[0], cmd)
    finally:
        os._exit(127)
if sample > 0:
    threading.Thread(target=watch, daemon=True).start()
_, status, _ = os.wait4(pid, 0)
wall = time.perf_counter() - t0
while True:  # every descendant, so that its CPU and memory are counted
    try:
        os.wait()
    except ChildProcessError:
        break
done.set()
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
code = os.waitstatus_to_exitcode(status)
cpu = ru.ru_utime + ru.ru_stime
with open(out, "w") as f:
    json.dump({"wall": wall, "returncode": code, "cpu": cpu, "maxrss_kb": ru.ru_maxrss,
               "tree_peak_kb": tree_peak[0]}, f)
"""
"""Runs a command as its child and writes its wall time and rusage. A process
starts with the peak RSS of the one it was forked from (the kernel carries the
parent's high-water mark through fork and exec into ru_maxrss), so the
benchmark, itself a few hundred MB, does not fork the measured process: this
small launcher does. It is a child subreaper (Linux), so worker processes
started by a fork server, which are not the command's own children, are
reaped by it and their CPU counted. ru_maxrss is the peak of the largest
single process; with a sampling period > 0 it also samples the RSS of all the
command's processes together (/proc, every period seconds) and keeps the
largest sum: a recording's microscope process runs beside the command."""

TREE_SAMPLE = 0.02
"""Seconds between samples of the memory of a memory case's processes together."""


@dataclass
class Child:
    wall: float
    cpu: float
    """User + system CPU seconds of the process and the children it waited for."""
    maxrss_mb: float
    """ru_maxrss of the process: its peak resident memory, or that of the largest
    child it waited for (worker processes), whichever is larger [MB]."""
    returncode: int
    log: Path
    tree_peak_mb: float = math.nan
    """The largest sampled RSS of all its processes together [MB] (``run_child``'s
    ``sample``; NaN without)."""


def run_child(cmd: Sequence[str], cwd: Path, log: Path, sample: float = 0.0) -> Child:
    """Run ``cmd`` in a fresh process (output to ``log``) under ``LAUNCHER``; with
    ``sample`` > 0 s also the peak of its processes' memory together."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    stats = log.with_suffix(".rusage.json")
    with open(log, "w") as out:
        launch = [sys.executable, "-I", "-S", "-c", LAUNCHER, str(stats), str(sample), *cmd]
        subprocess.run(launch, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, env=env, check=True)
    r = json.loads(stats.read_text())
    tree = r["tree_peak_kb"] / 1024 if sample > 0 else math.nan
    return Child(r["wall"], r["cpu"], r["maxrss_kb"] / 1024, r["returncode"], log, tree)


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "stage_twin", *args]


def failed(child: Child, ok: Sequence[int] = (0,)) -> bool:
    if child.returncode in ok:
        return False
    tail = child.log.read_text().strip().splitlines()[-5:]
    print(f"  (exit {child.returncode}; {child.log.name}: {' | '.join(tail)})")
    return True


# -- memory -----------------------------------------------------------------
def section_memory(s: Settings, rep: Report, tmp: Path) -> None:
    secs = f"{s.memory_seconds:g}"
    print(
        f"\n== memory: peak RSS of a fresh process per case (ru_maxrss), of a move's processes together "
        f"(sampled); stage-twin move --target "
        f"{' '.join(TARGET_ARGS)} --max-time {secs} (paper's controller); recording size per simulated s"
    )
    base = run_child(
        [sys.executable, "-c", "import stage_twin.loop, stage_twin.plant.twin"], tmp, tmp / "import.log"
    )
    if not failed(base):
        rep.add(
            Figure("memory", "python -c 'import stage_twin.loop' (no run)", base.maxrss_mb, "MB peak RSS")
        )
    move = ["move", "--target", *TARGET_ARGS, "--max-time", secs, "--json"]
    hz = f"{DEFAULT_MICROSCOPE_HZ:g}"
    cases: list[tuple[str, list[str], str]] = [
        ("move, no recording", [], ""),
        (f"move --save X.rrd (images at {hz} Hz, the default)", ["--save"], f"images at {hz} Hz"),
        ("move --save X.rrd --microscope-hz 0", ["--microscope-hz", "0", "--save"], "--microscope-hz 0"),
    ]
    plain = math.nan
    for i, (name, extra, size_label) in enumerate(cases):
        rrd = tmp / f"memory{i}.rrd"
        args = cli(*move, *extra, *([str(rrd)] if extra else []))
        child = run_child(args, tmp, tmp / f"memory{i}.log", sample=TREE_SAMPLE)
        if failed(child, ok=(0, 1)):  # 1: the move did not converge (it is cut at --max-time)
            continue
        sim = float(json.loads(child.log.read_text().strip().splitlines()[-1])["sim_time_s"])
        if not extra:
            plain = child.tree_peak_mb
        rep.add(
            Figure(
                "memory",
                f"{name}, ran {sim:.2f} s: all its processes together",
                child.tree_peak_mb,
                "MB peak RSS",
                ratio=child.tree_peak_mb / plain if extra and math.isfinite(plain) else None,
                ratio_to="no recording",
                note=f"sampled every {TREE_SAMPLE * 1e3:g} ms; largest process {fmt(child.maxrss_mb)} MB",
            )
        )
        if extra:
            size = rrd.stat().st_size
            rep.add(
                Figure(
                    "memory",
                    f"  recording size, {size_label} ({fmt(size / 1e6)} MB file)",
                    size / sim,
                    "bytes per simulated s",
                )
            )


# -- parallel -------------------------------------------------------------------
CEILING_STEPS = 200_000
"""Physics steps of each bare process of the two-process ceiling (about 1.5 s)."""
CEILING_CHILD = """
import sys, time
import stage_twin  # noqa: F401
import mujoco
from stage_twin.plant.twin import Twin
start_at, nstep, u = float(sys.argv[1]), int(sys.argv[2]), tuple(map(float, sys.argv[3:5]))
twin = Twin()
m, d = twin.model, twin.data
d.ctrl[:] = u
mujoco.mj_step(m, d, nstep=1000)
while time.time() < start_at:
    time.sleep(0.005)
t0 = time.perf_counter()
mujoco.mj_step(m, d, nstep=nstep)
print(nstep / (time.perf_counter() - t0))
"""
"""One bare ``mj_step`` process of the ceiling: it waits for a common start time, so
that the two of a pair step at the same time, not while the other imports."""


def bare_processes(n: int) -> list[float]:
    """Physics steps/s of each of ``n`` bare ``mj_step`` processes stepping at once."""
    start_at = time.time() + 3.0
    args = [str(start_at), str(CEILING_STEPS), *map(str, U)]
    procs = [
        subprocess.Popen([sys.executable, "-c", CEILING_CHILD, *args], stdout=subprocess.PIPE, text=True)
        for _ in range(n)
    ]
    return [float(p.communicate()[0]) for p in procs]


def section_ceiling(rep: Report) -> float:
    """What two workers can give on this machine at best: the speed of each of
    two bare ``mj_step`` processes stepping at once over that of one alone
    (alone, pair, alone; medians). 1 on two free cores; less where the cores
    share a physical core, caches or a busy host."""
    alone, pair = bare_processes(1), bare_processes(2)
    alone += bare_processes(1)
    ceiling = statistics.median(pair) / statistics.median(alone)
    rep.add(
        Figure(
            "parallel",
            "two bare mj_step processes at once, each",
            ceiling,
            "x one alone",
            note=f"alone {fmt(statistics.median(alone))}/s, pair {' and '.join(fmt(r) for r in pair)}/s",
        )
    )
    return ceiling


def schedule_bound(out: Path, workers: int = 2) -> float:
    """The efficiency the cases of a finished sweep in ``out`` allow on ``workers``:
    their summed wall time (each row's ``wall_time_s``) over ``workers`` x the
    makespan of handing them out in case order to the first free worker, as the
    sweep does. Below 1 when a long case runs alone at the end; no start-up or
    maps in it."""
    from stage_twin.study.sweep import load_sweep

    walls = [row["wall_time_s"] for row in load_sweep(out)]  # in case order
    free = [0.0] * workers
    for w in walls:
        free[free.index(min(free))] += w
    return sum(walls) / (workers * max(free))


def section_parallel(s: Settings, rep: Report, tmp: Path) -> None:
    print(
        "\n== parallel: wall time of fresh processes, serial (--workers 1) and with 2 workers, fresh "
        "--out; efficiency = serial / (2 x parallel) (Table II: the 15 trials share one pool of "
        "workers); CPU: user + system time of the process and its workers, cores busy = CPU / wall; "
        "load: the 1-minute load average just before"
    )
    jobs: list[tuple[str, list[str], Sequence[int]]] = []
    for c in s.table2:
        for w in (1, 2):
            out = tmp / f"table2_{c}_w{w}"
            args = ["reproduce", "table2", "--controller", c, "--workers", str(w), "--out", str(out)]
            jobs.append((f"reproduce table2 --controller {c}", args, (0,)))
    for w in (1, 2):
        out = tmp / f"sweep_w{w}"
        jobs.append(
            (
                "sweep benchmarks/sweep_scaling.toml",
                ["sweep", str(SWEEP), "--workers", str(w), "--out", str(out)],
                (0, 1),
            )
        )
    for w in (1, 2):
        out = tmp / f"sweep_mu_w{w}"
        jobs.append(
            (
                f"sweep {' '.join(SWEEP_MOVES)}",
                ["sweep", *SWEEP_MOVES, "--workers", str(w), "--out", str(out)],
                (0, 1),
            )
        )
    ceiling = section_ceiling(rep)
    walls: dict[tuple[str, int], float] = {}
    outs: dict[tuple[str, int], Path] = {}
    for name, args, ok in jobs:
        w = int(args[args.index("--workers") + 1])
        outs[(name, w)] = Path(args[args.index("--out") + 1])
        load = os.getloadavg()[0]
        child = run_child(cli(*args), tmp, tmp / f"parallel_{len(walls)}.log")
        walls[(name, w)] = math.nan if failed(child, ok) else child.wall
        note = f"{fmt(child.cpu)} s CPU, {child.cpu / child.wall:.2f} cores busy, load {load:.2f}"
        rep.add(Figure("parallel", f"{name} --workers {w}", walls[(name, w)], "s wall", note=note))
        if w == 2:
            serial, par = walls[(name, 1)], walls[(name, 2)]
            efficiency = serial / (2 * par)
            note = f"{efficiency / ceiling:.2f} of the two-process ceiling"
            if args[0] == "sweep" and not math.isnan(serial):
                bound = schedule_bound(outs[(name, 1)])
                note += f"; the cases' schedule allows {bound:.3f} (the serial run's case times)"
            rep.add(
                Figure(
                    "parallel",
                    f"  parallel efficiency, {name}",
                    efficiency,
                    "serial / (2 x 2 workers)",
                    note=note,
                )
            )


# -- output -------------------------------------------------------------------
def markdown(report: Report, m: dict[str, Any]) -> str:
    head = (
        f"Measured {m['date'][:10]} on {m['nproc']} cores ({m['cpu']}), python {m['python']}, "
        f"mujoco {m['mujoco']}, commit {m['commit']}, load average "
        + " ".join(f"{v:.2f}" for v in m["load_average_start"])
        + " at the start (`python benchmarks/speed.py --markdown`)."
    )
    rows = [head, "", "| section | case | value | unit | ratio | real time |", "|---|---|---:|---|---|---|"]
    for f in report.figures:
        name = f.name.strip().replace("|", "\\|")
        unit = f"{f.unit} ({f.note})" if f.note else f.unit
        rows.append(f"| {f.section} | {name} | {fmt(f.value)} | {unit} | {ratio_text(f)} | {rtf_text(f)} |")
    return "\n".join(rows)


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def section_mcs(s: Settings, rep: Report) -> None:
    """The virtual MCS (``benchmarks/mcs_latency.py``): GP and MPA round trips on a
    realtime ``serve-mcs``, a realtime move through it, and Exp 1 through a
    lockstep one beside the same trials in this process."""
    quick = not s.whole_moves
    lat = mcs_latency.latency(500 if quick else 2000)
    for k in ("GP", "MPA"):
        for p in ("p50", "p99"):
            v = lat[k][f"{p}_ms"]
            rep.add(
                Figure("mcs", f"{k} round trip on localhost, {p}", v, "ms", v / 10.0, "control period 10 ms")
            )
    mv = mcs_latency.realtime_move(10.0 if quick else 30.0)
    outcome = "converged" if mv["converged"] else f"NOT converged ({mv['reason']})"
    err = math.hypot(*mv["error_true_um"])
    rep.add(
        Figure(
            "mcs",
            "realtime move through mcs:// to [-100, 100, 0]",
            mv["move_wall_s"],
            "s wall",
            real_time=mv["sim_time_s"] / mv["move_wall_s"],
            note=f"{outcome}, {mv['sim_time_s']:.2f} s simulated, true error {err:.3f} um",
        )
    )
    eq = mcs_latency.equivalence(1 if quick else 5, 10.0 if quick else None)["trials"]
    worst = max(r["true_diff_um"] for r in eq)
    same = sum(r["outcome"][0] == r["outcome"][1] for r in eq)
    identical = sum(r["bit_identical"] for r in eq)
    rep.add(
        Figure(
            "mcs",
            f"exp1 via mcs:// (lockstep) vs in-process, {len(eq)} trial(s): largest final true difference",
            worst,
            "um",
            note=f"same outcome {same}/{len(eq)}; bit-identical {identical}/{len(eq)} "
            "(MCS targets are whole nm: docs/hardware.md)",
        )
    )


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short cases; no Table II or sweep timings")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, default=None, help="run these sections only")
    ap.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the figures as JSON")
    ap.add_argument("--markdown", action="store_true", help="also print the figures as a markdown table")
    ap.add_argument(
        "--table2",
        nargs="+",
        default=None,
        metavar="CONTROLLER",
        help=f"controllers whose Table II is timed (default {' '.join(TABLE2_DEFAULT)}; 'all': every one)",
    )
    args = ap.parse_args(argv)
    s = dataclasses.replace(QUICK) if args.quick else Settings()
    if args.table2:
        chosen = list(registry.names()) if args.table2 == ["all"] else args.table2
        unknown = [c for c in chosen if c not in registry.names()]
        if unknown:
            ap.error(
                f"--table2: unknown controller(s) {', '.join(unknown)} (one of {', '.join(registry.names())})"
            )
        s.table2 = tuple(chosen)
        s.parallel = True
    sections = args.only or list(SECTIONS)
    start = time.perf_counter()
    m = machine()
    print_machine(m)
    rep = Report()
    with tempfile.TemporaryDirectory(prefix="stage-twin-speed-") as name:
        tmp = Path(name)
        for sec in sections:
            t0 = time.perf_counter()
            if sec == "physics":
                section_physics(s, rep)
            elif sec == "loop":
                section_loop(s, rep, tmp)
            elif sec == "planner":
                section_planner(s, rep)
            elif sec == "tour":
                section_tour(s, rep)
            elif sec == "memory":
                section_memory(s, rep, tmp)
            elif sec == "gym":
                section_gym(s, rep)
            elif sec == "mda":
                section_mda(s, rep)
            elif sec == "parallel":
                if not s.parallel:
                    rep.skipped.append("parallel (Table II and sweep timings): --quick")
                    continue
                section_parallel(s, rep, tmp)
            elif sec == "mcs":
                section_mcs(s, rep)
            rep.durations[sec] = time.perf_counter() - t0
            print(f"  ({sec}: {rep.durations[sec]:.0f} s)", flush=True)
    if "parallel" in sections and s.parallel:
        rest = [c for c in registry.names() if c not in s.table2]
        if rest:
            rep.skipped.append(f"Table II timings of {', '.join(rest)} (--table2 all, or --table2 NAME)")
    elapsed = time.perf_counter() - start
    m["load_average_end"] = list(os.getloadavg())
    print()
    for text in rep.skipped:
        print(f"skipped: {text}")
    print("load average at end: " + " ".join(f"{v:.2f}" for v in m["load_average_end"]))
    print(f"benchmark wall time: {elapsed:.0f} s")
    if args.markdown:
        print()
        print(markdown(rep, m))
    if args.json:
        doc = {
            "machine": m,
            "settings": dataclasses.asdict(s),
            "sections": sections,
            "figures": [dataclasses.asdict(f) for f in rep.figures],
            "skipped": rep.skipped,
            "section_s": rep.durations,
            "elapsed_s": elapsed,
        }
        args.json.write_text(json.dumps(_clean(doc), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
