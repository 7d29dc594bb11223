"""The twin as a virtual SmarAct MCS: protocol, device, server and the mcs:// plant.

Every device test talks to a real server over a real socket on 127.0.0.1
(an ephemeral port), on the lockstep clock unless it says otherwise.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stage_twin.geometry import Pose
from stage_twin.loop import MoveConfig, run_move, run_sequence
from stage_twin.mcs import client as mcs_client
from stage_twin.mcs import protocol as P
from stage_twin.mcs.client import MCSPlant
from stage_twin.mcs.device import VirtualMCS
from stage_twin.mcs.server import ServerThread
from stage_twin.params import ParameterError, TwinParams

ANSWER = re.compile(r":[A-Z]+[-+0-9a-z.,e ;A-Z_()=]*")
"""What every answer line looks like (XERR carries text)."""


class Client:
    """A bare MCS client: one socket, answers one line each."""

    def __init__(self, port: int, timeout: float = 20.0):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        self.file = self.sock.makefile("rb")

    def q(self, *commands: str) -> list[str]:
        self.sock.sendall(b"".join(b":" + c.encode() + b"\n" for c in commands))
        return [self.file.readline().decode().strip() for _ in commands]

    def one(self, command: str) -> str:
        return self.q(command)[0]

    def close(self) -> None:
        self.file.close()
        self.sock.close()


@pytest.fixture(scope="module")
def server():
    with ServerThread(VirtualMCS()) as s:
        yield s


@pytest.fixture
def mcs(server):
    c = Client(server.port)
    c.one("XRESET0,0,0,0")  # every test starts from home at rest, seed 0
    for ch in (0, 1):
        c.q(f"SCLS{ch},0", f"SCLA{ch},0")
    yield c
    c.close()


def value(answer: str) -> int:
    return int(answer.rsplit(",", 1)[1])


def step_until(c: Client, ch: int, done, limit: int = 2000) -> int:
    """XSTEP until ``done(status)``; returns the periods stepped."""
    for n in range(1, limit + 1):
        c.one("XSTEP")
        if done(value(c.one(f"GS{ch}"))):
            return n
    raise AssertionError(f"channel {ch} still in status {c.one(f'GS{ch}')} after {limit} periods")


def near(c: Client, ch: int, target: int, lockstep: bool = True) -> bool:
    """Channel ``ch`` holds ``target``: 20 readings (one per period) each within
    5 nm (5 sigma of the 1 nm sensor noise), their mean within 1 nm."""
    readings = []
    for _ in range(20):
        if lockstep:
            c.one("XSTEP")
        else:
            time.sleep(0.01)
        readings.append(value(c.one(f"GP{ch}")) - target)
    return max(map(abs, readings)) <= 5 and abs(float(np.mean(readings))) <= 1.0


def setpoint(c: Client, ch: int) -> float:
    return float(c.one("XTRUTH").split(",")[9 + ch])


# -- protocol (pure) -----------------------------------------------------------------------
def test_framing_ignores_what_is_outside_a_command_and_empty_commands():
    buf = P.LineBuffer()
    assert buf.feed(b"noise\n:GNC\nmore noise:GP0\r\n:\n::GS1") == [b"GNC", b"GP0"]
    assert buf.feed(b"\n") == [b"GS1"]  # a command may arrive in pieces


def test_an_overlong_command_overflows_once_and_the_next_is_taken():
    buf = P.LineBuffer(limit=16)
    assert buf.feed(b":" + b"A" * 40) == [None]
    assert buf.feed(b"B" * 40 + b"\n:GNC\n") == [b"GNC"]


@pytest.mark.parametrize(
    ("text", "code"),
    [
        (b"gp0", P.SYNTAX),
        (b"GP0,,1", P.SYNTAX),
        (b"GP\xff", P.SYNTAX),
        (b"12", P.SYNTAX),
        (b"GP\x00", P.SYNTAX),
    ],
)
def test_malformed_command_strings_are_syntax_errors(text, code):
    with pytest.raises(P.ParseError) as info:
        P.parse(text)
    assert info.value.code == code


def test_parameters_are_32_bit_integers():
    assert P.parse(b"MPA0,-5,60000").ints(3) == (0, -5, 60000)
    for params, code in (
        ("0", P.TOO_FEW),
        ("0,1,2,3", P.TOO_MANY),
        ("0,1.5,0", P.SYNTAX),
        ("0,9999999999,0", 3),
    ):
        with pytest.raises(P.ParseError) as info:
            P.parse(f"MPA{params}".encode()).ints(3)
        assert info.value.code == code


# -- the MCS commands ----------------------------------------------------------------------
def test_a_client_finds_two_linear_positioners(mcs):
    assert mcs.q("GNC", "GST0", "GST1", "GCM", "XV") == [":N2", ":ST0,1", ":ST1,1", ":CM0", ":XV1"]
    positions = mcs.q("GP0", "GP1")
    assert [p.split(",")[0] for p in positions] == [":P0", ":P1"]
    assert all(abs(value(p)) <= 5 for p in positions)  # home: both tips at mid-stroke (1 nm noise)
    assert mcs.q("GS0", "GS1") == [":S0,0", ":S1,0"]


def test_errors_have_the_mcs_codes_and_the_connection_keeps_working(mcs):
    assert mcs.one("FOO") == ":E-1,2"  # unknown command
    assert mcs.one("GP2") == ":E-1,7"  # bad channel: an invalid parameter of the system
    assert mcs.one("SCLS0,-5") == ":E0,7"  # bad parameter of channel 0
    assert mcs.one("MPA1,40000000,0") == ":E1,147"  # beyond the 63 mm stroke: range limit
    assert mcs.one("GP") == ":E-1,5"
    assert mcs.one("GNC5") == ":E-1,6"
    assert mcs.one("MPA0,99999999999,0") == ":E-1,3"
    assert mcs.one("SCM1") == ":E-1,150"  # asynchronous mode is refused
    assert mcs.one("SCM0") == ":E-1,0"
    assert mcs.q("GNC", "GS1") == [":N2", ":S1,0"]


def test_speed_acceleration_and_sensor_mode_settings_read_back(mcs):
    assert mcs.q("SCLS0,123456", "GCLS0", "SCLA1,5000", "GCLA1") == [
        ":E0,0",
        ":CLS0,123456",
        ":E1,0",
        ":CLA1,5000",
    ]
    assert mcs.q("SSE2", "GSE", "SSE0", "GP0", "MPA0,0,0", "SSE1", "GSE") == [
        ":E-1,0",
        ":SE2",
        ":E-1,0",
        ":E0,140",  # sensor disabled: no reading, no closed-loop move
        ":E0,140",
        ":E-1,0",
        ":SE1",
    ]


def test_mpa_with_a_hold_time_reaches_the_target_within_a_few_nm_and_holds(mcs):
    assert mcs.q("SCLS0,2000000", "MPA0,20000,60000") == [":E0,0", ":E0,0"]
    assert mcs.one("GS0") == ":S0,4"
    n = step_until(mcs, 0, lambda s: s != 4)
    assert mcs.one("GS0") == ":S0,3"  # holding for ever
    assert near(mcs, 0, 20000)
    assert 10 <= n < 200  # 20 um at 2 mm/s is 10 ms of ramp... plus the closing of the loop
    for _ in range(50):
        mcs.one("XSTEP")
    assert mcs.one("GS0") == ":S0,3"
    assert near(mcs, 0, 20000)


def test_the_servo_follows_the_closed_loop_speed(mcs):
    speed = 100_000  # nm/s = 0.1 mm/s
    mcs.q(f"SCLS1,{speed}", "MPR1,-1000000,0")  # 1 mm down: 10 s at that speed
    for _ in range(100):  # 1 s
        mcs.one("XSTEP")
    assert setpoint(mcs, 1) == pytest.approx(-speed * 1e-9 * 1.0, rel=1e-6)
    assert mcs.one("GS1") == ":S1,4"
    assert mcs.one("S1") == ":E1,0"  # stop: the set-point stays where it was
    at = setpoint(mcs, 1)
    for _ in range(10):
        mcs.one("XSTEP")
    assert mcs.one("GS1") == ":S1,0" and setpoint(mcs, 1) == at


def test_the_servo_honours_the_closed_loop_acceleration(mcs):
    accel = 100  # um/s^2: from rest, 0.5 a t^2 = 5 um after 0.316 s; v = a t
    mcs.q("SCLS0,0", f"SCLA0,{accel}", "MPA0,1000000,0")
    for _ in range(30):
        mcs.one("XSTEP")
    t = 0.30
    expected = 0.5 * accel * 1e-6 * t**2
    assert setpoint(mcs, 0) == pytest.approx(expected, rel=0.05)  # the discrete ramp: (n(n+1)/2) a T^2


def test_a_finite_hold_time_ends_in_stopped(mcs):
    mcs.q("SCLS0,1000000", "MPA0,-5000,100")  # 5 um, hold 100 ms
    step_until(mcs, 0, lambda s: s == 3)
    n = step_until(mcs, 0, lambda s: s == 0)
    assert 9 <= n <= 11  # the hold of 100 ms is 10 periods


def test_reference_mark_and_set_position(mcs):
    mcs.one("MPA0,30000,0")
    step_until(mcs, 0, lambda s: s == 0)
    assert mcs.one("GPPK0").startswith(":PPK0,")
    assert mcs.one("FRM0,0,60000,1") == ":E0,0"
    assert mcs.one("GS0") == ":S0,7"  # finding the reference mark
    step_until(mcs, 0, lambda s: s != 7)
    assert mcs.q("GS0", "GPPK0") == [":S0,3", ":PPK0,1"]
    assert near(mcs, 0, 0)  # the mark is at mid-stroke
    assert mcs.one("SP0,1000") == ":E0,0"
    assert abs(value(mcs.one("GP0")) - 1000) <= 5
    mcs.one("SP0,0")


def test_stop_all_channels(mcs):
    mcs.q("SCLS0,1000", "SCLS1,1000", "MPA0,100000,0", "MPA1,100000,0")
    assert mcs.one("S") == ":E-1,0"
    assert mcs.q("GS0", "GS1") == [":S0,0", ":S1,0"]


def test_lockstep_step_refuses_bad_counts_and_realtime_refuses_step(mcs):
    assert mcs.one("XSTEP0") == ":E-1,7"
    assert mcs.one("XSTEP-3") == ":E-1,7"
    with ServerThread(VirtualMCS(), clock="realtime") as rt:
        c = Client(rt.port)
        assert c.q("XSTEP", "XCLK") == [":E-1,8", ":XCLK1,10000"]
        c.close()


# -- robustness ----------------------------------------------------------------------------
def test_malformed_overlong_and_binary_lines_get_answers_or_are_ignored(mcs):
    mcs.sock.sendall(b"\x00\xff\xfe garbage outside commands\n")
    binary = bytes(b for b in range(256) if b not in b":\n")  # no command start, no line end
    mcs.sock.sendall(b":" + binary * 8 + b"\n")  # overlong and binary
    mcs.sock.sendall(b":GP0\x01\n:" + b"9" * 5000 + b"\n:gp0\n:GNC\n")
    lines = [mcs.file.readline().decode().strip() for _ in range(5)]
    assert lines == [":E-1,3", ":E-1,1", ":E-1,3", ":E-1,1", ":N2"]


def test_a_second_client_is_refused_clearly_and_served_after_the_first_leaves(server):
    first = Client(server.port)
    assert first.one("GNC") == ":N2"
    second = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    assert second.makefile("rb").readline() == b":E-1,157\n"  # permission denied
    assert second.recv(10) == b""  # and closed
    second.close()
    first.close()
    deadline = time.monotonic() + 10
    while True:
        third = Client(server.port)
        answer = third.one("GNC")
        third.close()
        if answer == ":N2" or time.monotonic() > deadline:
            break
    assert answer == ":N2"


def test_a_client_that_disconnects_mid_move_leaves_the_channel_holding():
    """Realtime clock: the move goes on without the client and holds its target."""
    with ServerThread(VirtualMCS(), clock="realtime") as s:
        c = Client(s.port)
        c.q("SCLS0,1000000", "MPA0,100000,60000")  # 0.1 mm at 1 mm/s: 0.1 s
        c.sock.shutdown(socket.SHUT_RDWR)
        c.close()
        deadline = time.monotonic() + 60
        status = ""
        while time.monotonic() < deadline:
            try:
                d = Client(s.port)
            except OSError:
                continue
            status = d.one("GS0")
            if status == ":S0,3":
                break
            d.close()
            time.sleep(0.05)
        assert status == ":S0,3"
        assert near(d, 0, 100000, lockstep=False)
        d.close()


_COMMANDS = ["GNC", "GP", "GS", "MPA", "MPR", "S", "SP", "GCLS", "SCLS", "GCLA", "SCLA", "GPPK", "FRM"]
_COMMANDS += ["GSE", "SSE", "SCM", "GST", "XF", "XTRUTH", "XV", "XCLK", "XSTEP", "XRESET", "ZZ"]


@st.composite
def _lines(draw):
    if draw(st.booleans()):
        return draw(st.binary(max_size=300))
    name = draw(st.sampled_from(_COMMANDS))
    params = draw(st.lists(st.one_of(st.integers(-(2**40), 2**40), st.text(max_size=6)), max_size=5))
    text = name + ",".join(str(p) for p in params)
    return b":" + text.encode("utf-8", "replace") + draw(st.sampled_from([b"\n", b"\r\n", b"", b"::\n"]))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lines=st.lists(_lines(), min_size=1, max_size=6))
def test_fuzz_random_lines_keep_the_server_answering(realtime_server, lines):
    """Random bytes and random commands over a real socket: every line that comes
    back is an MCS answer, and the server answers GNC after them."""
    c = realtime_server
    c.sock.sendall(b"".join(lines) + b"\n:GNC\n")
    while True:
        line = c.file.readline().decode("ascii")
        assert line.endswith("\n") and ANSWER.fullmatch(line.strip()), line
        if line == ":N2\n":
            break


@pytest.fixture(scope="module")
def realtime_server():
    """A realtime device (XSTEP refused: the fuzz cannot ask for an hour of physics)."""
    lines: list[str] = []
    with ServerThread(VirtualMCS(), clock="realtime", log=lines.append) as s:
        c = Client(s.port)
        yield c
        c.close()
    assert not [line for line in lines if "internal error" in line], lines  # every command was handled


# -- the mcs:// plant ----------------------------------------------------------------------
class Direct:
    """The device in this process, without a socket (what the server would answer)."""

    def __init__(self, device: VirtualMCS):
        self.device = device

    def query(self, *commands: str) -> list[str]:
        return [self.device.handle(c.encode()).decode().strip()[1:] for c in commands]

    def close(self) -> None:
        pass


def test_a_move_through_the_socket_is_the_move_through_the_device_bit_for_bit(server):
    """The transport adds nothing: mcs:// over TCP gives the rows of the same
    client talking to a device in this process."""
    config = MoveConfig(
        target=Pose.from_user(-100, 100, 0), max_time=1.5, plant=f"mcs://127.0.0.1:{server.port}"
    )
    (by_socket,) = run_sequence([config], seed=4)
    direct = Direct(VirtualMCS())

    def make(name, model, params, seed):
        return MCSPlant(name, params, seed, connection=direct)

    (by_device,) = run_sequence([config], seed=4, make=make)
    assert by_socket.outcome == by_device.outcome
    for k, v in by_socket.samples.items():
        assert np.array_equal(v, by_device.samples[k]), k


def test_a_move_through_mcs_matches_the_in_process_move_within_nanometres(server):
    """Same seed, same start, same noise: the first tick is the same to the bit;
    after it the set-points differ by the MCS's whole-nm rounding (docs/hardware.md)."""
    config = MoveConfig(target=Pose.from_user(-100, 100, 0), max_time=2.0, start_jitter=(0.5e-6, 1e-5))
    inproc = run_move(config, seed=11)
    served = run_move(dataclasses.replace(config, plant=f"mcs://127.0.0.1:{server.port}"), seed=11)
    a, b = inproc.samples, served.samples
    assert len(a["t"]) == len(b["t"])
    for k in ("t", "x", "y", "theta", "x_q_meas", "y_p_meas", "y_qb_meas", "u1", "u2"):
        assert a[k][0] == b[k][0], k  # the reset and the first readings are the same
    assert np.array_equal(a["t"], b["t"])
    assert np.max(np.abs(a["x_q"] - b["x_q"])) < 20e-9  # tips within 20 nm all along
    assert np.max(np.abs(a["y_p"] - b["y_p"])) < 20e-9
    assert np.max(np.abs(inproc.final_true[:2] - served.final_true[:2])) < 50e-9
    assert served.summary()["plant"].startswith("mcs://")


