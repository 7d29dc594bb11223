"""The optional extras stay optional: the core imports none of their packages."""

from __future__ import annotations

import subprocess
import sys

EXTRAS = ("gymnasium", "pymmcore_plus", "useq")
"""The packages of the [gym] and [mm] extras."""

CORE = (
    "stage_twin",
    "stage_twin.cli",
    "stage_twin.loop",
    "stage_twin.study.experiments",
    "stage_twin.study.tour",
    "stage_twin.sensing.microscope",
    "stage_twin.report.recorder",
)


def test_the_core_imports_no_extra():
    code = (
        "import importlib, sys\n"
        f"for m in {CORE!r}: importlib.import_module(m)\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {EXTRAS!r}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "[]", out.stdout


def test_the_mm_extra_works_without_the_gym_extra():
    """``pip install -e ".[mm]"`` alone: the devices load with gymnasium absent
    (before, ``load_devices`` imported ``stage_twin.gym`` and so gymnasium)."""
    import pytest

    pytest.importorskip("pymmcore_plus")
    code = (
        "import sys\n"
        "sys.modules['gymnasium'] = None  # as if the [gym] extra were not installed\n"
        "from pymmcore_plus.experimental.unicore import UniMMCore\n"
        "import stage_twin.mm as mm\n"
        "core = UniMMCore()\n"
        "mm.load_devices(core, plant='kinematic')\n"
        "loaded = core.getXYStageDevice() != ''\n"
        # a core left to the interpreter's exit is finalized after the threads have ended,
        # and with the CPU shared the process then aborts (about 1 run in 3, two at once)
        "del core\n"
        "print(loaded)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("True"), (out.stdout, out.stderr[-800:])
