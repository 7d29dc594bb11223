"""Fingerprint of the seeded results, to show a refactoring changed no number.

Runs, through the ``stage-twin`` command, Exp 1-3 with both controllers
(5 trials, seed 0), Fig. 7 with both controllers and a 4-case sweep, and
writes every result row without wall times as JSON::

    python scripts/behaviour_fingerprint.py write before.json   # on the old commit
    python scripts/behaviour_fingerprint.py write after.json    # on the new one
    python scripts/behaviour_fingerprint.py compare before.json after.json

``compare`` exits 1 and names the first differing value unless every number
is bit-identical. A file records the machine's floating-point signature
(``stage_twin.machine.float_signature``: CPU, numpy's SIMD targets, numpy and
MuJoCo versions); two files from machines whose signatures differ are
compared within ``OTHER_MACHINE_TOLERANCE`` instead, and ``compare`` says so
(the last digits of a simulated float depend on the SIMD kernels). About 6
minutes on two cores.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

DROP = ("wall_time",)
RESULT_KEYS = (
    "target",
    "true",
    "measured",
    "error_true",
    "converged",
    "reason",
    "settle_time_s",
    "sim_time_s",
    "seed",
    "slope_a",
)
"""What ``compare`` holds equal in a move summary (fig7.json): the results, not
its bookkeeping keys, which a refactoring may add (the slope where a
controller has one)."""


OTHER_MACHINE_TOLERANCE = 1e-3
"""Absolute, in the file's units (um, deg, s): a hundredth of the 0.1 um
settle band. Strings and booleans (outcome, converged) must still be equal."""

MACHINE_KEY = "_machine"


def _clean(row: dict) -> dict:
    return {k: v for k, v in row.items() if not any(d in k for d in DROP)}


def _run(*args: str) -> None:
    subprocess.run(["stage-twin", *args], check=False, stdout=subprocess.DEVNULL)


def fingerprint() -> dict:
    import pyarrow.parquet as pq

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for controller in ("sliding_mode", "shooting"):
            for exp in ("exp1", "exp2", "exp3"):
                d = root / controller
                _run("experiment", exp, "--controller", controller, "--seed", "0", "--out", str(d))
                rows = pq.read_table(d / exp / "trials.parquet").to_pylist()
                out[f"{controller}/{exp}"] = [_clean(r) for r in rows]
            f = root / f"fig7_{controller}"
            _run("reproduce", "fig7", "--controller", controller, "--out", str(f))
            name = "fig7.json" if controller == "sliding_mode" else f"fig7_{controller}.json"
            out[f"fig7/{controller}"] = _clean(json.loads((f / "fig7" / name).read_text()))
        s = root / "sweep"
        _run(
            "sweep",
            "exp1",
            "--param",
            "friction.stage_base_mu=0.05,0.5",
            "--param",
            "servo.kp=1e5,1e6",
            "--max-time",
            "30",
            "--out",
            str(s),
        )
        out["sweep"] = [
            _clean(r) for p in sorted(s.glob("part-*.parquet")) for r in pq.read_table(p).to_pylist()
        ]
    return out


def _nan(v) -> bool:
    return v is None or (isinstance(v, float) and v != v)  # JSON null stands for NaN


def _diff(a, b, path="", tolerance: float = 0.0) -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                if _nan(a.get(k)) and _nan(b.get(k)):
                    continue  # a NaN stand-in (e.g. the slope of a controller without a line) dropped
                return f"{path}/{k}: present in only one file"
            d = _diff(a[k], b[k], f"{path}/{k}", tolerance)
            if d:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{path}: {len(a)} vs {len(b)} entries"
        for i, (x, y) in enumerate(zip(a, b)):
            d = _diff(x, y, f"{path}[{i}]", tolerance)
            if d:
                return d
        return None
    same = a == b or (_nan(a) and _nan(b))
    if not same and tolerance and _number(a) and _number(b):
        same = abs(a - b) <= tolerance
    return None if same else f"{path}: {a!r} != {b!r}"


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "write":
        from stage_twin.files import jsonable  # NaN as null: strict JSON
        from stage_twin.machine import float_signature

        found = {MACHINE_KEY: float_signature(), **fingerprint()}
        text = json.dumps(jsonable(found), indent=1, sort_keys=True, default=str, allow_nan=False)
        Path(argv[1]).write_text(text)
        return 0
    if len(argv) == 3 and argv[0] == "compare":
        a, b = (json.loads(Path(p).read_text()) for p in argv[1:])
        machines = a.pop(MACHINE_KEY, None), b.pop(MACHINE_KEY, None)
        tolerance = 0.0
        if machines[0] is None or machines[0] != machines[1]:
            tolerance = OTHER_MACHINE_TOLERANCE
            print(
                f"recorded on different machines ({machines[0]} / {machines[1]}): "
                f"numbers compared within {tolerance} (um, deg, s), not bit for bit"
            )
        for d in (a, b):
            for k in [k for k in d if k.startswith("fig7/")]:
                d[k] = {key: d[k][key] for key in RESULT_KEYS if key in d[k]}
        d = _diff(a, b, tolerance=tolerance)
        rows = sum(len(v) if isinstance(v, list) else 1 for v in a.values())
        print(d or (f"within {tolerance}: {rows} rows" if tolerance else f"bit-identical: {rows} rows"))
        return 1 if d else 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