def test_mcs_plant_refuses_an_mcs_without_the_twin_extensions():
    device = VirtualMCS()
    del device.handlers["XV"]  # what a real MCS answers: E-1,2
    with ServerThread(device) as s, pytest.raises(ParameterError, match="without the twin's extensions"):
        MCSPlant(f"mcs://127.0.0.1:{s.port}", TwinParams())


def test_mcs_plant_refuses_a_busy_server_and_a_wrong_control_period(server, monkeypatch):
    monkeypatch.setattr(mcs_client, "BUSY_WAIT", 0.3)
    holder = Client(server.port)
    try:
        with pytest.raises(ParameterError, match="serving another client"):
            MCSPlant(f"mcs://127.0.0.1:{server.port}", TwinParams())
    finally:
        holder.close()
    slow = dataclasses.replace(TwinParams(), control_period=0.02)
    with pytest.raises(ParameterError, match="control period is 10000 us"):
        MCSPlant(f"mcs://127.0.0.1:{server.port}", slow)


@pytest.mark.parametrize("url", ["mcs://host", "tcp://h:1", "mcs://h:0", "mcs://:5000", "mcs://h:99999"])
def test_bad_plant_urls_are_refused_in_one_line(url):
    with pytest.raises(ParameterError, match=r"^[^\n]*mcs://HOST:PORT|port"):
        mcs_client.parse_url(url)


