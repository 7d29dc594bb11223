"""The TMA tour (tour_tma.toml) as a Micro-Manager acquisition: `python experiments/tour_mda.py`.

Needs the extra [mm] (`pip install -e ".[mm]"`). Loads the twin's devices into a
pymmcore-plus UniMMCore (``stage_twin.mm.load_devices``, the tour's cores on the
slide), runs the tour as a ``useq.MDASequence`` (one stage position per core, its
angle as the TwinTheta device's Position property: ``mm.tour_sequence``) through
``core.mda.run``, and prints per core the ground-truth error at its frame and the
frame's grey levels. Options: --plant kinematic (fast), --controller NAME, --seed N.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import stage_twin  # noqa: F401 (sets MUJOCO_GL before mujoco is imported)

TOUR = Path(__file__).resolve().parent / "tour_tma.toml"


def main(argv: list[str]) -> int:
    from stage_twin.controllers import registry

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=("twin", "kinematic"), default="twin")
    ap.add_argument("--controller", choices=registry.names(), default="shooting_path")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        from pymmcore_plus.experimental.unicore import UniMMCore

        from stage_twin import mm
    except ImportError:
        print("tour_mda: needs the [mm] extra: pip install -e '.[mm]'", file=sys.stderr)
        return 2

    core = UniMMCore()
    devices = mm.load_devices(core, controller=args.controller, plant=args.plant, seed=args.seed, tour=TOUR)
    sequence = mm.tour_sequence(TOUR)
    rows: list[tuple[str, list[float], list[float], int, int, float]] = []
    wall0 = time.perf_counter()

    def frame(img, event, meta) -> None:
        position = next(p for p in sequence.stage_positions if p.name == event.pos_name)
        angle = float((position.properties or [])[0][2])
        target = [float(position.x or 0.0), float(position.y or 0.0), angle]
        true = devices.true_pose().to_user()
        result = devices.stage.result
        assert result is not None  # a frame comes after its position's move
        rows.append(
            (
                event.pos_name,
                target,
                [a - b for a, b in zip(true, target)],
                int(img.min()),
                int(img.max()),
                result.sim_time,
            )
        )
        print(f"  {event.pos_name}: {result.outcome} in {result.sim_time:.1f} s simulated", flush=True)

    core.mda.events.frameReady.connect(frame)
    core.mda.run(sequence)
    wall = time.perf_counter() - wall0
    print("| core | target (um, um, deg) | true error (um, um, deg) | grey min-max | move (s) |")
    print("|---|---|---|---|---:|")
    for name, target, err, lo, hi, sim in rows:
        t = ", ".join(f"{v:.1f}" for v in target)
        e = f"{err[0]:+.3f}, {err[1]:+.3f}, {err[2]:+.5f}"
        print(f"| {name} | {t} | {e} | {lo}-{hi} | {sim:.1f} |")
    print(f"{len(rows)}/{len(sequence.stage_positions)} frames, {wall:.0f} s wall")
    core.unloadAllDevices()
    return 0 if len(rows) == len(sequence.stage_positions) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
