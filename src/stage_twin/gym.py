"""The twin as a Gymnasium environment (optional extra ``[gym]``: ``pip install -e ".[gym]"``).

    import gymnasium
    env = gymnasium.make("stage_twin.gym:StageTwin-v0")            # the MuJoCo twin
    env = gymnasium.make("stage_twin.gym:StageTwinKinematic-v0")   # Eq. 13 integrated (fast)
    obs, info = env.reset(seed=0, options={"target": [100.0, 100.0, 10.0]})

One step is one control period (10 ms, ``ServoParams``) of the closed loop of
``stage_twin.loop``, stepped through ``loop.ticks``: the plant holds the
action's tip velocities for the period, then the sensors, their faults and the
Table I observer give the next estimate, and the loop's own checks (the settle
test, the divergence guard, the PZT stroke and guide ends, sensor faults,
the time limit) say whether the episode ends. The only thing the environment
leaves out is the controller: the agent is the controller.

Observation (float32, 6): the observer's estimate of O and theta and the error
to the target (target - estimate), ``[x_mm, y_mm, theta_deg, ex_mm, ey_mm,
etheta_deg]``: millimetres and degrees, unscaled otherwise (the workspace is
about +-17 mm and +-28 deg; the paper's settle band 0.1 um = 1e-4 mm and
1e-3 deg). A tick whose estimate a sensor fault made invalid repeats the last
valid one (``info["valid"]`` is False; the loop holds the tips on such a
tick whatever the action).

Action (float64, 2): the tip velocities u1 = xdot_Q, u2 = ydot_P as a fraction of
the PZT speed limit ``servo.max_speed`` (20 mm/s), a Box [-1, 1]^2. An action
outside it is clipped (the servo amplifier saturates at its speed limit; an
agent's exploration noise should not end an episode) and ``info["clipped"]``
says so; an action that is not two finite numbers is refused with a
ValueError (there is no velocity to clip it to), and the environment stays
as it was.

Reward: -(w_xy |e_xy| / 1 mm + w_theta |e_theta| / 1 deg) T per step (T = 10 ms:
the error's integral over the period, the same per second whatever the
control rate) from the estimate's error (what the real stage could compute too), plus
``success_bonus`` on the step the loop calls the move settled: the measured
error averaged over ``hold_time`` within the paper's settle band (0.1 um,
1e-3 deg; ``MoveConfig.settle_band``). Terminated on success, a range end
(a PZT stroke or a guide end, a sensor out of range or faulted), a
simulation error or the divergence guard (the rotation error grew 5 deg
past its start); truncated at ``max_time`` (default the ``stage-twin move``
limit, 120 s = 12000 steps). ``info["outcome"]`` is the loop's outcome
(``loop.OUTCOMES``) once the episode ends.

``reset(seed=, options=)``: deterministic in the seed. Options: ``target`` and
``start`` as [x_um, y_um, theta_deg] (default: a target drawn from the
environment's seeded generator within ``target_range`` of home, and home),
``profile`` (``experiments/profiles.toml``), ``params`` (``--param``-style
overrides, {"cable.stiffness": 0.375} or ["cable.stiffness=0.375"]) and
``max_time`` [s]. The run's seed (sensor noise, start jitter, faults,
stick-slip) is the reset's seed, so ``reset(seed=s)`` followed by a
controller's commands is ``stage-twin move --seed s`` (``ControllerPolicy``).
A bad option is a ParameterError naming it; the environment keeps its episode.

Render (``render_mode="rgb_array"``): ``render_view="microscope"`` (the
twin's microscope image at the current pose, ``MicroscopeParams`` noise
included) or ``"scene"`` (a MuJoCo view of the whole stage). The kinematic
plant renders through a twin placed at its pose.
"""

from __future__ import annotations

import math
import time
from collections.abc import Generator, Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from .controllers import registry
from .controllers.base import Context, Controller
from .geometry import Pose, check_reachable
from .loop import EXTERNAL, MoveConfig, MoveResult, Tick, _close, _jittered_start, _rig, ticks
from .params import ParameterError, TwinParams, param_overrides
from .units import PER_M_MM

__all__ = ["ENV_IDS", "ControllerPolicy", "StageTwinEnv", "register"]

ENV_IDS = {"twin": "StageTwin-v0", "kinematic": "StageTwinKinematic-v0"}
"""The registered ids by plant (``gymnasium.make("stage_twin.gym:<id>")``)."""

