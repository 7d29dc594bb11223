"""What every controller shares with the loop (and, in principle, the real stage).

The loop gives a controller the observed pose (``Estimate``, from the Table I
observer) and the clock, and takes back tip velocities; that is all it reads,
besides ``status`` for the logs and ``describe`` for the results. Each
controller reports its own status type: the fields it has, in SI, with their
units in ``UNITS`` so that recordings and plots can show them in um and deg.
"""

from __future__ import annotations

import dataclasses
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np

from stage_twin.geometry import Pose
from stage_twin.kinematics import PassiveModel
from stage_twin.params import StageGeometry
from stage_twin.sensing.observer import Estimate

__all__ = ["Config", "Context", "Controller", "Entry", "Status"]


@dataclass(frozen=True)
class Context:
    """What the loop tells every controller about the stage it drives (SI)."""

    model: PassiveModel
    """The passive-DOF model the controller plans with (paper Eq. 13 or the physical model)."""
    geometry: StageGeometry
    max_speed: float
    """PZT speed limit [m/s]."""
    period: float
    """Control period [s] (paper: 100 Hz)."""
    fiber_range: tuple[float, float] | None = None
    """The y_Q^B [m] the fiber-optic sensor reads (``Sensors.fiber_range``: its ADC
    saturates below 36.85 mm by default); None: not told (the guide travel)."""


@dataclass(frozen=True)
class Status:
    """Base of the controllers' status records: ``phase`` plus named SI signals."""

    phase: int
    """The controller's discrete state (its step or phase), logged on every change."""

    UNITS: ClassVar[dict[str, str]] = {}
    """Unit of each further field: "m", "rad" or "" (a pure number)."""
    PHASES: ClassVar[dict[int, str]] = {}
    """Name of each phase, for plots and logs."""

    def signals(self) -> dict[str, float]:
        """The fields other than ``phase`` as {name: value} (SI)."""
        return {name: float(getattr(self, name)) for name in _signal_names(type(self))}

    def signal_values(self) -> tuple[Any, ...]:
        """The values of ``signals``, in its order, as the fields hold them."""
        return _signal_getter(type(self))(self)


_SIGNAL_NAMES: dict[type, tuple[str, ...]] = {}
_SIGNAL_GETTERS: dict[type, Callable[[Status], tuple[Any, ...]]] = {}


def _signal_names(status_type: type) -> tuple[str, ...]:
    """The fields of a status type other than ``phase`` (looked up once per type)."""
    names = _SIGNAL_NAMES.get(status_type)
    if names is None:
        names = tuple(f.name for f in dataclasses.fields(status_type) if f.name != "phase")
        _SIGNAL_NAMES[status_type] = names
    return names


def _signal_getter(status_type: type) -> Callable[[Status], tuple[Any, ...]]:
    """A function from a status to its signals' values (made once per type)."""
    get = _SIGNAL_GETTERS.get(status_type)
    if get is None:
        names = _signal_names(status_type)
        if len(names) > 1:
            get = operator.attrgetter(*names)
        else:  # attrgetter of one name returns the value itself, of none it cannot be built
            get = lambda s, names=names: tuple(getattr(s, n) for n in names)
        _SIGNAL_GETTERS[status_type] = get
    return get


class Config(Protocol):
    """A controller's typed configuration: a frozen dataclass that checks itself."""

    def validate(self) -> Any:
        """Return self, or raise ``ParameterError`` naming the bad field and its limit."""
        ...


class Controller(Protocol):
    """Reset with a target; then observed poses and time in, tip velocities out."""

    def reset(self, target: Pose) -> None: ...

    def update(self, estimate: Estimate, t: float) -> np.ndarray:
        """Tip velocities [u1, u2] = [xdot_Q, ydot_P] [m/s] for the next period."""
        ...

    @property
    def status(self) -> Status:
        """What the controller did on its last update."""
        ...

    def describe(self) -> dict[str, Any]:
        """Facts of this controller for the results files (e.g. the sliding line's slope)."""
        ...


@dataclass(frozen=True)
class Entry:
    """One line of the controller registry (``registry.py``)."""

    name: str
    """What ``--controller`` and ``MoveConfig.controller`` call it."""
    description: str
    """One line for ``--help`` and the docs."""
    config_type: type[Config]
    """Its typed configuration (a frozen dataclass with ``validate()``); the default
    instance is the controller's default."""
    status_type: type[Status]
    """What its ``status`` returns: the signals (and their units) it reports."""
    factory: Callable[[Any, Context], Controller]
    """``factory(config, context)`` builds a controller ready for ``reset``."""
