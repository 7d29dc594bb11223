"""A small SmarAct MCS client over TCP, as lab scripts write them (standard library only).

    python scripts/mcs_demo_client.py [HOST] [PORT]        # default 127.0.0.1 5000

It knows nothing of stage-twin: it speaks the MCS ASCII interface as public
Python drivers do (one socket, ``:CMD`` + LF out, one answer line back,
``E<channel>,<code>`` for errors and acknowledgements): synchronous mode,
the number of channels, a closed-loop speed, ``MPA`` with a hold time on
each channel, ``GS`` polled until the move ends, ``GP`` against the target,
then a bad channel and an unknown command, and the connection still working.
Against ``stage-twin serve-mcs`` on the realtime clock each move takes its
real time. Exit code 0 when every check held.
"""

from __future__ import annotations

import socket
import sys
import time

MOVING = {1, 2, 4, 5, 6, 7}  # stepping, scanning, targeting, move delay, calibrating, finding ref
HOLD_FOREVER = 60000


class MCS:
    def __init__(self, host: str, port: int):
        self.sock = socket.create_connection((host, port), timeout=10)
        self.buf = b""

    def send_recv(self, command: str) -> tuple[str, list[int]]:
        """Send one command, return the answer's letters and numbers."""
        self.sock.sendall(f":{command}\n".encode("ascii"))
        while b"\n" not in self.buf:
            chunk = self.sock.recv(128)
            if not chunk:
                raise ConnectionError("the MCS closed the connection")
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        text = line.decode("ascii").lstrip(":")
        code = "".join(c for c in text if c.isalpha())
        numbers = text[len(code) :]
        return code, [int(v) for v in numbers.split(",")] if numbers else []

    def check_ack(self, command: str) -> None:
        code, values = self.send_recv(command)
        if code != "E" or values[-1] != 0:
            raise RuntimeError(f":{command} answered {code}{values}")

    def move_abs(self, channel: int, target_nm: int, timeout: float = 120.0) -> tuple[int, float, int]:
        """MPA with an infinite hold, GS polled every 20 ms; (position nm, seconds, final status)."""
        self.check_ack(f"MPA{channel},{target_nm},{HOLD_FOREVER}")
        t0 = time.monotonic()
        while True:
            _, (_ch, status) = self.send_recv(f"GS{channel}")
            if status not in MOVING or time.monotonic() - t0 > timeout:
                break
            time.sleep(0.02)
        _, (_ch, position) = self.send_recv(f"GP{channel}")
        return position, time.monotonic() - t0, status


def main(argv: list[str]) -> int:
    host = argv[1] if len(argv) > 1 else "127.0.0.1"
    port = int(argv[2]) if len(argv) > 2 else 5000
    mcs = MCS(host, port)
    ok = True
    mcs.check_ack("SCM0")  # synchronous communication
    _, (n,) = mcs.send_recv("GNC")
    print(f"channels: {n}")
    ok &= n == 2
    for ch in range(n):
        mcs.check_ack(f"SCLS{ch},500000")  # 0.5 mm/s
        _, (_, speed) = mcs.send_recv(f"GCLS{ch}")
        start = mcs.send_recv(f"GP{ch}")[1][1]
        target = start + (25000 if ch == 0 else -40000)  # +25 um, -40 um
        position, seconds, status = mcs.move_abs(ch, target)
        print(
            f"channel {ch}: speed {speed} nm/s, from {start} nm to {target} nm: reads {position} nm "
            f"({position - target:+d} nm) after {seconds:.2f} s, status {status}"
        )
        ok &= abs(position - target) <= 5 and status == 3
    for command in ("GP7", "MPA9,0,0", "XYZ", "GP"):
        code, values = mcs.send_recv(command)
        print(f":{command} -> {code}{','.join(map(str, values))}")
        ok &= code == "E" and values[-1] != 0
    code, values = mcs.send_recv("GNC")
    print(f"after the errors, :GNC -> {code}{values[0]}")
    ok &= (code, values) == ("N", [2])
    mcs.sock.close()
    print("all checks held" if ok else "SOME CHECKS FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
