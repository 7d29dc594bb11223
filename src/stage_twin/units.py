"""Units: SI inside (m, rad, s), micrometres, millimetres and degrees for people.

One place for the conversion factors, so that no module has a private ``MM``
that means 1e-3 in one file and 1e3 in another. Multiply a value in SI by
``PER_M_UM`` to show it in um; multiply a value typed in um by ``M_PER_UM``
to get metres. Angles use ``math.degrees`` / ``math.radians`` (and numpy's)
through ``to_deg`` / ``from_deg``.
"""

from __future__ import annotations

import math

__all__ = [
    "M_PER_MM",
    "M_PER_NM",
    "M_PER_UM",
    "PER_M_MM",
    "PER_M_NM",
    "PER_M_UM",
    "apart",
    "from_deg",
    "to_deg",
]

M_PER_UM = 1e-6
"""Metres in one micrometre."""
M_PER_MM = 1e-3
"""Metres in one millimetre."""
M_PER_NM = 1e-9
"""Metres in one nanometre."""
PER_M_UM = 1e6
"""Micrometres in one metre."""
PER_M_MM = 1e3
"""Millimetres in one metre."""
PER_M_NM = 1e9
"""Nanometres in one metre."""

to_deg = math.degrees
"""Radians to degrees (for display)."""
from_deg = math.radians
"""Degrees (as typed) to radians."""


def apart(value: float, *bounds: float, decimals: int = 3) -> tuple[str, ...]:
    """``value`` and ``bounds`` as text with ``decimals`` decimals, or with as many
    more as it takes to show ``value`` differ from each bound it differs from
    (a message must not say 63.909 mm is outside [19.579, 63.909] mm, or that
    3600.0000000000005 s is not at most 3600 s)."""
    for d in range(decimals, 18):
        texts = [f"{v:.{d}f}" for v in (value, *bounds)]
        if all(texts[0] != t or value == b for t, b in zip(texts[1:], bounds)):
            return tuple(texts)
    return tuple(repr(float(v)) for v in (value, *bounds))
