"""``ild1402``: the Micro-Epsilon optoNCDT ILD1402 laser displacement sensor over RS422.

Three rooms, as every instrument plugin has: :mod:`~devices.ild1402.protocol` (the wire
format, pure encode/decode), :mod:`~devices.ild1402.emulator` (the sensor on a real
pseudo-terminal, measuring the virtual scene) and :mod:`~devices.ild1402.device` (the driver).
"""
