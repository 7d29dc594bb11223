"""A tour of a tissue microarray (TMA): several cores on one slide, each put
under the microscope at its own orientation, one after the other
(``stage-twin tour experiments/tour_tma.toml``).

The slide. ``rows`` x ``cols`` tissue cores ``pitch`` apart (a 3 x 3 grid
1.5 mm apart in ``experiments/tour_tma.toml``), centred on the one at O that
``models/stage.xml`` already has; every core is a copy of that one, with its
three fiducial marks in the same layout. They are added to the model's spec
as visual geoms (no contact, no mass: ``add_cores``), so the physics is that
of the default twin, bitwise (``tests/test_tour.py``). Core names: row
letter from the top (+y), column number from the left (-x): A1 ... C3, B2 at O.

The targets. Core k sits at w_k in the stage frame (the MuJoCo stage frame,
equal to {W} at theta = 0) and is to be seen at angle theta_k: the stage pose
that puts its centre on the optical axis (the world origin) is
O = -R(theta_k) w_k, theta = theta_k (``Core.target``).

The order. ``order = "given"``: as listed (row by row); ``"optimised"``:
the order of least predicted time from the start pose through every core.
Up to ``EXACT_CORES`` cores it is found exactly over all orders (Held-Karp
dynamic programming: the same answer as trying all 9! = 362880 orders,
``best_order``), with the predicted time of a leg the tip time of the
shooting planner's first plan for it (``shooting.plan_moves``: sum over its
moves of the larger tip displacement over the tip speed). Held-Karp's time
and memory grow as 2^n n^2 (a 6 x 6 slide would need 18 TiB), and a real
microarray holds tens to hundreds of cores, so beyond that the legs are
priced by the planner's start (the first-order move and loop it begins its
Gauss-Newton from, ``first_plan_times``: all legs from one pose at once,
~100x cheaper, correlation 0.98 with the full plan's) and the order is
PyVRP's (``heuristic_order``: a well-kept open-source hybrid genetic search
for routing problems, which takes the asymmetric leg times as they are and a
route that starts at the start pose and ends anywhere; seeded, a fixed
number of iterations, so the same file gives the same order). A 10 x 10 slide
plans in about a second (``benchmarks/speed.py``, section tour).
Rotation between cores costs far more than the 1.5 mm between them, so the
best order sorts the cores roughly by angle.

The run. One twin for the whole tour (``loop.run_sequence``): each move
starts from the state the last one left, with a new controller that knows
only what the sensors say. After each move the microscope image of the
final state is measured: only the marks within ``ROI`` of the optical axis
count (the core in view; its neighbours' marks are >= 0.96 mm away), fitted
against the home image of the core at O (``Microscope.measure_image`` with
the reference pose -w_k), which gives O and theta.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers import registry, shooting
from ..controllers.shooting import plan_moves
from ..files import atomic_path, atomic_write, check_run_name, jsonable, read_toml
from ..geometry import Pose, check_reachable
from ..kinematics import PassiveModel, make_model
from ..loop import MoveConfig, MoveResult, make_plant, run_sequence
from ..params import ParameterError, TwinParams
from ..plant.base import Plant
from ..units import M_PER_UM, PER_M_UM

__all__ = [
    "EXACT_CORES",
    "MAX_SIDE",
    "ROI",
    "Core",
    "CoreResult",
    "TourResult",
    "TourSpec",
    "add_cores",
    "best_order",
    "first_plan_times",
    "heuristic_order",
    "leg_times",
    "load_tour",
    "run_tour",
    "write_tour",
]

ROI = 0.8e-3
"""Radius [m] of the microscope's region of interest: the marks of the core in
view lie within 0.61 mm of its centre (plus their 40 um radius), the nearest
mark of a neighbour 1.5 mm away is 0.96 mm off the axis."""

EXACT_CORES = 10
"""Tours of up to this many cores get the exact order (``best_order``: 2^10 x 10
states, ~0.1 s); longer ones PyVRP's (``heuristic_order``)."""

MAX_SIDE = 26
"""The most rows (one letter each, A..Z) and columns of a slide."""

HEURISTIC_ITERATIONS = 300
"""PyVRP iterations for a long tour: within 1 % of the tour 3000 iterations find
on a 10 x 10 slide (0.4 s against 2.7 s)."""

CORE_GEOMS = ("tissue_core", "fiducial_a", "fiducial_b", "fiducial_c")
"""The geoms of the core at O in ``models/stage.xml`` that each core copies."""


