"""Benchmark: wall time of one planning round of the shooting controller.

    python benchmarks/planner.py [--repeats 5] [--model physical paper]

Times ``plan_moves`` (the Gauss-Newton shooting plan, ``controllers/shooting.py``)
from realistic starts: the first round of Exp 2 and Exp 3 (from home to
[100 um, 100 um, +-10 deg]) and near-target rounds with um-scale errors, as
the later rounds see them. Prints the median and the fastest of ``--repeats``
runs [ms], the number of Gauss-Newton steps and the model end-pose miss. The
machine is shared: compare figures measured in one run.
"""

from __future__ import annotations

import argparse
import inspect
import math
import statistics
import time
from typing import Any

from stage_twin.controllers.shooting import _plan, plan_moves
from stage_twin.geometry import Pose
from stage_twin.kinematics import MODEL_NAMES, PassiveModel, make_model

HOME = Pose(0.0, 0.0, 0.0)
EXP2, EXP3 = Pose.from_user(100, 100, 10), Pose.from_user(100, 100, -10)


def _near(target: Pose, dx_um: float, dy_um: float, dtheta_deg: float) -> Pose:
    x, y, th = target.to_user()
    return Pose.from_user(x + dx_um, y + dy_um, th + dtheta_deg)


CASES = (
    ("exp2 first round", HOME, EXP2),
    ("exp3 first round", HOME, EXP3),
    ("exp2, 3 um off", _near(EXP2, -2.1, 1.4, -1.2e-3), EXP2),
    ("exp2, 0.3 um off", _near(EXP2, 0.25, -0.18, 3e-4), EXP2),
    ("exp3, 1 um off", _near(EXP3, 0.8, 0.6, -8e-4), EXP3),
)
"""(name, start, target): what the controller plans from and to."""


def plan_defaults() -> dict[str, Any]:
    """``plan_moves``' own defaults (as ``ShootingController`` uses them), for ``_plan``."""
    params = inspect.signature(plan_moves).parameters.values()
    return {p.name: p.default for p in params if p.default is not p.empty}


def time_case(model: PassiveModel, start: Pose, target: Pose, repeats: int) -> tuple[list[float], float, int]:
    """Wall times [s] of ``repeats`` plans from ``start`` to ``target``, the
    model end-pose miss [m] and the number of Gauss-Newton steps."""
    defaults = plan_defaults()
    times = []
    miss, steps = math.nan, 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, miss, steps = _plan(model, start, target, **defaults)
        times.append(time.perf_counter() - t0)
    return times, miss, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per case (median reported)")
    ap.add_argument("--model", nargs="+", choices=MODEL_NAMES, default=list(MODEL_NAMES))
    args = ap.parse_args()
    print(f"{'model':9s} {'case':18s} {'median ms':>10s} {'min ms':>8s} {'GN steps':>9s} {'miss (m)':>9s}")
    for name in args.model:
        model = make_model(name)
        for case, start, target in CASES:
            times, miss, steps = time_case(model, start, target, args.repeats)
            print(
                f"{name:9s} {case:18s} {statistics.median(times) * 1e3:10.1f} {min(times) * 1e3:8.1f} "
                f"{steps:9d} {miss:9.1e}"
            )


if __name__ == "__main__":
    main()
