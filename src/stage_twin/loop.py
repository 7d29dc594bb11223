"""The closed loop at the control rate:
plant -> sensors -> sensor faults -> observer (Table I) -> controller -> plant.

One run is a pure function of (MoveConfig, seed): ``run_move`` builds its own
plant, sensors, faults, observer and controller (by name, from
``stage_twin.controllers.registry``), returns a ``MoveResult`` and, when
given a recorder, hands it every sample. Nothing global, everything
picklable, so that a sweep can ship runs to worker processes.

Plants (``PLANTS``): ``"twin"`` (the MuJoCo twin) or ``"kinematic"`` (Eq. 13
of the model the controller uses, integrated with RK4: the paper's Fig. 7
set-up). A tick whose estimate a fault made invalid (a flagged sensor
fault, or a reading that jumped further than the stage can move in a tick:
``sensing.observer.JumpLimits``) is not given to the controller: the tips
hold still, and after ``fault_timeout`` of invalid ticks the move stops as
"sensor_fault". Faults the electronics cannot flag (``SensorFaultParams``:
drift, a stuck encoder, spikes within the jump limit) go unnoticed, as on
the real stage: the run ends however the controller fares, and the true
final pose shows the cost.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .controllers import registry
from .controllers.base import Context, Status
from .geometry import Pose, check_reachable, limit_violation
from .kinematics import MODEL_NAMES, PassiveModel, make_model
from .params import ParameterError, TwinParams
from .plant.base import Plant, SimulationError, TruthSample
from .plant.kinematic import KinematicPlant
from .plant.twin import Twin
from .sensing.faults import FiberDrift, FiberDropout, FiberSpikes, SensorFault, StuckEncoder, apply_faults
from .sensing.observer import Estimate, JumpLimits, Observer
from .sensing.sensors import SensorRangeError, Sensors
from .units import PER_M_UM

__all__ = [
    "OUTCOMES",
    "PLANTS",
    "SAMPLE_FIELDS",
    "MoveConfig",
    "MoveResult",
    "Recorder",
    "make_faults",
    "make_plant",
    "run_move",
    "run_sequence",
    "ticks",
]

OUTCOMES = (
    "settled",
    "timeout",
    "diverged",
    "stroke_end",
    "guide_end",
    "sensor_range",
    "sensor_fault",
    "simulation_error",
)
"""How a move ends: it settled in the band; ran out of time; its rotation error
grew (``divergence``); a PZT reached its stroke end or a carriage its guide
end; a sensor left its range (ADC, lookup table, Table I); the estimate was
invalid for ``fault_timeout``; the physics failed (MuJoCo warning, opened loop)."""

PLANTS = ("twin", "kinematic")
"""The plants ``MoveConfig.plant`` can name (``make_plant``); besides these, a
URL ``SCHEME://...`` names a plant that a package registers under the entry
point group ``PLANT_ENTRY_POINTS`` (``mcs://HOST:PORT``: ``stage_twin.mcs``)."""

PLANT_ENTRY_POINTS = "stage_twin.plants"
"""Entry point group of URL plants: name = the scheme, value = a factory with
``make_plant``'s arguments (the core imports no adapter)."""


def _url_plant(name: str) -> Callable[..., Plant] | None:
    """The registered factory of a ``SCHEME://`` plant name (None: not a URL or not registered)."""
    scheme, sep, _ = name.partition("://")
    if not sep:
        return None
    from importlib.metadata import entry_points

    found = [ep for ep in entry_points(group=PLANT_ENTRY_POINTS) if ep.name == scheme]
    return found[0].load() if found else None


def _plant_names() -> str:
    return ", ".join(PLANTS) + " or a registered URL (mcs://HOST:PORT)"


SAMPLE_FIELDS = (
    "t",
    "phase",
    "valid",
    "x",
    "y",
    "theta",
    "x_meas",
    "y_meas",
    "theta_meas",
    "u1",
    "u2",
    "x_q",
    "y_p",
    "x_q_meas",
    "y_p_meas",
    "y_qb",
    "y_qb_meas",
    "loop_residual",
)
"""Per-tick columns of every run (SI): time, the controller's phase, whether
the estimate was valid, true and observed pose, commanded tip velocities,
PZT positions and y_Q^B. Each controller adds its status signals as
``ctl_<name>`` (e.g. ``ctl_s1`` of the sliding-mode controller)."""


@dataclass(frozen=True)
class MoveConfig:
    """Everything that defines one closed-loop move (SI inside)."""

    target: Pose
    model: str = "physical"
    """Passive-DOF model inside the controller: "paper" or "physical"."""
    controller: str = "sliding_mode"
    """A name in ``stage_twin.controllers.REGISTRY``: "sliding_mode" (the paper's
    three steps) or "shooting" (iterative shooting, not the paper's)."""
    controller_config: Any = None
    """The controller's typed config (its registry entry's ``config_type``); None: its defaults."""
    plant: str = "twin"
    """One of ``PLANTS``."""
    twin: TwinParams = field(default_factory=TwinParams)
    start: Pose = Pose(0.0, 0.0, 0.0)
    """Where the move starts, at rest with the loops closed (``Plant.set_pose``);
    checked against the same limits as the target (``check_reachable``)."""
    start_jitter: tuple[float, float] = (0.0, 0.0)
    """Seeded disturbance of the start pose: std of x, y [m] and of theta [rad]."""
    settle_band: tuple[float, float] = (0.1e-6, math.radians(1e-3))
    """A move has settled when the measured |e_x|, |e_y| < band[0] and
    |e_theta| < band[1], each averaged over the last ``hold_time`` (the
    sensor noise is averaged out; the band is on the mean)."""
    settle_jump: tuple[float, float] = (2e-6, math.radians(3e-3))
    """...and the latest reading is within this of the window mean [m, rad]
    (chosen: ~5x the per-tick sensor noise, 0.36 um / 4.4e-4 deg), so a stage
    that has just started to move away is not called settled."""
    hold_time: float = 1.0
    """Averaging window of the settle test, and how long it must hold [s]."""
    max_time: float = 120.0
    """Give up after this much simulated time [s] (chosen: the slowest converging
    trial of Table II on the twin settles after 64 s)."""
    divergence: float = math.radians(5.0)
    """Stop when |e_theta| exceeds its start value by this much [rad]."""
    limit_margin: float = 0.5e-3
    """Stop when a PZT or carriage comes this close to its end [m]."""
    fault_timeout: float = 0.5
    """Stop when the estimate has been invalid (a sensor fault) for this long [s]."""

    def validate(self) -> MoveConfig:
        if self.model not in MODEL_NAMES:
            raise ParameterError(f"model = {self.model!r} must be one of {', '.join(MODEL_NAMES)}")
        entry = registry.entry(self.controller)
        config: Any = self.controller_config
        if config is not None and not isinstance(config, entry.config_type):
            raise ParameterError(
                f"controller_config of {self.controller!r} must be a {entry.config_type.__name__}"
            )
        if config is not None:
            config.validate()
        if self.plant not in PLANTS and _url_plant(self.plant) is None:
            raise ParameterError(f"plant = {self.plant!r} must be {_plant_names()}")
        for name, v in (
            ("target.x", self.target.x),
            ("target.y", self.target.y),
            ("target.theta", self.target.theta),
            ("start.x", self.start.x),
            ("start.y", self.start.y),
            ("start.theta", self.start.theta),
        ):
            if not math.isfinite(v):
                raise ParameterError(f"{name} = {v} is not a finite number")
        if not 0 < self.max_time <= 3600:
            raise ParameterError(f"max_time = {self.max_time} s must be in (0, 3600]")
        if not 0 <= self.hold_time < self.max_time:
            raise ParameterError(
                f"hold_time = {self.hold_time} s must be in [0, max_time = {self.max_time} s) "
                "(max_time, --max-time, must be longer than the settle window)"
            )
        if not (math.isfinite(self.fault_timeout) and self.fault_timeout > 0):
            raise ParameterError(f"fault_timeout = {self.fault_timeout} s must be > 0")
        for name, values, strict in (
            ("settle_band", self.settle_band, True),
            ("settle_jump", self.settle_jump, True),
            ("start_jitter", self.start_jitter, False),
        ):
            ok = len(values) == 2 and all(math.isfinite(v) and (v > 0 if strict else v >= 0) for v in values)
            if not ok:
                bound = "> 0" if strict else ">= 0"
                raise ParameterError(f"{name} = {values} must be two finite numbers {bound}")
        for name, v in (("divergence", self.divergence), ("limit_margin", self.limit_margin)):
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} = {v} must be a finite number >= 0")
        self.twin.validate()
        check_reachable(self.target, self.twin.geometry, margin=self.limit_margin)
        check_reachable(self.start, self.twin.geometry, margin=self.limit_margin, what="start")
        return self


