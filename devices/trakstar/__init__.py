"""``trakstar``: NDI/Ascension 3D Guidance electromagnetic trackers (trakSTAR, driveBAY,
medSAFE).

Rooms, as in every instrument plugin:

- :mod:`~devices.trakstar.protocol`: the Bird byte protocol, pure encode/decode (no I/O);
- :mod:`~devices.trakstar.emulator`: the tracker, speaking that protocol over a real
  pseudo-terminal (and a pyusb stand-in for the USB path), driven by the virtual scene;
- :mod:`~devices.trakstar.device`: the driver, over RS-232 or USB bulk endpoints;
- :mod:`~devices.trakstar.atc3dg`: an alternative backend through the vendor's ATC3DG library
  (ctypes), when it is installed.

Facts and their sources are in ``shared/reference/devices.md`` section 2; what is not
confirmed there is a setting, and says so.
"""
