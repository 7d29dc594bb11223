"""The Gymnasium environment (``stage_twin.gym``, extra ``[gym]``), with the real gymnasium."""

from __future__ import annotations

import math

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from stage_twin.controllers import registry  # noqa: E402
from stage_twin.gym import ControllerPolicy  # noqa: E402
from stage_twin.loop import MoveConfig, run_move  # noqa: E402
from stage_twin.params import ParameterError  # noqa: E402

KINEMATIC = "stage_twin.gym:StageTwinKinematic-v0"
TWIN = "stage_twin.gym:StageTwin-v0"


def kinematic(**kw):
    return gymnasium.make(KINEMATIC, model="paper", **kw)


def run_policy(env, policy, seed, options=None):
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(env)
    n, total = 0, 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        n, total = n + 1, reward  # the last step's reward
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            return n, total, terminated, truncated, info


@pytest.mark.parametrize("env_id", [KINEMATIC, TWIN])
def test_check_env_passes(env_id):
    env = gymnasium.make(env_id, max_time=2.0)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("name", registry.names())
def test_controller_as_policy_reaches_what_the_move_reaches(name):
    """Each registered controller through the env, to a target the env draws from
    its seed, against ``run_move`` (what ``stage-twin move`` runs) on the same seed."""
    env = kinematic(max_time=20.0)
    n, total, terminated, truncated, info = run_policy(env, ControllerPolicy(name), seed=11)
    config = env.unwrapped.config
    assert config.target.as_array().any()  # drawn, not home
    move = MoveConfig(target=config.target, plant="kinematic", model="paper", controller=name, max_time=20.0)
    ref = run_move(move, seed=11)
    res = env.unwrapped.result
    assert res.outcome == ref.outcome == info["outcome"]
    assert len(ref.samples["t"]) == n + 1  # one step per tick after the first
    assert terminated == (ref.outcome != "timeout") and truncated == (ref.outcome == "timeout")
    np.testing.assert_allclose(res.final_true[:2], ref.final_true[:2], rtol=0, atol=1e-9)  # 1 nm
    np.testing.assert_allclose(res.final_true[2], ref.final_true[2], rtol=0, atol=1e-8)  # 6e-7 deg
    # the last step's reward: the success bonus on settling, else only the (negative) error cost
    assert (total > 50.0) == ref.converged
    env.close()


def test_a_controller_converges_on_a_drawn_target():
    env = kinematic(max_time=20.0)
    for seed in (5, 6):
        *_, terminated, _, info = run_policy(env, ControllerPolicy("shooting"), seed=seed)
        assert terminated and info["outcome"] == "settled"
        err = env.unwrapped.result.final_true - env.unwrapped.config.target.as_array()
        assert max(abs(err[0]), abs(err[1])) < 0.5e-6 and abs(math.degrees(err[2])) < 5e-3


def test_reset_is_deterministic_in_its_seed():
    env = kinematic()

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        rows = [obs]
        rng = np.random.default_rng(0)
        for _ in range(20):
            rows.append(env.step(rng.uniform(-0.2, 0.2, 2))[0])
        return np.array(rows), env.unwrapped.config.target

    a, ta = episode(3)
    b, tb = episode(3)
    c, tc = episode(4)
    np.testing.assert_array_equal(a, b)
    assert ta == tb and tc != ta
    assert not np.array_equal(a, c)


def test_options_target_start_profile_params():
    env = kinematic()
    obs, info = env.reset(
        seed=0,
        options={
            "target": [100.0, -50.0, 2.0],
            "start": [10.0, 0.0, 0.0],
            "profile": "nominal",
            "params": ["sensors.encoder_noise=0"],
        },
    )
    config = env.unwrapped.config
    assert config.target.to_user() == pytest.approx([100.0, -50.0, 2.0])
    assert obs[0] == pytest.approx(0.010, abs=2e-3)  # the estimate of x [mm] at the start (fiber noise)
    assert obs[3] == pytest.approx(0.090, abs=2e-3)  # the error to the target [mm]
    assert config.twin.sensors.encoder_noise == 0
    assert info["valid"]


