"""The creep model of controllers.creep, and what it buys on the preloaded cable."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from stage_twin.controllers import shooting_envelope as se
from stage_twin.controllers.creep import FORGET, PATTERNS, CreepModel, dither
from stage_twin.geometry import Pose
from stage_twin.loop import MoveConfig, run_move
from stage_twin.params import CableParams, ParameterError, TwinParams


def test_a_dither_goes_nowhere_and_travels_two_amplitudes_a_cycle():
    moves = dither(PATTERNS[2], 0.4e-3, 3)
    assert moves.shape == (6, 2)
    assert np.allclose(moves.sum(axis=0), 0.0, atol=1e-18)
    assert math.isclose(np.hypot(moves[:, 0], moves[:, 1]).sum(), 6 * 0.4e-3, rel_tol=1e-12)


def _learned(a0: float, a1: float, b1: float, travel: float = 5e-3) -> CreepModel:
    model = CreepModel(noise=1e-12)
    for k, (dx, dy) in enumerate(PATTERNS):
        phi = math.atan2(dy, dx)
        model.learn(k, travel * (a0 + a1 * math.cos(2 * phi) + b1 * math.sin(2 * phi)), travel)
    return model


def test_the_second_harmonic_through_four_patterns_is_recovered_and_predicts_any_direction():
    a0, a1, b1 = -12e-3, 3e-3, -2e-3  # [m along w per m of travel]
    model = _learned(a0, a1, b1)
    assert np.allclose(model.harmonics(), (a0, a1, b1), rtol=1e-12, atol=0)
    rng = np.random.default_rng(3)
    moves = rng.normal(scale=1e-3, size=(7, 2))
    phi = np.arctan2(moves[:, 1], moves[:, 0])
    expected = np.sum(np.hypot(moves[:, 0], moves[:, 1]) * (a0 + a1 * np.cos(2 * phi) + b1 * np.sin(2 * phi)))
    assert math.isclose(model.predict(moves), expected, rel_tol=1e-12)
    # Even in the direction: a back-and-forth creeps twice what one stroke does.
    assert math.isclose(model.predict(np.vstack([moves, -moves])), 2 * expected, rel_tol=1e-12)


def test_rates_within_three_sigma_count_as_zero_and_best_follows_the_sign():
    model = CreepModel(noise=1e-6)
    travel = 1e-3  # sigma of a rate: 1e-3
    for k, creep in enumerate((-10e-6, 2e-6, 5e-6, -4e-6)):
        model.learn(k, creep, travel)
    assert np.array_equal(model.significant(), np.array([-10e-3, 0.0, 5e-3, -4e-3]))
    assert model.best(-1e-6) == 0
    assert model.best(+1e-6) == 2
    assert CreepModel(noise=1e-6).best(1e-6) is None  # nothing measured
    assert CreepModel(noise=1e-6).predict(np.ones((2, 2))) == 0.0


def test_a_second_dither_is_averaged_by_its_travel_and_the_first_partly_forgotten():
    model = CreepModel(noise=1e-6)
    model.learn(1, 1e-6, 1e-3)  # rate 1e-3, sigma 1e-3
    model.learn(1, 6e-6, 2e-3)  # rate 3e-3, sigma 0.5e-3: four times the weight
    assert 0 < FORGET < 1
    assert math.isclose(model.rates[1], (FORGET * 1e-3 + 4 * 3e-3) / (FORGET + 4), rel_tol=1e-12)
    assert model.unknown() == 0


def test_bad_creep_config_is_refused():
    for bad in ({"creep_amplitude": 0.0}, {"creep_cycles": -1}, {"creep_noise": math.nan}):
        with pytest.raises(ParameterError, match=r"shooting_envelope\.creep"):
            se.EnvelopeConfig(**bad).validate()


@pytest.mark.slow
def test_the_preloaded_cable_is_settled_with_the_creep_and_not_without():
    """The quick suite's move [30 um, -30 um, 0.5 deg] with the typical cable
    (5 mN preload): shooting_envelope settles within 40 s when it learns the
    creep, and times out with ``creep`` off (its loops along the bracket
    direction creep back by more than they correct, docs/controller.md)."""
    twin = dataclasses.replace(TwinParams(), cable=CableParams.typical())
    target = Pose.from_user(30.0, -30.0, 0.5)
    runs = {}
    for creep in (True, False):
        cfg = MoveConfig(
            target=target,
            controller="shooting_envelope",
            controller_config=se.EnvelopeConfig(creep=creep),
            twin=twin,
            max_time=40.0,
        )
        runs[creep] = run_move(cfg, seed=0)
    assert runs[True].outcome == "settled", runs[True].reason
    assert np.abs(runs[True].final_true - target.as_array())[:2].max() < 0.5e-6
    assert runs[False].outcome != "settled"


def _dithered_pose_change(twin_params: TwinParams, cycles: int = 5) -> np.ndarray:
    """Pose change [m, m, rad] of the twin at home after ``cycles`` strokes of
    tip 1 (x_Q) by +0.5 mm and back at 1 mm/s (5 mm of tip travel), tip 2 held."""
    from stage_twin.plant.twin import Twin

    twin = Twin(twin_params)
    twin.set_pose(Pose(0.0, 0.0, 0.0))
    period = twin_params.substeps * twin_params.timestep
    before = twin.pose().as_array()
    n = round(0.5 / period)
    for _ in range(cycles):
        for u in (1e-3, -1e-3):
            for _ in range(n):
                twin.step((u, 0.0))
    for _ in range(round(0.2 / period)):
        twin.step((0.0, 0.0))
    return twin.pose().as_array() - before


@pytest.mark.slow
def test_a_back_and_forth_creeps_the_twin_towards_the_cable_preload_only():
    """The physics ``controllers.creep`` learns: with the cable's 5 mN preload a
    back-and-forth of one tip moves the stage (-41 um, -41 um, -0.049 deg
    measured here), on the nominal twin it moves it by about 0.1 um (the
    kinematic model: not at all)."""
    cable = _dithered_pose_change(dataclasses.replace(TwinParams(), cable=CableParams.typical()))
    nominal = _dithered_pose_change(TwinParams())
    assert cable[0] < -20e-6 and cable[1] < -20e-6 and cable[2] < math.radians(-0.02)
    assert np.abs(nominal[:2]).max() < 1e-6 and abs(nominal[2]) < math.radians(1e-3)


def test_no_dither_leaves_a_range_nearer_than_it_starts():
    """At (9.5 mm, -9 mm, -21 deg) x_Q is 0.31 mm below its stroke end: the
    identification dithers of the patterns that move x_Q up (0.5 mm strokes)
    are shrunk or skipped, and no plan of the first rounds comes nearer the end."""
    from stage_twin.controllers.base import Context
    from stage_twin.controllers.shooting import _nodes, _paths
    from stage_twin.controllers.shooting_path import path_clearance
    from stage_twin.kinematics import PhysicalModel
    from stage_twin.params import GEOMETRY
    from stage_twin.sensing.sensors import Sensors

    model = PhysicalModel()
    c = se.EnvelopeController(
        se.EnvelopeConfig(), Context(model, GEOMETRY, 20e-3, 0.01, Sensors().fiber_range())
    )
    mean = Pose(9.5e-3, -9e-3, math.radians(-21.0))
    lo, hi = c.bounds
    start = path_clearance(mean.as_array(), lo, hi, GEOMETRY)
    assert 0.3e-3 < start[0] < 0.4e-3 and start[1:].min() > 3e-3  # x_Q near its end, the rest far
    target = Pose(mean.x + 10e-6, mean.y + 10e-6, mean.theta + math.radians(0.01))
    c.reset(target)
    err = target.as_array() - mean.as_array()
    for _ in range(2 * len(PATTERNS)):  # a skipped pattern's round is an ordinary correction
        if c.creep.unknown() is None:
            break
        moves = c._correction(mean, err)
        assert moves is not None
        nodes = _nodes(_paths(model, mean.as_array(), moves, GEOMETRY))
        assert path_clearance(nodes.T, lo, hi, GEOMETRY)[0].min() >= start[0] - 1e-9
    assert c.creep.unknown() is None
