"""The twin as Micro-Manager devices for pymmcore-plus (optional extra ``[mm]``).

    from pymmcore_plus.experimental.unicore import UniMMCore
    import useq
    from stage_twin import mm

    core = UniMMCore()
    twin = mm.load_devices(core, controller="shooting_path", profile="nominal")
    core.mda.run(useq.MDASequence(stage_positions=[(100, 100), (-100, 50)]))

``load_devices`` loads three Python devices into a ``UniMMCore`` (its
experimental unicore API, pymmcore-plus 0.18) and makes them current, so that
``core.mda.run`` needs no other set-up; no Micro-Manager install is needed.

* ``TwinXY`` (``XYStageDevice``): the sample's (x, y) [um], the pose of O. Setting
  it runs the closed loop of ``stage_twin.loop`` (``loop.ticks``, with the chosen
  registered controller) in a thread to that (x, y) at the commanded angle;
  the device is busy until the move settles or ends. Its position is what the
  stage's own sensors say (the Table I observer; averaged over the settle
  window once settled), as a real stage reports its encoders;
  ``TwinDevices.true_pose`` is the ground truth.
* ``TwinTheta`` (``StageDevice``): the stage angle [deg]. Micro-Manager has no
  rotation device type; a Stage is its one-axis positioner (set/get a
  position, busy, home, stop), all a rotation axis needs, and a stage
  position's ``properties`` can set it per position (``useq.Position(...,
  properties=[("TwinTheta", "Position", 4.0)])``). It is not the focus device
  (Z moves would turn the stage); the twin has no focus, so an MDA's z
  positions are refused up front. Setting it moves to the commanded (x, y)
  at that angle; within an MDA event the angle and the (x, y) are one move
  (``TwinEngine``).
* ``TwinCamera`` (``SimpleCameraDevice``): the twin's microscope image at the
  present pose (``sensing.microscope``: 8-bit, the grey level of its RGB
  image), ``microscope.*`` parameters (texture, vignetting, blur, shot noise)
  from the profile. Exposure [ms]: the light collected scales with it, the
  white glass is at full scale at ``REFERENCE_EXPOSURE_MS`` (longer saturates;
  shot noise from ``microscope.photons`` at that exposure); software ROI;
  binning 1, 2, 4 (the mean of b x b pixels). A pixel size config
  (``PIXEL_CONFIG``, the camera's um/px) lets grid plans know the field of view.

There is no shutter: the twin's light is always on and the camera forms its
image whenever it snaps. ``load_devices`` turns the core's autoshutter off:
the MDA engine would otherwise close the current shutter after each frame,
and with none loaded that is an error that ends the acquisition.

Moves. A move is one ``loop.ticks`` run on the devices' one plant (its state
carries on from move to move, as ``loop.run_sequence``; the first move is
``run_move`` of the same config and seed). A move that does not settle is a
device error: the next busy check (``waitForDevice``, ``waitForSystem``, and
so the MDA after each position) raises it once, naming the outcome; after
a limit, sensor or physics stop the stage needs ``core.home("TwinXY")``
(back to home at rest) before it moves again. A target outside the
mechanism's reach is refused before anything moves (ValueError naming the
limit), and an MDA whose positions leave it is refused before its first
move (``TwinEngine.setup_sequence``); the devices stay usable. The core's
timeout (``core.setTimeoutMs``) is raised to ``TIMEOUT_MS``: a move may take
``max_time`` simulated seconds.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import useq
from pymmcore_plus.experimental.unicore import (
    SimpleCameraDevice,
    StageDevice,
    UniMMCore,
    XYStageDevice,
)
from pymmcore_plus.mda import MDAEngine

from .controllers import registry
from .controllers.base import Context
from .geometry import Pose, check_reachable
from .loop import MoveConfig, MoveResult, Tick, _jittered_start, _rig, make_plant, ticks
from .params import ParameterError, param_overrides
from .plant.base import SimulationError
from .sensing.sensors import SensorRangeError
from .units import M_PER_UM, PER_M_UM

__all__ = [
    "LABELS",
    "PIXEL_CONFIG",
    "REFERENCE_EXPOSURE_MS",
    "TwinCamera",
    "TwinDevices",
    "TwinEngine",
    "TwinStage",
    "TwinTheta",
    "TwinXY",
    "load_devices",
    "tour_sequence",
]

LABELS = {"xy": "TwinXY", "theta": "TwinTheta", "camera": "TwinCamera"}
"""Default device labels."""

PIXEL_CONFIG = "TwinMicroscope"
"""Name of the pixel size config ``load_devices`` defines (the camera's um/px)."""

REFERENCE_EXPOSURE_MS = 10.0
"""Exposure [ms] at which the white glass reaches full scale (255) and
``microscope.photons`` holds (chosen: a typical brightfield exposure)."""

TIMEOUT_MS = 1_800_000
"""The core's device timeout ``load_devices`` sets [ms] (chosen: 30 min, far
above the wall time of a 120 s simulated move on a busy machine, ~1 min)."""

BINNINGS = (1, 2, 4)


class TwinStage:
    """The stage the devices share: one plant with its sensors, faults and
    observer (``loop._rig`` of ``config`` and ``seed``), one move at a time in
    a thread, a lock that each tick and each camera frame holds."""

    def __init__(self, config: MoveConfig, seed: int = 0, make: Any = make_plant, edit: Any = None):
        """``make``: the plant factory (``loop.PlantFactory``); ``edit``: the display twin's
        spec edit when the plant does not render (the slide's cores, ``study.tour.add_cores``)."""
        config.validate()
        self.config, self.seed, self.edit = config, seed, edit
        self.rig = _rig(config, seed, make)
        self.lock = threading.RLock()
        self._start: Pose | None = _jittered_start(config, self.rig)
        self.rig.plant.set_pose(self._start)
        self.target = self._start
        """The pose last commanded (where the next (x, y) or angle move keeps the other)."""
        self.measured = self._start.as_array()
        """What the sensors said last (the observer; averaged once a move settled) [m, m, rad]."""
        self.result: MoveResult | None = None
        """The last move's result."""
        self.pending_theta: float | None = None
        """An angle [rad] the next (x, y) move takes on (``TwinEngine``), or None."""
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._error: str | None = None  # a failed move, raised once by ``busy``
        self.stopped: str | None = None
        """Why the stage stopped where it cannot move on (home it), or None."""
        self._display: Any = None

    # -- moves ----------------------------------------------------------------------------
    def busy(self) -> bool:
        """Whether a move runs; a move that failed since the last call raises, once."""
        if self._thread is not None and self._thread.is_alive():
            return True
        if self._error is not None:
            error, self._error = self._error, None
            raise RuntimeError(error)
        return False

    def move_to(self, target: Pose, who: str) -> None:
        """Start the closed-loop move to ``target`` (refused if unreachable, busy or stopped)."""
        if not all(math.isfinite(v) for v in (target.x, target.y, target.theta)):
            raise ParameterError(f"{who}: target {target.to_user()} is not finite")
        check_reachable(
            target, self.config.twin.geometry, margin=self.config.limit_margin, what=f"{who} target"
        )
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError(f"{who}: a move is running (wait for it, or stop it)")
        if self.stopped is not None:
            raise RuntimeError(f"{who}: the stage stopped ({self.stopped}); home it first")
        self._error = None
        self.target = target
        config = dataclasses.replace(self.config, target=target)
        start, self._start = self._start, None
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, args=(config, start), daemon=True, name=who)
        self._thread.start()

    def _run(self, config: MoveConfig, start: Pose | None) -> None:
        rig, params = self.rig, config.twin
        context = Context(
            rig.model,
            params.geometry,
            params.servo.max_speed,
            params.control_period,
            rig.sensors.fiber_range(),
        )
        controller = registry.build(config.controller, config.controller_config, context)
        controller.reset(config.target)
        hold = np.zeros(2)
        steps = ticks(config, self.seed, rig, controller, None, time.perf_counter(), start)
        result: MoveResult | None = None
        try:
            with self.lock:
                tick: Tick = next(steps)
            while True:
                if self._stop.is_set():
                    steps.close()
                    break
                t, estimate, _, _ = tick
                if estimate.valid:
                    p = estimate.pose
                    self.measured = np.array((p.x, p.y, p.theta))
                try:
                    u = controller.update(estimate, t) if estimate.valid else hold
                except (SimulationError, SensorRangeError, ValueError) as exc:  # as loop._drive
                    with self.lock:
                        tick = steps.throw(exc)
                    continue
                with self.lock:
                    tick = steps.send(u)
        except StopIteration as stop:
            result = stop.value
        except Exception as exc:  # a device thread must not die silently
            self._error = f"move to {_user(config.target)} failed: {type(exc).__name__}: {exc}"
            self.stopped = str(exc)
            return
        if result is None:  # stopped (``stop``): the tips hold where they are; not an error
            return
        self.result = result
        if np.all(np.isfinite(result.final_measured)):
            self.measured = result.final_measured
        if not result.converged:
            self._error = f"move to {_user(config.target)} did not settle: {result.outcome}: {result.reason}"
            if result.outcome != "timeout":  # a limit, a sensor or the physics: not a place to go on from
                self.stopped = f"{result.outcome}: {result.reason}"

    def wait(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def stop(self) -> None:
        """End the running move where the stage is (the tips hold)."""
        self._stop.set()
        self.wait()

    def home(self) -> None:
        """Stop any move and put the stage at home at rest (clears a stop)."""
        self.stop()
        home = Pose(0.0, 0.0, 0.0)
        with self.lock:
            self.rig.plant.set_pose(home)
        self.target, self.measured, self.stopped, self._error = home, home.as_array(), None, None
        self._start = None

    def true_pose(self) -> Pose:
        """The plant's ground truth (what the devices' positions are checked against)."""
        with self.lock:
            return self.rig.plant.pose()

    # -- the picture ----------------------------------------------------------------------
    def render_target(self) -> tuple[Any, Any]:
        """(model, data) of the stage's present pose: the twin's, or a display twin's
        placed at the kinematic plant's pose. Call with ``lock`` held."""
        target = self.rig.plant.render_target()
        if target is not None:
            return target
        if self._display is None:
            self._display = self._make_display()
        self._display.set_pose(self.rig.plant.pose())
        return self._display.model, self._display.data

    def _make_display(self) -> Any:
        from .plant.twin import Twin

        return Twin(self.config.twin, edit=self.edit)


def _user(p: Pose) -> str:
    x, y, th = p.to_user()
    return f"({x:.3f} um, {y:.3f} um, {th:.4f} deg)"


class _OnTheStage:
    """What the XY and angle devices share: one ``TwinStage``, busy while it moves."""

    stage: TwinStage

    def busy(self) -> bool:
        return self.stage.busy()

    def home(self) -> None:
        self.stage.home()

    def stop(self) -> None:
        self.stage.stop()


class TwinXY(_OnTheStage, XYStageDevice):
    """The sample's (x, y) [um] on the twin: a closed-loop move per set (module doc)."""

    def __init__(self, stage: TwinStage):
        super().__init__()
        self.stage = stage

    def set_position_um(self, x: float, y: float) -> None:
        s = self.stage
        theta = s.target.theta if s.pending_theta is None else s.pending_theta
        s.move_to(Pose(float(x) * M_PER_UM, float(y) * M_PER_UM, theta), self.get_label() or "TwinXY")
        s.pending_theta = None

    def get_position_um(self) -> tuple[float, float]:
        m = self.stage.measured
        return float(m[0] * PER_M_UM), float(m[1] * PER_M_UM)

    def set_origin(self) -> None:
        raise NotImplementedError("the twin's origin is O at home; it cannot be moved")

    set_origin_x = set_origin_y = set_origin


class TwinTheta(_OnTheStage, StageDevice):
    """The stage angle [deg] (Micro-Manager calls a Stage position um; here it is deg)."""

    def __init__(self, stage: TwinStage):
        super().__init__()
        self.stage = stage

    def set_position_um(self, val: float) -> None:
        s = self.stage
        s.move_to(Pose(s.target.x, s.target.y, math.radians(float(val))), self.get_label() or "TwinTheta")

    def get_position_um(self) -> float:
        return math.degrees(float(self.stage.measured[2]))

    def set_origin(self) -> None:
        raise NotImplementedError("the twin's angle is zero at home; it cannot be moved")


class TwinCamera(SimpleCameraDevice):
    """The twin's microscope image at the present pose (module doc)."""

    def __init__(self, stage: TwinStage, size: int = 480):
        from .sensing.microscope import frame_seed

        self.stage, self.size = stage, int(size)
        self._exposure = REFERENCE_EXPOSURE_MS
        self._binning = 1
        self._scope: Any = None
        # Every frame is rendered on this one thread: a GL context is current in one thread, and
        # the MDA may snap on a thread of its own (``core.run_mda``) that ends with it.
        self._render: ThreadPoolExecutor | None = ThreadPoolExecutor(
            1, thread_name_prefix="TwinCamera-render"
        )
        self._rng = np.random.default_rng(frame_seed(stage.seed))
        super().__init__()
        self.set_property_allowed_values("Binning", BINNINGS)
        self.set_property_limits("Exposure", (0.001, 10_000.0))

    def get_exposure(self) -> float:
        return self._exposure

    def set_exposure(self, exposure: float) -> None:
        exposure = float(exposure)
        if not (math.isfinite(exposure) and exposure > 0):
            raise ValueError(f"exposure = {exposure} ms must be > 0")
        self._exposure = exposure

    def get_binning(self) -> int:
        return self._binning

    def set_binning(self, value: int) -> None:
        value = int(value)
        if value not in BINNINGS:
            raise ValueError(f"binning = {value} must be one of {', '.join(map(str, BINNINGS))}")
        self._binning = value
        self.clear_roi()  # a ROI is in pixels of the old binning

    def sensor_shape(self) -> tuple[int, int]:
        n = self.size // self._binning
        return (n, n)

    def dtype(self) -> Any:
        return np.uint8

    def um_per_px(self) -> float:
        """The unbinned pixel's size on the sample [um] (the microscope's camera model)."""
        from .sensing.microscope import camera_model

        with self.stage.lock:
            model, _ = self.stage.render_target()
        return float(camera_model(model, self.size).um_per_px)

    def _microscope(self) -> Any:
        """The Microscope on the stage's model (on the render thread)."""
        from .sensing.microscope import Microscope

        with self.stage.lock:
            model, _ = self.stage.render_target()
        if self._scope is None or self._scope.model is not model:
            if self._scope is not None:
                self._scope.close()
            self._scope = Microscope(model, self.size, params=self.stage.config.twin.microscope)
        return self._scope

    def image(self) -> np.ndarray:
        """The frame as the camera forms it now (binned, full sensor), uint8."""
        if self._render is None:
            raise RuntimeError("the camera is shut down")
        return self._render.submit(self._form).result()

    def _form(self) -> np.ndarray:
        from .sensing.microscope import form_image

        scope = self._microscope()
        k = self._exposure / REFERENCE_EXPOSURE_MS
        with self.stage.lock:
            _, data = self.stage.render_target()
            rendered = scope.render_ideal(data)
            texture = scope.texture_factor(data)
        params = scope.params
        if params.enabled:
            factor = k if texture is None else texture * k
            rgb = form_image(rendered, params, self._rng, np.broadcast_to(factor, rendered.shape[:2]))
        else:
            rgb = np.clip(np.round(rendered * k), 0, 255) if k != 1 else rendered
        grey = np.asarray(rgb, np.float64).mean(axis=2)
        b = self._binning
        if b > 1:
            n = self.size // b
            grey = grey[: n * b, : n * b].reshape(n, b, n, b).mean(axis=(1, 3))
        return np.clip(np.round(grey), 0, 255).astype(np.uint8)

    def snap(self, buffer: np.ndarray) -> Mapping:
        buffer[:] = self.image()
        x, y, th = self.stage.true_pose().to_user()
        return {"twin_true_pose": [x, y, th]}

    def shutdown(self) -> None:
        def close() -> None:
            if self._scope is not None:
                self._scope.close()
                self._scope = None

        if self._render is not None:
            self._render.submit(close).result()
            self._render.shutdown()
            self._render = None


@dataclasses.dataclass
class TwinDevices:
    """What ``load_devices`` loaded: the shared stage and its three devices. It holds
    no reference to the core (the core's engine holds it: no cycle, so a core that
    is dropped is freed at once, on the thread that drops it)."""

    stage: TwinStage
    xy: TwinXY
    theta: TwinTheta
    camera: TwinCamera
    labels: dict[str, str]

    def true_pose(self) -> Pose:
        return self.stage.true_pose()


class TwinEngine(MDAEngine):
    """pymmcore-plus's MDA engine, with the twin's checks: every position of a
    sequence is refused up front when the stage cannot reach it (z positions
    are the engine's: it logs that there is no focus device); an event's angle (``TwinTheta``'s ``Position``
    property) and (x, y) are one move."""

    def __init__(self, mmcore: UniMMCore, devices: TwinDevices):
        super().__init__(mmcore)
        self.devices = devices

    def _angle(self, properties: Iterable[Any] | None) -> tuple[float | None, list[Any]]:
        """The angle [deg] an event's properties set on the theta device, and the rest."""
        label, angle, rest = self.devices.labels["theta"], None, []
        for item in properties or ():
            dev, prop, value = item
            if dev == label and prop == "Position":
                angle = float(value)
            else:
                rest.append(item)
        return angle, rest

    def check_events(self, events: Iterable[useq.MDAEvent]) -> None:
        """Refuse the first event the stage cannot reach (ParameterError naming it), and
        any while the stage is stopped (it needs homing: the engine would only log that)."""
        stage = self.devices.stage
        if stage.stopped is not None:
            raise RuntimeError(f"the stage stopped ({stage.stopped}); home it first")
        x, y, theta = stage.target.x, stage.target.y, stage.target.theta
        for i, ev in enumerate(events):
            angle, _ = self._angle(ev.properties)
            x = x if ev.x_pos is None else ev.x_pos * M_PER_UM
            y = y if ev.y_pos is None else ev.y_pos * M_PER_UM
            theta = theta if angle is None else math.radians(angle)
            name = f" ({ev.pos_name})" if ev.pos_name else ""
            pose = Pose(x, y, theta)
            if not all(math.isfinite(v) for v in (x, y, theta)):
                raise ParameterError(f"position {ev.index.get('p', i)}{name} {pose.to_user()} is not finite")
            check_reachable(
                pose,
                stage.config.twin.geometry,
                margin=stage.config.limit_margin,
                what=f"position {ev.index.get('p', i)}{name} {_user(pose)}",
            )

    def setup_sequence(self, sequence: useq.MDASequence) -> Any:
        meta = super().setup_sequence(sequence)
        if type(sequence) is useq.MDASequence:  # a list of events is checked event by event
            self.check_events(sequence)
        return meta

    def setup_single_event(self, event: useq.MDAEvent) -> None:
        angle, rest = self._angle(event.properties)
        self.check_events([event])
        if angle is not None:
            event = event.model_copy(update={"properties": rest or None})
            self.devices.stage.pending_theta = math.radians(angle)
        super().setup_single_event(event)
        stage = self.devices.stage
        if stage.pending_theta is not None:  # the (x, y) did not move: turn on the spot
            theta, stage.pending_theta = stage.pending_theta, None
            if theta != stage.target.theta:
                self.mmcore.setPosition(self.devices.labels["theta"], math.degrees(theta))


def load_devices(
    core: UniMMCore,
    controller: str = "shooting_path",
    profile: str = "nominal",
    params: Mapping[str, Any] | Sequence[str] | None = None,
    plant: str = "twin",
    seed: int = 0,
    max_time: float = MoveConfig.max_time,
    camera_size: int = 480,
    labels: Mapping[str, str] | None = None,
    tour: str | Path | None = None,
) -> TwinDevices:
    """Load the twin's XY stage, angle stage and camera into ``core`` and make them
    its current XY stage and camera, with a pixel size config and the MDA engine
    ``TwinEngine``: ``core.mda.run(sequence)`` then works (module doc).
    ``controller``: a registered controller (``stage-twin move --controller``);
    ``profile``/``params``: the twin's parameters (``--profile``, ``--param``-style
    overrides); ``tour``: a tour TOML whose cores are put on the slide
    (``study.tour``). A bad argument is a ParameterError and nothing is loaded."""
    from .study.experiments import twin_params

    registry.entry(controller)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ParameterError(f"seed = {seed!r} must be a whole number >= 0")
    if not 16 <= int(camera_size) <= 2048:
        raise ParameterError(f"camera_size = {camera_size} px must be in [16, 2048]")
    names = {**LABELS, **(labels or {})}
    if set(names) != set(LABELS):
        raise ParameterError(f"labels must name {', '.join(LABELS)}")
    taken = [n for n in names.values() if n in core.getLoadedDevices()]
    if taken:
        raise ParameterError(f"device label {taken[0]!r} is loaded already")
    config = MoveConfig(
        target=Pose(0.0, 0.0, 0.0),
        controller=controller,
        plant=plant,
        twin=twin_params(profile, param_overrides(params)),
        max_time=max_time,
    ).validate()
    make: Any = make_plant
    edit: Any = None
    if tour is not None:
        from .study.tour import _plant_factory, add_cores, load_tour

        cores = load_tour(tour).cores()
        make, edit = _plant_factory(cores), add_cores(cores)
    stage = TwinStage(config, seed, make, edit)
    xy, theta, camera = TwinXY(stage), TwinTheta(stage), TwinCamera(stage, int(camera_size))
    core.loadPyDevice(names["xy"], xy)
    core.loadPyDevice(names["theta"], theta)
    core.loadPyDevice(names["camera"], camera)
    for label in names.values():
        core.initializeDevice(label)
    core.setXYStageDevice(names["xy"])
    core.setCameraDevice(names["camera"])
    core.definePixelSizeConfig(PIXEL_CONFIG)
    core.setPixelSizeUm(PIXEL_CONFIG, camera.um_per_px())
    core.setPixelSizeConfig(PIXEL_CONFIG)
    core.setTimeoutMs(TIMEOUT_MS)
    core.setAutoShutter(False)  # no shutter: the light is always on (module doc)
    devices = TwinDevices(stage, xy, theta, camera, names)
    core.mda.set_engine(TwinEngine(core, devices))
    return devices


def tour_sequence(tour: str | Path, theta_label: str = LABELS["theta"]) -> useq.MDASequence:
    """The tour's TMA (``experiments/tour_tma.toml``) as an MDA: one stage position per
    core, in the tour's order, at the pose that puts the core on the optical axis at
    its angle (``Core.target``: x, y [um] and the angle as the theta device's
    Position property). Load the devices with ``tour=`` the same file so the
    slide carries its cores."""
    from .study.tour import load_tour, tour_order

    order, _ = tour_order(load_tour(tour))
    positions = []
    for core_ in order:
        x, y, th = core_.target().to_user()
        setting = useq.PropertyTuple(theta_label, "Position", th)
        positions.append(useq.Position(x=x, y=y, name=core_.name, properties=[setting]))
    return useq.MDASequence(stage_positions=tuple(positions))
