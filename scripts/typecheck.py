"""Type-check stage_twin as it installs: ``python scripts/typecheck.py``.

The repository keeps ``controllers/``, ``models/`` and ``experiments/`` at the
top level and ``pyproject.toml`` maps them into the package
(``[tool.setuptools.package-dir]``); the editable install resolves that map
with an import hook, which mypy cannot follow. So this lays the package out
as the wheel does, in a temporary folder (the same files, copied by that
map), runs mypy on it and on ``benchmarks/`` and ``scripts/`` (not ``tests/``), and
prints every path as the repository's. Exit code: mypy's.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def stage(dest: Path) -> dict[str, str]:
    """Copy the package's Python files into ``dest`` by the package-dir map;
    returns {staged folder: repository folder} for the report."""
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    mapping = setup["package-dir"]
    back = {}
    for package in setup["packages"]:
        source = ROOT / mapping[package] if package in mapping else None
        if source is None:  # a subpackage of a mapped package
            parent = max((p for p in mapping if package.startswith(p + ".")), key=len)
            source = ROOT / mapping[parent] / package[len(parent) + 1 :].replace(".", "/")
        target = dest / package.replace(".", "/")
        target.mkdir(parents=True, exist_ok=True)
        for f in source.glob("*.py"):
            shutil.copy2(f, target / f.name)
        (target / "py.typed").touch()
        back[str(target)] = str(source.relative_to(ROOT))
    return back


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        back = stage(Path(tmp))
        run = subprocess.run(
            [
                sys.executable,
                "-m",
                "mypy",
                "--config-file",
                str(ROOT / "pyproject.toml"),
                str(Path(tmp) / "stage_twin"),
                "benchmarks",
                "scripts",
            ],
            cwd=ROOT,
            env={**__import__("os").environ, "MYPYPATH": tmp},
            capture_output=True,
            text=True,
        )
        text = run.stdout + run.stderr
        for staged, repo in sorted(back.items(), key=lambda kv: -len(kv[0])):
            text = text.replace(staged + "/", repo + "/")
        print(text, end="")
        return run.returncode


if __name__ == "__main__":
    sys.exit(main())
