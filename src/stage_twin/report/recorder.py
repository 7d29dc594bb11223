"""Rerun recordings of closed-loop runs (rerun-sdk 0.41).

``RerunRecorder`` implements the ``Recorder`` protocol of ``stage_twin.loop``:
give it to ``run_move`` (or a factory of them to ``run_experiment``) and it
logs every tick of the run to a ``.rrd`` file, a running viewer
(``connect``) or a gRPC server of its own (``serve``)::

    from stage_twin.report.recorder import RerunRecorder
    with RerunRecorder(save="runs/move.rrd") as rec:
        result = run_move(config, seed=0, recorder=rec)

Timelines: ``sim_time`` (simulated time, a duration) and ``tick`` (control
tick, a sequence). Wall-clock ``log_time`` is not logged, so a file is a
function of (config, seed).

Entities (scalars in um, deg, um/s; the 3D scene in **mm**, world frame {W},
z up; ``report.scene``)::

    run/config            static TextDocument: JSON of dataclasses.asdict(config) and the seed
    run/summary           TextDocument at the end: JSON of result.summary()
    run/log               TextLog: start, phase changes, the outcome (WARN/ERROR if not converged)
    scene/...             the plant's shapes (scene/stage/... move with the stage), tips, hinges,
                          A, T, O, M, S, C, the circle of diameter PQ, PZT sliders, carriages
    state/{x_um, y_um, theta_deg, alpha_deg}          true state X
    state/{x_meas_um, y_meas_um, theta_meas_deg}      observed pose (Table I)
    target/{x_um, y_um, theta_deg}
    errors/{e_x_um, e_y_um, e_theta_deg}              target - estimate (what the controller sees)
    errors/true/{e_x_um, e_y_um, e_theta_deg}         target - truth
    controller/phase      the controller's step or phase
    controller/<signal>_<unit>                        its status signals (e.g. s2_um), from its Status
    inputs/{u1_um_s, u2_um_s}
    sensors/{x_q, y_p, y_qb}/{true_um, meas_um, error_um}
    plant/loop_residual_nm
    microscope/image      RGB image (JPEG) every ``microscope_every`` ticks (plants that render)
    microscope/sample     Points2D: the sample point (Eq. 29) drawn on the image
    microscope/markers    Points2D: the fiducial centroids found in the image
    microscope/{x_um, y_um, theta_deg}                image-measured pose of O
    microscope/error/{x_um, y_um, theta_deg}          image minus truth

Cost: per tick, ``tick`` copies the sample into a row of a buffer; every
``flush_every`` ticks the rows go out as columns, one ``send_columns`` per
entity (the scene with them, its labels, colours and sizes logged once, static).
The microscope's frames are rendered, measured and JPEG-encoded in a process of
their own (``microscope_background``; ``report.frames``), overlapping the physics
on another core; the main thread copies the scene's state at the frame's tick and
logs the finished frames, stamped at their ticks.

Robustness: ``finish`` always flushes and closes the stream (``close`` first
waits for every frame taken and logs it). Used as a
context manager, ``__exit__`` also closes it, and if the block raised, logs
the exception to ``run/log`` at ERROR level first: a run that dies midway
still leaves a complete, readable file. ``close`` is idempotent.
"""

from __future__ import annotations

import dataclasses
import errno
import ipaddress
import logging
import operator
import socket
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers.base import Status
from ..controllers.registry import entry
from ..files import OutputError, check_output_dir, check_writable_target, deferred_interrupt, dumps_json
from ..geometry import Pose, alpha_of_pose
from ..loop import SAMPLE_FIELDS
from ..params import ParameterError
from ..units import PER_M_NM, PER_M_UM
from .blueprint import SHOWN, default_blueprint, signal_path
from .frames import Frames, ScopeSpec
from .scene import ScalarColumns, SceneColumns, log_static_scene, time_columns

__all__ = [
    "APP_ID",
    "DEFAULT_BIND",
    "DEFAULT_CONNECT_URL",
    "DEFAULT_PORT",
    "RerunRecorder",
    "check_connect_url",
    "check_serve_address",
    "serve_url",
]

log = logging.getLogger(__name__)

DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_BIND = "127.0.0.1"
"""Address ``serve`` listens on: this machine only (the server has no authentication)."""
DEFAULT_PORT = 9876
"""Port ``serve`` listens on (Rerun's default)."""
APP_ID = "stage_twin"
NETWORK_FLUSH_TIMEOUT = 5.0
"""Seconds ``close`` waits for a viewer to take the data of a connect/serve recording."""
UM = PER_M_UM
_served: dict[str, Any] = {}
"""This process's gRPC server (``serve``): its ``url``, shared by later recorders,
and the ``stream`` that owns it (kept here: the server stops when that stream
is garbage-collected, and it must outlive the run that started it)."""

SERIES_STYLE = {
    "state/x_um": ("x", (31, 119, 180)),
    "state/y_um": ("y", (214, 39, 40)),
    "state/x_meas_um": ("x measured", (120, 170, 220)),
    "state/y_meas_um": ("y measured", (240, 130, 130)),
    "target/x_um": ("x target", (31, 119, 180)),
    "target/y_um": ("y target", (214, 39, 40)),
    "state/theta_deg": ("theta", (44, 160, 44)),
    "state/alpha_deg": ("alpha", (148, 103, 189)),
    "state/theta_meas_deg": ("theta measured", (140, 210, 140)),
    "target/theta_deg": ("theta target", (44, 160, 44)),
    "inputs/u1_um_s": ("u1 = xdot_Q", (31, 119, 180)),
    "inputs/u2_um_s": ("u2 = ydot_P", (214, 39, 40)),
    "errors/e_x_um": ("e_x", (31, 119, 180)),
    "errors/e_y_um": ("e_y", (214, 39, 40)),
    "errors/e_theta_deg": ("e_theta", (44, 160, 44)),
    "sensors/x_q/error_um": ("x_Q", (31, 119, 180)),
    "sensors/y_p/error_um": ("y_P", (214, 39, 40)),
    "sensors/y_qb/error_um": ("y_Q^B", (255, 127, 14)),
    "microscope/error/x_um": ("x", (31, 119, 180)),
    "microscope/error/y_um": ("y", (214, 39, 40)),
    "microscope/error/theta_deg": ("theta", (44, 160, 44)),
}
"""Legend name and colour of each plotted series."""

SIGNAL_COLORS = [(44, 160, 44), (255, 127, 14), (31, 119, 180), (148, 103, 189)]

SAMPLE_KEYS = tuple(k for k in SAMPLE_FIELDS if k != "valid")
"""The sample fields a buffered row keeps (then the target and the controller's signals)."""
_COL = {k: j for j, k in enumerate(SAMPLE_KEYS)}
_TARGET = len(SAMPLE_KEYS)
"""Column of the target's x in a buffered row (y, theta follow; then the signals)."""
_sample_values = operator.itemgetter(*SAMPLE_KEYS)
SENSORS = (("x_q", "x_q", "x_q_meas"), ("y_p", "y_p", "y_p_meas"), ("y_qb", "y_qb", "y_qb_meas"))
"""(entity, true, measured) sample keys of each sensor."""


def check_connect_url(url: str, what: str = "--connect") -> str:
    """Refuse a URL Rerun cannot connect to (checked by Rerun's own parser,
    without connecting); returns it."""
    import rerun as rr

    try:
        rr.GrpcSink(url)
    except (RuntimeError, ValueError, TypeError) as exc:
        first = (str(exc).strip().splitlines() or ["not a Rerun URL"])[0]
        raise ParameterError(f"{what} {url!r}: {first} (e.g. {DEFAULT_CONNECT_URL})") from None
    return url