@dataclass
class MoveResult:
    """Outcome of one move. Poses as [x, y, theta] in SI; see ``summary`` for um/deg."""

    config: MoveConfig
    seed: int
    converged: bool
    outcome: str
    """How the move ended, one of ``OUTCOMES``."""
    reason: str
    """"settled", or why the move stopped without settling, in words."""
    settle_time: float
    """Start of the window from which the averaged measured error stayed in
    the settle band [s] (nan if never)."""
    sim_time: float
    """Simulated time the move took [s]."""
    wall_time: float
    controller_info: dict[str, Any]
    """What the controller reported of itself (``Controller.describe``), e.g. the
    sliding-mode controller's slope ``slope_a`` (Eq. 24) and ``line``."""
    final_true: np.ndarray
    final_measured: np.ndarray
    """The measured final pose: averaged like the settle test when the move
    settled, else the last valid estimate (NaN if there was none)."""
    samples: dict[str, np.ndarray]
    start_time: float = 0.0
    """The plant's clock when the move began [s] (0 for ``run_move``; later moves of
    ``run_sequence`` begin where the one before ended). ``settle_time`` and
    ``sim_time`` count from here, the samples' ``t`` is the plant's clock."""
    image: list[float] | None = None
    """Final pose measured from the simulated microscope image, [x_um, y_um,
    theta_deg] (the "I" row of Table II); set by the experiments, None if not measured."""

    def outcome_fields(self) -> dict[str, Any]:
        """How the move ended, as the result rows of experiments and sweeps carry it."""
        s = self.summary()
        return {
            k: s[k] for k in ("converged", "outcome", "reason", "settle_time_s", "sim_time_s", "wall_time_s")
        }

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary in um and deg."""
        to_user = lambda p: [p[0] * PER_M_UM, p[1] * PER_M_UM, math.degrees(p[2])]
        t = self.config.target
        return {
            "target": t.to_user(),
            "true": to_user(self.final_true),
            "measured": to_user(self.final_measured),
            "error_true": [a - b for a, b in zip(to_user(self.final_true), t.to_user())],
            "converged": self.converged,
            "outcome": self.outcome,
            "reason": self.reason,
            "settle_time_s": self.settle_time,
            "sim_time_s": self.sim_time,
            "wall_time_s": self.wall_time,
            "controller": self.config.controller,
            **self.controller_info,
            "model": self.config.model,
            "plant": self.config.plant,
            "seed": self.seed,
            **({"image": self.image} if self.image is not None else {}),
        }


class Recorder(Protocol):
    """Receives a run as it happens (e.g. ``stage_twin.report.recorder.RerunRecorder``)."""

    def start(self, config: MoveConfig, seed: int, plant: Plant) -> None: ...
    def tick(self, sample: dict[str, float], status: Status) -> None: ...
    def finish(self, result: MoveResult) -> None: ...


def make_plant(
    name: str, model: PassiveModel, params: TwinParams, seed: np.random.SeedSequence | int = 0
) -> Plant:
    """The plant ``name`` (``PLANTS``); the kinematic plant integrates ``model``; ``seed``
    seeds the twin's random disturbances (stick-slip)."""
    if name == "twin":
        return Twin(params, seed=seed)
    if name == "kinematic":
        return KinematicPlant(model, params)
    factory = _url_plant(name)
    if factory is not None:
        return factory(name, model, params, seed)
    raise ParameterError(f"plant = {name!r} must be {_plant_names()}")