@dataclasses.dataclass(frozen=True)
class Core:
    """One tissue core on the slide (SI)."""

    name: str
    offset: tuple[float, float]
    """Its centre in the stage frame (= {W} at theta = 0) [m]."""
    theta: float
    """The stage angle at which it is to be seen [rad]."""

    def target(self) -> Pose:
        """The pose that puts the core's centre on the optical axis at ``theta``."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        wx, wy = self.offset
        return Pose(-(c * wx - s * wy), -(s * wx + c * wy), self.theta)

    def reference(self) -> Pose:
        """The pose at which this core's marks sit where the core at O's are at
        home (the microscope's reference image)."""
        return Pose(-self.offset[0], -self.offset[1], 0.0)


@dataclasses.dataclass(frozen=True)
class TourSpec:
    """A tour from a TOML file (``load_tour``); SI inside."""

    name: str
    title: str
    rows: int
    cols: int
    pitch: float
    """[m]"""
    angles: tuple[tuple[float, ...], ...]
    """Orientation of each core, rows from the top [rad]."""
    order: str = "optimised"
    """"given" (row by row, left to right) or "optimised" (``best_order``)."""
    controller: str = "shooting_path"
    plant: str = "twin"
    start: Pose = Pose(0.0, 0.0, 0.0)
    max_time: float = 120.0
    """Per core [s]."""
    seed: int = 0
    visit: tuple[str, ...] = ()
    """The cores to visit (names); empty: every core."""

    def cores(self) -> list[Core]:
        """Every core of the slide, row by row from the top, left to right."""
        out = []
        for r in range(self.rows):
            for c in range(self.cols):
                out.append(
                    Core(
                        f"{chr(ord('A') + r)}{c + 1}",
                        ((c - (self.cols - 1) / 2) * self.pitch, ((self.rows - 1) / 2 - r) * self.pitch),
                        self.angles[r][c],
                    )
                )
        return out

    def visited(self) -> list[Core]:
        """The cores to visit, in the given order."""
        cores = self.cores()
        if not self.visit:
            return cores
        by = {c.name: c for c in cores}
        return [by[n] for n in self.visit]

    def move_config(self, core: Core, start: Pose | None = None) -> MoveConfig:
        return MoveConfig(
            target=core.target(),
            start=self.start if start is None else start,
            controller=self.controller,
            plant=self.plant,
            max_time=self.max_time,
        )


_KEYS = {"name", "title", "rows", "cols", "pitch_um", "angles_deg", "order", "controller", "plant"}
_KEYS |= {"start", "max_time", "seed", "visit"}


def load_tour(path: Path | str) -> TourSpec:
    """Read and check a tour TOML (``experiments/tour_tma.toml``); a bad key,
    type or value is a one-line ``ParameterError``."""
    path = Path(path)
    raw = read_toml(path, "tour file")
    where = f"{path.name}"
    unknown = sorted(set(raw) - _KEYS)
    if unknown:
        raise ParameterError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(_KEYS))})")

    def number(key: str, default: Any = None, whole: bool = False) -> Any:
        v = raw.get(key, default)
        ok = isinstance(v, int) if whole else isinstance(v, (int, float))
        if v is None or isinstance(v, bool) or not ok or not math.isfinite(v):
            kind = "a whole number" if whole else "a number"
            raise ParameterError(f"{where}: {key} = {v!r} must be {kind}")
        return v

    rows, cols = number("rows", whole=True), number("cols", whole=True)
    if not (1 <= rows <= MAX_SIDE and 1 <= cols <= MAX_SIDE):
        raise ParameterError(f"{where}: rows = {rows}, cols = {cols} must each be in 1..{MAX_SIDE}")
    pitch = number("pitch_um")
    if not 700 <= pitch <= 5000:
        raise ParameterError(f"{where}: pitch_um = {pitch} must be in [700, 5000] (cores are 600 um)")
    angles = raw.get("angles_deg")
    if (
        not isinstance(angles, list)
        or len(angles) != rows
        or not all(isinstance(r, list) and len(r) == cols for r in angles)
        or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for r in angles for a in r)
    ):
        raise ParameterError(f"{where}: angles_deg must be {rows} rows of {cols} numbers [deg]")
    order = raw.get("order", "optimised")
    if order not in ("given", "optimised"):
        raise ParameterError(f"{where}: order = {order!r} must be 'given' or 'optimised'")
    controller = raw.get("controller", TourSpec.controller)
    registry.entry(controller)
    plant = raw.get("plant", TourSpec.plant)
    start = raw.get("start", [0.0, 0.0, 0.0])
    if not (
        isinstance(start, list)
        and len(start) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in start)
    ):
        raise ParameterError(f"{where}: start must be [x_um, y_um, theta_deg]")
    visit = raw.get("visit", [])
    if not (isinstance(visit, list) and all(isinstance(v, str) for v in visit)):
        raise ParameterError(f"{where}: visit must be a list of core names")
    if "visit" in raw and not visit:
        raise ParameterError(f"{where}: visit = [] names no core (leave visit out to visit every core)")
    seed = number("seed", 0, whole=True)
    if seed < 0:
        raise ParameterError(f"{where}: seed = {seed} must be >= 0")
    for key in ("name", "title"):
        if not isinstance(raw.get(key, ""), str):
            raise ParameterError(f"{where}: {key} = {raw[key]!r} must be text")
    check_run_name(raw.get("name", path.stem), f"{where}: name")
    spec = TourSpec(
        name=str(raw.get("name", path.stem)),
        title=str(raw.get("title", path.stem)),
        rows=rows,
        cols=cols,
        pitch=pitch * M_PER_UM,
        angles=tuple(tuple(math.radians(a) for a in r) for r in angles),
        order=order,
        controller=controller,
        plant=plant,
        start=Pose.from_user(*start),
        max_time=float(number("max_time", TourSpec.max_time)),
        seed=seed,
        visit=tuple(visit),
    )
    names = [c.name for c in spec.cores()]
    bad = [v for v in visit if v not in names]
    if bad or len(set(visit)) < len(visit):
        raise ParameterError(
            f"{where}: visit names {bad or visit} must be distinct cores of {', '.join(names)}"
        )
    for core in spec.cores():
        try:
            check_reachable(core.target(), margin=MoveConfig.limit_margin, what=f"core {core.name}")
        except ParameterError as exc:
            raise ParameterError(f"{where}: {exc}") from None
    spec.move_config(spec.cores()[0]).validate()  # plant, controller, start, max_time
    return spec