def _ip(bind: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    if bind == "localhost":
        bind = "127.0.0.1"
    try:
        return ipaddress.ip_address(bind)
    except ValueError:
        raise ParameterError(
            f"--bind {bind!r} is not an IP address "
            "(e.g. 127.0.0.1: this machine only; 0.0.0.0: every interface)"
        ) from None


def serve_url(bind: str, port: int) -> str:
    """The URL a viewer on this machine connects to for a server on ``bind``:``port``."""
    ip = _ip(bind)
    if ip.is_unspecified:  # 0.0.0.0 / :: listen everywhere; this machine reaches them on loopback
        ip = ipaddress.ip_address("::1" if ip.version == 6 else "127.0.0.1")
    host = f"[{ip}]" if ip.version == 6 else str(ip)
    return f"rerun+http://{host}:{port}/proxy"


def check_serve_address(bind: str, port: int) -> None:
    """Refuse ``bind``:``port`` unless this process can listen there now: the
    address must be this machine's and the port free. (Rerun's server reports
    a taken port only in its own log and drops the data, so it is tried first.)"""
    ip = _ip(bind)
    if not (isinstance(port, int) and 1 <= port <= 65535):
        raise ParameterError(f"--port {port!r} must be a whole number in [1, 65535]")
    family = socket.AF_INET6 if ip.version == 6 else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Rerun's server does
        try:
            probe.bind((str(ip), port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                why = "the port is taken (another viewer or server?): choose another with --port"
            elif exc.errno == errno.EADDRNOTAVAIL:
                why = "not an address of this machine"
            else:
                why = exc.strerror or type(exc).__name__
            raise OutputError(f"--serve: cannot listen on {ip}:{port}: {why}") from None


class RecordingIncomplete(OutputError):
    """A ``.rrd`` file could not be written to its end (a full disk): one line, exit code 2."""


RRD_FOOTER = b"RRF2FOOT"
"""The tag near the end of a complete ``.rrd`` (rerun-sdk 0.41: ``rerun rrd verify``
reports a file without it as "Missing RRD footer")."""


def rrd_complete(path: Path) -> bool:
    """The file ``path`` ends with Rerun's footer (its last bytes hold ``RRD_FOOTER``)."""
    try:
        with open(path, "rb") as fh:
            fh.seek(0, 2)
            size = fh.tell()
            fh.seek(max(0, size - 64))
            return RRD_FOOTER in fh.read()
    except OSError:
        return False


class RerunRecorder:
    """Logs a run to Rerun. Give exactly one output, or ``save`` plus ``connect``.

    save: path of the .rrd file (parent directories are created).
    connect: URL of a running viewer (True: ``DEFAULT_CONNECT_URL``).
    serve: serve the recording over gRPC from this process (later recorders
        of the same process log to the same server); the URL is ``self.url``.
    bind, port: where ``serve`` listens (default 127.0.0.1:9876, this machine
        only: the server has no authentication). A taken port or an address
        not of this machine raises ``OutputError`` before anything is logged.
    microscope_every: log a microscope image every N ticks (0: never;
        default 10 = 10 Hz at the 100 Hz control rate). Ignored if
        ``microscope_hz`` is given (converted with the run's control period).
    scene_every: log the 3D scene every N ticks (default 5 = 20 Hz) and at
        the last tick; scalars are logged for every tick.
    flush_every: the scalars, the scene and the microscope's images (JPEG)
        and measurements are buffered and sent as columns every N ticks (and
        by ``close``; a run that stops or raises loses nothing); the text log
        is logged as it comes.
    microscope_background: render, measure and encode the microscope's frames
        in a process of their own (default; ``report.frames``), which overlaps
        them with the physics; the main thread copies the scene's state at the
        frame's tick and logs the finished frames at later ticks, stamped at
        their own, and waits for them at the end of a move and on close.
        False: each frame at its tick, in this process. The recording is the
        same either way.
    """

    def __init__(
        self,
        save: str | Path | None = None,
        *,
        connect: str | bool | None = None,
        serve: bool = False,
        bind: str = DEFAULT_BIND,
        port: int = DEFAULT_PORT,
        microscope_every: int = 10,
        microscope_hz: float | None = None,
        microscope_px: int = 480,
        microscope_roi: float | None = None,
        name: str | None = None,
        app_id: str = APP_ID,
        jpeg_quality: int = 90,
        scene_every: int = 5,
        flush_every: int = 200,
        microscope_background: bool = True,
    ):
        import rerun as rr

        if save is None and not connect and not serve:
            raise ValueError("RerunRecorder needs an output: save=PATH, connect=URL or serve=True")
        if serve and (save is not None or connect):
            raise ValueError("serve=True cannot be combined with save or connect")
        if microscope_every < 0:
            raise ValueError(f"microscope_every = {microscope_every} must be >= 0")
        self.path = Path(save) if save is not None else None
        self.name = name or (self.path.stem if self.path else "run")
        self.microscope_every = int(microscope_every)
        self.microscope_hz = microscope_hz
        self.microscope_px = int(microscope_px)
        self.microscope_roi = microscope_roi
        self.microscope_reference = Pose(0.0, 0.0, 0.0)
        """The pose whose marks the home reference image shows as the marks now in
        view (``Microscope.measure_image``); a tour sets it per core."""
        self.jpeg_quality = jpeg_quality
        self.url: str | None = None
        self.result: Any = None
        self.final_image_pose: Any = None
        """ImagePose of the last state (plants that render, microscope on), set by ``finish``."""
        self._closed = False
        self.scene_every = max(1, int(scene_every))
        self.flush_every = max(1, int(flush_every))
        # Scalars: one row per tick (SAMPLE_KEYS, target, signals), sent as columns by _flush.
        self._rows = np.empty((0, 0))
        self._ticks = np.empty(0, np.int64)
        self._n = 0
        self._target = (0.0, 0.0, 0.0)
        self._status_type: type | None = None
        self._signals: list[tuple[str, float]] = []
        """(entity path, factor from SI) of each controller signal, in ``Status.signals`` order."""
        self._signal_values: Any = None
        """The signals' values of a sample (its ctl_<name> fields, in that order)."""
        self._scene_rows: SceneColumns | None = None
        self._mic_pose: list[tuple[Any, ...]] = []
        """(tick, time, x_um, y_um, theta_deg, and image - truth of each) of each valid frame."""
        self._mic_images: list[tuple[int, float, bytes]] = []
        """(tick, time, JPEG) of each frame logged since the last flush."""
        self._mic_sample: list[tuple[int, float, np.ndarray]] = []
        self._mic_markers: list[tuple[int, float, np.ndarray]] = []
        self._mic_styled = False
        self._now: tuple[int, float] = (0, 0.0)
        """(tick, sim_time) of the latest tick: what a log call is stamped with."""
        self._stamped: tuple[int, float] | None = None
        """The (tick, sim_time) the stream's time was last set to (``_stamp``)."""
        self._last_sample: dict[str, float] | None = None
        self._last_scene_tick = -1
        self._tick = 0
        self._phase: int | None = None
        self._phases: dict[int, str] = {}
        self.microscope_background = bool(microscope_background)
        self._frames: Frames | None = None
        """The microscope's frames being taken (created at the first frame)."""
        self._plant: Any = None
        self._config: Any = None
        self._seed: Any = 0
        self._microscope_enabled = self.microscope_every > 0 or bool(microscope_hz)

        self.stream = rr.RecordingStream(app_id)
        self.stream.set_log_time_enabled(False)
        url = DEFAULT_CONNECT_URL if connect is True else connect
        self._network = bool(url or serve)
        self._owns_server = False
        self.incomplete: RecordingIncomplete | None = None
        """Set by ``close`` when the file has no footer (cut short); raised by the ``with`` block's end."""
        if self.path is not None:
            check_output_dir(self.path.parent, "recording folder")
            check_writable_target(self.path, "recording")
        if url:
            check_connect_url(url, "connect")
        if self.path is not None and url:
            self.stream.set_sinks(rr.FileSink(str(self.path)), rr.GrpcSink(url))
        elif self.path is not None:
            self.stream.save(self.path)
        elif url:
            self.stream.connect_grpc(url)
        elif "url" in _served:
            self.url = _served["url"]
            self.stream.connect_grpc(self.url)
        else:
            # Not stream.serve_grpc(): in rerun-sdk 0.41 it listens on 0.0.0.0 whatever it
            # prints, and takes no address; GrpcServerSink does.
            check_serve_address(bind, port)
            ip = _ip(bind)  # Rerun takes an IP literal, IPv6 in brackets ("localhost" and "::1" fail)
            self.stream.set_sinks(
                rr.GrpcServerSink(bind_ip=f"[{ip}]" if ip.version == 6 else str(ip), port=port)
            )
            self.url = serve_url(bind, port)
            _served.update(url=self.url, stream=self.stream)
            self._owns_server = True
        self.stream.send_recording_name(self.name)

    # -- context manager ------------------------------------------------------------------
    def __enter__(self) -> RerunRecorder:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc is not None and not self._closed:
            text = "".join(traceback.format_exception_only(exc_type, exc)).strip()
            self._log_text(f"run raised {text}", "ERROR")
            self._log_text("".join(traceback.format_exception(exc_type, exc, tb)), "DEBUG")
        self.close()
        if self.incomplete is not None and exc is None:  # else the run's own error is the one to report
            raise self.incomplete

    def close(self) -> None:
        """Flush and close the stream (idempotent), after logging every frame taken;
        the microscope's process goes back to the idle ones."""
        if self._closed:
            return
        try:
            self._flush(wait_frames=True)
        finally:  # even if that was interrupted (a second Ctrl-C while it waits for frames)
            self._closed = True
            try:
                # A file is flushed completely; a network sink may have nobody at the other
                # end (no viewer running), so give up on it after NETWORK_FLUSH_TIMEOUT.
                failure = None
                try:
                    self.stream.flush(timeout_sec=NETWORK_FLUSH_TIMEOUT if self._network else 1e38)
                except RuntimeError as exc:  # nobody took the data: say so, do not hang
                    log.warning("Rerun recording %r: %s", self.name, exc)
                    failure = exc
                if not self._owns_server:  # the server lives until the process exits
                    self.stream.disconnect()
                if self.path is not None and not rrd_complete(self.path):
                    why = f"{failure}; " if failure is not None else ""
                    self.incomplete = RecordingIncomplete(
                        f"recording {self.path} is incomplete: Rerun could not write it to its end "
                        f"({why}is the disk full?)"
                    )
                    log.error("%s", self.incomplete)
            finally:
                if self._frames is not None:
                    self._frames.close()

    # -- Recorder protocol ----------------------------------------------------------------
    def start(self, config: Any, seed: int, plant: Any) -> None:
        import rerun as rr

        self._config, self._plant, self._seed = config, plant, seed
        status = entry(config.controller).status_type
        self._phases = status.PHASES
        if plant.render_target() is None:
            self._microscope_enabled = False
        self.stream.send_blueprint(default_blueprint(status, microscope=self._microscope_enabled))
        log_static_scene(self.stream, plant.scene())
        self._scene_rows = SceneColumns(config.twin.geometry)
        self._target = (config.target.x, config.target.y, config.target.theta)
        period = config.twin.control_period
        if self.microscope_hz is not None:
            self.microscope_every = (
                max(1, round(1.0 / (self.microscope_hz * period))) if self.microscope_hz > 0 else 0
            )
        doc = {"seed": seed, "units": "SI (m, rad, s)", "config": dataclasses.asdict(config)}
        self.stream.log(
            "run/config",
            rr.TextDocument("```json\n" + dumps_json(doc) + "\n```", media_type="text/markdown"),
            static=True,
        )
        self._series_styles(status)
        self._now = (0, 0.0)
        t = config.target.to_user()
        self._log_text(
            f"start: target [{t[0]:.3f} um, {t[1]:.3f} um, {t[2]:.5f} deg], "
            f"controller {config.controller}, plant {config.plant}, model {config.model}, seed {seed}",
            "INFO",
        )

    def tick(self, sample: dict[str, float], status: Status) -> None:
        if self._microscope_enabled and self.microscope_every > 0 and self._tick % self.microscope_every == 0:
            # A Ctrl-C leaves the tick's row with its frame handed over, or neither.
            with deferred_interrupt():
                self._tick_row(sample, status)
        else:
            self._tick_row(sample, status)

    def _tick_row(self, sample: dict[str, float], status: Status) -> None:
        s = sample
        i = self._tick
        self._tick = i + 1
        self._now = (i, s["t"])
        if type(status) is not self._status_type:
            self._layout(status)
        k = self._n
        if k == len(self._ticks):
            self._grow()
        self._ticks[k] = i
        row = self._rows[k]
        row[:_TARGET] = _sample_values(s)
        row[_TARGET : _TARGET + 3] = self._target
        if self._signals:
            try:  # the loop's sample carries them as ctl_<name> (run_move)
                row[_TARGET + 3 :] = self._signal_values(s)
            except KeyError:
                row[_TARGET + 3 :] = tuple(status.signals().values())
        self._n = k + 1
        self._last_sample = s
        phase = int(s["phase"])
        if phase != self._phase:
            if self._phase is not None:
                self._log_text(
                    f"phase {self._phase_name(self._phase)} -> {self._phase_name(phase)} "
                    f"at t = {s['t']:.3f} s",
                    "INFO",
                )
            self._phase = phase
        if i % self.scene_every == 0:
            self._scene(s, i)
        if self._microscope_enabled and self.microscope_every > 0 and i % self.microscope_every == 0:
            self._microscope(Pose(s["x"], s["y"], s["theta"]))
        if self._n >= self.flush_every:
            self._flush()

    def next_move(self, config: Any, text: str = "") -> None:
        """Go on with another move in the same recording (a tour): the timelines
        run on, target and errors follow ``config`` from the next tick."""
        self._config = config
        self._target = (config.target.x, config.target.y, config.target.theta)
        t = config.target.to_user()
        self._log_text(
            f"next move{': ' + text if text else ''}: target [{t[0]:.3f} um, {t[1]:.3f} um, {t[2]:.5f} deg]",
            "INFO",
        )

    def end_move(self, result: Any) -> Any:
        """A move of several ended: its last scene and microscope image (the
        image behind an "I" measurement, whatever the rate) and its outcome;
        the stream stays open. Returns the image pose (None without a microscope)."""
        if self._last_sample is not None and self._last_scene_tick != self._tick - 1:
            self._scene(self._last_sample, self._tick - 1)
        image = None
        if self._microscope_enabled and self._tick > 0:
            image = self._microscope(Pose(*map(float, result.final_true)), wait=True)
        self._log_text(
            f"move ended: {result.reason} after {result.sim_time:.2f} s",
            "INFO" if result.converged else "WARN",
        )
        return image

    def finish(self, result: Any) -> None:
        import rerun as rr

        try:
            self.result = result
            if self._last_sample is not None and self._last_scene_tick != self._tick - 1:
                self._scene(self._last_sample, self._tick - 1)
            if self._microscope_enabled and self._tick > 0:
                # The final state, whatever the rate: the image behind an "I" row
                # (with the shot noise of ``measure_result``'s frame).
                from ..sensing.microscope import frame_seed

                rng = np.random.default_rng(frame_seed(result.seed))
                self.final_image_pose = self._microscope(Pose(*map(float, result.final_true)), rng, wait=True)
            summary = result.summary()
            if self.final_image_pose is not None:
                summary["image"] = self.final_image_pose.to_user()
            self._stamp()
            self.stream.log(
                "run/summary",
                rr.TextDocument(
                    "```json\n" + dumps_json(summary) + "\n```",
                    media_type="text/markdown",
                ),
            )
            if result.converged:
                self._log_text(f"converged: {result.reason} at t = {result.settle_time:.3f} s", "INFO")
            else:
                level = "ERROR" if result.reason.startswith("stopped") else "WARN"
                self._log_text(f"NOT converged: {result.reason}", level)
        finally:
            self.close()

    # -- helpers --------------------------------------------------------------------------
    def _phase_name(self, phase: int) -> str:
        return f"{phase} ({self._phases[phase]})" if phase in self._phases else str(phase)

    def _layout(self, status: Status) -> None:
        """The row layout for ``status``'s signals (at the first tick, and again
        should the status type change: the rows so far are flushed first)."""
        self._flush()
        self._status_type = type(status)
        self._signals = []
        for name in status.signals():
            unit = status.UNITS.get(name, "")
            self._signals.append((signal_path(name, unit), SHOWN[unit][1]))
        if self._signals:
            self._signal_values = operator.itemgetter(*(f"ctl_{name}" for name in status.signals()))
        self._rows = np.empty((0, _TARGET + 3 + len(self._signals)))
        self._ticks = np.empty(0, np.int64)

    def _grow(self) -> None:
        """Room for more buffered rows (``flush_every`` of them, or twice as many as now)."""
        size = max(min(self.flush_every, 1024), 2 * len(self._ticks))
        rows = np.empty((size, self._rows.shape[1]))
        ticks = np.empty(size, np.int64)
        rows[: self._n], ticks[: self._n] = self._rows[: self._n], self._ticks[: self._n]
        self._rows, self._ticks = rows, ticks

    def _flush(self, wait_frames: bool = False) -> None:
        """Send what is buffered as columns, one ``send_columns`` per entity: the
        per-tick scalars, the scene rows and the microscope's measurements (of the
        frames finished by now; ``wait_frames``: of every frame taken)."""
        if self._closed:
            return
        if self._frames is not None:
            self._log_frames(wait=wait_frames)
        if self._n:
            self._flush_scalars()
        if self._scene_rows is not None:
            self._scene_rows.send(self.stream)
        if self._mic_images or self._mic_sample or self._mic_pose:
            self._flush_microscope()

    def _scalar_columns(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Entity path -> values (um, deg, um/s, nm) of the buffered ``rows``."""
        c = {k: rows[:, j] for k, j in _COL.items()}
        tx, ty, tth = rows[:, _TARGET], rows[:, _TARGET + 1], rows[:, _TARGET + 2]
        deg = np.degrees
        pose = Pose(*rows[:, [_COL["x"], _COL["y"], _COL["theta"]]].T)
        out = {
            "state/x_um": c["x"] * UM,
            "state/y_um": c["y"] * UM,
            "state/theta_deg": deg(c["theta"]),
            "state/alpha_deg": deg(alpha_of_pose(pose, self._config.twin.geometry)),
            "state/x_meas_um": c["x_meas"] * UM,
            "state/y_meas_um": c["y_meas"] * UM,
            "state/theta_meas_deg": deg(c["theta_meas"]),
            "target/x_um": tx * UM,
            "target/y_um": ty * UM,
            "target/theta_deg": deg(tth),
            "errors/e_x_um": (tx - c["x_meas"]) * UM,
            "errors/e_y_um": (ty - c["y_meas"]) * UM,
            "errors/e_theta_deg": deg(tth - c["theta_meas"]),
            "errors/true/e_x_um": (tx - c["x"]) * UM,
            "errors/true/e_y_um": (ty - c["y"]) * UM,
            "errors/true/e_theta_deg": deg(tth - c["theta"]),
            "inputs/u1_um_s": c["u1"] * UM,
            "inputs/u2_um_s": c["u2"] * UM,
            "controller/phase": c["phase"],
            "plant/loop_residual_nm": c["loop_residual"] * PER_M_NM,
        }
        for j, (path, factor) in enumerate(self._signals):
            out[path] = rows[:, _TARGET + 3 + j] * factor
        for name, true_k, meas_k in SENSORS:
            out[f"sensors/{name}/true_um"] = c[true_k] * UM
            out[f"sensors/{name}/meas_um"] = c[meas_k] * UM
            out[f"sensors/{name}/error_um"] = (c[meas_k] - c[true_k]) * UM
        return out

    def _flush_scalars(self) -> None:

        n = self._n
        # Copies: rerun-sdk 0.41 takes numpy buffers without copying and encodes them
        # later, on its own thread; the buffer rows are overwritten from the next tick on.
        rows, ticks = self._rows[:n].copy(), self._ticks[:n].copy()
        idx = time_columns(ticks, rows[:, _COL["t"]])  # sim_time rounded to ns, as the scene's
        columns = ScalarColumns(self.stream, idx)
        for path, vals in self._scalar_columns(rows).items():
            columns.send(path, vals)
        self._n = 0

    def _flush_microscope(self) -> None:
        import rerun as rr

        send = self.stream.send_columns
        if self._mic_images:
            ticks, times, jpegs = zip(*self._mic_images)
            send(
                "microscope/image",
                indexes=time_columns(ticks, times),
                columns=rr.EncodedImage.columns(blob=list(jpegs), media_type=["image/jpeg"] * len(jpegs)),
            )
        if self._mic_sample:
            ticks, times, px = zip(*self._mic_sample)
            send(
                "microscope/sample",
                indexes=time_columns(ticks, times),
                columns=rr.Points2D.columns(positions=np.stack(px)),
            )
        if self._mic_markers:
            ticks, times, marks = zip(*self._mic_markers)
            send(
                "microscope/markers",
                indexes=time_columns(ticks, times),
                columns=rr.Points2D.columns(positions=np.concatenate(marks)).partition(
                    [len(m) for m in marks]
                ),
            )
        if self._mic_pose:
            cols = np.array([r[2:] for r in self._mic_pose])
            idx = time_columns([r[0] for r in self._mic_pose], [r[1] for r in self._mic_pose])
            columns = ScalarColumns(self.stream, idx)
            for j, k in enumerate(("x_um", "y_um", "theta_deg")):
                columns.send(f"microscope/{k}", cols[:, j])
                columns.send(f"microscope/error/{k}", cols[:, 3 + j])
        self._mic_images, self._mic_sample, self._mic_markers, self._mic_pose = [], [], [], []

    def _stamp(self, at: tuple[int, float] | None = None) -> None:
        """Set the stream's time to the latest tick (or to ``at``: (tick, sim_time)),
        for a ``log`` call (the columns carry their own times; most ticks log nothing)."""
        now = self._now if at is None else at
        if self._stamped != now:
            i, t = now
            self.stream.set_time("tick", sequence=i)
            self.stream.set_time("sim_time", duration=float(t))
            self._stamped = now

    def _log_text(self, text: str, level: str, at: tuple[int, float] | None = None) -> None:
        import rerun as rr

        if not self._closed:
            self._stamp(at)
            self.stream.log("run/log", rr.TextLog(text, level=getattr(rr.TextLogLevel, level)))

    def _series_styles(self, status: type[Status]) -> None:
        import rerun as rr

        style = dict(SERIES_STYLE)
        for (name, unit), color in zip(status.UNITS.items(), SIGNAL_COLORS * 4):
            style[signal_path(name, unit)] = (name, color)
        for path, (name, color) in style.items():
            width = 1.0 if path.startswith("target/") else 2.0
            self.stream.log(path, rr.SeriesLines(names=name, colors=[color], widths=width), static=True)

    def _scene(self, s: dict[str, float], i: int) -> None:
        self._last_scene_tick = i
        assert self._scene_rows is not None
        self._scene_rows.add(i, s["t"], Pose(s["x"], s["y"], s["theta"]), s, self._plant.hinge_points())

    def _microscope(self, pose: Pose, rng: Any = None, wait: bool = False) -> Any:
        """Take a frame of the plant's present state at the latest tick (true pose
        ``pose``; ``rng``: its shot noise, default the microscope's stream); log
        the frames finished so far. ``wait``: wait for this one too and return
        its ImagePose (None if the microscope failed)."""
        model, data = self._plant.render_target()
        if self._frames is None:
            spec = ScopeSpec(
                model,
                self.microscope_px,
                self._config.twin.microscope,
                self._seed,
                self.microscope_roi,
                self.jpeg_quality,
            )
            self._frames = Frames(spec, background=self.microscope_background)
        i, t = self._now
        self._frames.submit(i, t, pose, data, rng, self.microscope_reference)
        return self._log_frames(wait)

    def _log_frames(self, wait: bool) -> Any:
        """Log the finished frames, in the order they were taken (``wait``: all of
        them); returns the ImagePose of the last (None if none, or failed)."""
        import rerun as rr

        assert self._frames is not None
        meas = None
        for frame in self._frames.collect(wait):
            meas = None
            if not self._microscope_enabled:  # a frame before failed: the ones after are dropped
                continue
            at = (frame.tick, frame.time)
            if frame.error is not None:  # no GL here: say so once and stop trying
                exc = frame.error
                self._log_text(f"microscope disabled: {type(exc).__name__}: {exc}", "WARN", at)
                self._microscope_enabled = False
                continue
            if not self._mic_styled:
                self._mic_styled = True
                self.stream.log(
                    "microscope/sample",
                    rr.Points2D.from_fields(radii=4.0, colors=[(0, 200, 0)], labels=["sample (Eq. 29)"]),
                    static=True,
                )
                self.stream.log(
                    "microscope/markers",
                    rr.Points2D.from_fields(radii=3.0, colors=[(255, 200, 0)]),
                    static=True,
                )
            i, t = at
            if isinstance(frame.image, bytes):  # JPEG: sent with the flush, as a column
                self._mic_images.append((i, t, frame.image))
            else:
                self._stamp(at)
                self.stream.log("microscope/image", rr.Image(frame.image))
            self._mic_sample.append((i, t, frame.sample_px))
            meas = frame.meas
            markers = meas.pixels
            if markers is not None and len(markers):
                self._mic_markers.append((i, t, np.asarray(markers, np.float64).reshape(-1, 2)))
            if meas.valid:
                m = meas.to_user()
                truth = frame.pose.to_user()
                self._mic_pose.append((i, t, *m, *(v - tv for v, tv in zip(m, truth))))
        return meas
