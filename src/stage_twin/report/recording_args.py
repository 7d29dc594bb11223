"""The recording flags of the ``stage-twin`` command and the recorders they make.

``add_recording_args(parser)`` adds ``--save PATH``, ``--connect [URL]``,
``--serve`` (with ``--bind ADDRESS`` and ``--port PORT``) and
``--microscope-hz HZ``; ``check_recording_args(args, runs)`` refuses bad or
conflicting flags, an unwritable ``--save`` and a taken port *before* any run
starts; ``recorder_from_args(args, run_name, trial=None)`` builds a
``RerunRecorder`` (or None when no flag was given).
``--save`` naming: a path ending in ``.rrd`` is the file of a single run;
with several trials, trial i goes to ``<stem>_trial<i>.rrd`` beside it.
Any other path is a directory, created if needed, holding
``<run_name>.rrd`` (single run) or ``<run_name>_trial<i>.rrd``.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import math
import socket
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..files import check_output_dir, check_writable_target, path_argument
from ..params import ParameterError
from .recorder import (
    DEFAULT_BIND,
    DEFAULT_CONNECT_URL,
    DEFAULT_PORT,
    RerunRecorder,
    _served,
    check_connect_url,
    check_serve_address,
)

__all__ = [
    "MAX_MICROSCOPE_HZ",
    "TrialRecorders",
    "add_recording_args",
    "check_recording_args",
    "recorder_from_args",
    "recording_path",
]

DEFAULT_MICROSCOPE_HZ = 10.0
MAX_MICROSCOPE_HZ = 100.0
"""At most one microscope image per 100 Hz control tick."""


def _microscope_hz(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(v) and 0 <= v <= MAX_MICROSCOPE_HZ):
        raise argparse.ArgumentTypeError(
            f"{text} must be in [0, {MAX_MICROSCOPE_HZ:g}] Hz (0: no images; at most one per control tick)"
        )
    return v


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"{v} must be in [1, 65535]")
    return v


def add_recording_args(parser: argparse.ArgumentParser) -> None:
    """--save PATH, --connect [URL], --serve, --microscope-hz HZ (no viewer is spawned)."""
    grp = parser.add_argument_group("Rerun recording")
    grp.add_argument(
        "--save",
        type=path_argument,
        default=None,
        metavar="PATH",
        help="write a Rerun recording: a .rrd file for one run (trial i of several: "
        "<stem>_trial<i>.rrd), else a directory for <run>[_trial<i>].rrd",
    )
    grp.add_argument(
        "--connect",
        nargs="?",
        const=DEFAULT_CONNECT_URL,
        default=None,
        metavar="URL",
        help=f"stream to a running Rerun viewer (default URL {DEFAULT_CONNECT_URL})",
    )
    grp.add_argument(
        "--serve",
        action="store_true",
        help="serve the recording over gRPC from this process (connect a viewer to the "
        f"printed URL; data lives only while the process runs); listens on {DEFAULT_BIND}:"
        f"{DEFAULT_PORT}, this machine only, unless --bind/--port say otherwise",
    )
    grp.add_argument(
        "--bind",
        default=None,
        metavar="ADDRESS",
        help=f"--serve only: IP address to listen on (default {DEFAULT_BIND}; e.g. 0.0.0.0 for "
        "every interface: the server has no authentication, anyone who reaches it can read the data)",
    )
    grp.add_argument(
        "--port",
        type=_port,
        default=None,
        metavar="PORT",
        help=f"--serve only: TCP port to listen on (default {DEFAULT_PORT})",
    )
    grp.add_argument(
        "--microscope-hz",
        type=_microscope_hz,
        default=None,
        metavar="HZ",
        help=f"rate of microscope images in the recording, in [0, {MAX_MICROSCOPE_HZ:g}] "
        f"(0: none; default {DEFAULT_MICROSCOPE_HZ:g})",
    )


def recording_path(save: Path, run_name: str, trial: int | None = None, several_runs: bool = False) -> Path:
    """Where ``--save`` puts a run (see the module doc). ``several_runs``: the
    command records several named runs (``reproduce table2``), so a .rrd
    path becomes ``<stem>_<run_name>_trial<i>.rrd``."""
    save = Path(save)
    if save.suffix == ".rrd":
        if trial is None:
            return save
        stem = f"{save.stem}_{run_name}" if several_runs else save.stem
        return save.with_name(f"{stem}_trial{trial}.rrd")
    return save / (f"{run_name}.rrd" if trial is None else f"{run_name}_trial{trial}.rrd")


def _wait_for_viewer() -> None:
    """At exit of a process that serves a recording: keep serving until Enter/Ctrl-C."""
    import sys

    url = _served.get("url")
    if not url or not sys.stdin or not sys.stdin.isatty():
        return
    with contextlib.suppress(EOFError, KeyboardInterrupt):
        input(f"Rerun: serving at {url}; press Enter to stop serving ")


def _serve_address(args: argparse.Namespace) -> tuple[str, int]:
    bind = getattr(args, "bind", None) or DEFAULT_BIND
    port = getattr(args, "port", None) or DEFAULT_PORT
    return bind, port


def check_recording_args(
    args: argparse.Namespace, runs: Sequence[tuple[str, int | None]], several_runs: bool = False
) -> None:
    """Refuse bad recording flags before any run starts (ParameterError /
    OutputError, one line naming the flag). ``runs``: (run name, number of
    trials, or None for a single run) of every run the command will record, so
    that every ``--save`` file is checked (its folder created and proven
    writable, a symlinked or folder target refused) before the first trial.
    Warns on stderr when ``--bind`` listens beyond this machine."""
    save = getattr(args, "save", None)
    connect = getattr(args, "connect", None)
    serve = getattr(args, "serve", False)
    if serve and (save is not None or connect):
        raise ParameterError(
            "--serve cannot be combined with --save or --connect: serve the recording, or save it "
            "(and open the file later), or stream it to a running viewer"
        )
    for flag, value in (("--bind", getattr(args, "bind", None)), ("--port", getattr(args, "port", None))):
        if value is not None and not serve:
            raise ParameterError(f"{flag} applies to --serve")
    hz = getattr(args, "microscope_hz", None)
    if hz is not None and save is None and not connect and not serve:
        raise ParameterError("--microscope-hz applies to a recording (--save, --connect or --serve)")
    if hz is not None and not (math.isfinite(hz) and 0 <= hz <= MAX_MICROSCOPE_HZ):
        raise ParameterError(f"--microscope-hz {hz} must be in [0, {MAX_MICROSCOPE_HZ:g}]")
    if connect is not None and not connect.strip():
        raise ParameterError("--connect '': an empty URL (give none for the default viewer)")
    if connect:
        check_connect_url(connect)
        check_viewer_listens(connect)
    if save is not None:
        folders: set[Path] = set()
        for run_name, trials in runs:
            for trial in [None] if trials is None else range(trials):
                path = recording_path(save, run_name, trial, several_runs)
                if path.parent not in folders:
                    check_output_dir(path.parent, "--save")
                    folders.add(path.parent)
                check_writable_target(path, "--save file")
    if serve and "url" not in _served:
        bind, port = _serve_address(args)
        check_serve_address(bind, port)
        ip = ipaddress.ip_address("127.0.0.1" if bind == "localhost" else bind)
        if not ip.is_loopback:
            print(
                f"stage-twin: warning: --bind {bind}: the recording server has no authentication; "
                f"anyone who can reach port {port} of this machine can read the recording",
                file=sys.stderr,
                flush=True,
            )


def check_viewer_listens(url: str, timeout: float = 2.0) -> None:
    """Refuse ``--connect URL`` (one line) when nothing listens at its host and port:
    the run would go on and the command then wait at its end for a viewer that
    is not there (~15 s)."""
    from urllib.parse import urlsplit

    target = urlsplit(url)
    host, port = target.hostname or "127.0.0.1", target.port or 9876
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        raise ParameterError(
            f"--connect {url}: no viewer answers at {host}:{port} "
            f"({exc.strerror or type(exc).__name__}): start one (rerun) first, or --save a file"
        ) from None


def recorder_from_args(
    args: argparse.Namespace,
    run_name: str,
    trial: int | None = None,
    several_runs: bool = False,
    microscope_roi: float | None = None,
) -> RerunRecorder | None:
    """A RerunRecorder for the recording flags in ``args`` (None if none was given);
    ``several_runs`` as in ``recording_path``; ``microscope_roi`` [m] the
    microscope's field of view (None: the recorder's). The command checks the
    flags first (``check_recording_args``)."""
    save = getattr(args, "save", None)
    connect = getattr(args, "connect", None)
    serve = getattr(args, "serve", False)
    if save is None and not connect and not serve:
        return None
    hz = getattr(args, "microscope_hz", None)
    hz = DEFAULT_MICROSCOPE_HZ if hz is None else hz
    if not (math.isfinite(hz) and 0 <= hz <= MAX_MICROSCOPE_HZ):
        raise ParameterError(f"--microscope-hz {hz} must be in [0, {MAX_MICROSCOPE_HZ:g}]")
    name = run_name if trial is None else f"{run_name}_trial{trial}"
    first_server = "url" not in _served
    bind, port = _serve_address(args)
    rec = RerunRecorder(
        recording_path(save, run_name, trial, several_runs) if save is not None else None,
        connect=connect,
        serve=serve,
        bind=bind,
        port=port,
        microscope_every=10 if hz else 0,
        microscope_hz=hz,
        microscope_roi=microscope_roi,
        name=name,
    )
    if rec.url and first_server:
        import atexit

        beyond = ""
        if ipaddress.ip_address("127.0.0.1" if bind == "localhost" else bind).is_unspecified:
            beyond = (
                f"; listening on every interface ({bind}): from another machine use this machine's address"
            )
        print(
            f"Rerun: serving at {rec.url} (connect a viewer: rerun --connect {rec.url}{beyond})", flush=True
        )
        atexit.register(_wait_for_viewer)
    return rec


class TrialRecorders:
    """``recorder_factory`` for ``run_experiment`` from the CLI flags: trial i
    gets ``recorder_from_args(args, run_name, trial=i)`` (None without flags).

    As a context manager it closes every recorder it made on exit, and if the
    block raised, logs the exception (ERROR) into those still open: an
    experiment that dies in trial k leaves complete files for trials 0..k.
    """

    def __init__(self, args: argparse.Namespace, run_name: str, several_runs: bool = False):
        self.args, self.run_name, self.several_runs = args, run_name, several_runs
        self.recorders: list[RerunRecorder] = []

    def __call__(self, trial: int) -> RerunRecorder | None:
        rec = recorder_from_args(self.args, self.run_name, trial=trial, several_runs=self.several_runs)
        if rec is not None:
            self.recorders.append(rec)
        return rec

    def __enter__(self) -> TrialRecorders:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        for rec in self.recorders:
            rec.close() if exc is None else rec.__exit__(exc_type, exc, tb)
        cut = [rec.incomplete for rec in self.recorders if rec.incomplete is not None]
        if cut and exc is None:  # every trial's results are written: the first cut recording is the error
            raise cut[0]
