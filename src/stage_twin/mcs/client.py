"""An MCS client that is a ``Plant``: ``--plant mcs://HOST:PORT``.

The loop drives it as it drives the twin, and the controller does not know
the difference. Each control tick:

* ``truth`` sends ``XTRUTH``, ``GP0``, ``GP1`` and ``XF`` in one write and
  reads their four answers (in lockstep they come with the step before:
  one round trip a tick); ``read_sensors`` turns the two
  positions [nm] and the fiber's ADC counts into the loop's ``Measurement``
  with the loop's own ``Sensors`` (its lookup table), as the paper's C++
  program did with the MCS and the DAQ;
* ``step(u)`` integrates the tip velocities into set-points, rounds them to
  the MCS's whole nanometres and sends ``MPA<ch>,<nm>,0`` for both channels
  (speed and acceleration control off, hold time 0: the channel follows its
  set-point and stops there), then in lockstep ``XSTEP`` (the server
  advances one control period), in realtime it waits for the next tick of
  its own 100 Hz clock.

``XTRUTH``, ``XF``, ``XSTEP`` and ``XRESET`` are the twin's extensions
(``mcs.device.EXTENSIONS``): ground truth for the result rows, the DAQ's
counts, the lockstep clock and ``set_pose``. A real MCS has none of them:
this client refuses one (``docs/hardware.md``, "On the real stage").
"""

from __future__ import annotations

import math
import socket
import time
from typing import Any

import numpy as np

from ..geometry import Pose, Tips
from ..params import ParameterError, TwinParams
from ..plant.base import SceneGeom, SimulationError, TruthSample
from ..sensing.sensors import Measurement, Sensors

__all__ = ["MCSConnection", "MCSError", "MCSPlant", "parse_url", "plant_from_url"]

NM = 1e-9
CONNECT_TIMEOUT = 10.0
"""How long to wait for the server to answer [s]."""
BUSY_WAIT = 5.0
"""How long to wait for a server that refuses: it serves one client at a
time, and a previous connection of this process may still be closing [s]."""


READINGS = ("XTRUTH", "GP0", "GP1", "XF")
"""What the client asks each tick: ground truth, the two positions, the fiber's counts."""


class MCSError(SimulationError):
    """The MCS connection failed or answered something unexpected."""


def parse_url(url: str) -> tuple[str, int]:
    """``mcs://HOST:PORT`` -> (host, port); raises ParameterError naming the limit."""
    scheme, sep, rest = url.partition("://")
    host, colon, port_text = rest.rpartition(":")
    host = host.strip("[]")
    if scheme != "mcs" or not sep or not colon or not host or not port_text.isdigit():
        raise ParameterError(f"--plant {url!r} must look like mcs://HOST:PORT")
    port = int(port_text)
    if not 1 <= port <= 65535:
        raise ParameterError(f"--plant {url!r}: port {port} must be in [1, 65535]")
    return host, port


class MCSConnection:
    """Synchronous MCS ASCII over TCP: commands out, one answer line each."""

    def __init__(self, host: str, port: int, timeout: float = CONNECT_TIMEOUT):
        self.where = f"mcs://{host}:{port}"
        try:
            self.sock = socket.create_connection((host, port), timeout=timeout)
        except OSError as exc:
            raise ParameterError(
                f"{self.where}: cannot connect ({exc.strerror or exc}); is stage-twin serve-mcs running?"
            ) from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._file = self.sock.makefile("rb")

    def query(self, *commands: str) -> list[str]:
        """Send the commands in one write, return their answers without ``:`` and LF."""
        try:
            self.sock.sendall(b"".join(b":" + c.encode("ascii") + b"\n" for c in commands))
            out = []
            for _ in commands:
                line = self._file.readline(65536)
                if not line.endswith(b"\n"):
                    raise MCSError(f"{self.where} closed the connection")
                text = line.decode("ascii", "replace").strip()
                if not text.startswith(":"):
                    raise MCSError(f"{self.where} answered {text[:40]!r}, not an MCS answer")
                out.append(text[1:])
            return out
        except OSError as exc:
            raise MCSError(f"{self.where}: {exc.strerror or exc}") from None

    def close(self) -> None:
        try:
            self._file.close()
            self.sock.close()
        except OSError:  # pragma: no cover - closing a broken socket
            pass


