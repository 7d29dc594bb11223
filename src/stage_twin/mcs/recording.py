"""``serve-mcs --save FILE.rrd``: a Rerun recording of everything the server ran.

Every control period of the twin (its clock, ``sim_time``): the true tip
positions and the PZT set-points [um], the stage pose [um, deg], y_Q^B [mm]
and each channel's status; and every command that changes the device
(moves, stops, settings, resets) with its answer, and every error answer,
as a text log. Polls (GP, GS, XF, XTRUTH, XSTEP) are not logged: they change
nothing, and a lockstep client sends several per period.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..units import PER_M_UM

__all__ = ["ServerRecording"]

POLLS = (b"GP", b"GS", b"XF", b"XTRUTH", b"XSTEP", b"GCLS", b"GCLA", b"GPPK", b"GSE", b"GNC", b"XV", b"XCLK")


class ServerRecording:
    """A Rerun stream saved to ``path`` (written as it goes; ``close`` flushes)."""

    def __init__(self, path: Path):
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stream = rr.RecordingStream("stage-twin serve-mcs")
        self.stream.set_log_time_enabled(False)  # the twin's clock only: a file is a function of the run
        self.stream.save(str(self.path))
        self._t = 0.0

    def tick(self, device: Any) -> None:
        rr, s = self._rr, self.stream
        truth = device.twin.truth()
        self._t = device.time
        s.set_time("sim_time", duration=self._t)
        s.log("tips/true_um", rr.Scalars([truth.tips.x_q * PER_M_UM, truth.tips.y_p * PER_M_UM]))
        act = device.twin.data.act
        s.log("tips/setpoint_um", rr.Scalars([act[0] * PER_M_UM, act[1] * PER_M_UM]))
        s.log("stage/x_um", rr.Scalars(truth.pose.x * PER_M_UM))
        s.log("stage/y_um", rr.Scalars(truth.pose.y * PER_M_UM))
        s.log("stage/theta_deg", rr.Scalars(math.degrees(truth.pose.theta)))
        s.log("stage/y_qb_mm", rr.Scalars(truth.y_qb * 1e3))
        s.log("channels/status", rr.Scalars([c.status for c in device.channels]))

    def command(self, command: bytes | None, answer: bytes) -> None:
        error = answer.startswith(b":E") and not answer.rstrip().endswith(b",0")
        if command is not None and command.startswith(POLLS) and not error:
            return
        rr = self._rr
        self.stream.set_time("sim_time", duration=self._t)
        text = "(overlong command)" if command is None else command.decode("ascii", "replace")
        level = "WARN" if error else "INFO"
        self.stream.log("commands", rr.TextLog(f":{text} -> {answer.decode('ascii').strip()}", level=level))

    def close(self) -> None:
        self.stream.flush()
        self.stream.disconnect()
