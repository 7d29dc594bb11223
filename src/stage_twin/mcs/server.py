"""The TCP server of ``stage-twin serve-mcs``: a ``VirtualMCS`` on a socket, with a clock.

One client at a time, as the MCS's network interface serves one (a second
connection gets ``:E-1,157``, permission denied, and is closed; public
clients say "maybe there is another client connected" when a connection
fails: ALBA-Synchrotron/smaract ``communication.py``). Commands are answered
in order, synchronously; whatever bytes a client sends, the server answers
or ignores them as ``mcs.protocol`` says and goes on. A client that
disconnects leaves the device as it is: a channel moving to its target
goes on and holds it, and the next client finds it so.

Clocks: ``realtime`` steps the twin one control period per control period
of wall-clock time (a 60 s move takes 60 s); ``lockstep`` steps it only on
the ``XSTEP`` extension, so a run through the protocol is reproducible and
as fast as the physics.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from ..plant.base import SimulationError
from . import protocol as P
from .device import VirtualMCS

__all__ = ["CLOCKS", "MCSServer", "ServerThread"]

CLOCKS = ("realtime", "lockstep")
READ_CHUNK = 4096
BEHIND_RESET = 1.0
"""A realtime clock that falls this far behind [s] starts again from now (said once)."""


def _say(text: str) -> None:
    print(f"stage-twin serve-mcs: {text}", file=sys.stderr, flush=True)


class MCSServer:
    """Serves ``device`` on ``bind``:``port`` (0: any free port) with ``clock``."""

    def __init__(
        self,
        device: VirtualMCS,
        bind: str = "127.0.0.1",
        port: int = 0,
        clock: str = "lockstep",
        log: Callable[[str], None] = _say,
        on_command: Callable[[bytes | None, bytes], None] | None = None,
    ):
        if clock not in CLOCKS:
            raise ValueError(f"clock {clock!r} must be one of {', '.join(CLOCKS)}")
        self.device, self.bind, self.port, self.clock = device, bind, port, clock
        self.device.lockstep = clock == "lockstep"
        self.log = log
        self.on_command = on_command
        self._client: Any = None
        self._server: asyncio.base_events.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._handlers: set[asyncio.Task[Any]] = set()
        self.clients_served = 0

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._serve, self.bind, self.port)
        self.port = self._server.sockets[0].getsockname()[1]
        if self.clock == "realtime":
            self._ticker = asyncio.create_task(self._tick_realtime())

    async def serve_forever(self) -> None:
        await self.start()
        assert self._server is not None
        async with self._server:
            await self._server.serve_forever()

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await self._server.wait_closed()
        ticker = getattr(self, "_ticker", None)
        if ticker is not None:
            ticker.cancel()
            await asyncio.gather(ticker, return_exceptions=True)
        handlers = list(self._handlers)
        for writer in self._writers:  # the handlers then end on their own (EOF)
            writer.close()
        if handlers:
            await asyncio.wait(handlers, timeout=5)

    async def _tick_realtime(self) -> None:
        period = self.device.params.control_period
        deadline = time.monotonic()
        failed = False
        while True:
            deadline += period
            delay = deadline - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -BEHIND_RESET:
                self.log(f"the physics fell {-delay:.1f} s behind the wall clock; going on from now")
                deadline = time.monotonic()
            if self.device.failure:
                failed = True
                continue
            try:
                self.device.tick()
            except SimulationError as exc:
                if not failed:
                    self.log(f"the twin stopped: {exc} (XRESET starts it again)")
                failed = True
            else:
                failed = False

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
            task.add_done_callback(self._handlers.discard)
        self._writers.add(writer)
        try:
            await self._session(reader, writer)
        except asyncio.CancelledError:  # the loop is closing (Ctrl-C): end quietly
            pass
        finally:
            self._writers.discard(writer)

    async def _session(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername")
        who = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)
        if self._client is not None:
            self.log(f"refused {who}: serving {self._client}")
            with contextlib.suppress(Exception):
                writer.write(P.error(P.PERMISSION_DENIED))
                await writer.drain()
                writer.close()
            return
        self._client = who
        self.clients_served += 1
        self.log(f"client {who} connected")
        frames = P.LineBuffer()
        try:
            while True:
                data = await reader.read(READ_CHUNK)
                if not data:
                    break
                out = []
                for command in frames.feed(data):
                    try:
                        ans = self.device.handle(command)
                    except Exception as exc:  # never a traceback to a client
                        self.log(f"internal error on {command!r}: {type(exc).__name__}: {exc}")
                        ans = P.error(P.NOT_PROCESSABLE)
                    if self.on_command is not None:
                        self.on_command(command, ans)
                    out.append(ans)
                if out:
                    writer.write(b"".join(out))
                    await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            self._client = None
            with contextlib.suppress(Exception):
                writer.close()
        self.log(f"client {who} disconnected")  # not when cancelled (Ctrl-C: no more lines)


class ServerThread:
    """An ``MCSServer`` on an event loop in a thread of this process (tests,
    benchmarks, scripts): ``with ServerThread(device) as s: ... s.port``."""

    def __init__(
        self,
        device: VirtualMCS,
        clock: str = "lockstep",
        bind: str = "127.0.0.1",
        port: int = 0,
        log: Callable[[str], None] | None = None,
    ):
        """``log``: where the server's lines go (default: nowhere)."""
        self.server = MCSServer(device, bind, port, clock, log=log or (lambda text: None))
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mcs-server", daemon=True)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self.server.start())
        self._ready.set()
        self._loop.run_forever()

    @property
    def port(self) -> int:
        return self.server.port

    def __enter__(self) -> ServerThread:
        self._thread.start()
        if not self._ready.wait(30):
            raise RuntimeError("the MCS server did not start")
        return self

    def __exit__(self, *exc: object) -> None:
        fut = asyncio.run_coroutine_threadsafe(self.server.close(), self._loop)
        with contextlib.suppress(Exception):
            fut.result(10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10)
        self._loop.close()
