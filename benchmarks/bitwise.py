"""Check: the closed loop gives bit-identical results before and after a change.

    python benchmarks/bitwise.py --save /tmp/before.npz   # on the old code
    python benchmarks/bitwise.py --check /tmp/before.npz  # on the new code

Runs a fixed set of seeded moves (every registered controller on Exp 1-3 of
Table II, two trials each; the kinematic plant of Fig. 7; the twin with the
typical cable and stick-slip drive; a pads4 stage) for ``--max-time``
simulated seconds each, and stores or compares, bit for bit, every result's
final true and measured pose, outcome, settle time and every per-tick sample
column. Exits 1 on the first difference it reports (all are listed).

Bit for bit holds on one machine only: the file records the machine's
floating-point signature (``stage_twin.machine.float_signature``), and
``--check`` against a file from another machine (or numpy SIMD level) is
refused with exit 2: record the baseline again there.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import json
import sys
from typing import Any

import numpy as np

from stage_twin.controllers import registry
from stage_twin.loop import MoveConfig, MoveResult, run_move
from stage_twin.machine import float_signature
from stage_twin.params import CableParams, FrictionParams, StickSlipParams, TwinParams
from stage_twin.study.experiments import TABLE2, load_experiment, trial_config, trial_seeds

MACHINE_KEY = "_machine"


def cases(max_time: float) -> list[tuple[str, MoveConfig, int]]:
    """(name, config, seed) of every checked move."""
    out = []
    for ctl in registry.names():
        for exp in TABLE2:
            config = trial_config(load_experiment(exp), controller=ctl, max_time=max_time)
            for i, seed in enumerate(trial_seeds(0, 2)):
                out.append((f"{ctl}/{exp}/trial{i}", config, seed))
    fig7 = trial_config(load_experiment("fig7"), max_time=max_time)
    out.append(("sliding_mode/fig7 (kinematic plant)", fig7, 0))
    disturbed = TwinParams(cable=CableParams.typical(), stick_slip=StickSlipParams.typical())
    pads = TwinParams(friction=dataclasses.replace(FrictionParams(), model="pads4"))
    for name, twin in (("cable+stick_slip", disturbed), ("pads4", pads)):
        for ctl in registry.names():
            config = trial_config(load_experiment("exp2"), controller=ctl, twin=twin, max_time=max_time)
            out.append((f"{ctl}/exp2/{name}", config, 7))
    return out


def _arrays(result: MoveResult) -> dict[str, np.ndarray]:
    out = {
        "final_true": np.asarray(result.final_true, float),
        "final_measured": np.asarray(result.final_measured, float),
        "scalars": np.array([result.converged, result.settle_time, result.sim_time], float),
    }
    out.update({f"samples/{k}": np.asarray(v) for k, v in result.samples.items()})
    return out


def _run(item: tuple[str, MoveConfig, int]) -> tuple[str, dict[str, np.ndarray], str]:
    name, config, seed = item
    r = run_move(config, seed=seed)
    return name, _arrays(r), r.outcome


def run_all(max_time: float, workers: int) -> dict[str, Any]:
    items = cases(max_time)
    with cf.ProcessPoolExecutor(max_workers=workers) as pool:
        done = list(pool.map(_run, items))
    flat: dict[str, Any] = {}
    for name, arrays, outcome in done:
        for key, value in arrays.items():
            flat[f"{name}|{key}"] = value
        flat[f"{name}|outcome"] = np.array(outcome)
    return flat


def compare(before: dict[str, Any], after: dict[str, Any]) -> list[str]:
    """Every key whose array differs in shape, dtype or any bit."""
    diffs = []
    for key in sorted(set(before) | set(after)):
        if key not in before or key not in after:
            diffs.append(f"{key}: only {'before' if key in before else 'after'}")
            continue
        a, b = np.asarray(before[key]), np.asarray(after[key])
        if a.shape != b.shape or a.dtype != b.dtype:
            diffs.append(f"{key}: shape/dtype {a.shape} {a.dtype} -> {b.shape} {b.dtype}")
        elif a.tobytes() != b.tobytes():
            diffs.append(f"{key}: values differ")
    return diffs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", help="write the results to this .npz")
    group.add_argument("--check", help="compare with the results in this .npz")
    ap.add_argument("--max-time", type=float, default=30.0, help="simulated seconds per move at most")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    here = json.dumps(float_signature(), sort_keys=True)
    if args.check:
        with np.load(args.check) as f:
            there = str(f[MACHINE_KEY]) if MACHINE_KEY in f.files else "unknown"
        if there != here:
            print(f"{args.check} was recorded on another machine ({there}; here {here}): save it again here")
            return 2
    flat = run_all(args.max_time, args.workers)
    moves = {k.split("|")[0] for k in flat}
    if args.save:
        np.savez(args.save, **{**flat, MACHINE_KEY: np.array(here)})
        print(f"saved {len(moves)} moves to {args.save}")
        return 0
    with np.load(args.check) as f:
        before = {k: f[k] for k in f.files if k != MACHINE_KEY}
    diffs = compare(before, flat)
    for d in diffs:
        print("DIFFERENT", d)
    finals = [k for k in flat if k.endswith("|final_true")]
    same = sum(1 for k in finals if k in before and before[k].tobytes() == flat[k].tobytes())
    print(
        f"{len(moves)} moves: final true poses bit-identical in {same}/{len(finals)}; "
        f"{'all arrays bit-identical' if not diffs else f'{len(diffs)} arrays differ'}"
    )
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
