"""The twin as a virtual SmarAct MCS, and an MCS client that is a plant.

``protocol`` (framing, parsing, answers: pure functions), ``device`` (the
virtual MCS: a twin, its sensors, two channels), ``server`` (TCP, one client
at a time, realtime or lockstep clock), ``client`` (``--plant mcs://HOST:PORT``)
and ``cli`` (``stage-twin serve-mcs``). Only the standard library besides the
twin; the loop finds the client through the ``stage_twin.plants`` entry point
and imports nothing of this package. ``docs/hardware.md`` says what each
behaviour rests on.
"""
