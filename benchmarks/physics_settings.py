"""Study: cost and accuracy of the physics step against timestep and solver settings.

    python benchmarks/physics_settings.py                 # speed, loop residual, creep (~2 min)
    python benchmarks/physics_settings.py --table2        # + Table II on every setting (long)
    python benchmarks/physics_settings.py --table2 --only default dt=2e-4
    python benchmarks/physics_settings.py --cached       # + the Table II runs already cached

For each setting (``SETTINGS``: the default, other timesteps with the control
period a whole number of steps and the loops at solref = 2 timestep, and the
solver options of ``TwinParams.solver``) it measures, in one run:

* speed: physics steps/s and real-time factor of ``Twin.step`` on the move
  of ``tests/test_twin.py`` (u = (0.1, -0.06) mm/s from home), CPU time of
  this process (the machine is shared: CPU time is less sensitive to the
  other processes than wall time), ``--repeats`` chunks interleaved over
  the settings, medians;
* move change: how far the final pose of that 10 s move is from the
  default's (the same measure as Table II's change, below): the open-loop
  error of the step, no controller to amplify or hide it;
* loop residual: the largest loop opening at the ticks of that 10 s move;
* creep: how far the stage moves in the 10 s after that move stops (the
  PZT servos hold their set-points; the servo's lag under the friction load
  relaxes as far as the contact lets the stage slide), and in 10 s from rest
  at home and at (3 mm, -2 mm, 8 deg) (``test_no_creep_while_pzts_hold``):
  position change plus theta change at the plate's edge (56 mm), nm;
* with ``--table2``: Table II (``run_experiment`` of Exp 1-3, 5 trials,
  ``--seed``) with every registered controller, and for each trial the change
  of its final true pose from the default setting's, same seed: max of
  |delta O| and |delta theta| x 56 mm, nm, worst over all, apart for the
  trials that settled under both settings and the others (timed out, or
  stopped at a sensor or guide end), and per controller; how many trials
  changed outcome; the worst ground-truth error of the trials that settled;
  the largest loop residual of all ticks; CPU time of the Table II runs.

Table II results are cached per setting in ``--out`` (JSON), so an
interrupted study resumes; delete the folder to measure again.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import resource
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from stage_twin.controllers import registry
from stage_twin.geometry import Pose
from stage_twin.params import SolverParams, TwinParams
from stage_twin.plant.twin import Twin
from stage_twin.study.experiments import TABLE2, load_experiment, run_experiment

EDGE = 0.056
"""Half the plate's side [m]: a theta change is shown as the move of the plate's edge."""
MOVE_U = (1e-4, -6e-5)
"""Tip velocities of the test move [m/s] (tests/test_twin.py)."""
CREEP_POSES = (Pose(0.0, 0.0, 0.0), Pose(3e-3, -2e-3, math.radians(8.0)))


def _solver(**kw: Any) -> TwinParams:
    return TwinParams(solver=dataclasses.replace(SolverParams(), **kw))


SETTINGS: dict[str, TwinParams] = {
    "default": TwinParams(),
    "dt=1.25e-4": TwinParams(timestep=0.01 / 80),
    "dt=1.5625e-4": TwinParams(timestep=0.01 / 64),
    "dt=2e-4": TwinParams(timestep=0.01 / 50),
    "dt=5e-4": TwinParams(timestep=0.01 / 20),
    "noslip=5": _solver(noslip_iterations=5),
    "noslip=1": _solver(noslip_iterations=1),
    "noslip=0": _solver(noslip_iterations=0),
    "pyramidal": _solver(cone="pyramidal"),
    "tolerance=1e-6": _solver(tolerance=1e-6),
    "iterations=5": _solver(iterations=5),
    "dt=1.7857e-4": TwinParams(timestep=0.01 / 56),
    "dt=1.25e-4,noslip=0": TwinParams(
        timestep=0.01 / 80, solver=dataclasses.replace(SolverParams(), noslip_iterations=0)
    ),
    "dt=1.5625e-4,noslip=0": TwinParams(
        timestep=0.01 / 64, solver=dataclasses.replace(SolverParams(), noslip_iterations=0)
    ),
    "dt=1.5625e-4,tolerance=1e-6": TwinParams(
        timestep=0.01 / 64, solver=dataclasses.replace(SolverParams(), tolerance=1e-6)
    ),
}
"""The settings compared; "default" is ``TwinParams()`` (dt 1e-4 s, elliptic cone,
20 no-slip iterations, tolerance 1e-8, 100 iterations)."""


def describe(p: TwinParams) -> str:
    s = p.solver
    return (
        f"dt {p.timestep:g} s, {s.cone}, noslip {s.noslip_iterations}, "
        f"tol {s.tolerance:g}, iter {s.iterations}"
    )


def _change(a: Pose, b: Pose) -> float:
    """How far apart two poses are: max of |delta O| and |delta theta| x ``EDGE``."""
    return max(math.hypot(b.x - a.x, b.y - a.y), abs(b.theta - a.theta) * EDGE)


def _moved(a: Pose, b: Pose) -> float:
    return math.hypot(b.x - a.x, b.y - a.y) + abs(b.theta - a.theta) * EDGE


# -- speed, residual, creep -------------------------------------------------
def speed(settings: dict[str, TwinParams], repeats: int, seconds: float) -> dict[str, dict[str, float]]:
    """Median physics steps/s (CPU time) of ``Twin.step`` on the test move,
    ``repeats`` chunks of ``seconds`` simulated, interleaved over settings."""
    twins = {k: Twin(p) for k, p in settings.items()}
    rates: dict[str, list[float]] = {k: [] for k in settings}
    for _ in range(repeats):
        for k, twin in twins.items():
            twin.reset()
            ticks = round(seconds / twin.params.control_period)
            t0 = time.process_time()
            for _ in range(ticks):
                twin.step(MOVE_U)
            rates[k].append(ticks * twin.params.substeps / (time.process_time() - t0))
    out = {}
    for k, v in rates.items():
        steps = statistics.median(v)
        out[k] = {"steps_per_s": steps, "real_time": steps * settings[k].timestep}
    return out


def accuracy(params: TwinParams) -> dict[str, Any]:
    """On the 10 s test move: the largest loop residual at its ticks [m] and
    the final state; then creep: how far the stage moves in the 10 s after
    the PZTs stop (the servo's lag under the friction load relaxes), and in
    10 s from rest at ``CREEP_POSES`` [m, theta at the plate edge]."""
    twin = Twin(params)
    ticks = round(10.0 / params.control_period)
    residual = 0.0
    for _ in range(ticks):
        twin.step(MOVE_U)
        residual = max(residual, twin.loop_residual())
    final = twin.data.qpos.copy()
    stop = twin.pose()
    for _ in range(ticks):
        twin.step((0.0, 0.0))
    after_move = _moved(stop, twin.pose())
    from_rest = 0.0
    for pose in CREEP_POSES:
        twin.set_pose(pose)
        a = twin.pose()
        for _ in range(ticks):
            twin.step((0.0, 0.0))
        from_rest = max(from_rest, _moved(a, twin.pose()))
    return {
        "loop_residual": residual,
        "creep_after_move": after_move,
        "creep_from_rest": from_rest,
        "qpos": final,
        "pose": stop,
    }


# -- Table II ---------------------------------------------------------------
def _cpu() -> float:
    """CPU seconds of this process and its finished worker processes."""
    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def table2(params: TwinParams, seed: int, workers: int) -> dict[str, Any]:
    """Final true poses, targets, outcomes and the largest loop residual of
    Table II with every controller (JSON-ready)."""
    out: dict[str, Any] = {"trials": [], "wall_s": 0.0}
    t0, c0 = time.perf_counter(), _cpu()
    for ctl in registry.names():
        for exp in TABLE2:
            spec = load_experiment(exp)
            results = run_experiment(spec, seed=seed, workers=workers, controller=ctl, twin=params)
            for i, r in enumerate(results):
                out["trials"].append(
                    {
                        "controller": ctl,
                        "experiment": exp,
                        "trial": i,
                        "seed": r.seed,
                        "target": r.config.target.as_array().tolist(),
                        "final_true": [float(v) for v in r.final_true],
                        "converged": r.converged,
                        "outcome": r.outcome,
                        "sim_time": r.sim_time,
                        "loop_residual_max": float(np.max(r.samples["loop_residual"])),
                    }
                )
    out["wall_s"] = time.perf_counter() - t0
    out["cpu_s"] = _cpu() - c0
    return out


def change(base: dict[str, Any], other: dict[str, Any]) -> dict[str, Any]:
    """Worst change of a trial's final true pose from ``base`` [m]: max of
    |delta O| and |delta theta| x ``EDGE``; per controller and over all, and
    apart for the trials that settled under both settings ("settled") and
    the others ("not settled": timed out or otherwise ended in either), with
    how many trials each group holds and how many changed outcome."""
    keyed = {(t["controller"], t["experiment"], t["trial"]): t for t in base["trials"]}
    worst: dict[str, float] = {}
    groups: dict[str, dict[str, float]] = {g: {"n": 0, "worst": 0.0} for g in ("settled", "not settled")}
    flips = 0
    for t in other["trials"]:
        b = keyed[(t["controller"], t["experiment"], t["trial"])]
        assert b["seed"] == t["seed"]
        delta = _change(Pose(*b["final_true"]), Pose(*t["final_true"]))
        worst[t["controller"]] = max(worst.get(t["controller"], 0.0), delta)
        g = groups["settled" if t["converged"] and b["converged"] else "not settled"]
        g["n"] += 1
        g["worst"] = max(g["worst"], delta)
        flips += t["outcome"] != b["outcome"]
    return {"all": max(worst.values()), "per": worst, "groups": groups, "flips": flips}


def truth_error(result: dict[str, Any]) -> dict[str, Any]:
    """Per controller: trials settled, and the worst ground-truth error of those [m, rad]."""
    out: dict[str, Any] = {}
    for t in result["trials"]:
        o = out.setdefault(t["controller"], {"settled": 0, "trials": 0, "pos": 0.0, "theta": 0.0})
        o["trials"] += 1
        if t["converged"]:
            e = np.subtract(t["final_true"], t["target"])
            o["settled"] += 1
            o["pos"] = max(o["pos"], math.hypot(e[0], e[1]))
            o["theta"] = max(o["theta"], abs(e[2]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=list(SETTINGS), help="settings to measure (default: all)")
    ap.add_argument("--repeats", type=int, default=7, help="interleaved speed chunks per setting")
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated seconds per speed chunk")
    ap.add_argument("--table2", action="store_true", help="also run Table II on each setting (long)")
    ap.add_argument(
        "--cached",
        action="store_true",
        help="show the Table II columns of the settings already in --out (runs none)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2, help="worker processes for Table II")
    ap.add_argument("--out", type=Path, default=Path("runs/physics_settings"), help="Table II cache")
    args = ap.parse_args()
    names = args.only or list(SETTINGS)
    if (args.table2 or args.cached) and "default" not in names:
        names = ["default", *names]
    settings = {k: SETTINGS[k] for k in names}
    for k, p in settings.items():
        print(f"{k:15s} {describe(p)}")
    rates = speed(settings, args.repeats, args.seconds)
    acc = {k: accuracy(p) for k, p in settings.items()}
    results: dict[str, dict[str, Any]] = {}
    if args.table2 or args.cached:
        args.out.mkdir(parents=True, exist_ok=True)
        for k, p in settings.items():
            path = args.out / f"{k}.json"
            if path.is_file():
                results[k] = json.loads(path.read_text())
            elif args.table2:
                print(f"Table II, {k} ...", flush=True)
                results[k] = table2(p, args.seed, args.workers)
                path.write_text(json.dumps(results[k], indent=1))
    ref = rates.get("default")
    cols = [
        "setting",
        "steps/s",
        "RT x",
        "cost",
        "same bits",
        "move change nm",
        "residual nm",
        "creep nm (move)",
        "creep nm (rest)",
    ]
    if results:
        cols += [
            "Table II change nm",
            "settled / not settled nm",
            "per controller nm",
            "Table II residual nm",
            "Table II CPU s",
            "settled; worst true error",
        ]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for k in settings:
        r, a = rates[k], acc[k]
        cost = ref["real_time"] / r["real_time"] if ref else math.nan
        same = "yes" if "default" in acc and a["qpos"].tobytes() == acc["default"]["qpos"].tobytes() else "no"
        row = [
            k,
            f"{r['steps_per_s']:.0f}",
            f"{r['real_time']:.1f}",
            f"{cost:.2f}",
            same,
            f"{_change(acc['default']['pose'], a['pose']) * 1e9:.3g}" if "default" in acc else "",
            f"{a['loop_residual'] * 1e9:.3f}",
            f"{a['creep_after_move'] * 1e9:.1f}",
            f"{a['creep_from_rest'] * 1e9:.3f}",
        ]
        if k in results:
            ch = change(results["default"], results[k])
            row.append(f"{ch['all'] * 1e9:.3g}")
            row.append(
                "; ".join(f"{g} ({v['n']:.0f}) {v['worst'] * 1e9:.3g}" for g, v in ch["groups"].items())
                + f"; outcome changed {ch['flips']}"
            )
            row.append(", ".join(f"{c} {v * 1e9:.3g}" for c, v in ch["per"].items()))
            row.append(f"{max(t['loop_residual_max'] for t in results[k]['trials']) * 1e9:.1f}")
            row.append(f"{results[k]['cpu_s']:.0f}" if "cpu_s" in results[k] else "")
            row.append(
                "; ".join(
                    f"{c} {e['settled']}/{e['trials']}, {e['pos'] * 1e9:.0f} nm, "
                    f"{math.degrees(e['theta']):.1e} deg"
                    for c, e in truth_error(results[k]).items()
                )
            )
        elif results:
            row += [""] * 6
        print("| " + " | ".join(row) + " |")
    print(
        "steps/s: Twin.step on the test move, CPU time, median; RT x: simulated / CPU seconds; "
        "cost: CPU per simulated second / the default's; same bits: the test move's final qpos "
        "equals the default's bit for bit; move change: its final pose from the default's "
        "(max of |delta O| and |delta theta| x 56 mm)"
    )


if __name__ == "__main__":
    main()
