"""benchmarks/speed.py runs and prints its figures (no timing is checked)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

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


def test_schedule_bound_hands_cases_out_in_order_to_the_first_free_worker(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import speed

    def sweep(walls: list[float]) -> Path:
        folder = tmp_path / "_".join(map(str, walls))
        folder.mkdir()
        for case_id, wall in enumerate(walls):
            pq.write_table(
                pa.Table.from_pylist([{"case_id": case_id, "wall_time_s": wall}]),
                folder / f"part-{case_id:06d}.parquet",
            )
        return folder

    # Case 2 (4 s) goes to worker 0 at 1 s, case 3 to worker 1 at 2 s: makespan 5 s
    # (longest first would give 4 s).
    assert speed.schedule_bound(sweep([1.0, 2.0, 4.0, 1.0])) == 8.0 / (2 * 5.0)
    # Cases 1-3 all go to worker 1 while worker 0 runs case 0: makespan 3 s (in turn: 4 s).
    assert speed.schedule_bound(sweep([3.0, 1.0, 1.0, 1.0])) == 1.0
    assert speed.schedule_bound(sweep([1.0, 2.0, 4.0, 1.0, 5.0]), workers=1) == 1.0


def test_the_benchmarks_sweep_of_many_cases_is_sweep_smalls_moves_on_a_larger_grid(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from stage_twin.study.sweep import build_cases, load_sweep_spec

    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import speed

    small = load_sweep_spec(ROOT / "experiments" / "sweep_small.toml")
    many = load_sweep_spec(speed.SWEEP)
    assert len(build_cases(many)) == 32  # 16 cases a worker on two
    assert (many.experiments, many.controllers, many.max_time) == (
        small.experiments,
        small.controllers,
        small.max_time,
    )
    grid = dict(many.grid)
    for name, values in small.grid:
        assert set(values) <= set(grid[name])