def _child(seed: np.random.SeedSequence | int, i: int) -> np.random.SeedSequence:
    """The i-th child of ``seed`` (what ``seed.spawn`` would give), without
    spawning: the same seed gives the same children however often it is asked."""
    if not isinstance(seed, np.random.SeedSequence):
        seed = np.random.SeedSequence(seed)
    return np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, i), pool_size=seed.pool_size)


def make_faults(params: TwinParams, seed: np.random.SeedSequence | int) -> tuple[SensorFault, ...]:
    """The sensor faults of ``params.sensor_faults``, in the order they act:
    stuck encoder, drift, spikes, dropout (a dropout hides whatever else the
    reading had). A fault that is off is not built (no random draws: the
    nominal run is unchanged); the random ones each draw from their own child
    of ``seed`` (dropouts the 0th, spikes the 1st), so turning one on does
    not move the other's events."""
    f = params.sensor_faults
    period = params.control_period
    out: list[SensorFault] = []
    if f.stuck_encoder != "none":
        out.append(StuckEncoder(f.stuck_encoder, f.stuck_time))
    if f.drift_rate != 0:
        out.append(FiberDrift(f.drift_rate))
    if f.spike_probability > 0:
        out.append(FiberSpikes(f.spike_probability, f.spike_magnitude, period, _child(seed, 1)))
    if f.dropout_probability > 0:
        out.append(FiberDropout(f.dropout_probability, f.dropout_duration, period, _child(seed, 0)))
    return tuple(out)


