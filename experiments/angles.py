"""How far the stage turns from home, on the twin: targets [0, 0, theta] from
0 to +-27.5 deg in 2.5 deg steps, per controller (``stage_twin.study.angles``).

    python experiments/angles.py [--controller shooting_path --controller shooting]
        [--step 2.5] [--max-time 300] [--workers 1] [--out runs/angles]

Writes angles.json, angles.md (the table of docs/controller.md) and angles.png.
"""

import sys
from pathlib import Path

from stage_twin.cli import OneLineParser, finite_number, max_time_s, positive_int, run_script, seed_int
from stage_twin.controllers import registry
from stage_twin.files import check_output_dir, path_argument
from stage_twin.study.angles import ANGLE_FILES, angle_targets, format_angles, run_angles, write_angles


def main(argv: list[str]) -> int:
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", action="append", choices=registry.names(), default=None)
    p.add_argument("--step", type=finite_number, default=2.5, help="angle step [deg] (default 2.5)")
    p.add_argument("--max-time", type=max_time_s, default=300.0, help="simulated-time limit per move [s]")
    p.add_argument("--seed", type=seed_int, default=0)
    p.add_argument("--workers", type=positive_int, default=1)
    p.add_argument("--out", type=path_argument, default=Path("runs") / "angles")
    args = p.parse_args(argv)
    controllers = args.controller or ["shooting_path", "shooting"]
    targets = angle_targets(args.step)  # refuses a step that is not > 0
    check_output_dir(args.out, "--out", targets=ANGLE_FILES.values())  # before the first move

    def progress(a):
        print(
            f"{a.controller:14s} {a.target_deg:+6.1f} deg: {a.outcome:12s} reached {a.reached!s:5s} "
            f"theta {a.final_deg:+8.4f} deg, nearest {a.nearest_limit} "
            f"{a.nearest_mm[a.nearest_limit]:.2f} mm, "
            f"{a.sim_time:.0f} s sim, {a.wall_time:.0f} s wall",
            flush=True,
        )

    runs = run_angles(controllers, targets, args.max_time, args.seed, args.workers, progress)
    paths = write_angles(runs, args.out)
    print(format_angles(runs))
    print("written: " + ", ".join(str(v) for v in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(run_script(main, sys.argv[1:]))
