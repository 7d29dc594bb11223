"""The microscope's frames of a recording: rendered, measured and JPEG-encoded in a
process of their own (or at once, in this one).

``Frames`` takes the frames of one recording in order. In the background (the
default of ``RerunRecorder``) a child process (``python -m stage_twin.report.frames``)
owns the ``Microscope``: the recorder hands it the state of each frame
(``microscope.scene_state``: the poses the scene is drawn from, a few kB) and goes
on stepping; the child renders, measures and encodes, and sends the finished frame
back. The child has an interpreter of its own, so rendering, image measurement and
JPEG encoding (~8-9 ms a frame on software OpenGL) run on the second core without
taking the recorder's GIL. It takes the frames one after the other with the seed of
the synchronous microscope, so the frames, shot noise included, are those of taking
each at its tick (tested).

The child is reused: a recording that ends hands it back, idle, to the next one of
the process; idle children end with the process (and each ends by itself on the
end of its socket, should the process die). The child runs in a process group of
its own and ignores SIGINT, and the recorder holds a Ctrl-C back while a frame
crosses the socket: after a Ctrl-C it still receives, and logs, every frame it
handed over. The child reads its requests on a thread of its own, so neither end
waits on the other with both directions of the socket full.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import io
import os
import pickle
import queue
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from multiprocessing.connection import Connection
from typing import Any, NamedTuple

import numpy as np

from ..files import deferred_interrupt
from ..geometry import Pose

__all__ = ["Frame", "Frames", "ScopeSpec", "encode_image"]


class ScopeSpec(NamedTuple):
    """What a recording's ``Microscope`` is made of (picklable: sent to the child)."""

    model: Any
    height_px: int
    params: Any
    seed: Any
    roi: float | None
    jpeg_quality: int
    """JPEG quality of the logged image (0: the raw image)."""

    def camera(self) -> tuple[Any, int, Any, float | None]:
        """The microscope but its seed: a child whose last recording had the same
        (pickled) reseeds its Microscope instead of making a new one
        (``Microscope.reseed``: no new GL context, ~150 ms)."""
        return self.model, self.height_px, self.params, self.roi


class Frame(NamedTuple):
    """A microscope frame: taken at control tick ``tick``, sim time ``time``, of the
    state with true pose ``pose``; measured (``meas``, the ImagePose), encoded for
    the log (``image``: JPEG bytes, or the raw image with ``jpeg_quality`` 0), the
    sample point's pixel; or the ``error`` it raised."""

    tick: int
    time: float
    pose: Pose
    meas: Any = None
    image: bytes | np.ndarray | None = None
    sample_px: Any = None
    error: BaseException | None = None


def encode_image(img: np.ndarray, quality: int) -> bytes | np.ndarray:
    """The frame as logged: JPEG bytes of ``quality`` (encoded by PIL with the settings
    ``rr.Image.compress`` uses, the same bytes without its round trip through Arrow),
    or ``img`` itself with ``quality`` 0."""
    if not quality:
        return img
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(img)).save(out, format="JPEG", quality=quality)
    return out.getvalue()


class _Taker:
    """Takes frames of one recording in order (its Microscope made at the first, or
    ``reuse``d: a Microscope of the same ``ScopeSpec.camera``, reseeded).

    In the child the camera comes pickled (``ScopeSpec.camera``): unpickling the model
    needs MuJoCo, whose failure is then the frames' error."""

    def __init__(self, camera: bytes | tuple, seed: Any, jpeg_quality: int, reuse: _Taker | None = None):
        self.camera, self.seed, self.jpeg_quality = camera, seed, jpeg_quality
        self._scope: Any = None
        self._data: Any = None
        self._model: Any = None
        if reuse is not None and reuse.camera == camera and reuse._scope is not None:
            self._scope, self._model, self._data = reuse._scope, reuse._model, reuse._data
            reuse._scope = None
            self._scope.reseed(seed)
        elif reuse is not None:
            reuse.close()

    def take(self, tick: int, time: float, pose: Pose, state: Any, rng: Any, reference: Pose) -> Frame:
        try:
            from ..sensing.microscope import Microscope, scene_data, stage_point_pixel

            if self._scope is None:
                camera = pickle.loads(self.camera) if isinstance(self.camera, bytes) else self.camera
                model, px, params, roi = camera
                self._scope = Microscope(model, px, params=params, seed=self.seed, roi=roi)
                self._model = model
            self._data = scene_data(self._model, state, self._data)
            meas, img = self._scope.measure(self._data, rng, reference)
            image = encode_image(img, self.jpeg_quality)
            return Frame(tick, time, pose, meas, image, stage_point_pixel(self._scope.camera, pose))
        except Exception as exc:
            return Frame(tick, time, pose, error=exc)

    def close(self) -> None:
        if self._scope is not None:
            self._scope.close()
            self._scope = None


