"""``stage-twin serve-mcs`` and the ``--plant`` flag: their arguments and handler.

``stage_twin.cli`` registers them (``add_serve_parser``, ``add_plant_arg``,
``cmd_serve``); nothing here imports MuJoCo until the command runs.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from typing import Any

__all__ = ["DEFAULT_PORT", "add_plant_arg", "add_serve_parser", "cmd_serve", "plant_url"]

DEFAULT_PORT = 5000
"""The port public MCS clients use by default (ALBA-Synchrotron/smaract, labcontrol)."""


def plant_url(text: str) -> str:
    """--plant: ``mcs://HOST:PORT`` (checked here; connected when the run starts)."""
    from ..params import ParameterError
    from .client import parse_url

    try:
        parse_url(text)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--plant ")) from None
    return text


def add_plant_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plant",
        type=plant_url,
        default=None,
        metavar="mcs://HOST:PORT",
        help="drive a (virtual) SmarAct MCS instead of the in-process twin, e.g. a running "
        "'stage-twin serve-mcs' (docs/hardware.md); trials then run one at a time",
    )


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"{v} must be in [0, 65535] (0: any free port)")
    return v


def add_serve_parser(sub: Any, add_twin: Any, seed_type: Any, path_type: Any) -> None:
    """The ``serve-mcs`` sub-command (``add_twin``: the CLI's --profile/--param)."""
    from .server import CLOCKS

    sv = sub.add_parser(
        "serve-mcs",
        help="serve the twin as a virtual SmarAct MCS (TCP, MCS ASCII interface, 2 channels)",
        description="A TCP server speaking the SmarAct MCS ASCII programming interface for two "
        "positioner channels backed by the twin's PZT servos, plus the twin-only extensions "
        "(fiber-optic ADC, lockstep clock, ground truth, reset) of docs/hardware.md. "
        "One client at a time; Ctrl-C stops it.",
    )
    sv.add_argument("--bind", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    sv.add_argument(
        "--port", type=_port, default=DEFAULT_PORT, help=f"TCP port (default {DEFAULT_PORT}; 0: any free)"
    )
    sv.add_argument(
        "--clock",
        choices=CLOCKS,
        default="realtime",
        help="realtime: the physics at wall-clock pace (default); lockstep: one control period "
        "per XSTEP command, reproducible and as fast as the physics",
    )
    sv.add_argument("--seed", type=seed_type, default=0, help="seeds the twin and sensors (default 0)")
    add_twin(sv)
    sv.add_argument(
        "--save", type=path_type, default=None, metavar="FILE.rrd", help="record everything the server ran"
    )


def cmd_serve(args: argparse.Namespace, usage_error: type[Exception]) -> int:
    from ..files import check_writable_target
    from ..params import ParameterError
    from ..study.experiments import twin_params
    from .device import VirtualMCS
    from .server import MCSServer

    overrides: dict[str, Any] = {}
    from ..params import parse_value

    for text in args.param or []:
        name, sep, value = text.partition("=")
        if not sep or not name.strip() or not value.strip():
            raise usage_error(f"--param {text!r} must look like group.field=value")
        if name.strip() in overrides:
            raise usage_error(f"--param {name.strip()} is given twice")
        overrides[name.strip()] = parse_value(value)
    params = twin_params(args.profile, overrides)
    recording = None
    if args.save is not None:
        if args.save.suffix != ".rrd":
            raise usage_error(f"--save {args.save}: give a .rrd file")
        check_writable_target(args.save, "--save")
    device = VirtualMCS(params, seed=args.seed, lockstep=args.clock == "lockstep")
    server = MCSServer(device, args.bind, args.port, args.clock)

    def quiet(loop: Any, context: dict[str, Any]) -> None:
        """asyncio's handler of errors no task took: Ctrl-C is the command's one
        line; anything else one line too, never a traceback."""
        exc = context.get("exception")
        if not isinstance(exc, KeyboardInterrupt):
            print(f"stage-twin serve-mcs: {context.get('message', '')}: {exc!r}", file=sys.stderr, flush=True)

    async def run() -> None:
        asyncio.get_running_loop().set_exception_handler(quiet)
        try:
            await server.start()
        except OSError as exc:
            where = f"--bind {args.bind} --port {args.port}"
            raise usage_error(f"{where}: cannot listen ({exc.strerror or exc})") from None
        period = params.control_period * 1e3
        print(
            f"stage-twin serve-mcs: MCS on {args.bind}:{server.port}, 2 channels, clock {args.clock} "
            f"({period:g} ms control period), seed {args.seed}; Ctrl-C stops",
            flush=True,
        )
        assert server._server is not None
        await server._server.serve_forever()

    def terminate(signum: int, frame: Any) -> None:  # SIGTERM ends the server as Ctrl-C does
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, terminate)
    # Ctrl-C raises at once, also inside a long XSTEP: asyncio.run would otherwise
    # turn it into a cancellation that waits for the event loop (a SIGINT that
    # this process was started ignoring stays ignored, as for every command).
    interrupt = signal.getsignal(signal.SIGINT)
    if interrupt is signal.default_int_handler:
        signal.signal(signal.SIGINT, terminate)
    try:
        if args.save is not None:
            from .recording import ServerRecording

            recording = ServerRecording(args.save)
            device.on_tick = recording.tick
            server.on_command = recording.command
        asyncio.run(run())
    except ParameterError:
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, interrupt)
        if recording is not None:
            with contextlib.suppress(Exception):
                recording.close()
    return 0
