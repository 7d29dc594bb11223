"""The Plant protocol: what the loop and the recorder may ask of a plant.

The twin (``plant.twin``) and the kinematic plant (``plant.kinematic``) both
meet it. The loop reads ``truth`` and calls ``set_pose`` and ``step``; the
recorder draws the plant through ``scene`` (static geometry),
``hinge_points`` and ``render_target`` (what a camera can render), so it
never reaches into a plant's internals.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ..geometry import Pose, Tips
from ..params import TwinParams

if TYPE_CHECKING:
    from ..sensing.sensors import Measurement, Sensors

__all__ = ["Plant", "SceneGeom", "SensingPlant", "SimulationError", "TruthSample"]


class SimulationError(RuntimeError):
    """The physics warned, or left what it can be trusted with."""


@dataclass(frozen=True)
class TruthSample:
    """Ground truth of a plant at one instant (SI)."""

    pose: Pose
    tips: Tips
    y_qb: float
    """Carriage position y_Q^B on its guide [m] (what the fiber-optic sensor sees)."""
    x_pb: float
    loop_residual: float
    """Largest opening of the two loop closures [m] (0 for a kinematic plant)."""
    servo_error: tuple[float, float]
    """PZT set-point minus position [m]."""


@dataclass(frozen=True)
class SceneGeom:
    """One static shape of a plant, for drawing (SI)."""

    name: str
    body: str
    """"world" (fixed) or "stage" (moves with the stage frame)."""
    kind: str
    """"box" (``size`` = half sizes) or "cylinder" (``size`` = radius, half length, 0)."""
    pos: np.ndarray
    """Centre in the body's frame [m]."""
    size: np.ndarray
    rgba: np.ndarray


class Plant(Protocol):
    """A stage the loop can drive: tip velocities in, ground truth out."""

    params: TwinParams

    @property
    def sim_time(self) -> float: ...

    def set_pose(self, pose: Pose) -> None:
        """Place the stage at ``pose`` at rest, tips where that pose puts them."""
        ...

    def step(self, u: np.ndarray) -> None:
        """Hold tip velocities u = [u1, u2] [m/s] for one control period."""
        ...

    def truth(self) -> TruthSample: ...

    def pose(self) -> Pose: ...

    def scene(self) -> list[SceneGeom]:
        """Static shapes to draw (may be empty)."""
        ...

    def hinge_points(self) -> np.ndarray:
        """World positions of the carriage hinges P and Q, 2 x 3 [m]."""
        ...

    def render_target(self) -> Any:
        """``(mujoco.MjModel, mujoco.MjData)`` for a camera, or None if nothing can be rendered."""
        ...


class SensingPlant(Plant, Protocol):
    """A plant whose sensors are read by a device (an MCS and a DAQ:
    ``stage_twin.mcs.client``): the loop asks it for this tick's
    ``Measurement`` instead of sampling ``Sensors`` on the ground truth, and
    lets it go with ``close``. ``sensors`` is the loop's, for its conversion
    (``Sensors.convert``: ADC counts to distance)."""

    def read_sensors(self, sensors: Sensors) -> Measurement: ...

    def close(self) -> None: ...