# -- the command ---------------------------------------------------------------------------
def _serve(*flags: str) -> tuple[subprocess.Popen, int]:
    cmd = [sys.executable, "-m", "stage_twin", "serve-mcs", "--port", "0", *flags]
    proc = subprocess.Popen(
        cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    m = re.search(r"MCS on 127\.0\.0\.1:(\d+), 2 channels", line)
    assert m, line
    return proc, int(m.group(1))


def test_ctrl_c_ends_the_server_in_one_line_with_a_client_connected_and_a_long_step(tmp_path):
    rec = tmp_path / "server.rrd"
    proc, port = _serve("--clock", "lockstep", "--save", str(rec))
    try:
        c = Client(port)
        assert c.q("SCLS0,1000000", "MPA0,5000,60000", "XSTEP20")[:2] == [":E0,0", ":E0,0"]
        c.sock.sendall(b":XSTEP360000\n")  # an hour of physics: Ctrl-C must not wait for it
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    lines = err.splitlines()
    assert lines[-1] == "stage-twin: interrupted"
    assert [line for line in lines if "connected" not in line] == ["stage-twin: interrupted"]
    assert "Traceback" not in err + out
    from test_recording import read_rrd

    temporal, _static, _ = read_rrd(rec)  # the recording has every period and the commands
    times = temporal["/tips/true_um"]["sim_time"]
    assert len(times) > 20 and times[19] == pytest.approx(0.2) and np.all(np.diff(times) > 0)
    logged = " ".join(map(str, temporal["/commands"]["TextLog:text"]))
    assert ":MPA0,5000,60000 -> :E0,0" in logged and "GS0" not in logged


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--port", "70000"], "--port"),
        (["--clock", "fast"], "--clock"),
        (["--bind", "203.0.113.7"], "cannot listen"),
        (["--param", "servo.kp=-1"], "servo.kp"),
        (["--save", "x.txt"], ".rrd"),
    ],
)
def test_serve_mcs_refuses_bad_flags_in_one_line(flags, needle, capsys):
    from stage_twin.cli import main

    try:
        code = main(["serve-mcs", "--port", "0", *flags])
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and needle in err, err


