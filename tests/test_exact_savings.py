"""The twin's exact savings (models/README.md, "Timestep and solver"): work
that MuJoCo would do for nothing is skipped, the trajectory stays the same
bit for bit, and what the skipped work would serve still works when it is
there (the cable's tendons and damping, the pads' contacts, a user's
MuJoCo callbacks)."""

import dataclasses

import mujoco
import numpy as np
import pytest

import stage_twin.plant.twin as twin_module
from stage_twin.params import CableParams, FrictionParams, StickSlipParams, TwinParams
from stage_twin.plant.twin import CABLE_TENDONS, Twin, has_damping, stop_mujoco_profiler

D = mujoco.mjtDisableBit
SKIPPED = D.mjDSBL_MIDPHASE | D.mjDSBL_DAMPER
"""The flags ``Twin`` sets that change with the model (besides sensor and island)."""

PADS4 = TwinParams(friction=dataclasses.replace(FrictionParams(), model="pads4"))
CABLE = TwinParams(cable=CableParams.typical(), stick_slip=StickSlipParams.typical())


def _commands() -> list[tuple[float, float]]:
    """Tip velocities [m/s] per tick: slow, a stop, fast, faster."""
    return [(1e-4, -6e-5)] * 30 + [(0.0, 0.0)] * 10 + [(-2e-3, 1e-3)] * 30 + [(5e-3, 5e-3)] * 10


def _every_step(twin: Twin) -> list[bytes]:
    """qpos, qvel and act after every physics step of ``_commands``."""
    m, d = twin.model, twin.data
    out = []
    for u in _commands():
        d.ctrl[:] = u
        for _ in range(twin.params.substeps):
            mujoco.mj_step(m, d)
            out.append(d.qpos.tobytes() + d.qvel.tobytes() + d.act.tobytes())
    return out


@pytest.mark.parametrize("params", [TwinParams(), PADS4], ids=["default", "pads4"])
def test_savings_leave_every_step_bit_identical(params, monkeypatch):
    """Against the same twin with the cable's tendons loaded (at zero force)
    and MuJoCo's midphase and damper passes on."""
    fast = Twin(params)
    assert fast.model.ntendon == 0 and fast.model.opt.disableflags & SKIPPED == SKIPPED
    load = twin_module._load_model
    monkeypatch.setattr(twin_module, "_load_model", lambda *a, **kw: load(*a, **{**kw, "cable": True}))
    full = Twin(params)
    full.model.opt.disableflags &= ~SKIPPED
    full.reset()
    assert full.model.ntendon == len(CABLE_TENDONS)
    steps = _every_step(fast)
    assert steps == _every_step(full)
    assert len(steps) == len(_commands()) * params.substeps


def test_cable_keeps_its_tendons_and_damping():
    twin = Twin(CABLE)
    m = twin.model
    assert [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, i) for i in range(m.ntendon)] == list(
        CABLE_TENDONS
    )
    assert has_damping(m) and not m.opt.disableflags & D.mjDSBL_DAMPER
    for _ in range(20):
        twin.step((2e-3, -1e-3))
    assert np.any(twin.data.qfrc_damper != 0)  # the cable's damper acts on the stage
    assert np.linalg.norm(twin.cable_force()) > 0


def test_default_twin_has_no_cable_and_no_damping():
    twin = Twin()
    assert twin.model.ntendon == 0 and not has_damping(twin.model)
    assert np.all(twin.cable_force() == 0)


@pytest.mark.parametrize("model, pads", [("pads3", 3), ("pads4", 4)])
def test_pads_still_touch_the_base_without_midphase(model, pads):
    twin = Twin(TwinParams(friction=dataclasses.replace(FrictionParams(), model=model)))
    assert twin.model.opt.disableflags & D.mjDSBL_MIDPHASE
    d = twin.data
    assert d.ncon == pads
    geom = lambda name: mujoco.mj_name2id(twin.model, mujoco.mjtObj.mjOBJ_GEOM, name)
    touching = [{int(d.contact.geom[i][0]), int(d.contact.geom[i][1])} for i in range(d.ncon)]
    assert touching == [{geom("base_surface"), geom(f"pad_{i}")} for i in range(1, pads + 1)]


def test_profiler_is_off_after_a_twin():
    twin = Twin()
    twin.step((1e-4, 0.0))
    timer = twin.data.timer[mujoco.mjtTimer.mjTIMER_STEP]
    assert timer.number > 0 and timer.duration == 0.0


def test_profiler_stays_when_a_callback_is_set():
    """A timer or any other mjcb_* callback someone set survives (and the
    trajectory does not depend on the timer)."""
    calls = []

    def clock() -> float:
        calls.append(1)
        return float(len(calls))

    reference = Twin()
    reference.step((1e-4, 0.0))
    try:
        mujoco.set_mjcb_time(clock)
        twin = Twin()
        assert mujoco.get_mjcb_time() is clock
        twin.step((1e-4, 0.0))
        assert calls and twin.data.timer[mujoco.mjtTimer.mjTIMER_STEP].duration > 0
        assert twin.data.qpos.tobytes() == reference.data.qpos.tobytes()
    finally:
        mujoco.set_mjcb_time(None)

    # A Python control callback: set after the twin (MuJoCo's compiler calls
    # it with a model the bindings do not know, and raises).
    def control(m, d):
        return None

    try:
        mujoco.set_mjcb_control(control)
        stop_mujoco_profiler()
        assert mujoco.get_mjcb_control() is control
    finally:
        mujoco.set_mjcb_control(None)
    stop_mujoco_profiler()
