"""The twin as a virtual MCS: round-trip latency, a realtime move, lockstep equivalence.

    python benchmarks/mcs_latency.py            # all three (about 3 minutes on two cores)
    python benchmarks/mcs_latency.py --quick    # short: 500 round trips, 1 trial of 10 s
    python benchmarks/speed.py --only mcs       # the same figures in speed.py's report

Each part starts its own ``stage-twin serve-mcs --port 0`` process (127.0.0.1):

* latency: ``GP0`` and ``MPA0,<nm>,0`` round trips on a realtime server (the
  physics stepping at 100 Hz beside them), p50 and p99 against the 10 ms
  control period;
* realtime move: ``stage-twin move --plant mcs://... --target -100 100 0`` on a
  realtime server: converged or not, true error, simulated and wall time;
* equivalence: ``experiment exp1`` trials in this process on the twin, and the
  same seeds through ``mcs://`` on a lockstep server; the largest difference of
  each result column and of the per-tick samples.

It prints figures and asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np


@contextmanager
def served(clock: str) -> Iterator[int]:
    """A ``serve-mcs`` process on a free port; yields the port; SIGTERM ends it
    (as Ctrl-C would; a SIGINT this script was started ignoring it would ignore too)."""
    cmd = [sys.executable, "-m", "stage_twin", "serve-mcs", "--port", "0", "--clock", clock]
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    try:
        assert proc.stdout is not None
        m = re.search(r":(\d+), 2 channels", proc.stdout.readline())
        if m is None:
            raise RuntimeError("serve-mcs did not start")
        yield int(m.group(1))
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()


def percentiles(samples: list[float]) -> dict[str, float]:
    a = np.array(samples) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "n": len(samples)}


def latency(n: int = 2000) -> dict[str, Any]:
    """Round trips of GP0 and MPA0 on a realtime server [ms]."""
    with served("realtime") as port:
        sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        f = sock.makefile("rb")

        def rt(command: bytes) -> float:
            t0 = time.perf_counter()
            sock.sendall(command)
            f.readline()
            return time.perf_counter() - t0

        for _ in range(50):  # warm up
            rt(b":GP0\n")
        gp = [rt(b":GP0\n") for _ in range(n)]
        mpa = [rt(b":MPA0,%d,0\n" % (1000 * (i % 2))) for i in range(n)]
        sock.close()
    return {"GP": percentiles(gp), "MPA": percentiles(mpa)}


MOVE = [sys.executable, "-m", "stage_twin", "move", "--target", "-100", "100", "0", "--json"]


def realtime_move(max_time: float = 30.0) -> dict[str, Any]:
    """``stage-twin move`` through mcs:// on a realtime server (Exp 1's target)."""
    with served("realtime") as port:
        t0 = time.perf_counter()
        r = subprocess.run(
            [*MOVE, "--plant", f"mcs://127.0.0.1:{port}", "--max-time", str(max_time)],
            capture_output=True,
            text=True,
            timeout=max_time + 120,
        )
        wall = time.perf_counter() - t0
    s = json.loads(r.stdout)
    return {
        "converged": s["converged"],
        "reason": s["reason"],
        "error_true_um": s["error_true"][:2],
        "error_true_deg": s["error_true"][2],
        "sim_time_s": s["sim_time_s"],
        "move_wall_s": s["wall_time_s"],
        "command_wall_s": wall,
    }


def equivalence(trials: int = 5, max_time: float | None = None) -> dict[str, Any]:
    """Exp 1 in this process and through mcs:// (lockstep), trial by trial."""
    from stage_twin.study.experiments import load_experiment, run_trial, trial_config, trial_seeds

    spec = load_experiment("exp1")
    options: dict[str, Any] = {} if max_time is None else {"max_time": max_time}
    seeds = trial_seeds(0, trials)
    inproc = [run_trial(trial_config(spec, **options), s) for s in seeds]
    with served("lockstep") as port:
        url = f"mcs://127.0.0.1:{port}"
        served_runs = [run_trial(trial_config(spec, plant=url, **options), s) for s in seeds]
    rows = []
    for a, b in zip(inproc, served_runs):
        n = min(len(a.samples["t"]), len(b.samples["t"]))
        first = min(
            (
                int(np.flatnonzero(a.samples[k][:n] != b.samples[k][:n])[0])
                for k in ("x_q", "y_p")
                if np.any(a.samples[k][:n] != b.samples[k][:n])
            ),
            default=n,
        )
        rows.append(
            {
                "seed": a.seed,
                "outcome": [a.outcome, b.outcome],
                "settle_time_s": [a.settle_time, b.settle_time],
                "true_diff_um": (np.abs(a.final_true[:2] - b.final_true[:2]) * 1e6).max(),
                "true_diff_deg": math.degrees(abs(a.final_true[2] - b.final_true[2])),
                "measured_diff_um": (np.abs(a.final_measured[:2] - b.final_measured[:2]) * 1e6).max(),
                "image_diff_um": (np.abs(np.subtract(a.image, b.image)[:2])).max()
                if a.image and b.image
                else math.nan,
                "first_differing_tick": first,
                "ticks": [len(a.samples["t"]), len(b.samples["t"])],
                "tip_diff_nm_first_second": float(
                    np.max(
                        np.abs(
                            np.r_[
                                a.samples["x_q"][:100] - b.samples["x_q"][:100],
                                a.samples["y_p"][:100] - b.samples["y_p"][:100],
                            ]
                        )
                    )
                    * 1e9
                ),
                "wall_s": [a.wall_time, b.wall_time],
                "bit_identical": all(np.array_equal(a.samples[k], b.samples[k]) for k in a.samples),
            }
        )
    return {"trials": rows}


def report(quick: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {}
    out["latency"] = lat = latency(500 if quick else 2000)
    for k in ("GP", "MPA"):
        print(
            f"mcs: {k} round trip on localhost (realtime server): p50 {lat[k]['p50_ms']:.3f} ms, "
            f"p99 {lat[k]['p99_ms']:.3f} ms over {lat[k]['n']} (control period 10 ms)",
            flush=True,
        )
    out["realtime_move"] = mv = realtime_move(10.0 if quick else 30.0)
    print(
        f"mcs: realtime move to [-100 um, 100 um, 0 deg]: "
        f"{'converged' if mv['converged'] else 'NOT converged'} "
        f"({mv['reason']}), true error [{mv['error_true_um'][0]:+.3f}, {mv['error_true_um'][1]:+.3f}] um, "
        f"{mv['sim_time_s']:.2f} s simulated in {mv['move_wall_s']:.2f} s wall",
        flush=True,
    )
    out["equivalence"] = eq = equivalence(1 if quick else 5, 10.0 if quick else None)
    for r in eq["trials"]:
        print(
            f"mcs: exp1 seed {r['seed']}: in-process {r['outcome'][0]} / mcs {r['outcome'][1]}; "
            f"final true pose differs by {r['true_diff_um']:.4f} um and {r['true_diff_deg']:.2e} deg, "
            f"measured by {r['measured_diff_um']:.4f} um, image by {r['image_diff_um']:.4f} um; "
            f"settle {r['settle_time_s'][0]:.2f} / {r['settle_time_s'][1]:.2f} s; tips first differ at "
            f"tick {r['first_differing_tick']} (first second: {r['tip_diff_nm_first_second']:.2f} nm); "
            f"bit-identical: {r['bit_identical']}; wall {r['wall_s'][0]:.1f} / {r['wall_s'][1]:.1f} s",
            flush=True,
        )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None, metavar="PATH")
    args = ap.parse_args(argv)
    out = report(args.quick)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
