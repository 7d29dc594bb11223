"""Fit the `hardware` profile on Exp 1, then predict Exp 2 and 3 with no refit.

    python experiments/fit_hardware.py [--out runs/fit_hardware] [--workers 2]

What is fitted, on the paper's Exp 1 rows only (Table II, the paper's own
three-step controller, 5 trials, seed 0):
* ``microscope.scale_error``, in closed form from the I row's mean: the
  paper's I displacement is (|I_x| + |I_y|) / (|D_x| + |D_y|) = 1.0019 times
  the target's, so the image scale the hardware believed was 0.19 % large;
* the fiber cable's preload (``cable.preload``: the paper names the cable as
  the disturbance it could not compensate) and the image's shot noise
  (``microscope.photons``), on a grid, by the log-ratio score of
  ``stage_twin.study.calibration`` against the paper's M and I standard
  deviations in x and y. (The typical 5 mN preload was tried first: with it
  the paper's controller cannot finish Exp 1 on the twin, M std 1.09 mm
  against the paper's 0.23 um, so it is not consistent with the hardware.)
Not fitted (held at the typical values derived in ``stage_twin.params``): the
cable's stiffness, damping and bracket, the PZT stick-slip drive, the tissue
texture, vignetting and blur.
Then Exp 2 and 3 run with the best candidate, both controllers, and their M
and I rows are printed beside the paper's as predictions. Everything is
written to ``--out``: ``fit.json`` (every candidate, its score and rows) and
one results folder per run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from stage_twin.cli import OneLineParser, positive_int, run_script
from stage_twin.files import atomic_write, check_output_dir, path_argument, write_json
from stage_twin.params import ParameterError
from stage_twin.study.calibration import fit_profile
from stage_twin.study.experiments import (
    format_table2,
    load_experiment,
    run_experiment,
    twin_params,
    write_results,
)

BASE = {  # typical magnitudes (stage_twin.params: CableParams, StickSlipParams, MicroscopeParams .typical())
    "cable.stiffness": 0.375,
    "cable.damping": 0.04,
    "cable.bracket_stiffness": 3000.0,
    "stick_slip.step": 50e-9,
    "stick_slip.dead_band": 30e-9,
    "stick_slip.slip_probability": 0.02,
    "stick_slip.settle_time": 5e-3,
    "microscope.tissue_contrast": 0.25,
    "microscope.vignetting": 0.2,
    "microscope.blur": 1.0,
}
GRID = {
    "cable.preload": [0.0, 1e-3],
    "microscope.photons": [1000.0, 200.0],
}


def scale_error_from_exp1() -> float:
    """Closed form from the paper's Exp 1 I mean (module doc)."""
    spec = load_experiment("exp1")
    i_mean, d = spec.paper["paper_I"]["mean"], spec.target.to_user()
    return (abs(i_mean[0]) + abs(i_mean[1])) / (abs(d[0]) + abs(d[1])) - 1.0


def main(argv: list[str]) -> int:
    ap = OneLineParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=path_argument, default=Path("runs") / "fit_hardware")
    ap.add_argument("--workers", type=positive_int, default=2)
    ap.add_argument("--trials", type=positive_int, default=None, help="default: the paper's 5")
    args = ap.parse_args(argv)
    if args.trials is not None and args.trials < 2:
        raise ParameterError(f"--trials {args.trials}: the fit scores the trials' spread, give 2 or more")
    check_output_dir(args.out, "--out", targets=["table2_hardware.txt", "fit.json"])  # before the fit
    base = {**BASE, "microscope.scale_error": round(scale_error_from_exp1(), 5)}
    print(f"fitting on Exp 1: base {base}", flush=True)
    found = fit_profile(
        GRID,
        base=base,
        experiment="exp1",
        controller="sliding_mode",
        trials=args.trials,
        workers=args.workers,
        out=args.out / "fit",
    )
    for c in found:
        m, i = c.summary["measured"]["std"], c.summary.get("image", {}).get("std", [float("nan")] * 3)
        print(
            f"  score {c.score:.3f}: M std {m[0]:.2f}, {m[1]:.2f}  I std {i[0]:.2f}, {i[1]:.2f}  "
            f"{ {k: v for k, v in c.overrides.items() if k in GRID} }",
            flush=True,
        )
    best = found[0]
    print(f"best: {best.overrides}", flush=True)
    summaries = [best.summary]
    for controller in ("sliding_mode", "shooting"):
        for name in ("exp1", "exp2", "exp3") if controller == "shooting" else ("exp2", "exp3"):
            spec = load_experiment(name)
            results = run_experiment(
                spec,
                trials=args.trials,
                controller=controller,
                twin=twin_params("nominal", best.overrides),
                workers=args.workers,
            )
            summaries.append(write_results(args.out / "predict" / controller / name, spec, results))
            print(format_table2(summaries[-1:]), flush=True)
    table = format_table2(summaries)
    print(table)
    atomic_write(args.out / "table2_hardware.txt", table + "\n")
    write_json(
        args.out / "fit.json",
        {
            "fitted_on": "exp1, sliding_mode",
            "base": base,
            "grid": GRID,
            "best": best.overrides,
            "candidates": [
                {
                    "overrides": c.overrides,
                    "score": c.score,
                    "measured": c.summary["measured"],
                    "image": c.summary.get("image"),
                }
                for c in found
            ],
            "predicted": [
                {k: s[k] for k in ("experiment", "controller", "measured", "true", "converged", "trials")}
                | {"image": s.get("image")}
                for s in summaries[1:]
            ],
        },
    )
    print(json.dumps(best.overrides))
    return 0


if __name__ == "__main__":
    sys.exit(run_script(main, sys.argv[1:]))
