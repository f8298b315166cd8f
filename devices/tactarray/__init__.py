"""``tactarray``: a PPS Conformable TactArray pressure mat, met where a lab controls it.

Pressure Profile Systems publish no protocol or SDK, so the plugin has four rooms:

- ``protocol``: touchrig's bridge frame format (pure encode/decode) that a lab's bridge on the
  mat's computer sends over TCP or UDP, and the layout of Chameleon TVR CSV exports;
- ``device``: the driver (:class:`~devices.tactarray.device.TactArray`), checking every frame
  and counting every defect;
- ``calibration`` and ``geometry``: raw counts to pressure per element, and where each element
  lies on the forearm, for contact area, force and centre of pressure in the arm frame;
- ``emulator``: the mat on the virtual scene, the reference sender of the bridge format and a
  writer of CSV exports; :mod:`acquire.importers.tactarray` imports such exports into a session.
"""
