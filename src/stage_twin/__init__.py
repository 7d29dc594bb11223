"""stage-twin: a MuJoCo digital twin of the Park & Desai (2016) XY-theta stage."""

import os

# Offscreen rendering (the simulated microscope) works headless with EGL; set
# before mujoco is first imported. A user's own MUJOCO_GL wins.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
