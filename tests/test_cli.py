"""The command line: bad input is one line and exit code 2; --json has the keys."""

import json
import subprocess
import sys

import pytest

from stage_twin.cli import main
from stage_twin.geometry import Pose
from stage_twin.kinematics import PhysicalModel, sliding_slope


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["move", "--target", "1e9", "0", "0"], "stroke"),
        (["move", "--target", "0", "0", "40"], "angular range"),
        (["move", "--target", "nan", "0", "0"], "finite"),
        (["experiment", "exp1", "--trials", "0"], ">= 1"),
        (["move", "--target", "0", "0", "0", "--line", "straight"], "contour"),
        (
            ["move", "--target", "0", "0", "0", "--controller", "shooting", "--line", "tangent"],
            "--line applies to --controller sliding_mode",
        ),
        (["move", "--target", "0", "0", "0", "--controller", "pid"], "invalid choice"),
        (["move", "--target", "0", "0", "0", "--seed", "-5"], "must be >= 0"),
        (["reproduce", "fig4", "--trials", "3"], "unrecognized arguments: --trials"),
        (["reproduce", "fig7", "--model", "physical"], "unrecognized arguments: --model"),
        (["experiment", "exp9"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        rc = main(argv)
        raise SystemExit(rc)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert "Traceback" not in err


def test_defaults_come_from_the_dataclasses(capsys):
    """--max-time and --controller default to MoveConfig's, the experiments are the TOML files."""
    from stage_twin.loop import MoveConfig
    from stage_twin.study.experiments import experiment_names

    with pytest.raises(SystemExit):
        main(["move", "--help"])
    text = capsys.readouterr().out
    assert f"default {MoveConfig.max_time:g}" in text and f"default {MoveConfig.controller}" in text
    # The shipped TOML files with a target are the experiments, and they are the command's choices.
    assert experiment_names() == ["exp1", "exp2", "exp3", "fig7"]
    with pytest.raises(SystemExit):
        main(["experiment", "--help"])
    assert "{" + ",".join(experiment_names()) + "}" in capsys.readouterr().out


def test_python_m_entry_point_reports_usage():
    out = subprocess.run([sys.executable, "-m", "stage_twin", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "reproduce" in out.stdout


def test_move_json_has_the_documented_keys(capsys):
    rc = main(["move", "--target", "-20", "20", "0", "--json", "--max-time", "10"])
    obj = json.loads(capsys.readouterr().out)
    for key in ("target", "true", "measured", "converged", "settle_time_s", "sim_time_s"):
        assert key in obj
    assert obj["target"] == pytest.approx([-20, 20, 0])
    # regression pin (measured 2026-12: settled at 7.2 s, 0.03 um off); physical bound: within the
    # 0.5 um of test_translations_converge_on_the_twin_by_ground_truth.
    assert obj["converged"] and obj["reason"] == "settled" and rc == 0
    assert max(abs(e) for e in obj["error_true"][:2]) < 0.5
    assert obj["sim_time_s"] <= 10.02
    assert obj["line"] == "contour"


def test_move_takes_the_tangent_line(capsys):
    main(["move", "--target", "-20", "20", "1", "--json", "--max-time", "2", "--line", "tangent"])
    obj = json.loads(capsys.readouterr().out)
    assert obj["line"] == "tangent"
    # regression pin (measured 2026-12: -0.96569); no physical bound: J_d of the physical model at
    # the target (test_kinematics checks J_d against the geometry). The command passes the line and
    # the model on: the contour line there is -1.0000, the paper model's J_d -1.0674.
    assert obj["slope_a"] == pytest.approx(-0.9657, abs=5e-4)
    tangent = sliding_slope(PhysicalModel(), Pose.from_user(-20, 20, 1), line="tangent")
    assert obj["slope_a"] == pytest.approx(tangent, rel=1e-12)


@pytest.mark.parametrize("fig", ["fig4", "fig6"])
def test_figure_commands_write_their_png(fig, tmp_path):
    assert main(["reproduce", fig, "--out", str(tmp_path)]) == 0
    png = tmp_path / fig / f"{fig}.png"
    assert png.stat().st_size > 10_000


def test_move_with_the_shooting_controller(capsys):
    rc = main(
        ["move", "--target", "-20", "20", "0", "--controller", "shooting", "--json", "--max-time", "15"]
    )
    obj = json.loads(capsys.readouterr().out)
    assert obj["controller"] == "shooting"
    assert rc == 0 and obj["converged"]
    assert max(abs(e) for e in obj["error_true"][:2]) < 0.5


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--param", "sensors.adc_bits=2.5"], "whole number"),
        (["--param", "servo.kp"], "group.field=value"),
        (["--param", "servo.kp=1e5", "--param", "servo.kp=1e6"], "given twice"),
        (["--param", "geometry.d_x=0"], "must be one of"),
        (["--profile", "moon"], "invalid choice"),
    ],
)
def test_bad_twin_parameters_are_one_line_and_exit_2(extra, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["move", "--target", "0", "0", "0", "--max-time", "1.5", *extra]))
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err


def test_a_twin_parameter_reaches_the_run(capsys):
    """--param friction.model=none takes the stage-base friction away: the same
    seed ends elsewhere (the passive rotation follows the frictionless model)."""
    base = ["move", "--target", "-200", "100", "0", "--max-time", "1.5", "--json"]
    main(base)
    nominal = json.loads(capsys.readouterr().out)["true"]
    main([*base, "--param", "friction.model=none"])
    frictionless = json.loads(capsys.readouterr().out)["true"]
    assert frictionless != pytest.approx(nominal, abs=1e-3)


@pytest.mark.slow
def test_reproduce_all_writes_every_figure(tmp_path, monkeypatch, capsys):
    """The issue's command end to end, cut short: one trial per experiment and
    1 s of simulated time (the moves time out; the figures still draw), so
    what ``reproduce all`` hands its parts (recording flags, defaults) is
    what a user's run gets."""
    from stage_twin import cli
    from stage_twin.loop import MoveConfig

    monkeypatch.setattr(MoveConfig, "max_time", 1.5)
    out = tmp_path / "paper"
    assert main(["reproduce", "all", "--out", str(out), "--trials", "1", "--workers", "1"]) == 0
    lines = (out / "reproduce_all.txt").read_text().splitlines()
    names = ["table2", *cli.FIGURES, *cli.RUN_FIGURES]
    assert [line.split(":")[0] for line in lines] == names
    for name in names[1:]:
        assert list((out / name).rglob("*.png")), name
    assert (out / "fig7" / "fig7.png").is_file()
    assert "NOT ALL" in (out / "table2" / "table2.txt").read_text()
    # A run figure on its own runs the Table II it reads first.
    alone = tmp_path / "alone"
    assert main(["reproduce", "fig11", "--out", str(alone), "--workers", "1"]) == 0
    assert (alone / "fig11" / "fig11.png").is_file()
    assert (alone / "table2" / "shooting" / "exp3" / "paths.parquet").is_file()
