"""How far the stage turns from home: targets [0, 0, theta] in steps of
2.5 deg, each one closed-loop move on the twin per controller, and how
close each range end came along the run (``experiments/angles.py``).

The paper turns its stage +-10 deg under control (a carriage reaches its
guide end on the way to the sliding line) and +-28.5 deg by hand with the
PZTs at home. The targets here go from 0 to the largest multiple of the step
that ``check_reachable`` accepts at O = home with the loop's margin
(+-27.5 deg: the angular range +-28.5 deg is the last limit there). For each
run: the outcome, the angle reached (the final one; for a run that did not
settle also the largest along the run), the final error by ground truth, and
for each range the smallest distance to its nearer end over every tick, from
the run's true samples (x_Q, y_P, y_Q^B; x_P^B from the true pose through
``geometry.guide_positions``): the PZT strokes, the guide travel of each
carriage, and the near end of the fiber sensor's range (ADC saturation,
``Sensors.fiber_range``).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_write, write_json
from ..geometry import Pose, check_reachable, guide_positions
from ..loop import MoveConfig, MoveResult, run_move
from ..params import GEOMETRY, ParameterError, StageGeometry, TwinParams
from ..sensing.sensors import Sensors
from ..units import PER_M_MM, PER_M_UM

__all__ = [
    "ANGLE_FILES",
    "LIMITS",
    "REACHED",
    "AngleRun",
    "angle_run",
    "angle_targets",
    "format_angles",
    "largest_reached",
    "limit_distances",
    "run_angles",
    "write_angles",
]

LIMITS = ("x_q", "y_p", "x_pb", "y_qb", "fiber")
"""The ranges whose nearest approach a run reports: PZT1 x_Q and PZT2 y_P
(stroke), carriages x_P^B and y_Q^B (guide travel), y_Q^B against the fiber
sensor's near end (ADC saturation)."""

REACHED = (0.5e-6, math.radians(0.02))
"""A target counts as reached when the move settled and its true final pose
is within 0.5 um (x, y) and 0.02 deg (the DESIGN.md bar of the shooting controller)."""


ANGLE_FILES = {"json": "angles.json", "md": "angles.md", "png": "angles.png"}
"""The files ``write_angles`` writes in its folder, by kind."""


def angle_targets(
    step_deg: float = 2.5, g: StageGeometry = GEOMETRY, margin: float = MoveConfig.limit_margin
) -> list[float]:
    """0, +-step, +-2 step, ... [deg], up to the largest |theta| for which
    ``check_reachable`` accepts [0, 0, theta] (each sign on its own); ``step_deg``
    must be in (0, the hand-rotation limit]."""
    top = math.degrees(g.hand_rotation_limit)
    if not (math.isfinite(step_deg) and 0 < step_deg <= top):
        raise ParameterError(f"--step {step_deg} deg must be in (0, {top:g}] (the angular range)")
    out = [0.0]
    for sign in (1.0, -1.0):
        k = 1
        while True:
            deg = sign * k * step_deg
            try:
                check_reachable(Pose(0.0, 0.0, math.radians(deg)), g, margin)
            except ParameterError:
                break
            out.append(deg)
            k += 1
    return sorted(out)


def limit_distances(samples: dict[str, np.ndarray], params: TwinParams) -> dict[str, float]:
    """Smallest distance [m] to the nearer end of each range in ``LIMITS`` over
    the samples of a run (true values; negative: beyond the end)."""
    g = params.geometry
    x_pb, _ = guide_positions(Pose(*np.array([samples["x"], samples["y"], samples["theta"]])), g)
    fiber_lo = Sensors(params.sensors, 0, g).fiber_range()[0]

    def inside(v: np.ndarray, lo: float, hi: float) -> float:
        return float(np.min(np.minimum(v - lo, hi - v)))

    return {
        "x_q": inside(samples["x_q"], *g.pzt_range),
        "y_p": inside(samples["y_p"], *g.pzt_range),
        "x_pb": inside(np.asarray(x_pb), *g.guide_travel),
        "y_qb": inside(samples["y_qb"], *g.guide_travel),
        "fiber": float(np.min(samples["y_qb"]) - fiber_lo),
    }


@dataclasses.dataclass(frozen=True)
class AngleRun:
    """One move from home to [0, 0, theta] (user units: um, deg, mm, s)."""

    controller: str
    target_deg: float
    outcome: str
    reason: str
    reached: bool
    """Settled and within ``REACHED`` of the target by ground truth."""
    final_deg: float
    """True theta at the end of the run."""
    extreme_deg: float
    """The true theta of largest |theta| along the run."""
    error_um_deg: tuple[float, float, float]
    """True final pose minus target: x [um], y [um], theta [deg]."""
    nearest_mm: dict[str, float]
    """``limit_distances`` [mm]."""
    sim_time: float
    wall_time: float
    plans: int | None
    """Plans moved (controllers that report it)."""
    cut_short: int | None = None
    """Moves the guard cut short (``shooting_path``; None: the controller has none)."""

    @property
    def nearest_limit(self) -> str:
        return min(self.nearest_mm, key=lambda k: self.nearest_mm[k])


