"""``sim-signal``: a synthetic multi-rate test source with its own drifting clock.

It exists so that the framework (transports, sessions, clock models, the store) is exercised
end to end before any instrument's emulator does. It has the same rooms as every instrument:
``protocol`` (pure framing), ``emulator`` (the source, over a real pty or socket) and
``device`` (the driver).
"""