def add_cores(cores: Sequence[Core]) -> Callable[[Any], None]:
    """An edit of the model's spec (``Twin(edit=...)``) that copies the core at
    O and its fiducial marks to every other core's offset (visual geoms)."""

    def edit(spec: Any) -> None:
        stage = spec.body("stage")
        originals = {g.name: g for g in stage.geoms if g.name in CORE_GEOMS}
        visual = spec.find_default("visual")
        for core in cores:
            if core.offset == (0.0, 0.0):
                continue
            for name in CORE_GEOMS:
                src = originals[name]
                geom = stage.add_geom(default=visual)
                geom.name = f"{name}_{core.name}"
                geom.type, geom.size, geom.material = src.type, src.size, src.material
                geom.pos = (src.pos[0] + core.offset[0], src.pos[1] + core.offset[1], src.pos[2])

    return edit


def _plant_factory(cores: Sequence[Core]) -> Callable[[str, PassiveModel, TwinParams, Any], Plant]:
    from ..plant.twin import Twin

    def make(name: str, model: PassiveModel, params: TwinParams, seed: Any) -> Plant:
        if name == "twin":
            return Twin(params, seed=seed, edit=add_cores(cores))
        return make_plant(name, model, params, seed)

    return make


# -- the order ------------------------------------------------------------------------------
def leg_times(poses: Sequence[Pose], model: PassiveModel, speed: float) -> np.ndarray:
    """times[i, j] [s]: the tip time of the shooting planner's first plan from
    pose i to pose j (sum over moves of the larger tip displacement / speed)."""
    n = len(poses)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i != j:
                moves, _ = plan_moves(model, poses[i], poses[j])
                out[i, j] = float(np.abs(moves).max(axis=1).sum()) / speed
    return out