OBS_HIGH = np.array([100.0, 100.0, 90.0, 200.0, 200.0, 180.0], np.float32)
"""Observation bounds [mm, mm, deg] x 2: beyond any pose the stage reaches
(PZT strokes +-31.5 mm, rotation +-28.5 deg) and any error between two of them."""

DEFAULT_TARGET_RANGE = (500.0, 500.0, 5.0)
"""Half widths [um, um, deg] of the box around home that random targets are drawn from (chosen:
Table II's targets are 100-141 um and up to 10 deg away, Fig. 7's 2.2 mm and 1 deg)."""

_OPTION_KEYS = ("target", "start", "profile", "params", "max_time")


def _pose_option(value: Any, name: str) -> Pose:
    try:
        x, y, th = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} must be [x_um, y_um, theta_deg]") from None
    return Pose.from_user(x, y, th)


class StageTwinEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """The closed loop with the agent as its controller (module doc)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}  # noqa: RUF012 (one frame a 10 ms step)

    def __init__(
        self,
        plant: str = "twin",
        model: str = MoveConfig.model,
        profile: str = "nominal",
        params: Any = None,
        max_time: float = MoveConfig.max_time,
        target_range: tuple[float, float, float] = DEFAULT_TARGET_RANGE,
        weights: tuple[float, float] = (1.0, 1.0),
        success_bonus: float = 100.0,
        render_mode: str | None = None,
        render_view: str = "microscope",
        render_size: int = 240,
    ):
        from .study.experiments import twin_params

        if render_mode not in (None, "rgb_array"):
            raise ParameterError(f"render_mode = {render_mode!r} must be None or 'rgb_array'")
        if render_view not in ("microscope", "scene"):
            raise ParameterError(f"render_view = {render_view!r} must be 'microscope' or 'scene'")
        if not (len(weights) == 2 and all(math.isfinite(w) and w >= 0 for w in weights)):
            raise ParameterError(f"weights = {weights} must be two finite numbers >= 0")
        if not math.isfinite(success_bonus):
            raise ParameterError(f"success_bonus = {success_bonus} must be a finite number")
        self.render_mode, self.render_view, self.render_size = render_mode, render_view, int(render_size)
        self.profile = profile
        self.base_params = param_overrides(params)
        twin = twin_params(profile, self.base_params)
        self.target_range = tuple(float(v) for v in target_range)
        self.weights = (float(weights[0]), float(weights[1]))
        self.success_bonus = float(success_bonus)
        # the defaults every reset starts from (checked now: a bad one fails at make)
        self._base = MoveConfig(
            target=Pose(0.0, 0.0, 0.0), model=model, plant=plant, twin=twin, max_time=max_time
        )
        self._base.validate()
        self.max_speed = twin.servo.max_speed
        self._period = twin.control_period
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self.observation_space = spaces.Box(-OBS_HIGH, OBS_HIGH, dtype=np.float32)
        self.config = self._base
        self.seed_used = 0
        self._steps: Generator[Tick, np.ndarray, MoveResult] | None = None
        self._rig: Any = None
        self._obs = np.zeros(6, np.float32)
        self.tick: Tick | None = None
        """The loop's latest tick: (t [s], the observer's Estimate, the plant's truth, last)."""
        self._last = (0.0, 0.0, 0.0)
        self.result: MoveResult | None = None
        """The loop's result of the episode once it has ended (outcome, samples)."""
        self._display: Any = None
        self._scope: Any = None
        self._scene: Any = None

    # -- episodes -------------------------------------------------------------------------
    def _config(self, options: Mapping[str, Any]) -> MoveConfig:
        """The episode's MoveConfig from ``options`` (checked, nothing changed yet)."""
        from .study.experiments import twin_params

        unknown = sorted(set(options) - set(_OPTION_KEYS))
        if unknown:
            raise ParameterError(f"reset option {unknown[0]!r} is not one of {', '.join(_OPTION_KEYS)}")
        base = self._base
        twin = base.twin
        if "profile" in options or "params" in options:
            overrides = {**self.base_params, **param_overrides(options.get("params"))}
            twin = twin_params(options.get("profile", self.profile), overrides)
        start = _pose_option(options["start"], "start") if "start" in options else base.start
        check_reachable(start, twin.geometry, margin=base.limit_margin, what="start")
        if "target" in options:
            target = _pose_option(options["target"], "target")
        else:
            target = self._draw_target(start, twin)
        try:
            max_time = float(options.get("max_time", base.max_time))
        except (TypeError, ValueError):
            given = options.get("max_time")
            raise ParameterError(f"max_time = {given!r} must be a number of seconds") from None
        config = MoveConfig(
            target=target, start=start, model=base.model, plant=base.plant, twin=twin, max_time=max_time
        )
        return config.validate()

    def _draw_target(self, start: Pose, twin: TwinParams) -> Pose:
        """A target within ``target_range`` of home, drawn from the seeded generator
        (redrawn, at most 100 times, until the stage reaches it)."""
        hx, hy, hth = self.target_range
        for _ in range(100):
            x, y, th = self.np_random.uniform(-1.0, 1.0, 3) * (hx, hy, hth)
            pose = Pose.from_user(float(x), float(y), float(th))
            try:
                check_reachable(pose, twin.geometry, margin=MoveConfig.limit_margin)
            except ParameterError:
                continue
            return pose
        raise ParameterError(f"target_range = {self.target_range} holds no pose the stage reaches")

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        config = self._config(options or {})
        run_seed = seed if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        if run_seed < 0:
            raise ParameterError(f"seed = {run_seed} must be >= 0")
        self._let_go()  # the last episode's plant: a connection (mcs://) serves one client
        rig = _rig(config, run_seed)
        start = _jittered_start(config, rig)
        steps = ticks(config, run_seed, rig, EXTERNAL, None, time.perf_counter(), start)
        try:
            tick = next(steps)
        except StopIteration as stop:
            reason = stop.value.reason
            raise ParameterError(
                f"start {start.to_user()} ends the move before it begins: {reason}"
            ) from None
        self.config, self.seed_used, self._rig, self._steps, self.result = config, run_seed, rig, steps, None
        self.max_speed, self._period = config.twin.servo.max_speed, config.twin.control_period
        self._last = (start.x, start.y, start.theta)
        obs, info, _ = self._observe(tick)
        if tick[3]:  # the first tick already ends it (never with a sane start and max_time)
            self._finish()
        return obs, info

    def _observe(self, tick: Tick) -> tuple[np.ndarray, dict[str, Any], float]:
        """Observation, info and the weighted error (the reward without bonus) of a tick."""
        t, estimate, truth, _ = tick
        self.tick = tick
        if estimate.valid:
            p = estimate.pose
            self._last = (p.x, p.y, p.theta)
        x, y, th = self._last
        target = self.config.target
        ex, ey, eth = target.x - x, target.y - y, target.theta - th
        obs = self._obs = np.array(
            (x * PER_M_MM, y * PER_M_MM, math.degrees(th), ex * PER_M_MM, ey * PER_M_MM, math.degrees(eth)),
            np.float32,
        )
        cost = self._period * (
            self.weights[0] * math.hypot(ex, ey) * PER_M_MM + self.weights[1] * abs(math.degrees(eth))
        )
        info = {
            "t": t,
            "valid": estimate.valid,
            "estimate": (x, y, th),
            "alpha": estimate.alpha,
            "true_pose": (truth.pose.x, truth.pose.y, truth.pose.theta),
        }
        return obs, info, cost

    def _finish(self) -> MoveResult:
        """End the episode's move (its last tick has been observed)."""
        assert self._steps is not None
        try:
            self._steps.send(np.zeros(2))
        except StopIteration as stop:
            self.result = stop.value
        self._steps = None
        assert self.result is not None
        return self.result

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._steps is None:
            raise RuntimeError("the episode has ended (or never began): call reset()")
        try:
            a0, a1 = float(action[0]), float(action[1])
            ok = len(action) == 2 and math.isfinite(a0) and math.isfinite(a1)
        except (TypeError, ValueError, IndexError):
            ok = False
        if not ok:
            raise ValueError(
                f"action {action!r} must be two finite numbers in [-1, 1] (tip speed / max_speed)"
            )
        clipped = not (-1.0 <= a0 <= 1.0 and -1.0 <= a1 <= 1.0)
        if clipped:
            a0, a1 = min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0)
        v = self.max_speed
        try:
            tick = self._steps.send(np.array((a0 * v, a1 * v)))
        except StopIteration as stop:  # the physics or a sensor failed during the period
            self._steps, self.result = None, stop.value
            r = stop.value
            info = {"valid": False, "clipped": clipped, "outcome": r.outcome, "reason": r.reason}
            return self._obs, 0.0, True, False, info
        obs, info, cost = self._observe(tick)
        info["clipped"] = clipped
        reward = -cost
        terminated = truncated = False
        if tick[3]:
            result = self._finish()
            info["outcome"], info["reason"] = result.outcome, result.reason
            if result.outcome == "timeout":
                truncated = True
            else:
                terminated = True
                if result.converged:
                    reward += self.success_bonus
        return obs, reward, terminated, truncated, info

    # -- rendering ------------------------------------------------------------------------
    def _render_data(self) -> tuple[Any, Any]:
        """(model, data) showing the stage's present pose: the twin's own, else a display twin."""
        plant = self._rig.plant if self._rig is not None else None
        target = plant.render_target() if plant is not None else None
        if target is not None:
            return target
        if self._display is None or self._display.params != self.config.twin:
            from .plant.twin import Twin

            self._display = Twin(self.config.twin)
        self._display.set_pose(plant.pose() if plant is not None else Pose(0.0, 0.0, 0.0))
        return self._display.model, self._display.data

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        model, data = self._render_data()
        n = self.render_size
        if self.render_view == "microscope":
            from .sensing.microscope import Microscope

            if self._scope is None or self._scope.model is not model:
                if self._scope is not None:
                    self._scope.close()
                self._scope = Microscope(model, n, params=self.config.twin.microscope, seed=self.seed_used)
            return self._scope.render(data)
        import mujoco

        if self._scene is None or self._scene[0] is not model:
            if self._scene is not None:
                self._scene[1].close()
            from .sensing.microscope import _renderer

            self._scene = (model, _renderer(model, n, n), mujoco.MjvCamera())
            cam = self._scene[2]
            cam.lookat[:] = (0.0, 0.0, 0.0)
            cam.distance, cam.azimuth, cam.elevation = 0.25, 90.0, -55.0
        renderer, cam = self._scene[1], self._scene[2]
        renderer.update_scene(data, camera=cam)
        return renderer.render()

    def _let_go(self) -> None:
        """End the running episode's tick loop and close its plant."""
        if self._steps is not None:
            self._steps.close()
            self._steps = None
        if self._rig is not None:
            _close(self._rig.plant)
            self._rig = None

    def close(self) -> None:
        self._let_go()
        if self._scope is not None:
            self._scope.close()
            self._scope = None
        if self._scene is not None:
            self._scene[1].close()
            self._scene = None
        super().close()


