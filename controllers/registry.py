"""The controller registry: name -> factory, typed config and a one-line description.

The CLI's choices, ``MoveConfig``, sweeps, plots and recordings read this
table, so adding a controller is one new module (a controller class, its
config and status dataclasses and an ``ENTRY``) plus one ``register`` line
below (safe-control-gym keeps its controllers the same way).
"""

from __future__ import annotations

from typing import Any

from stage_twin.params import ParameterError

from . import shooting, shooting_envelope, shooting_path, sliding_mode
from .base import Context, Controller, Entry

__all__ = ["REGISTRY", "build", "entry", "names", "register"]

REGISTRY: dict[str, Entry] = {}
"""Every known controller by name, in the order registered (the first is the default)."""


def register(item: Entry) -> Entry:
    """Add a controller (a name already taken is refused)."""
    if item.name in REGISTRY:
        raise ValueError(f"controller {item.name!r} is registered already")
    REGISTRY[item.name] = item
    return item


def names() -> tuple[str, ...]:
    return tuple(REGISTRY)


def entry(name: str) -> Entry:
    """The registry entry of ``name``; a one-line ParameterError for an unknown name."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ParameterError(f"controller = {name!r} must be one of {', '.join(REGISTRY)}") from None


def build(name: str, config: Any, context: Context) -> Controller:
    """A controller ``name`` with ``config`` (None: its default config)."""
    item = entry(name)
    if config is None:
        config = item.config_type()
    if not isinstance(config, item.config_type):
        raise ParameterError(
            f"controller {name!r} takes a {item.config_type.__name__}, not a {type(config).__name__}"
        )
    return item.factory(config, context)


register(sliding_mode.ENTRY)
register(shooting.ENTRY)
register(shooting_path.ENTRY)
register(shooting_envelope.ENTRY)