# -- the child process ------------------------------------------------------------------
def _serve(conn: Connection) -> None:
    """The child's loop: ("open", camera, seed, jpeg_quality) starts a recording,
    ("frame", task...) -> a Frame, ("exit",) ends. A thread of its own reads the
    requests as they come, so the parent's sends never wait on this process's
    replies (both directions of the socket full would block both sides)."""
    requests: queue.SimpleQueue[tuple[Any, ...]] = queue.SimpleQueue()

    def read() -> None:
        try:
            while True:
                msg = conn.recv()
                requests.put(msg)
                if msg[0] == "exit":
                    return
        except Exception:  # EOF (the parent is gone), or a request that does not unpickle
            requests.put(("exit",))

    threading.Thread(target=read, name="requests", daemon=True).start()
    taker: _Taker | None = None
    try:
        while True:
            msg = requests.get()
            if msg[0] == "frame":
                assert taker is not None
                frame = taker.take(*msg[1:])
                try:
                    conn.send(frame)
                except (pickle.PicklingError, TypeError, AttributeError):  # an error that won't pickle
                    error = RuntimeError(f"{type(frame.error).__name__}: {frame.error}")
                    conn.send(frame._replace(error=error))
            elif msg[0] == "open":
                _, camera, seed, quality = msg
                taker = _Taker(camera, seed, quality, reuse=taker)
            else:  # "exit"
                return
    finally:
        if taker is not None:
            taker.close()


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # (it has a process group of its own, too)
    import stage_twin  # noqa: F401  (MUJOCO_GL before mujoco)

    with contextlib.closing(Connection(int(argv[0]))) as conn, contextlib.suppress(OSError):
        _serve(conn)  # (OSError: the command is gone while a frame was sent; nobody to tell)
    return 0


# -- the parent's side ------------------------------------------------------------------
class _Child:
    """A frame-taking child process and its end of a socket pair."""

    def __init__(self) -> None:
        ours, theirs = socket.socketpair()
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "stage_twin.report.frames", str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                env=_child_env(),
                process_group=0,  # a terminal's Ctrl-C goes to the command, which waits for its frames
            )
        finally:
            theirs.close()
        self.conn = Connection(ours.detach())

    def alive(self) -> bool:
        return self.proc.poll() is None

    def end(self, timeout: float = 5.0) -> None:
        """Ask the child to exit; kill it if it does not within ``timeout`` s."""
        with contextlib.suppress(OSError):
            self.conn.send(("exit",))
        self.conn.close()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _child_env() -> dict[str, str]:
    """The child's environment: this one, with Mesa's software rasteriser drawing on
    the child's own thread (``LP_NUM_THREADS=0``, unless set): its helper threads
    would otherwise take the core the physics runs on."""
    env = dict(os.environ)
    env.setdefault("LP_NUM_THREADS", "0")
    return env


_idle: list[_Child] = []
"""Children of finished recordings, for the next ones."""


@atexit.register
def _end_idle() -> None:
    while _idle:
        _idle.pop().end()


def _child() -> _Child:
    while _idle:
        child = _idle.pop()
        if child.alive():
            return child
        child.end()
    return _Child()


