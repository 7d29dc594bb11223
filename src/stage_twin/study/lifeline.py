"""Worker processes end with the command that started them, however it ends.

A command's trials and sweep cases run in processes started by a
multiprocessing fork server (``experiments.worker_pool``). When the command
ends normally the pool and the server are shut down; when it is killed
(SIGKILL, the OOM killer) nothing of it runs to tell them. So each of them
watches the command's pid: the fork server from its preload import of this
module (the command names itself in ``ENV`` before it starts the server),
each pool worker from its initializer (``worker_init``). A watcher is a
daemon thread blocked on a pidfd of the command (Linux >= 5.3; else it polls
the pid twice a second); when the command is gone it removes the fork
server's ``pymp-*`` folder (its socket) and ends the process at once
(``os._exit``: a trial half run has nothing to keep, its result had nowhere
to go). On Linux a worker also asks for SIGKILL when its parent, the fork
server, dies (``prctl(PR_SET_PDEATHSIG)``). The resource tracker ends by
itself once every process that holds its pipe is gone.
"""

from __future__ import annotations

import contextlib
import os
import select
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["ENV", "watch", "worker_init"]

ENV = "STAGE_TWIN_LIFELINE"
"""``<pid of the command>:<its multiprocessing temp folder>``, set by the command for its fork server."""

EXIT_CODE = 137
"""A process that ends because its command is gone exits as if killed (128 + SIGKILL)."""


def _gone(pid: int) -> None:
    """Block until process ``pid`` has ended (a zombie counts as ended)."""
    try:
        fd = os.pidfd_open(pid)
    except (AttributeError, OSError):  # not Linux, an old kernel, or already gone
        fd = None
    if fd is not None:
        try:
            select.select([fd], [], [])
        finally:
            os.close(fd)
        return
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        except PermissionError:
            pass
        time.sleep(0.5)


SHORT_TMP = "/tmp"
"""Where a command makes its multiprocessing folder when the temporary folder
is too long for a socket under it (``experiments.socket_temp_dir``)."""


def watch(pid: int, remove: Path | None = None) -> threading.Thread:
    """Start a daemon thread that ends this process once process ``pid`` has
    ended, first removing the folder ``remove`` (if it is a ``pymp-*`` folder
    of the temporary folder or of ``SHORT_TMP``: nothing else is ever removed).
    The temporary folder is looked up now: ``tempfile.gettempdir`` probes it
    with a file of its own, which a process ending meanwhile leaves behind."""
    parents = {_tmp(), Path(SHORT_TMP).resolve()} if remove is not None else set()

    def run() -> None:
        _gone(pid)
        if remove is not None and remove.name.startswith("pymp-") and remove.parent in parents:
            shutil.rmtree(remove, ignore_errors=True)
        os._exit(EXIT_CODE)

    thread = threading.Thread(target=run, name=f"lifeline of {pid}", daemon=True)
    thread.start()
    return thread


def _tmp() -> Path:
    return Path(tempfile.gettempdir()).resolve()


def _parent_death_signal() -> None:
    """SIGKILL to this process when its parent dies (Linux ``prctl``; elsewhere nothing)."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def worker_init(command_pid: int) -> None:
    """Pool initializer: Ctrl-C goes to the command (which lets running trials
    finish), and the worker ends when the command or the fork server does."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()
    _parent_death_signal()
    if os.getppid() != parent:  # the server died before the request took effect
        os._exit(EXIT_CODE)
    watch(command_pid)


def environment(pid: int, temp_dir: str) -> str:
    """The ``ENV`` value naming the command ``pid`` and its multiprocessing folder."""
    return f"{pid}:{temp_dir}"


def _from_environment() -> None:
    """In the fork server (a child of the command that named itself in ``ENV``): watch it."""
    value = os.environ.get(ENV, "")
    pid, _, folder = value.partition(":")
    if pid.isdigit() and int(pid) == os.getppid():
        watch(int(pid), Path(folder).resolve() if folder else None)


_from_environment()