@dataclass
class _Rig:
    """What a run keeps across its moves: the plant and what reads it (one seed)."""

    plant: Plant
    sensors: Sensors
    faults: tuple[SensorFault, ...]
    observer: Observer
    model: PassiveModel
    jitter_seed: np.random.SeedSequence


PlantFactory = Callable[[str, PassiveModel, TwinParams, np.random.SeedSequence], Plant]
"""Builds the plant of a run: (``MoveConfig.plant``, model, twin parameters, seed) -> plant."""


def _rig(config: MoveConfig, seed: int, make: PlantFactory = make_plant) -> _Rig:
    """Plant, sensors, faults and observer of ``config`` from the children of
    ``SeedSequence(seed)`` (sensors, start jitter, faults, plant)."""
    sensor_seed, jitter_seed, fault_seed, plant_seed = np.random.SeedSequence(seed).spawn(4)
    params = config.twin
    model = make_model(config.model, params.geometry)
    return _Rig(
        plant=make(config.plant, model, params, plant_seed),
        sensors=Sensors(params.sensors, sensor_seed, params.geometry),
        faults=make_faults(params, fault_seed),
        observer=Observer(
            params.geometry, JumpLimits.of(params.servo.max_speed, params.control_period, params.sensors)
        ),
        model=model,
        jitter_seed=jitter_seed,
    )


def _jittered_start(config: MoveConfig, rig: _Rig) -> Pose:
    jit = np.random.default_rng(rig.jitter_seed).standard_normal(3) * (
        config.start_jitter[0],
        config.start_jitter[0],
        config.start_jitter[1],
    )
    return Pose(config.start.x + jit[0], config.start.y + jit[1], config.start.theta + jit[2])


def run_move(config: MoveConfig, seed: int = 0, recorder: Recorder | None = None) -> MoveResult:
    """Run one closed-loop move and return its result (never raises on a failed move)."""
    config = config.validate()
    wall0 = time.perf_counter()
    rig = _rig(config, seed)
    try:
        start = _jittered_start(config, rig)
        return _drive(config, seed, rig, recorder, wall0, start)
    finally:
        _close(rig.plant)