def test_bad_input_is_refused_and_the_env_stays_usable():
    env = kinematic()
    env.reset(seed=0, options={"target": [100.0, 100.0, 1.0]})
    with pytest.raises(ParameterError, match=r"target needs|outside the angular range"):
        env.reset(options={"target": [40000.0, 0.0, 0.0]})
    with pytest.raises(ParameterError, match="reset option 'speed'"):
        env.reset(options={"speed": 1})
    with pytest.raises(ParameterError, match=r"cable\.nonsense|parameter"):
        env.reset(options={"params": {"cable.nonsense": 1.0}})
    for bad in ("abc", [1]):
        with pytest.raises(ParameterError, match=r"max_time = .* must be a number of seconds"):
            env.reset(options={"max_time": bad})
    with pytest.raises(ValueError, match="two finite numbers"):
        env.step([math.nan, 0.0])
    with pytest.raises(ValueError, match="two finite numbers"):
        env.step([0.1])
    with pytest.raises(ParameterError, match="controller = 'pid'"):
        ControllerPolicy("pid")
    # the episode of the first reset goes on: the same target, the clock one step on
    *_, info = env.step([0.0, 0.0])
    assert env.unwrapped.config.target.to_user() == pytest.approx([100.0, 100.0, 1.0])
    assert info["t"] == pytest.approx(0.01)


def test_an_action_outside_the_box_is_clipped_to_the_speed_limit():
    env = kinematic()
    env.reset(seed=0, options={"target": [0.0, 0.0, 1.0]})
    *_, info = env.step([5.0, -5.0])
    assert info["clipped"]
    env2 = kinematic()
    env2.reset(seed=0, options={"target": [0.0, 0.0, 1.0]})
    *_, info2 = env2.step([1.0, -1.0])
    assert not info2["clipped"]
    np.testing.assert_array_equal(info["true_pose"], info2["true_pose"])


def test_range_end_terminates_and_time_limit_truncates():
    env = kinematic(max_time=1.5)
    env.reset(seed=0, options={"target": [0.0, 0.0, 0.0]})
    for _ in range(1000):
        _, _, terminated, truncated, info = env.step([1.0, 1.0])  # both tips at full speed, one way
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["outcome"] in ("stroke_end", "guide_end", "sensor_range", "diverged")
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0.0, 0.0])
    env.reset(seed=0, options={"target": [100.0, 0.0, 0.0]})
    steps = 0
    while True:
        _, _, terminated, truncated, info = env.step([0.0, 0.0])
        steps += 1
        if terminated or truncated:
            break
    assert truncated and not terminated and info["outcome"] == "timeout"
    assert steps == round(1.5 / env.unwrapped.config.twin.control_period)


def test_async_vector_env_runs_several():
    envs = gymnasium.vector.AsyncVectorEnv([lambda: kinematic(max_time=2.0) for _ in range(2)])
    try:
        obs, _ = envs.reset(seed=[1, 2])
        assert obs.shape == (2, 6)
        for _ in range(5):
            obs, reward, *_ = envs.step(np.zeros((2, 2)))
        assert obs.shape == (2, 6) and reward.shape == (2,)
        assert not np.array_equal(obs[0], obs[1])  # two seeds, two targets
    finally:
        envs.close()


@pytest.mark.parametrize("view", ["microscope", "scene"])
def test_render_rgb_array(view):
    env = kinematic(render_mode="rgb_array", render_view=view, render_size=96)
    env.reset(seed=0, options={"target": [0.0, 0.0, 0.0], "start": [0.0, 0.0, 0.0]})
    home = env.render()
    assert home.shape == (96, 96, 3) and home.dtype == np.uint8
    env.reset(seed=0, options={"target": [0.0, 0.0, 0.0], "start": [150.0, 0.0, 0.0]})
    moved = env.render()
    assert moved.shape == home.shape
    assert np.abs(moved.astype(int) - home.astype(int)).sum() > 0  # the stage moved in the view
    env.close()


def test_controller_as_policy_on_the_twin_follows_the_move():
    """The MuJoCo twin, the first 1.5 s of Exp 2's move: the same trajectory as ``run_move``."""
    env = gymnasium.make(TWIN, max_time=1.5)
    options = {"target": [100.0, 100.0, 10.0]}
    *_, truncated, _ = run_policy(env, ControllerPolicy("sliding_mode"), seed=2, options=options)
    ref = run_move(MoveConfig(target=env.unwrapped.config.target, max_time=1.5), seed=2)
    assert truncated and ref.outcome == "timeout"
    res = env.unwrapped.result
    for key in ("x", "y", "theta", "x_meas", "theta_meas"):
        np.testing.assert_allclose(res.samples[key], ref.samples[key], rtol=0, atol=1e-12)
    for key in ("u1", "u2"):  # the last tick's velocities are never applied (the env sends none)
        np.testing.assert_allclose(res.samples[key][:-1], ref.samples[key][:-1], rtol=0, atol=1e-12)
