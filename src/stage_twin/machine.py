"""What decides the last digits of a float from a run: the CPU, the SIMD
kernels numpy dispatches to at run time (``NPY_DISABLE_CPU_FEATURES`` limits
them), and the numpy and MuJoCo builds. Two runs of one seed give the same
bits on one machine; on machines whose signatures differ they may not, so a
result recorded elsewhere is compared within a tolerance (README,
"Development")."""

from __future__ import annotations

import importlib
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or what ``platform`` says."""
    try:
        for row in Path("/proc/cpuinfo").read_text().splitlines():
            if row.startswith("model name"):
                return row.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def numpy_simd() -> list[str]:
    """numpy's run-time SIMD targets in use beyond its baseline (``np.show_runtime``'s "found")."""
    try:  # private, hence no stubs; numpy._core from numpy 2.0, numpy.core before
        um = importlib.import_module("numpy._core._multiarray_umath")
    except ImportError:
        um = importlib.import_module("numpy.core._multiarray_umath")
    return [t for t in um.__cpu_dispatch__ if um.__cpu_features__.get(t)]


def float_signature() -> dict[str, object]:
    """CPU, numpy's SIMD targets, numpy and MuJoCo versions: equal signatures, equal bits."""
    import mujoco
    import numpy as np

    return {
        "cpu": cpu_model(),
        "machine": platform.machine(),
        "numpy": np.__version__,
        "numpy_simd": numpy_simd(),
        "mujoco": mujoco.__version__,
    }