class Frames:
    """The frames of one recording, in the order they were taken; in a child process
    (``background``) or at once.

    ``submit`` copies the frame's state (``scene_state``) and hands it over, waiting
    while ``DEPTH`` frames are in the works; ``collect`` returns the finished frames in
    order. A frame that raises becomes a frame with ``error``; so do the frames in the
    works if the child ends."""

    DEPTH = 8
    """Frames in the works at most (then ``submit`` waits for the oldest)."""
    WAIT_TIMEOUT = 60.0
    """Seconds ``collect(wait=True)`` waits for one frame before it gives the child up."""

    def __init__(self, spec: ScopeSpec, background: bool):
        self.spec = spec
        self.background = bool(background)
        self._taker: _Taker | None = None
        if not self.background:
            self._taker = _Taker(spec.camera(), spec.seed, spec.jpeg_quality)
        self._child: _Child | None = None
        self._pending: collections.deque[tuple[int, float, Pose]] = collections.deque()
        """(tick, time, pose) of the frames handed to the child, not yet back."""
        self._done: collections.deque[Frame] = collections.deque()
        self._lost: BaseException | None = None
        """Why the child is gone (its frames then fail with it)."""

    def submit(self, tick: int, time: float, pose: Pose, data: Any, rng: Any, reference: Pose) -> None:
        from ..sensing.microscope import scene_state

        state = scene_state(data)
        if self._taker is not None:
            self._done.append(self._taker.take(tick, time, pose, state, rng, reference))
            return
        while len(self._pending) >= self.DEPTH and self._lost is None:
            self._receive(self.WAIT_TIMEOUT)
        if self._lost is not None:  # the child is gone: so is this frame
            self._done.append(Frame(tick, time, pose, error=self._lost))
            return
        try:
            if self._child is None:
                self._child = _child()
                with deferred_interrupt():
                    opening = pickle.dumps(self.spec.camera()), self.spec.seed, self.spec.jpeg_quality
                    self._child.conn.send(("open", *opening))
            with deferred_interrupt():
                self._child.conn.send(("frame", tick, time, pose, state, rng, reference))
                self._pending.append((tick, time, pose))
        except OSError as exc:
            self._give_up(exc)
            self._done.append(Frame(tick, time, pose, error=self._lost))

    def collect(self, wait: bool) -> Iterator[Frame]:
        """The frames finished and not yet collected, in order (``wait``: every frame
        submitted), each handed over as the caller asks for the next: a caller
        interrupted while it logs one leaves the later ones for the next call."""
        while self._pending and self._lost is None:
            if not self._receive(self.WAIT_TIMEOUT if wait else 0.0):
                break
        while self._done:
            yield self._done.popleft()

    def _receive(self, timeout: float) -> bool:
        """One finished frame from the child, waiting up to ``timeout`` s; False if none."""
        assert self._child is not None
        conn = self._child.conn
        try:
            if not conn.poll(timeout):
                if timeout > 0:
                    self._give_up(TimeoutError(f"microscope process gave no frame in {timeout:.0f} s"))
                return False
            with deferred_interrupt():  # a Ctrl-C is raised once the frame is in _done
                frame = conn.recv()
                self._pending.popleft()
                self._done.append(frame)
        except Exception as exc:  # EOF, a broken socket, a message that does not unpickle
            self._give_up(exc)
            return False
        return True

    def _give_up(self, exc: BaseException) -> None:
        """The child is gone (or stuck): its frames in the works fail with the reason."""
        child = self._child
        code = child.proc.poll() if child is not None else None
        self._lost = RuntimeError(
            f"microscope process ended ({type(exc).__name__}: {exc}"
            + (f"; exit code {code})" if code is not None else ")")
        )
        self._done.extend(Frame(*p, error=self._lost) for p in self._pending)
        self._pending.clear()
        if child is not None:
            child.proc.kill()
            child.end()
            self._child = None

    def close(self) -> None:
        """End this recording's frames (the child goes back to the idle ones)."""
        if self._taker is not None:
            self._taker.close()
            return
        child, self._child = self._child, None
        if child is None:
            return
        if self._pending or not child.alive():
            child.proc.kill()
            child.end()
            return
        _idle.append(child)  # its Microscope kept for the next recording


if __name__ == "__main__":
    # Serve from the module under its own name: the frames sent back pickle by it.
    from stage_twin.report import frames

    sys.exit(frames.main(sys.argv[1:]))
