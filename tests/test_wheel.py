"""The package as a user installs it: build the wheel, install it into a fresh
venv and run the command from a folder that is not the repository."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--outdir", str(out), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (path,) = out.glob("stage_twin-*.whl")
    return path


def test_the_wheel_holds_one_top_level_package_with_its_data(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"stage_twin"}, top
    for data in (
        "stage_twin/models/stage.xml",
        "stage_twin/experiments/exp1.toml",
        "stage_twin/controllers/registry.py",
        "stage_twin/py.typed",
        "stage_twin/mcs/server.py",
    ):
        assert data in names, data
    (entry_points,) = [n for n in names if n.endswith(".dist-info/entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert "[stage_twin.plants]" in text and "mcs = stage_twin.mcs.client:plant_from_url" in text


def test_the_installed_wheel_runs_from_any_directory(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    bin_dir = env_dir / "bin"
    pip = subprocess.run(
        [str(bin_dir / "pip"), "install", "--quiet", str(wheel)], capture_output=True, text=True
    )
    assert pip.returncode == 0, pip.stderr[-2000:]
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    run = lambda *a: subprocess.run(
        [str(bin_dir / "stage-twin"), *a], cwd=work, env=env, capture_output=True, text=True, timeout=600
    )
    # Both runs are too short to settle (the stage is still 0.2-0.5 mm away): they time out, exit code 1.
    move = run("move", "--target", "-20", "20", "0", "--max-time", "2", "--json")
    assert move.returncode == 1, move.stderr
    obj = json.loads(move.stdout)
    assert obj["controller"] == "sliding_mode" and obj["reason"] == "timeout"
    exp = run("experiment", "exp1", "--trials", "1", "--max-time", "3", "--out", "runs")
    assert exp.returncode == 1, exp.stderr
    assert "NOT converged (timeout)" in exp.stdout
    assert (work / "runs" / "exp1" / "trials.parquet").is_file()
    where = subprocess.run(
        [str(bin_dir / "python"), "-c", "import stage_twin; print(stage_twin.__file__)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
    )
    assert str(env_dir) in where.stdout  # the installed copy, not the repository
