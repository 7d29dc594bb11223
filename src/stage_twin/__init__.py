"""stage-twin: a MuJoCo digital twin of the Park & Desai (2016) XY-theta stage."""

import os

# Offscreen rendering (the simulated microscope) works headless with EGL; set
# before mujoco is first imported. A user's own MUJOCO_GL wins.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"


def run() -> None:
    """The ``stage-twin`` command: ``cli.main``. A Ctrl-C while the command still
    imports (~0.25 s) is held to the end of the imports (one that a Ctrl-C
    interrupts can fail half-way: MuJoCo's does) and ends the command as one
    later does, in one line and exit code 130, not a traceback. A process
    started with SIGINT ignored (a background job of a script) keeps ignoring it."""
    import signal
    import sys

    held: list[int] = []
    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    previous = signal.signal(
        signal.SIGINT, signal.SIG_IGN if ignored else lambda sig, frame: held.append(sig)
    )
    try:
        from .cli import main
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        if held:
            raise KeyboardInterrupt
        code = main()
    except KeyboardInterrupt:
        print("stage-twin: interrupted", file=sys.stderr)
        code = 130
    sys.exit(code)
