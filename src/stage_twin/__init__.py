"""stage-twin: a MuJoCo digital twin of the Park & Desai (2016) XY-theta stage."""

__version__ = "0.1.0"