def _close(plant: Plant) -> None:
    """Let go of a plant that holds a connection (``close``, if it has one)."""
    close = getattr(plant, "close", None)
    if close is not None:
        close()


def run_sequence(
    configs: Sequence[MoveConfig],
    seed: int = 0,
    recorder: Recorder | None = None,
    progress: Callable[[MoveResult], None] | None = None,
    make: PlantFactory = make_plant,
) -> list[MoveResult]:
    """Several moves on one plant, each from where the last one left it (its
    state, not a pose set again): the first starts at ``configs[0].start``
    (jittered as in ``run_move``); every later move starts from the plant's
    state at the end of the one before, with a new controller reset to its
    target and the same sensors (their noise stream goes on). Plant, twin
    parameters, model and seed come from the first config. The samples of
    each move keep the plant's clock (``t`` runs on across moves); a result's
    ``start_time`` is where its move began, its ``sim_time`` and
    ``settle_time`` count from there. The sequence stops after a move that
    neither settled nor timed out (a limit, a sensor, the physics): the
    plant is not where a next move could start. ``recorder`` sees every move
    (start, ticks, finish); ``progress`` each result as it ends. ``make``
    builds the plant (default ``make_plant``; e.g. a twin with more samples on
    its slide, ``study.tour``)."""
    configs = [c.validate() for c in configs]
    if not configs:
        return []
    first = configs[0]
    for c in configs[1:]:
        if (c.plant, c.twin, c.model) != (first.plant, first.twin, first.model):
            raise ParameterError("run_sequence: every move needs the plant, twin and model of the first")
    rig = _rig(first, seed, make)
    start: Pose | None = _jittered_start(first, rig)
    results = []
    try:
        for config in configs:
            r = _drive(config, seed, rig, recorder, time.perf_counter(), start)
            results.append(r)
            if progress:
                progress(r)
            if r.outcome not in ("settled", "timeout"):
                break
            start = None
    finally:
        _close(rig.plant)
    return results


class _Window:
    """The last ``size`` rows pushed (3-vectors), oldest first, and their mean
    (what ``np.mean`` of a deque of them gives, bit for bit: the same rows
    summed in the same order). Each row is stored twice, ``size`` apart, so
    the window is always one contiguous slice: no copy per tick."""

    def __init__(self, size: int):
        self.size = size
        self._rows = np.empty((2 * size, 3))
        self._end = 0  # rows pushed so far
        self.full = False

    def push(self, row: tuple[float, float, float] | np.ndarray) -> None:
        """Add ``row``."""
        i = self._end % self.size
        self._rows[i] = self._rows[i + self.size] = row
        self._end += 1
        self.full = self._end >= self.size

    def mean(self) -> np.ndarray:
        n = min(self._end, self.size)
        start = self._end % self.size if self.full else 0
        return np.add.reduce(self._rows[start : start + n], axis=0) / n


def _drive(
    config: MoveConfig,
    seed: int,
    rig: _Rig,
    recorder: Recorder | None,
    wall0: float,
    start: Pose | None,
) -> MoveResult:
    """One move on ``rig`` with the controller of ``config``: drives ``ticks``,
    giving the controller each valid estimate (an invalid one holds the tips)."""
    params = config.twin
    context = Context(
        rig.model, params.geometry, params.servo.max_speed, params.control_period, rig.sensors.fiber_range()
    )
    controller = registry.build(config.controller, config.controller_config, context)
    controller.reset(config.target)
    steps = ticks(config, seed, rig, controller, recorder, wall0, start)
    update, hold = controller.update, np.zeros(2)
    try:
        t, estimate, _, _ = next(steps)
        while True:
            try:
                u = update(estimate, t) if estimate.valid else hold
            except (SimulationError, SensorRangeError, ValueError) as exc:
                # ends the move as it did inside the tick loop (StopIteration)
                t, estimate, _, _ = steps.throw(exc)
                continue
            t, estimate, _, _ = steps.send(u)
    except StopIteration as stop:
        result: MoveResult = stop.value
    return result