class ControllerPolicy:
    """A registered controller as a policy of ``StageTwinEnv``: ``action =
    policy(obs, info)`` after each ``reset`` and ``step``. It gives the
    controller what the loop gives it, the observer's estimate and the clock
    of the env's latest tick (``StageTwinEnv.tick``; the same as
    ``info["estimate"]`` and ``info["t"]`` in SI, not the float32
    observation), holds the tips on an invalid estimate, and returns its tip
    velocities over the speed limit. Reset it with the env's target after
    each ``env.reset`` (``policy.reset(env)``)."""

    def __init__(self, name: str, config: Any = None):
        registry.entry(name)  # an unknown name: ParameterError naming the known ones
        self.name, self.controller_config = name, config
        self._controller: Controller | None = None
        self._speed = 1.0
        self._env: StageTwinEnv | None = None

    def reset(self, env: gymnasium.Env) -> None:
        """Build the controller for the episode ``env`` (any wrapper of a StageTwinEnv) has begun."""
        base: StageTwinEnv = env.unwrapped  # type: ignore[assignment]
        config, rig = base.config, base._rig
        params = config.twin
        speed, period = params.servo.max_speed, params.control_period
        context = Context(rig.model, params.geometry, speed, period, rig.sensors.fiber_range())
        self._controller = registry.build(self.name, self.controller_config, context)
        self._controller.reset(config.target)
        self._speed = params.servo.max_speed
        self._env = base

    def __call__(self, obs: np.ndarray, info: Mapping[str, Any]) -> np.ndarray:
        tick = self._env.tick if self._env is not None else None
        if self._controller is None or tick is None:
            raise RuntimeError("ControllerPolicy: call reset(env) after env.reset()")
        t, estimate, _, _ = tick
        if not estimate.valid:
            return np.zeros(2)
        return np.divide(self._controller.update(estimate, t), self._speed)


def register() -> None:
    """Register ``ENV_IDS`` with Gymnasium (done when this module is imported)."""
    for plant, env_id in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:StageTwinEnv", kwargs={"plant": plant})


register()
