"""Experiment results on disk: files a user can load, with M, I and true rows."""

import json

import pyarrow.parquet as pq
import pytest

from stage_twin.study.experiments import format_table2, load_experiment, run_experiment, write_results


@pytest.mark.slow
def test_exp1_results_files_hold_measured_image_and_true_rows(tmp_path):
    spec = load_experiment("exp1")
    results = run_experiment(spec, trials=1, seed=1, max_time=20.0)
    summary = write_results(tmp_path, spec, results)
    rows = pq.read_table(tmp_path / "trials.parquet").to_pylist()
    assert len(rows) == 1
    r = results[0]
    assert rows[0]["true_x_um"] == r.final_true[0] * 1e6
    # the microscope sees the final pose within 1 um and 0.05 deg
    assert abs(rows[0]["image_x_um"] - rows[0]["true_x_um"]) < 1.0
    assert abs(rows[0]["image_y_um"] - rows[0]["true_y_um"]) < 1.0
    assert abs(rows[0]["image_theta_deg"] - rows[0]["true_theta_deg"]) < 0.05
    paths = pq.read_table(tmp_path / "paths.parquet")
    assert paths.num_rows == len(r.samples["t"])
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["versions"]["mujoco"] and on_disk["trials"] == 1
    text = format_table2([summary])
    for row in (
        "M paper",
        "M sliding_mode",
        "I paper",
        "I sliding_mode",
        "true sliding_mode",
        "conv sliding_mode 1/1",
    ):
        assert row in text


@pytest.mark.slow
def test_trials_of_several_experiments_in_one_pool_match_a_serial_run():
    """``run_batches``: the trials of two experiments (twin and kinematic plant)
    in one pool of two workers give the serial results bit for bit, and each
    experiment's progress hears its own trials in trial order."""
    import numpy as np

    from stage_twin.study.experiments import Batch, run_batches, trial_config, trial_seeds

    def batches(heard):
        out = []
        for name, max_time in (("exp2", 1.5), ("fig7", 2.0)):
            seeds = trial_seeds(3, 3)
            config = trial_config(load_experiment(name), max_time=max_time)
            out.append(Batch(config, seeds, lambda r, name=name: heard.append((name, r.seed))))
        return out

    heard_serial, heard_pool = [], []
    serial = run_batches(batches(heard_serial), workers=1)
    pooled = run_batches(batches(heard_pool), workers=2)
    seeds = trial_seeds(3, 3)
    for heard in (heard_serial, heard_pool):
        assert [s for n, s in heard if n == "exp2"] == seeds
        assert [s for n, s in heard if n == "fig7"] == seeds
    for a_rows, b_rows in zip(serial, pooled):
        assert [r.seed for r in a_rows] == [r.seed for r in b_rows] == seeds
        for a, b in zip(a_rows, b_rows):
            assert np.array_equal(a.final_true, b.final_true)
            assert a.image is b.image is None or np.array_equal(a.image, b.image, equal_nan=True)
            for k in a.samples:
                assert np.array_equal(a.samples[k], b.samples[k], equal_nan=True), k
    assert len(serial[0][0].image) == 3 and serial[1][0].image is None  # the twin's trials were imaged
    assert len({tuple(r.final_true) for r in serial[0]}) == 3  # the seeds made different trials
