"""Shared test fixtures.

* ``@pytest.mark.workspace_poses(every=N)`` on a test with a ``pose`` argument
  runs it at every N-th pose of ``WORKSPACE`` (a grid within +-10 mm and
  +-10 deg that ``check_reachable`` accepts); the ``workspace`` fixture gives
  the whole grid.
* ``make_controller(name, model, **config_fields)`` builds a registered
  controller for a model, with the twin's speed limit and control period
  unless told otherwise.
"""

from __future__ import annotations

import itertools
import math
import signal

import pytest

from stage_twin.controllers import Context, registry
from stage_twin.geometry import Pose, check_reachable
from stage_twin.params import GEOMETRY, ParameterError, TwinParams

# The Ctrl-C tests need SIGINT to interrupt, in this process and in the commands they
# start, however the suite was launched: a background job of a script starts with it
# ignored, and a process that starts so keeps ignoring it (as the command does).
signal.signal(signal.SIGINT, signal.default_int_handler)


def _workspace(xs=(-10e-3, -5e-3, 0.0, 5e-3, 10e-3), thetas=(-10, -5, 0, 5, 10)) -> list[Pose]:
    out = []
    for x, y, th in itertools.product(xs, xs, thetas):
        p = Pose(x, y, math.radians(th))
        try:
            check_reachable(p)
        except ParameterError:
            continue
        out.append(p)
    return out


WORKSPACE = _workspace()


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    marker = metafunc.definition.get_closest_marker("workspace_poses")
    if marker is not None and "pose" in metafunc.fixturenames:
        poses = WORKSPACE[:: marker.kwargs.get("every", 1)]
        ids = [f"{p.x * 1e3:g}mm_{p.y * 1e3:g}mm_{math.degrees(p.theta):g}deg" for p in poses]
        metafunc.parametrize("pose", poses, ids=ids)


@pytest.fixture
def workspace() -> list[Pose]:
    return list(WORKSPACE)


@pytest.fixture
def make_controller():
    def make(name: str, model, max_speed: float | None = None, **fields):
        entry = registry.entry(name)
        params = TwinParams()
        context = Context(
            model, GEOMETRY, params.servo.max_speed if max_speed is None else max_speed, params.control_period
        )
        return entry.factory(entry.config_type(**fields), context)

    return make