def first_plan_times(poses: Sequence[Pose], model: PassiveModel, speed: float) -> np.ndarray:
    """times[i, j] [s]: the tip time of the plan ``plan_moves`` starts from for the
    leg from pose i to pose j (its result with ``iterations=0``: the first-order
    straight move plus the loop sized for the bracket part of the error), for
    every j at once from each i: one Jacobian per start pose."""
    g, segments, keep_clear = shooting.GEOMETRY, 6, 2e-3  # plan_moves' defaults
    ends = np.array([p.as_array() for p in poses])
    n = len(ends)
    ring = 2 * math.pi * np.arange(segments) / segments
    loop = np.column_stack([np.cos(ring), np.sin(ring)]).ravel()
    out = np.zeros((n, n))
    for i in range(n):
        still = np.zeros((segments, 2))
        paths = shooting._paths(model, ends[i], still, g)
        jac = shooting._jacobian(model, paths, still, keep_clear, g)[:3]
        r = (paths[-1][-1] - ends) * shooting._weights(g)  # n x 3: the residual of each leg
        flat = -(np.linalg.pinv(jac) @ r.T).T
        w = np.cross(jac[:, 0], jac[:, 1])
        beta = np.abs(r @ w) / float(np.linalg.norm(w))
        size = np.sqrt(beta * g.d_y) + 1e-3 * np.sqrt(np.linalg.norm(r, axis=1) * g.d_y)
        flat += 0.3 * size[:, None] * loop
        out[i] = np.abs(flat.reshape(n, segments, 2)).max(axis=2).sum(axis=1) / speed
        out[i, i] = 0.0
    return out


def heuristic_order(times: np.ndarray, seed: int = 0) -> tuple[list[int], float]:
    """An order of nodes 1..n-1 from node 0 (open path) of short total time, and
    that time: PyVRP's hybrid genetic search (one vehicle from a depot at node 0
    to a free end depot reached at no cost; legs in 0.1 ms integers),
    ``HEURISTIC_ITERATIONS`` iterations, seeded."""
    from pyvrp import Model
    from pyvrp.stop import MaxIterations

    n = len(times)
    if n <= 1:
        return [], 0.0
    model = Model()
    locations = [model.add_location(x=0, y=0) for _ in range(n + 1)]  # n: the free end
    start, end = model.add_depot(locations[0]), model.add_depot(locations[n])
    for loc in locations[1:n]:
        model.add_client(loc)
    model.add_vehicle_type(1, start_depot=start, end_depot=end)
    ticks = np.rint(np.asarray(times) * 1e4).astype(np.int64)
    never = int(ticks.sum()) + 1  # back to the start, or on from the end
    for i in range(n + 1):
        for j in range(n + 1):
            if i != j:
                far = i == n or j == 0
                d = 0 if j == n else never if far else int(ticks[i, j])
                model.add_edge(locations[i], locations[j], distance=d)
    result = model.solve(
        stop=MaxIterations(HEURISTIC_ITERATIONS), seed=seed, display=False, collect_stats=False
    )
    (route,) = result.best.routes()
    order = [a.idx + 1 for a in route if a.is_client()]
    total = float(sum(times[a, b] for a, b in zip([0, *order[:-1]], order)))
    return order, total


def best_order(times: np.ndarray) -> tuple[list[int], float]:
    """The order of nodes 1..n-1 that, starting at node 0, visits each once in
    least total time (open path), and that time: Held-Karp dynamic
    programming over subsets, exact (the answer of trying every order).
    At most ``EXACT_CORES`` + 1 nodes: its work grows as 2^n n^2."""
    n = len(times)
    if n <= 1:
        return [], 0.0
    if n - 1 > EXACT_CORES:
        raise ValueError(f"best_order of {n - 1} nodes: at most {EXACT_CORES} (use heuristic_order)")
    m = n - 1
    full = (1 << m) - 1
    cost = np.full((1 << m, m), math.inf)
    back = np.full((1 << m, m), -1, dtype=int)
    for j in range(m):
        cost[1 << j, j] = times[0, j + 1]
    for subset in range(1, full + 1):
        for j in range(m):
            if not subset & (1 << j) or not math.isfinite(cost[subset, j]):
                continue
            for k in range(m):
                if subset & (1 << k):
                    continue
                nxt, c = subset | (1 << k), cost[subset, j] + times[j + 1, k + 1]
                if c < cost[nxt, k]:
                    cost[nxt, k], back[nxt, k] = c, j
    last = int(np.argmin(cost[full]))
    total = float(cost[full, last])
    order, subset = [], full
    while last >= 0:
        order.append(last + 1)
        subset, last = subset & ~(1 << last), int(back[subset, last])
    return order[::-1], total