def _values(answer: str, name: str) -> list[str]:
    """The parameters of ``answer`` if it is ``name<params>``; else MCSError."""
    if not answer.startswith(name) or (len(answer) > len(name) and answer[len(name)].isalpha()):
        raise MCSError(f"expected a {name} answer, got {answer[:60]!r}")
    rest = answer[len(name) :]
    return rest.split(",") if rest else []


def _ack(answer: str, what: str) -> None:
    code = _values(answer, "E")
    if len(code) != 2 or code[1] != "0":
        raise MCSError(f"{what} answered E{','.join(code)}")


class MCSPlant:
    """A ``Plant`` (and sensing plant: ``read_sensors``) behind an MCS connection."""

    def __init__(
        self,
        url: str,
        params: TwinParams,
        seed: np.random.SeedSequence | int = 0,
        connection: Any = None,
    ):
        """``connection``: anything with ``query(*commands) -> answers`` and ``close``
        instead of a socket to ``url`` (e.g. a device in this process)."""
        self.params = params
        self.url = url
        self._seed = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        host, port = parse_url(url)
        self.conn: Any = None
        try:
            deadline = time.monotonic() + BUSY_WAIT
            while True:
                self.conn = connection if connection is not None else MCSConnection(host, port)
                first = self.conn.query("XV")[0]
                if first != "E-1,157" or connection is not None or time.monotonic() > deadline:
                    break
                self.conn.close()  # busy with another client: wait for it (BUSY_WAIT)
                time.sleep(0.05)
            if first == "E-1,157":
                self.conn.close()
                raise ParameterError(f"{url}: the server refused: it is serving another client")
            if first != "XV1":
                self.conn.close()
                raise ParameterError(
                    f"{url} answers XV with {first!r}: an MCS without the twin's extensions; "
                    "the fiber-optic sensor is read by a DAQ that mcs:// cannot reach (docs/hardware.md)"
                )
            clock, n, *_ = (*_values(self.conn.query("XCLK")[0], "XCLK"), "", "")
            period_us = round(params.control_period * 1e6)
            if n != str(period_us):
                self.conn.close()
                raise ParameterError(
                    f"{url}: the server's control period is {n} us, this run's {period_us} us "
                    "(give both the same --param control_period)"
                )
            self.lockstep = clock == "0"
            channels = _values(self.conn.query("GNC")[0], "N")
            if not channels or not channels[0].isdigit() or int(channels[0]) < 2:
                self.conn.close()
                raise ParameterError(f"{url}: the MCS has {channels} channels, the stage needs 2")
            for answer in self.conn.query("SCM0", "SCLS0,0", "SCLS1,0", "SCLA0,0", "SCLA1,0"):
                _ack(answer, "set-up (SCM, SCLS, SCLA)")
            lo, hi = params.geometry.pzt_range
            self._stroke = (math.ceil(lo / NM), math.floor(hi / NM))
            self._set = [0.0, 0.0]
            """The set-points this client has commanded [m], before rounding."""
            self._truth: TruthSample | None = None
            """This tick's ground truth (None once stepped)."""
            self._last: TruthSample | None = None
            self._readings: tuple[int, int, list[str]] | None = None
            self._time = 0.0
            self._next_tick = time.monotonic()
            self._refresh()
            self._set = list(self._setpoints)
        except MCSError as exc:  # the server went away or answered garbage during the set-up
            if self.conn is not None:
                self.conn.close()
            raise ParameterError(f"{url}: {exc}") from None

    # -- Plant ------------------------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return self._time

    def set_pose(self, pose: Pose) -> None:
        """The twin placed at ``pose`` at rest (``XRESET``, seeded as the in-process
        twin and sensors are for this run's seed)."""
        key = ",".join(str(k) for k in self._seed.spawn_key[:-1])
        seed = f",{self._seed.entropy}" + (f",{key}" if key else "")
        x, y, theta = (repr(float(v)) for v in (pose.x, pose.y, pose.theta))
        answer = self.conn.query(f"XRESET{x},{y},{theta}{seed}")[0]
        if answer.startswith("XERR"):
            raise SimulationError(answer[4:])
        _ack(answer, "XRESET")
        self._refresh()
        self._set = list(self._setpoints)  # from where the servos stand
        self._next_tick = time.monotonic()

    def step(self, u: np.ndarray | tuple[float, float]) -> None:
        """Hold tip velocities u [m/s] for one control period (module doc)."""
        try:
            ok = len(u) == 2 and math.isfinite(u[0]) and math.isfinite(u[1])
        except TypeError:
            ok = False
        if not ok:
            raise SimulationError(f"tip velocity command {u!r} is not two finite numbers")
        period = self.params.control_period
        lo, hi = self._stroke
        targets = []
        for i in range(2):
            self._set[i] += float(u[i]) * period
            targets.append(min(max(round(self._set[i] / NM), lo), hi))
        commands = [f"MPA{i},{targets[i]},0" for i in range(2)]
        self._truth, self._readings = None, None
        if self.lockstep:  # the step and the next tick's readings in one round trip
            a0, a1, stepped, *readings = self.conn.query(*commands, "XSTEP", *READINGS)
        else:
            (a0, a1), stepped, readings = self.conn.query(*commands), "", []
        for a in (a0, a1):
            _ack(a, "MPA")
        if self.lockstep:
            if stepped.startswith("XERR"):
                raise SimulationError(stepped[4:])
            _values(stepped, "XT")
            self._refresh(readings)
        else:
            self._next_tick += period
            delay = self._next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -1.0:  # fell behind by a second: start the clock again
                self._next_tick = time.monotonic()

    def _refresh(self, answers: list[str] | None = None) -> None:
        """Ground truth and this tick's readings (``READINGS``), in one round
        trip, or from their ``answers`` already read."""
        t, p0, p1, f = answers or self.conn.query(*READINGS)
        v = [float(x) for x in _values(t, "XTRUTH")]
        if len(v) != 11:
            raise MCSError(f"XTRUTH answered {len(v)} values, not 11")
        self._time = v[0]
        self._truth = self._last = TruthSample(
            pose=Pose(v[1], v[2], v[3]),
            tips=Tips(v[4], v[5]),
            y_qb=v[6],
            x_pb=v[7],
            loop_residual=v[8],
            servo_error=(v[9] - v[4], v[10] - v[5]),
        )
        readings = [_values(p, "P") for p in (p0, p1)]
        if any(len(r) != 2 for r in readings):
            raise MCSError(f"GP answered {p0!r}, {p1!r}")
        self._readings = (int(readings[0][1]), int(readings[1][1]), [f])
        self._setpoints = (v[9], v[10])

    def truth(self) -> TruthSample:
        if self._truth is None:
            self._refresh()
        assert self._truth is not None
        return self._truth

    def read_sensors(self, sensors: Sensors) -> Measurement:
        """This tick's readings as the loop's Measurement (``Sensors.convert``)."""
        if self._readings is None:
            self._refresh()
        assert self._readings is not None and self._truth is not None
        nm0, nm1, (fiber,) = self._readings
        if fiber.startswith("XFS"):
            counts, saturated = np.empty(0), float(fiber[3:])
        else:
            values = _values(fiber, "XF")
            counts, saturated = np.array([float(c) for c in values[1:]]), math.nan
        return sensors.convert(nm0 * NM, nm1 * NM, counts, saturated, self._truth.y_qb)

    def pose(self) -> Pose:
        try:
            return self.truth().pose
        except MCSError:
            if self._last is None:
                raise
            return self._last.pose  # the connection is gone: the last pose it told

    def scene(self) -> list[SceneGeom]:
        return []

    def hinge_points(self) -> np.ndarray:
        return np.full((2, 3), np.nan)

    def render_target(self) -> Any:
        return None

    def close(self) -> None:
        self.conn.close()


def plant_from_url(name: str, model: Any, params: TwinParams, seed: Any = 0) -> MCSPlant:
    """The ``stage_twin.plants`` entry point of ``mcs://`` (``loop.make_plant``)."""
    return MCSPlant(name, params, seed)
