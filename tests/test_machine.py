"""The floating-point signature of a machine, and the fingerprint comparison
that holds files from one machine bit for bit and from two within a stated
tolerance (README, "Development")."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from stage_twin.machine import float_signature, numpy_simd

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "behaviour_fingerprint.py"


def test_signature_names_what_decides_the_last_digits():
    sig = float_signature()
    assert set(sig) == {"cpu", "machine", "numpy", "numpy_simd", "mujoco"}
    assert all(isinstance(t, str) and t for t in sig["numpy_simd"])


def test_limiting_numpys_simd_shows_in_the_signature():
    """NPY_DISABLE_CPU_FEATURES (numpy's documented switch) takes effect in a new
    process and the signature tells the two apart, where the machine has targets
    beyond the baseline to switch off."""
    here = numpy_simd()
    if not here:
        pytest.skip("numpy uses no SIMD target beyond its baseline on this CPU: nothing to limit")
    # On top of what this process already has switched off (a child's variable replaces it).
    off = [*os.environ.get("NPY_DISABLE_CPU_FEATURES", "").split(), *here]
    env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": " ".join(off)}
    code = "import json; from stage_twin.machine import numpy_simd; print(json.dumps(numpy_simd()))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == []


def _compare(tmp_path: Path, a: dict, b: dict) -> subprocess.CompletedProcess:
    pa, pb = tmp_path / "a.json", tmp_path / "b.json"
    pa.write_text(json.dumps(a))
    pb.write_text(json.dumps(b))
    return subprocess.run(
        [sys.executable, str(SCRIPT), "compare", str(pa), str(pb)], capture_output=True, text=True
    )


ROWS = {"sweep": [{"true": [1.0, 2.0], "converged": True, "reason": "settled"}]}


def _with(machine: dict | None, **change) -> dict:
    rows = {"sweep": [{**ROWS["sweep"][0], **change}]}
    return rows if machine is None else {"_machine": machine, **rows}


def test_fingerprints_of_one_machine_compare_bit_for_bit(tmp_path):
    m = float_signature()
    same = _compare(tmp_path, _with(m), _with(m))
    assert same.returncode == 0 and "bit-identical: 1 rows" in same.stdout
    off = _compare(tmp_path, _with(m), _with(m, true=[1.0 + 1e-12, 2.0]))
    assert off.returncode == 1 and "/sweep[0]/true[0]" in off.stdout


def test_fingerprints_of_two_machines_compare_within_the_tolerance_and_say_so(tmp_path):
    here, there = float_signature(), {**float_signature(), "cpu": "another CPU"}
    near = _compare(tmp_path, _with(here), _with(there, true=[1.0 + 1e-6, 2.0]))
    assert near.returncode == 0 and "recorded on different machines" in near.stdout
    assert "within 0.001: 1 rows" in near.stdout
    far = _compare(tmp_path, _with(here), _with(there, true=[1.01, 2.0]))
    assert far.returncode == 1 and "/sweep[0]/true[0]" in far.stdout
    outcome = _compare(tmp_path, _with(here), _with(there, converged=False))
    assert outcome.returncode == 1 and "converged" in outcome.stdout
    unknown = _compare(tmp_path, _with(None), _with(None, true=[1.0 + 1e-6, 2.0]))
    assert unknown.returncode == 0 and "recorded on different machines" in unknown.stdout
