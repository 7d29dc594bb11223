"""Tours of a tissue microarray (``study.tour``, ``stage-twin tour``): the slide,
the targets, the order, one plant across the moves, the image of each core,
the results files and the recording."""

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from stage_twin.cli import main
from stage_twin.geometry import Pose
from stage_twin.params import ParameterError, TwinParams
from stage_twin.plant.twin import Twin
from stage_twin.study.tour import ROI, add_cores, best_order, load_tour, run_tour, write_tour

TOUR = Path(__file__).resolve().parents[1] / "experiments" / "tour_tma.toml"


def _write(tmp_path: Path, text: str, name: str = "t.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


SMALL = """
name = "small"
title = "two cores"
rows = 3
cols = 3
pitch_um = 1500.0
angles_deg = [[0.0, 0.0, 2.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]
order = "given"
controller = "shooting"
plant = "{plant}"
max_time = 60.0
visit = [{visit}]
"""


def test_best_order_is_the_exhaustive_optimum():
    rng = np.random.default_rng(4)
    for n in (2, 4, 7):
        times = rng.uniform(1.0, 10.0, (n, n))
        order, total = best_order(times)
        brute = min(
            itertools.permutations(range(1, n)),
            key=lambda p: sum(times[a, b] for a, b in zip((0, *p[:-1]), p)),
        )
        cost = sum(times[a, b] for a, b in zip((0, *brute[:-1]), brute))
        assert sorted(order) == list(range(1, n))
        assert total == pytest.approx(cost, rel=1e-12)
        assert sum(times[a, b] for a, b in zip((0, *order[:-1]), order)) == pytest.approx(total, rel=1e-12)


def test_the_tma_slide_and_its_targets():
    """3 x 3 cores 1.5 mm apart, B2 at O; each target puts its core on the
    optical axis at the core's angle; the optimised order predicts less time."""
    spec = load_tour(TOUR)
    cores = spec.cores()
    assert [c.name for c in cores] == ["A1", "A2", "A3", "B1", "B2", "B3", "C1", "C2", "C3"]
    assert cores[4].offset == (0.0, 0.0) and cores[0].offset == pytest.approx((-1.5e-3, 1.5e-3))
    for core in cores:
        t = core.target()
        c, s = math.cos(t.theta), math.sin(t.theta)
        wx, wy = core.offset
        assert np.hypot(t.x + c * wx - s * wy, t.y + s * wx + c * wy) < 1e-15
        assert t.theta == core.theta
    from stage_twin.study.tour import tour_order

    few = dataclasses.replace(spec, visit=("A1", "C2", "A3", "B1"))  # +4, -7, +6, -5 deg
    order, optimised = tour_order(few)
    _, given = tour_order(dataclasses.replace(few, order="given"))
    assert sorted(c.name for c in order) == sorted(few.visit)
    assert optimised < given
    assert [c.name for c in order] in (["A1", "A3", "B1", "C2"], ["B1", "C2", "A1", "A3"])  # by angle


def test_the_tma_twin_has_the_physics_of_the_default_twin():
    """The cores are visual geoms only: the same seeded steps give the same pose, bitwise."""
    spec = load_tour(TOUR)
    tma = Twin(TwinParams(), edit=add_cores(spec.cores()))
    assert tma.model.ngeom == Twin().model.ngeom + 4 * 8

    def steps(twin: Twin) -> tuple[float, float, float]:
        rng = np.random.default_rng(3)
        for _ in range(30):
            twin.step(rng.uniform(-2e-4, 2e-4, 2))
        p = twin.pose()
        return (p.x, p.y, p.theta)

    assert steps(tma) == steps(Twin())


def test_the_microscope_measures_the_core_in_view():
    """The TMA twin placed 3 um, -2 um, +0.01 deg off core A1's target: the
    image (marks within ROI, against the home image of B2) gives the true pose
    within 0.3 um and 0.003 deg; the whole image, with the neighbours' marks
    in view, gives none."""
    from stage_twin.sensing.microscope import Microscope

    spec = load_tour(TOUR)
    core = spec.cores()[0]
    twin = Twin(TwinParams(), edit=add_cores(spec.cores()))
    t = core.target()
    true = Pose(t.x + 3e-6, t.y - 2e-6, t.theta + math.radians(0.01))
    twin.set_pose(true)
    pose = twin.pose()
    with Microscope(twin.model, roi=ROI) as scope:
        m, _ = scope.measure(twin.data, reference_pose=core.reference())
    assert m.valid, m.reason
    assert abs(m.x - pose.x) < 0.3e-6 and abs(m.y - pose.y) < 0.3e-6
    assert abs(math.degrees(m.theta - pose.theta)) < 0.003
    with Microscope(twin.model) as whole:
        assert not whole.measure(twin.data, reference_pose=core.reference())[0].valid


@pytest.mark.parametrize(
    "edit, needle",
    [
        (("rows = 3", "rows = 3\nspeed = 2"), "unknown key 'speed'"),
        (("angles_deg = [[0.0, 0.0, 2.0], ", "angles_deg = [[0.0, 2.0], "), "angles_deg must be 3 rows of 3"),
        (("[-1.0, 0.0, 0.0]]", "[-40.0, 0.0, 0.0]]"), "core C1 theta = -40.000 deg is outside the angular"),
        (('order = "given"', 'order = "random"'), "order = 'random' must be"),
        (('visit = ["A3", "C1"]', 'visit = ["A3", "Z9"]'), "visit names ['Z9']"),
        (("pitch_um = 1500.0", "pitch_um = 100.0"), "pitch_um = 100.0 must be in [700, 5000]"),
        (("rows = 3", "rows = 3\nseed = -1"), "seed = -1 must be >= 0"),
        (("rows = 3", "rows = 3\nstart = [true, 0.0, 0.0]"), "start must be [x_um, y_um, theta_deg]"),
        (('name = "small"', 'name = ""'), "must be a non-empty name"),
        (('name = "small"', 'name = "../up"'), "without '/'"),
    ],
)
def test_a_bad_tour_file_is_one_line_and_exit_2(tmp_path, capsys, edit, needle):
    text = SMALL.format(plant="kinematic", visit='"A3", "C1"')
    assert edit[0] in text
    path = _write(tmp_path, text.replace(*edit))
    with pytest.raises(ParameterError, match=None):
        load_tour(path)
    assert main(["tour", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


def test_a_two_core_tour_on_the_kinematic_plant(tmp_path, capsys):
    """A3 (+2 deg) then C1 (-1 deg) on one kinematic plant: each core within
    0.5 um and 0.02 deg by ground truth (noisy sensors), the second move starts
    where the first ended, the results files hold every tick of both."""
    import pyarrow.parquet as pq

    path = _write(tmp_path, SMALL.format(plant="kinematic", visit='"A3", "C1"'))
    out = tmp_path / "out"
    assert main(["tour", str(path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2/2 cores settled" in text and "| 1 | A3 |" in text and "| 2 | C1 |" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["visits"] == ["A3", "C1"] and summary["complete"]
    for core in summary["cores"]:
        e = core["true_error"]
        assert max(abs(e[0]), abs(e[1])) < 0.5 and abs(e[2]) < 0.02
        assert core["image_error"] == [None, None, None]  # the kinematic plant renders nothing
    paths = pq.read_table(out / "paths.parquet").to_pydict()
    core = np.array(paths["core"])
    assert list(dict.fromkeys(core)) == ["A3", "C1"]
    assert np.all(np.diff(paths["t"]) >= 0)  # one clock across the moves
    pose = np.array([paths["x"], paths["y"], paths["theta"]])
    last_a3, first_c1 = np.flatnonzero(core == "A3")[-1], np.flatnonzero(core == "C1")[0]
    np.testing.assert_array_equal(pose[:, last_a3], pose[:, first_c1])
    assert summary["total_time_s"] == pytest.approx(sum(c["time"] for c in summary["cores"]))
    for name in ("summary.md", "cores.csv", "tour.png"):
        assert (out / name).stat().st_size > 100


@pytest.mark.slow
def test_a_recorded_tour_shows_every_core_in_the_microscope(tmp_path):
    """B2 then B3 (1.5 mm, 0 deg) on the TMA twin, recorded: one file, one
    timeline across the moves, and at the end of each move the microscope
    image measured on that core's marks, equal to the true pose within 0.3 um."""
    from test_recording import read_rrd, series, texts  # the suite's reader of .rrd files

    from stage_twin.report.recorder import RerunRecorder

    spec = load_tour(_write(tmp_path, SMALL.format(plant="twin", visit='"B2", "B3"')))
    rec = RerunRecorder(tmp_path / "tour.rrd", microscope_hz=2.0, microscope_roi=ROI)
    result = run_tour(spec, recorder=rec)
    assert result.complete
    temporal, _, _ = read_rrd(tmp_path / "tour.rrd")
    ticks, x_um = series(temporal, "/microscope/x_um")
    assert np.all(np.isfinite(x_um))
    ends = np.cumsum([len(m.samples["t"]) for m in result.moves]) - 1
    for move, end in zip(result.moves, ends):
        at = np.flatnonzero(ticks == end)
        assert at.size, f"no microscope measurement at the end of the move to {move.config.target}"
        assert abs(x_um[at[-1]] - move.final_true[0] * 1e6) < 0.3
    assert any("next move: core B3" in t for _, t in texts(temporal))
    assert np.all(np.diff(np.asarray(temporal["/state/x_um"]["tick"])) >= 0)


@pytest.mark.slow
def test_the_tour_visits_every_core_on_the_twin(tmp_path):
    """experiments/tour_tma.toml on the nominal twin: every core of the 3 x 3
    TMA settles within 0.5 um and 0.02 deg by ground truth, in the optimised
    order, and the image of each agrees with the truth within 1 um and 0.02 deg
    (measured: 0.07 um, 0.0002 deg by truth; image - truth up to 0.40 um and
    0.0115 deg, three marks 0.5 mm from the core centre on 5 um pixels)."""
    result = run_tour(load_tour(TOUR))
    write_tour(result, tmp_path)
    assert result.complete, [(c.core, c.outcome) for c in result.cores]
    assert len(result.cores) == 9
    for c in result.cores:
        e, i = np.array(c.true_error), np.array(c.image_error)
        assert max(abs(e[0]), abs(e[1])) < 0.5 and abs(e[2]) < 0.02, c
        assert max(abs(i[0] - e[0]), abs(i[1] - e[1])) < 1.0 and abs(i[2] - e[2]) < 0.02, c
    assert [c.name for c in result.order] == ["B2", "C1", "C3", "B3", "A1", "A3", "A2", "B1", "C2"]
