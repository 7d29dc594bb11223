"""Worker processes end with the command that started them, however it ends:
after SIGKILL of a command run with ``--workers 2`` no process it started is
alive 5 s later (checked by pid), and no ``pymp-*`` folder is left in the
temporary folder."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from stage_twin.study import lifeline

psutil = pytest.importorskip("psutil")


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


# Three trials or cases per worker: each takes about 0.6 s of CPU, so with one each the
# command could end within 0.2 s of both workers passing the 0.5 s the test waits for.
COMMANDS = {
    "experiment": ["experiment", "exp1", "--trials", "6", "--workers", "2", "--out", "OUT"],
    "sweep": [
        *("sweep", "exp1", "--param", "friction.stage_base_mu=0.1,0.12,0.14,0.16,0.18,0.2"),
        *("--workers", "2", "--out", "OUT"),
    ],
}


@pytest.mark.parametrize("long_tmp", [False, True], ids=["tmpdir", "long-tmpdir"])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_sigkill_of_the_command_ends_every_worker(command, long_tmp, tmp_path):
    """...and the command's pymp-* folder is gone, in a TMPDIR of its own or,
    under one too long for a socket, in /tmp (``lifeline.SHORT_TMP``)."""
    tmp = Path(tempfile.mkdtemp(prefix="wk", dir="/tmp"))
    if long_tmp:
        tmp = tmp / ("t" * (120 - len(str(tmp))))
        tmp.mkdir()
    argv = [str(tmp_path / "out") if a == "OUT" else a for a in COMMANDS[command]]
    p = subprocess.Popen(
        [sys.executable, "-m", "stage_twin", *argv],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        stdin=subprocess.DEVNULL,
        env={**os.environ, "TMPDIR": str(tmp)},
    )
    pids: list[int] = []
    try:
        main = psutil.Process(p.pid)
        deadline = time.monotonic() + 240
        workers: list = []
        while time.monotonic() < deadline:  # the fork server, the resource tracker, two busy workers
            if p.poll() is not None:
                pytest.fail(f"the command ended (exit {p.returncode}) before both workers were seen busy")
            try:
                family = main.children(recursive=True)
                workers = [c for c in family if c.ppid() != p.pid]  # the fork server's children
                if len(workers) >= 2 and all(sum(w.cpu_times()[:2]) > 0.5 for w in workers):
                    break  # both are running their trial or case (CPU time, not a share: a loaded machine)
            except psutil.NoSuchProcess:  # a short-lived helper ended meanwhile
                pass
            time.sleep(0.2)
        else:
            pytest.fail("the workers did not start")
        pids = [c.pid for c in main.children(recursive=True)]
        assert len(pids) >= 3, pids  # the fork server and two workers at least (and the tracker)
        folder = Path(workers[0].parent().environ()[lifeline.ENV].partition(":")[2])  # the server's
        assert folder.name.startswith("pymp-") and folder.is_dir(), folder
        assert folder.parent == (Path(lifeline.SHORT_TMP) if long_tmp else tmp)
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        time.sleep(5)
        left = [pid for pid in pids if _alive(pid)]
        assert left == [], [psutil.Process(pid).cmdline() for pid in left if _alive(pid)]
        assert [x.name for x in tmp.iterdir() if x.name.startswith("pymp-")] == []
        assert not folder.exists(), folder
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        for pid in pids:  # none, unless the test failed: end them by pid
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        shutil.rmtree(tmp.parent if long_tmp else tmp, ignore_errors=True)


def test_a_long_temporary_folder_still_runs_workers(tmp_path):
    """Under a TMPDIR too long for the fork server's AF_UNIX socket (here 120
    characters; pytest's own folders under xdist are over 75) the command
    still runs its two workers: its pymp-* folder is made in /tmp
    (``experiments.socket_temp_dir``), where it failed with "OSError: AF_UNIX
    path too long" and a traceback before."""
    tmp = tmp_path / ("t" * max(1, 120 - len(str(tmp_path)) - 1))
    tmp.mkdir()
    assert len(str(tmp)) >= 120
    out = subprocess.run(
        [sys.executable, "-m", "stage_twin", *COMMANDS["experiment"][:-1], str(tmp_path / "out")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        env={**os.environ, "TMPDIR": str(tmp)},
        timeout=600,
    )
    assert "Traceback" not in out.stderr, out.stderr[-2000:]
    assert out.returncode in (0, 1), out.stderr[-2000:]  # 1: a trial did not converge
    assert out.stdout.count(" seed ") == 6, out.stdout[-2000:]  # every trial ran and reported
    assert [x.name for x in tmp.iterdir()] == []
