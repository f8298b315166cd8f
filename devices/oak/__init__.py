"""Luxonis OAK stereo cameras through depthai v3 (:mod:`devices.oak.device`)."""
