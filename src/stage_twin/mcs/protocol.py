"""The MCS ASCII programming interface as pure functions: framing, parsing, answers.

What each rule rests on (public sources; ``docs/hardware.md`` cites them):

* A command is ``:`` + command string + line feed (0x0a); an empty command
  (``:`` then LF) is ignored, and so is every character between a line feed
  and the next ``:``. The command string is a command name of upper-case
  letters and decimal parameters, ``<name>[param][,param]...``; answers have
  the same form, also led by ``:`` (the EPICS motorSmarAct driver parses
  replies as ``":%[A-Z]%i,%i"``).
* An error or an acknowledgement is ``E<sourceChannel>,<errorCode>``; source
  channel -1 is the system; code 0 acknowledges a command that answers
  nothing else (synchronous mode).
* Error codes (``ERRORS``) as SmarAct's MCS ASCII interface numbers them.

Choices of this module where the sources say nothing: a command longer than
``MAX_COMMAND`` bytes is answered ``E-1,3`` (overflow) once and the rest up
to its line feed dropped; a carriage return just before the line feed is
dropped (terminals send CR LF); a ``:`` inside a command starts a new one;
a command with a byte outside printable ASCII is a syntax error (1).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = [
    "ERRORS",
    "MAX_COMMAND",
    "STATUS",
    "Command",
    "LineBuffer",
    "ParseError",
    "answer",
    "error",
    "parse",
]

ERRORS = {
    0: "no error (acknowledge)",
    1: "syntax error",
    2: "invalid command",
    3: "overflow",
    4: "parse error",
    5: "too few parameters",
    6: "too many parameters",
    7: "invalid parameter",
    8: "wrong mode",
    129: "no sensor present",
    140: "sensor disabled",
    141: "command overridden",
    142: "end stop reached",
    143: "wrong sensor type",
    144: "could not find reference mark",
    146: "movement locked",
    147: "range limit reached",
    148: "physical position unknown",
    150: "command not processable",
    157: "permission denied",
}
"""The MCS ASCII error codes this device answers with (SmarAct's numbering, as
public clients list it: ALBA-Synchrotron/smaract ``controller.py``)."""

SYNTAX, INVALID_COMMAND, OVERFLOW, PARSE = 1, 2, 3, 4
TOO_FEW, TOO_MANY, INVALID_PARAMETER, WRONG_MODE = 5, 6, 7, 8
SENSOR_DISABLED, RANGE_LIMIT, NOT_PROCESSABLE, PERMISSION_DENIED = 140, 147, 150, 157

STATUS = {
    0: "stopped",
    1: "stepping",
    2: "scanning",
    3: "holding",
    4: "targeting",
    5: "move delay",
    6: "calibrating",
    7: "finding reference mark",
    9: "locked",
}
"""``GS`` status codes (EPICS motorSmarAct ``smarActMCSMotorDriver.cpp``; ALBA ``constants.py``)."""

STOPPED, HOLDING, TARGETING, FINDING_REF = 0, 3, 4, 7

MAX_COMMAND = 256
"""Longest command string taken [bytes] (chosen: the longest real command is
under 40; the EPICS driver's buffers are 50)."""

INT32 = (-(2**31), 2**31 - 1)
"""MCS parameters are 32-bit signed integers; beyond is an overflow (3)."""

_NAME = re.compile(r"[A-Z]+")
_INT = re.compile(r"[+-]?[0-9]+")
_FLOAT = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")


class ParseError(ValueError):
    """A command the device answers with an error code."""

    def __init__(self, code: int, channel: int = -1):
        super().__init__(f"E{channel},{code}")
        self.code, self.channel = code, channel


@dataclass(frozen=True)
class Command:
    """One command string: its name and its parameters as text."""

    name: str
    params: tuple[str, ...]

    def _count(self, n_min: int, n_max: int | None) -> None:
        """``n_min`` to ``n_max`` (default ``n_min``) parameters, else codes 5 / 6."""
        if len(self.params) < n_min:
            raise ParseError(TOO_FEW)
        if len(self.params) > (n_min if n_max is None else n_max):
            raise ParseError(TOO_MANY)

    def ints(self, n_min: int, n_max: int | None = None) -> tuple[int, ...]:
        """The parameters as integers, ``n_min`` to ``n_max`` of them (codes 5, 6, 1, 3)."""
        self._count(n_min, n_max)
        out = []
        for p in self.params:
            if not _INT.fullmatch(p):
                raise ParseError(SYNTAX)
            v = int(p)
            if not INT32[0] <= v <= INT32[1]:
                raise ParseError(OVERFLOW)
            out.append(v)
        return tuple(out)

    def floats(self, n_min: int, n_max: int | None = None) -> tuple[float, ...]:
        """The parameters as decimal numbers (the twin's extensions only)."""
        self._count(n_min, n_max)
        if not all(_FLOAT.fullmatch(p) for p in self.params):
            raise ParseError(SYNTAX)
        return tuple(float(p) for p in self.params)


def parse(text: bytes) -> Command:
    """A command string (without ``:`` and LF) -> Command; raises ParseError
    (1: bytes that are not printable ASCII or no command name)."""
    if any(b < 0x20 or b > 0x7E for b in text):
        raise ParseError(SYNTAX)
    s = text.decode("ascii")
    m = _NAME.match(s)
    if m is None:
        raise ParseError(SYNTAX)
    name, rest = m.group(), s[m.end() :]
    params = tuple(rest.split(",")) if rest else ()
    if any(not p for p in params):
        raise ParseError(SYNTAX)
    return Command(name, params)


def answer(name: str, *values: object) -> bytes:
    """``:<name><v1>,<v2>...`` + LF."""
    return f":{name}{','.join(str(v) for v in values)}\n".encode("ascii")


def error(code: int, channel: int = -1) -> bytes:
    """``:E<channel>,<code>`` + LF (code 0: the acknowledgement)."""
    return answer("E", channel, code)


class LineBuffer:
    """Framing of the byte stream: ``feed`` bytes, get back the complete command
    strings in order, and for each overlong one the overflow marker None."""

    def __init__(self, limit: int = MAX_COMMAND):
        self.limit = limit
        self._buf = bytearray()
        self._inside = False  # after ':' and before LF
        self._overflow = False  # the current command passed the limit

    def feed(self, data: bytes) -> list[bytes | None]:
        out: list[bytes | None] = []
        for chunk in re_split(data):
            if chunk == b"\n":
                if self._inside and not self._overflow:
                    cmd = bytes(self._buf)
                    if cmd.endswith(b"\r"):
                        cmd = cmd[:-1]
                    if cmd:  # an empty command is ignored
                        out.append(cmd)
                self._inside, self._overflow = False, False
                self._buf.clear()
            elif chunk == b":":
                self._inside, self._overflow = True, False
                self._buf.clear()
            elif self._inside and not self._overflow:
                if len(self._buf) + len(chunk) > self.limit:
                    out.append(None)
                    self._overflow = True
                    self._buf.clear()
                else:
                    self._buf += chunk
        return out


_SPLIT = re.compile(rb"(\n|:)")


def re_split(data: bytes) -> list[bytes]:
    """``data`` cut at every LF and ':' (each kept as its own piece)."""
    return [p for p in _SPLIT.split(data) if p]