def tour_order(spec: TourSpec) -> tuple[list[Core], float]:
    """The cores to visit in the spec's order, and the predicted tip time of
    that order [s] (``leg_times``; beyond ``EXACT_CORES`` cores ``first_plan_times``)."""
    cores = spec.visited()
    config = spec.move_config(cores[0])
    model = make_model(config.model, config.twin.geometry)
    entry = registry.entry(spec.controller)
    speed = min(getattr(entry.config_type(), "speed", 2e-3), config.twin.servo.max_speed)
    poses = [spec.start, *(c.target() for c in cores)]
    exact = len(cores) <= EXACT_CORES
    times = (leg_times if exact else first_plan_times)(poses, model, speed)
    if spec.order == "given":
        idx = list(range(1, len(cores) + 1))
        total = float(sum(times[a, b] for a, b in zip([0, *idx[:-1]], idx)))
    elif exact:
        idx, total = best_order(times)
    else:
        idx, total = heuristic_order(times, seed=spec.seed)
    return [cores[i - 1] for i in idx], total


# -- the run --------------------------------------------------------------------------------
@dataclasses.dataclass
class CoreResult:
    """One core of a tour (user units: um, deg, s)."""

    core: str
    visit: int
    """1 for the first core visited."""
    target: list[float]
    true_error: list[float]
    """True final pose - target: x [um], y [um], theta [deg]."""
    image_error: list[float]
    """Pose measured from the final microscope image - target (nan: no image)."""
    measured_error: list[float]
    """The sensors' final pose (Table I, averaged when settled) - target."""
    outcome: str
    converged: bool
    time: float
    """Simulated time of the move [s]."""
    settle_time: float
    wall_time: float


@dataclasses.dataclass
class TourResult:
    spec: TourSpec
    order: list[Core]
    predicted_time: float
    """Tip time of the order as ``tour_order`` predicted it [s]."""
    moves: list[MoveResult]
    cores: list[CoreResult]
    images: dict[str, np.ndarray]
    """Final microscope image per core (plants that render)."""

    @property
    def total_time(self) -> float:
        return float(sum(r.time for r in self.cores))

    @property
    def complete(self) -> bool:
        return len(self.cores) == len(self.order) and all(r.converged for r in self.cores)


class _TourLog:
    """The tour's recorder for ``run_sequence``: after each move, the image of
    the final state measured against the core in view; every call also goes
    to a ``RerunRecorder`` when given (one recording for the whole tour)."""

    def __init__(self, order: Sequence[Core], rerun: Any = None):
        self.order, self.rerun = list(order), rerun
        self.images: dict[str, np.ndarray] = {}
        self.image_poses: dict[str, Any] = {}
        self._i = 0
        self._plant: Plant | None = None
        self._scope: Any = None

    def start(self, config: MoveConfig, seed: int, plant: Plant) -> None:
        self._plant = plant
        core = self.order[self._i]
        if self.rerun is not None:
            self.rerun.microscope_reference = core.reference()
            if self._i == 0:
                self.rerun.start(config, seed, plant)
            else:
                self.rerun.next_move(config, f"core {core.name}")

    def tick(self, sample: dict[str, float], status: Any) -> None:
        if self.rerun is not None:
            self.rerun.tick(sample, status)

    def finish(self, result: MoveResult) -> None:
        core = self.order[self._i]
        self._i += 1
        target = self._plant.render_target() if self._plant is not None else None
        if target is not None:
            from ..sensing.microscope import Microscope

            if self._scope is None:
                self._scope = Microscope(target[0], roi=ROI)
            pose, image = self._scope.measure(target[1], reference_pose=core.reference())
            self.images[core.name], self.image_poses[core.name] = image, pose
        if self.rerun is not None:
            self.rerun.end_move(result)

    def close(self) -> None:
        if self._scope is not None:
            self._scope.close()


def run_tour(
    spec: TourSpec,
    recorder: Any = None,
    progress: Callable[[CoreResult], None] | None = None,
) -> TourResult:
    """Visit the spec's cores in its order on one plant (module doc). ``recorder``:
    a ``RerunRecorder`` for the whole tour (closed at the end, with the
    summary table logged); ``progress`` sees each core as it ends."""
    order, predicted = tour_order(spec)
    log = _TourLog(order, recorder)
    configs = [spec.move_config(c) for c in order]
    cores: list[CoreResult] = []

    def done(r: MoveResult) -> None:
        core = order[len(cores)]
        t = core.target().to_user()
        user = lambda p: [p[0] * PER_M_UM, p[1] * PER_M_UM, math.degrees(p[2])]
        img = log.image_poses.get(core.name)
        image = img.to_user() if img is not None else [math.nan] * 3
        cores.append(
            CoreResult(
                core=core.name,
                visit=len(cores) + 1,
                target=t,
                true_error=[a - b for a, b in zip(user(r.final_true), t)],
                image_error=[a - b for a, b in zip(image, t)],
                measured_error=[a - b for a, b in zip(user(r.final_measured), t)],
                outcome=r.outcome,
                converged=r.converged,
                time=r.sim_time,
                settle_time=r.settle_time,
                wall_time=r.wall_time,
            )
        )
        if progress:
            progress(cores[-1])

    try:
        moves = run_sequence(
            configs, seed=spec.seed, recorder=log, progress=done, make=_plant_factory(spec.cores())
        )
    finally:
        log.close()
    result = TourResult(spec, order, predicted, moves, cores, log.images)
    if recorder is not None:
        import rerun as rr

        recorder.stream.log("run/summary", rr.TextDocument(format_tour(result), media_type="text/markdown"))
        recorder.close()
    return result