MOVE = [sys.executable, "-m", "stage_twin", "move", "--target", "-100", "100", "0"]


@pytest.mark.slow
def test_move_through_a_running_serve_mcs_converges():
    proc, port = _serve("--clock", "lockstep")
    try:
        r = subprocess.run(
            [*MOVE, "--plant", f"mcs://127.0.0.1:{port}", "--json"],
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        proc.communicate(timeout=60)
    assert r.returncode == 0, r.stderr
    import json

    s = json.loads(r.stdout)
    assert s["converged"] and s["plant"] == f"mcs://127.0.0.1:{port}"
    assert math.hypot(s["error_true"][0], s["error_true"][1]) < 1.0  # um


def test_a_server_that_goes_away_mid_move_ends_the_move_not_the_run():
    """The connection closes at 0.5 s: the move stops as a simulation error naming
    it, with the last pose the server told; nothing raises."""
    device = VirtualMCS()
    with ServerThread(device) as s:

        def cut(d: VirtualMCS) -> None:
            if d.time > 0.5:
                for writer in list(s.server._writers):
                    writer.close()

        device.on_tick = cut
        r = run_move(
            MoveConfig(target=Pose.from_user(-100, 100, 0), max_time=3.0, plant=f"mcs://127.0.0.1:{s.port}")
        )
    assert r.outcome == "simulation_error" and "closed the connection" in r.reason, r.reason
    assert 0.4 < r.sim_time < 0.7
    assert np.all(np.isfinite(r.final_true))


def test_experiment_and_move_commands_run_through_mcs(server, tmp_path, capsys):
    """``experiment --plant mcs://`` writes its rows (one trial at a time), and
    the rows name the plant; ``move --plant`` prints its JSON."""
    import csv
    import json

    from stage_twin.cli import main

    url = f"mcs://127.0.0.1:{server.port}"
    code = main(
        ["experiment", "exp1", "--trials", "2", "--max-time", "1.5", "--plant", url, "--out", str(tmp_path)]
    )
    assert code == 1  # 1.5 s is too short to settle
    with open(tmp_path / "exp1" / "trials.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(r["outcome"] == "timeout" for r in rows)
    assert json.loads((tmp_path / "exp1" / "summary.json").read_text())["config"]["plant"] == url
    capsys.readouterr()
    assert main(["move", "--target", "-100", "100", "0", "--max-time", "1.5", "--plant", url, "--json"]) == 1
    s = json.loads(capsys.readouterr().out)
    assert s["plant"] == url and s["outcome"] == "timeout"


def test_the_demo_client_passes_against_a_realtime_server():
    """scripts/mcs_demo_client.py, a plain MCS client (standard library only)."""
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "mcs_demo_client.py"
    with ServerThread(VirtualMCS(), clock="realtime") as s:
        r = subprocess.run(
            [sys.executable, str(script), "127.0.0.1", str(s.port)],
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "channels: 2" in r.stdout and "all checks held" in r.stdout


@pytest.mark.slow
def test_a_tour_through_mcs_visits_its_cores(server, tmp_path, capsys):
    """``tour --plant mcs://``: both cores settle on the served twin; no images
    (the microscope renders the in-process twin only)."""
    from stage_twin.cli import main

    toml = tmp_path / "two.toml"
    toml.write_text(
        'name = "two"\ntitle = "two cores"\nrows = 1\ncols = 2\npitch_um = 800.0\n'
        'angles_deg = [[0.0, 1.0]]\norder = "given"\ncontroller = "shooting"\nplant = "twin"\n'
        "start = [0.0, 0.0, 0.0]\nmax_time = 60.0\nseed = 0\n"
    )
    url = f"mcs://127.0.0.1:{server.port}"
    assert main(["tour", str(toml), "--plant", url, "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert f"plant {url}" in out and "2/2 cores settled" in out


TARGET = ("--target", "-100", "100", "0")


def test_a_server_that_hangs_up_in_the_set_up_is_one_line_exit_2():
    """A server that answers XV as the twin does and then closes the connection:
    the command says so in one line, exit 2, no traceback (before: MCSError, exit 1)."""
    import socket as socket_module
    import subprocess
    import sys
    import threading

    listener = socket_module.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    port = listener.getsockname()[1]

    def serve_once():
        conn, _ = listener.accept()
        with conn:
            conn.recv(100)  # :XV
            conn.sendall(b":XV1\n")
            conn.recv(100)  # :XCLK, then hang up

    thread = threading.Thread(target=serve_once, daemon=True)
    thread.start()
    try:
        run = subprocess.run(
            [sys.executable, "-m", "stage_twin", "move", "--plant", f"mcs://127.0.0.1:{port}", *TARGET],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        listener.close()
    assert run.returncode == 2, (run.stdout, run.stderr)
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert f"mcs://127.0.0.1:{port}" in run.stderr
