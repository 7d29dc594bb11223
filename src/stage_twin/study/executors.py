"""Where the cases of a sweep or a suite run: this process, a process pool or a Dask cluster.

``open_executor`` yields a ``Runner``: the ``concurrent.futures`` Executor
(None: ``run_sweep``'s own process pool), how many cases to keep handed out
(``slots``: the pool's workers, or the cluster's worker threads as the
scheduler reports them now) and a ``poll`` that warns while a cluster has no
worker. On a cluster only as many cases as it has worker threads are handed
out, so a Ctrl-C leaves nothing queued there: the cases running finish and
are kept, the rest never start. When the scheduler goes away the Dask client
cancels every case it holds; ``run_sweep`` then raises ``ExecutorLost``
(the command's exit code 3) with every finished row on disk, and the
client's reconnect logs are kept off the terminal (one line says it).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import logging
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

from ..params import ParameterError

__all__ = ["EXECUTORS", "EXIT_EXECUTOR_LOST", "Runner", "check_scheduler", "open_executor"]

EXECUTORS = ("process", "dask", "serial")

EXIT_EXECUTOR_LOST = 3
"""Exit code of ``sweep`` and ``robustness`` when the executor lost cases it was
given (the Dask scheduler went away, a worker pool broke): the finished cases
are kept, ``--resume`` runs the rest."""

DASK_HINT = "pip install 'stage-twin[dask]'"


@dataclass
class Runner:
    """An executor and what the sweep loop asks of it."""

    executor: cf.Executor | None
    """None: ``run_sweep``'s own process pool of ``workers``."""
    workers: int
    """Workers (threads of a cluster) at the start."""
    where: str
    """How the first line names it, e.g. '2 process worker(s)'."""
    slots: Callable[[], int] | None = None
    poll: Callable[[], None] | None = None
    warnings: list[str] = field(default_factory=list)
    """Warnings to print before the run (e.g. a cluster without workers)."""


def check_scheduler(text: str) -> str:
    """A --scheduler address: not empty (an empty one would start a local cluster)."""
    if not text.strip():
        raise ParameterError(
            "--scheduler '' is empty: give the scheduler's address, e.g. tcp://10.0.0.5:8786"
        )
    return text.strip()


@contextlib.contextmanager
def _quiet_dask() -> Iterator[None]:
    """Dask's own loggers at CRITICAL while the run lasts (a lost scheduler makes
    the client log its reconnect attempts and their tracebacks: ~50 lines)."""
    names = [
        n for n in list(logging.root.manager.loggerDict) if n.split(".")[0] in ("distributed", "tornado")
    ]
    saved = {n: logging.getLogger(n).level for n in (*names, "distributed")}
    for n in saved:
        logging.getLogger(n).setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for n, level in saved.items():
            logging.getLogger(n).setLevel(level)


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while the block starts processes (they keep ignoring it, as the
    process pool's workers do); the main thread's handler is back after it."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _dask_threads(client: Any, before: int = 0) -> int:
    """Worker threads the scheduler has now (``before`` while the client is not
    connected: it is then reconnecting, and the sweep loop sees the cases cancelled)."""
    if getattr(client, "status", "running") != "running":
        return before
    try:
        return int(sum(client.nthreads().values()))
    except Exception:  # a scheduler that went away: the sweep loop sees the cancelled cases
        return before


@contextlib.contextmanager
def open_executor(
    kind: str,
    n_cases: int,
    workers: int | None = None,
    scheduler: str | None = None,
    warn: Callable[[str], None] | None = None,
) -> Iterator[Runner]:
    """The executor of ``--executor kind`` for ``n_cases`` cases; bad input is a
    one-line ``ParameterError``. ``workers`` None: the number of cores (refused
    with a ``scheduler``, whose cluster has the workers started on it)."""
    import os

    if kind not in EXECUTORS:
        raise ParameterError(f"--executor {kind!r} must be one of {', '.join(EXECUTORS)}")
    if scheduler is not None:
        scheduler = check_scheduler(scheduler)
        if kind != "dask":
            raise ParameterError("--scheduler goes with --executor dask")
        if workers is not None:
            raise ParameterError(
                "--workers does not go with --scheduler: the cluster runs on the workers started on it "
                "(dask worker ADDRESS), one case per worker thread"
            )
    n_cases = max(1, n_cases)
    if kind == "serial":
        with cf.ThreadPoolExecutor(max_workers=1) as pool:
            yield Runner(pool, 1, "1 serial worker (this process)", slots=lambda: 1)
        return
    wanted = min(workers or os.cpu_count() or 1, n_cases)
    if kind == "process":
        yield Runner(None, wanted, f"{wanted} process worker(s)")
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ParameterError(f"--executor dask needs the [dask] extra ({DASK_HINT})") from None
    say = warn or (lambda text: print(text, file=sys.stderr, flush=True))
    with _quiet_dask():
        if scheduler is None:
            with _sigint_ignored():  # inherited by the worker processes: a Ctrl-C is the command's
                cluster = LocalCluster(
                    n_workers=wanted, threads_per_worker=1, processes=True, dashboard_address=None
                )
            with cluster, Client(cluster) as client:
                yield _dask_runner(client, f"a local Dask cluster of {wanted} worker process(es)", say)
            return
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ParameterError(f"--scheduler {scheduler}: {' '.join(str(exc).split())}") from None
        try:
            yield _dask_runner(client, f"the Dask scheduler {scheduler}", say)
        finally:
            with contextlib.suppress(Exception):
                client.close(timeout=2)


def _dask_runner(client: Any, name: str, say: Callable[[str], None]) -> Runner:
    state: dict[str, Any] = {"threads": _dask_threads(client), "checked": time.monotonic(), "warned": False}
    address = getattr(client.scheduler, "address", "ADDRESS")

    def slots() -> int:
        return max(1, int(state["threads"]))

    def poll() -> None:
        now = time.monotonic()
        if now - state["checked"] < 2.0:
            return
        state["checked"] = now
        state["threads"] = _dask_threads(client, state["threads"])
        if state["threads"] == 0 and not state["warned"]:
            say(f"warning: {name} has no worker: the cases wait (start one: dask worker {address})")
            state["warned"] = True
        elif state["threads"]:
            state["warned"] = False

    n = int(state["threads"])
    runner = Runner(client.get_executor(), n, f"{n} worker thread(s) of {name}", slots=slots, poll=poll)
    if n == 0:
        runner.warnings.append(
            f"warning: {name} has no worker yet: the cases wait until one joins (dask worker {address})"
        )
        state["warned"] = True
    return runner