# -- results --------------------------------------------------------------------------------
def format_tour(result: TourResult) -> str:
    """The summary table (Markdown): per core the errors by ground truth and by
    image, the time; then the total."""
    lines = [
        "| visit | core | target (um, um, deg) | true error (um, um, deg) | image error (um, um, deg) "
        "| outcome | time (s) |",
        "|---:|---|---|---|---|---|---:|",
    ]
    f = lambda v: f"{v[0]:+.3f}, {v[1]:+.3f}, {v[2]:+.5f}"
    for c in result.cores:
        t = c.target
        lines.append(
            f"| {c.visit} | {c.core} | {t[0]:.1f}, {t[1]:.1f}, {t[2]:+.1f} | {f(c.true_error)} "
            f"| {f(c.image_error)} | {c.outcome} | {c.time:.1f} |"
        )
    n_ok = sum(c.converged for c in result.cores)
    lines.append(
        f"\n{n_ok}/{len(result.order)} cores settled; total {result.total_time:.1f} s simulated "
        f"({sum(c.wall_time for c in result.cores):.0f} s wall); order {result.spec.order} "
        f"({' '.join(c.name for c in result.order)}), predicted tip time {result.predicted_time:.1f} s"
    )
    return "\n".join(lines)


TOUR_FILES = {
    "json": "summary.json",
    "md": "summary.md",
    "csv": "cores.csv",
    "parquet": "paths.parquet",
    "png": "tour.png",
}
"""The files ``write_tour`` writes in its folder, by kind."""


def write_tour(result: TourResult, out: Path) -> dict[str, Path]:
    """summary.json, summary.md (``format_tour``), cores.csv, paths.parquet
    (every tick of every move, with its core) and tour.png in ``out``."""
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    from ..report.figures import draw_tour

    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / v for k, v in TOUR_FILES.items()}
    spec = result.spec
    doc = {
        "tour": spec.name,
        "title": spec.title,
        "order": spec.order,
        "visits": [c.name for c in result.order],
        "predicted_tip_time_s": result.predicted_time,
        "total_time_s": result.total_time,
        "complete": result.complete,
        "controller": spec.controller,
        "plant": spec.plant,
        "seed": spec.seed,
        "cores": [dataclasses.asdict(c) for c in result.cores],
    }
    atomic_write(paths["json"], json.dumps(jsonable(doc), indent=1, allow_nan=False) + "\n")
    atomic_write(paths["md"], f"# {spec.title}\n\n{format_tour(result)}\n")
    rows = []
    for c in result.cores:
        row: dict[str, Any] = {
            "visit": c.visit,
            "core": c.core,
            "outcome": c.outcome,
            "converged": c.converged,
        }
        for key in ("target", "true_error", "image_error", "measured_error"):
            for axis, v in zip(("x_um", "y_um", "theta_deg"), getattr(c, key)):
                row[f"{key}_{axis}"] = v
        row |= {"time_s": c.time, "settle_time_s": c.settle_time, "wall_time_s": c.wall_time}
        rows.append(row)
    with atomic_path(paths["csv"]) as tmp:
        pcsv.write_csv(pa.Table.from_pylist(rows), tmp)
    tables = []
    for core, move in zip(result.cores, result.moves):
        n = len(move.samples["t"])
        tables.append(pa.table({"visit": np.full(n, core.visit), "core": [core.core] * n, **move.samples}))
    with atomic_path(paths["parquet"]) as tmp:
        pq.write_table(pa.concat_tables(tables), tmp)
    draw_tour(result, paths["png"])
    return paths