def angle_run(r: MoveResult) -> AngleRun:
    """The ``AngleRun`` of a finished move."""
    s, target = r.samples, r.config.target
    err = r.final_true - target.as_array()
    reached = bool(r.converged and max(abs(err[0]), abs(err[1])) < REACHED[0] and abs(err[2]) < REACHED[1])
    theta = s["theta"]
    return AngleRun(
        controller=r.config.controller,
        target_deg=round(math.degrees(target.theta), 9),
        outcome=r.outcome,
        reason=r.reason,
        reached=reached,
        final_deg=math.degrees(float(r.final_true[2])),
        extreme_deg=math.degrees(float(theta[int(np.argmax(np.abs(theta)))])),
        error_um_deg=(float(err[0] * PER_M_UM), float(err[1] * PER_M_UM), math.degrees(float(err[2]))),
        nearest_mm={k: v * PER_M_MM for k, v in limit_distances(s, r.config.twin).items()},
        sim_time=float(r.sim_time),
        wall_time=float(r.wall_time),
        plans=r.controller_info.get("plans"),
        cut_short=r.controller_info.get("cut_short"),
    )


def _one(controller: str, deg: float, max_time: float, seed: int) -> AngleRun:
    config = MoveConfig(target=Pose(0.0, 0.0, math.radians(deg)), controller=controller, max_time=max_time)
    return angle_run(run_move(config, seed=seed))


def run_angles(
    controllers: Sequence[str],
    degs: Sequence[float] | None = None,
    max_time: float = 300.0,
    seed: int = 0,
    workers: int = 1,
    progress: Callable[[AngleRun], None] | None = None,
) -> list[AngleRun]:
    """Every (controller, target angle) as one move of the default twin from
    home (``seed``, no start jitter); in worker processes when ``workers`` > 1
    (the same results). Sorted by controller, then angle."""
    cases = [(c, float(d)) for c in controllers for d in (angle_targets() if degs is None else degs)]
    out: list[AngleRun] = []
    if workers > 1:
        with cf.ProcessPoolExecutor(max_workers=min(workers, len(cases))) as pool:
            futures = [pool.submit(_one, c, d, max_time, seed) for c, d in cases]
            for fut in cf.as_completed(futures):
                out.append(fut.result())
                if progress:
                    progress(out[-1])
    else:
        for c, d in cases:
            out.append(_one(c, d, max_time, seed))
            if progress:
                progress(out[-1])
    order = {c: i for i, c in enumerate(controllers)}
    return sorted(out, key=lambda a: (order[a.controller], a.target_deg))


def largest_reached(runs: Sequence[AngleRun], controller: str) -> tuple[float, float]:
    """(most negative, most positive) target angle [deg] reached by ``controller``
    with every smaller target of the same sign reached too."""
    by = {a.target_deg: a.reached for a in runs if a.controller == controller}
    ends = []
    for sign in (-1.0, 1.0):
        best = 0.0
        for d in sorted((d for d in by if d * sign > 0), key=abs):
            if not by[d]:
                break
            best = d
        ends.append(best)
    return ends[0], ends[1]


def format_angles(runs: Sequence[AngleRun]) -> str:
    """The table as Markdown: per controller and angle the outcome, the angle
    reached, the final error and the nearest approach to each range end."""
    head = (
        "| controller | target (deg) | outcome | reached (deg) | extreme (deg) | true error (um, um, deg) "
        "| x_Q | y_P | x_P^B | y_Q^B | fiber | sim (s) |\n"
        "|---|---:|---|---:|---:|---|---:|---:|---:|---:|---:|---:|"
    )
    rows = [head]
    for a in runs:
        e = a.error_um_deg
        near = a.nearest_limit
        cells = [f"**{a.nearest_mm[k]:.2f}**" if k == near else f"{a.nearest_mm[k]:.2f}" for k in LIMITS]
        rows.append(
            f"| {a.controller} | {a.target_deg:+.1f} | {a.outcome}{'' if a.reached else ' (not reached)'} "
            f"| {a.final_deg:+.4f} | {a.extreme_deg:+.2f} | {e[0]:+.3f}, {e[1]:+.3f}, {e[2]:+.5f} | "
            + " | ".join(cells)
            + f" | {a.sim_time:.1f} |"
        )
    return "\n".join(rows)


def write_angles(runs: Sequence[AngleRun], out: Path) -> dict[str, Path]:
    """angles.json (every run), angles.md (``format_angles`` and the largest
    angles reached) and angles.png (``report.figures.draw_angles``) in ``out``."""
    from ..report.figures import draw_angles

    out.mkdir(parents=True, exist_ok=True)
    paths = {k: out / v for k, v in ANGLE_FILES.items()}
    write_json(paths["json"], [dataclasses.asdict(a) for a in runs])
    lines = [format_angles(runs), ""]
    for c in dict.fromkeys(a.controller for a in runs):
        lo, hi = largest_reached(runs, c)
        lines.append(f"- {c}: reached every target from {lo:+.1f} deg to {hi:+.1f} deg")
    atomic_write(paths["md"], "\n".join(lines) + "\n")
    draw_angles(runs, paths["png"])
    return paths


def load_angles(path: Path) -> list[AngleRun]:
    """The runs of an angles.json."""
    rows: list[dict[str, Any]] = json.loads(Path(path).read_text())
    return [AngleRun(**{**r, "error_um_deg": tuple(r["error_um_deg"])}) for r in rows]
