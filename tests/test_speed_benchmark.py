"""benchmarks/speed.py runs and prints its figures (no timing is checked)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_speed_quick_physics_prints_finite_positive_figures(tmp_path: Path) -> None:
    out = tmp_path / "speed.json"
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "speed.py"),
            "--quick",
            "--only",
            "physics",
            "--json",
            str(out),
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert "machine:" in run.stdout and "mujoco" in run.stdout
    doc = json.loads(out.read_text())
    assert doc["sections"] == ["physics"]
    figures = doc["figures"]
    names = [f["name"] for f in figures]
    assert any(n.startswith("bare mj_step") for n in names)
    assert sum("rollout" in n and "steps" in n for n in names) == 2  # 1 and 2 threads
    lines = run.stdout.splitlines()
    for f in figures:
        assert f["section"] == "physics"
        assert math.isfinite(f["value"]) and f["value"] > 0, f
        for key in ("ratio", "real_time"):
            assert f[key] is None or (math.isfinite(f[key]) and f[key] > 0), f
        # The printed line: the name, then the same figure.
        (row,) = [r for r in lines if r.strip().startswith(f["name"])]
        printed = float(row.strip()[len(f["name"]) :].split()[0].replace(",", ""))
        assert math.isfinite(printed) and printed > 0
        assert math.isclose(printed, f["value"], rel_tol=0.01), (row, f)
