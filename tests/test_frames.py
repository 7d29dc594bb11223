"""The microscope's frames process (``stage_twin.report.frames``) on its own."""

import time
from pathlib import Path

import mujoco
import numpy as np
import pytest

from stage_twin.geometry import Pose
from stage_twin.report.frames import Frames, ScopeSpec

MANY_BODIES = 400


def _crowded_model() -> mujoco.MjModel:
    """A camera "microscope" over 400 free bodies: ~110 kB of scene state a frame."""
    bodies = "".join(
        f'<body pos="{0.001 * (i % 20)} {0.001 * (i // 20)} 0"><freejoint/><geom size="0.0003"/></body>'
        for i in range(MANY_BODIES)
    )
    camera = '<camera name="microscope" pos="0 0 0.05" fovy="2.75"/><site name="sample"/>'
    xml = f"""<mujoco><visual><global offwidth="480" offheight="480"/></visual>
      <worldbody>{camera}{bodies}</worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


@pytest.mark.timeout(120)
def test_large_states_and_raw_frames_do_not_block_both_ends_of_the_socket():
    """Eight frames of a large model (~110 kB of state each, more than the socket
    holds) with raw replies (691 kB each): the process reads its requests while it
    answers, so neither end waits on the other for good; every frame comes back,
    in order, each the image the in-process microscope takes of its state."""
    from stage_twin.sensing.microscope import scene_state

    model = _crowded_model()
    data = mujoco.MjData(model)
    spec = ScopeSpec(model, 480, None, 0, None, 0)
    assert len(scene_state(data)) * Frames.DEPTH > 500_000
    background, at_once = Frames(spec, background=True), Frames(spec, background=False)
    got, expected = [], []
    try:
        for tick in range(20):
            data.qpos[0] = 1e-4 * tick  # the first body moves across the view
            mujoco.mj_forward(model, data)
            for frames in (background, at_once):
                frames.submit(tick, 0.01 * tick, Pose(0.0, 0.0, 0.0), data, None, Pose(0.0, 0.0, 0.0))
            got += background.collect(wait=False)
        got += background.collect(wait=True)
        expected = list(at_once.collect(wait=True))
    finally:
        background.close()
        at_once.close()
    assert [f.tick for f in got] == list(range(20)) and all(f.error is None for f in got)
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a.image, b.image)
    assert not np.array_equal(got[0].image, got[-1].image)


def test_a_command_that_dies_with_frames_in_the_works_leaves_a_quiet_process_that_ends():
    """The command exits at once (``os._exit``, no clean-up) with frames still in the
    microscope's process: the process ends by itself (the end of its socket) and
    writes nothing to the terminal (no traceback of the frame it could not send)."""
    import subprocess
    import sys

    script = """
import os, mujoco
import stage_twin
from stage_twin.geometry import Pose
from stage_twin.plant.twin import Twin
from stage_twin.report.frames import Frames, ScopeSpec
twin = Twin()
frames = Frames(ScopeSpec(twin.model, 480, None, 0, None, 0), background=True)
for tick in range(8):
    frames.submit(tick, 0.0, Pose(0.0, 0.0, 0.0), twin.data, None, Pose(0.0, 0.0, 0.0))
print(frames._child.proc.pid, flush=True)
os._exit(0)
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    # run() returns once every holder of the stderr pipe has closed it: the process is
    # ending. It closes its files before it is gone (or a zombie for init to reap), so
    # on a loaded machine it may still be "R" for a moment: wait for it (not a time limit
    # on the test; 60 s only so that a process that never ends fails it).
    stat = Path(f"/proc/{int(done.stdout)}/stat")
    deadline = time.monotonic() + 60
    while stat.exists() and _state(stat) != "Z" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not stat.exists() or _state(stat) == "Z"


def _state(stat: Path) -> str:
    try:
        return stat.read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return "gone"