class _External:
    """The controller's place in ``ticks`` when the tip velocities come from
    outside (``stage_twin.gym``): no status signals, nothing to describe."""

    status = Status(phase=0)

    def describe(self) -> dict[str, Any]:
        return {}


EXTERNAL = _External()
"""``ticks``'s ``controller`` when the caller sends the tip velocities itself."""


Tick = tuple[float, Estimate, TruthSample, bool]
"""What ``ticks`` yields each control period: (t [s], the observer's estimate,
the plant's ground truth, whether this is the move's last tick)."""


def ticks(
    config: MoveConfig,
    seed: int,
    rig: _Rig,
    controller: Any,
    recorder: Recorder | None,
    wall0: float,
    start: Pose | None,
) -> Generator[Tick, np.ndarray, MoveResult]:
    """The tick loop of one move on ``rig``, steppable: from ``start`` set on the
    plant (``Plant.set_pose``), or with None from the plant's present state.
    Each control period it reads the sensors, runs the observer and the
    move's checks (settle band, divergence, limits, sensor faults, time),
    yields a ``Tick`` and takes the tip velocities [m/s] to hold for the
    period (``send``; on an invalid estimate the tips hold still whatever is
    sent); after the last tick's velocities it returns the ``MoveResult``
    (``StopIteration.value``). A ``SimulationError``, ``SensorRangeError`` or
    ``ValueError`` thrown in (``throw``) ends the move as one raised inside.
    ``controller`` gives each row its ``status`` and the result its
    ``describe()`` (``EXTERNAL`` when the velocities come from outside)."""
    params = config.twin
    plant, sensors, faults, observer = rig.plant, rig.sensors, rig.faults, rig.observer
    sensing = getattr(plant, "read_sensors", None)
    """A plant that reads its own sensors (a device: ``plant.base.SensingPlant``)."""
    names = [*SAMPLE_FIELDS, *(f"ctl_{k}" for k in controller.status.signals())]
    n_ticks = round(config.max_time / params.control_period)
    rows = np.empty((n_ticks + 1, len(names)))  # one row per tick, the columns of ``names``
    n_rows = 0  # rows filled
    if recorder is not None:
        recorder.start(config, seed, plant)

    reason, outcome, converged, settle_since = "timeout", "timeout", False, math.nan
    target = config.target.as_array()
    tx, ty, tth = config.target.x, config.target.y, config.target.theta
    last_valid = (math.nan, math.nan, math.nan)  # the last valid estimate (the final one if it ends invalid)
    window = max(1, round(config.hold_time / params.control_period))
    errs = _Window(window)  # the last hold_time of measured errors
    band, jump = config.settle_band, config.settle_jump
    near_band = (2 * (band[0] + jump[0]), 2 * (band[1] + jump[1]))  # twice the sum: room for rounding
    invalid_ticks, fault_ticks = 0, max(1, round(config.fault_timeout / params.control_period))
    hold = np.zeros(2)
    t0 = 0.0
    try:
        if start is not None:
            plant.set_pose(start)
            e_theta0 = abs(target[2] - start.theta)
        else:
            e_theta0 = abs(target[2] - plant.pose().theta)
        t0 = float(plant.sim_time)
        for tick in range(n_ticks + 1):  # samples at t0, t0 + T, ..., t0 + max_time
            truth = plant.truth()
            t = plant.sim_time
            raw = sensing(sensors) if sensing is not None else sensors.read(truth.tips, truth.y_qb)
            meas = apply_faults(faults, raw, t)
            estimate = observer.estimate(meas)
            pose, tips = estimate.pose, meas.tips
            err = (tx - pose.x, ty - pose.y, tth - pose.theta)  # target - measured pose
            # The move's checks (they read the estimate and the truth, not the velocities):
            # ``stop`` is (reason, outcome, converged) when this tick ends the move.
            stop: tuple[str, str, bool] | None = None
            if not estimate.valid:
                invalid_ticks += 1
                if invalid_ticks >= fault_ticks:
                    stop = (f"stopped: sensor fault: {estimate.fault}", "sensor_fault", False)
            else:
                invalid_ticks = 0
                last_valid = (pose.x, pose.y, pose.theta)
                errs.push(err)
                # A latest error beyond near_band fails the test (|e| <= |mean| + |e - mean|):
                # the window's mean is taken only within it.
                near = max(abs(err[0]), abs(err[1])) < near_band[0] and abs(err[2]) < near_band[1]
                in_band = errs.full and near
                if in_band:
                    m_x, m_y, m_theta = errs.mean().tolist()  # the mean error over the window
                    in_band = (
                        abs(m_x) < band[0]
                        and abs(m_y) < band[0]
                        and abs(m_theta) < band[1]
                        and max(abs(err[0] - m_x), abs(err[1] - m_y)) < jump[0]
                        and abs(err[2] - m_theta) < jump[1]
                    )
                if not in_band:
                    settle_since = math.nan
                elif math.isnan(settle_since):
                    settle_since = t - config.hold_time
                if in_band and t - settle_since >= 2 * config.hold_time:
                    stop = ("settled", "settled", True)
                elif abs(err[2]) > e_theta0 + config.divergence:
                    stop = (
                        f"diverged: rotation error grew from {math.degrees(e_theta0):.3f} to "
                        f"{math.degrees(abs(err[2])):.3f} deg",
                        "diverged",
                        False,
                    )
                else:
                    limit = limit_violation(
                        truth.tips, truth.x_pb, truth.y_qb, params.geometry, config.limit_margin
                    )
                    if limit:
                        stop = (
                            f"stopped at a hardware limit: {limit}",
                            "stroke_end" if "stroke" in limit else "guide_end",
                            False,
                        )
            u = yield (t, estimate, truth, stop is not None or tick == n_ticks)
            if not estimate.valid:
                u = hold
            status = controller.status
            row = rows[n_rows]  # in the order of SAMPLE_FIELDS
            row[: len(SAMPLE_FIELDS)] = (
                t,
                status.phase,
                estimate.valid,
                truth.pose.x,
                truth.pose.y,
                truth.pose.theta,
                pose.x,
                pose.y,
                pose.theta,
                u[0],
                u[1],
                truth.tips.x_q,
                truth.tips.y_p,
                tips.x_q,
                tips.y_p,
                truth.y_qb,
                meas.y_qb,
                truth.loop_residual,
            )
            row[len(SAMPLE_FIELDS) :] = status.signal_values()
            n_rows += 1
            if recorder is not None:
                recorder.tick(dict(zip(names, row.tolist())), status)
            if stop is not None:
                reason, outcome, converged = stop
                break
            if tick < n_ticks:  # the last sample ends the move: nothing is stepped after it
                plant.step(u)
    except GeneratorExit:  # closed before its end (``close``): no result; names checked first, so a
        raise  # generator finalised at interpreter exit does not meet the module's cleared globals
    except SimulationError as exc:
        reason, outcome = f"stopped: {exc}", "simulation_error"
    except (SensorRangeError, ValueError) as exc:  # ValueError: Table I has no pose for the readings
        reason, outcome = f"stopped: {exc}", "sensor_range"
    final_true = plant.pose().as_array()
    if converged:  # the measured pose, averaged like the settle test (else the last valid sample)
        meas_pose = target - errs.mean()
    else:
        meas_pose = np.array(last_valid)
    result = MoveResult(
        config=config,
        seed=seed,
        converged=converged,
        outcome=outcome,
        reason=reason,
        settle_time=settle_since - t0,
        sim_time=float(plant.sim_time) - t0,
        wall_time=time.perf_counter() - wall0,
        controller_info=controller.describe(),
        final_true=final_true,
        final_measured=meas_pose,
        samples={k: rows[:n_rows, j].copy() for j, k in enumerate(names)},
        start_time=t0,
    )
    if recorder is not None:
        recorder.finish(result)
    return result
