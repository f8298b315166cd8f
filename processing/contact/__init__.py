"""Contact attributes from RGB-D (Xu et al. 2022, section 2): forearm, hand, seven attributes.

Modules
-------
:mod:`~processing.contact.equations`
    The paper's equations 1-10 on plain arrays (:func:`paper_contact`, :func:`paper_velocity`,
    :func:`smoothed_velocity`, :func:`touches`).
:mod:`~processing.contact.handmodel`
    A closed, lawful hand surface from 21 joints (tapered capsules and a palm blended into one
    signed distance field; a watertight mesh by marching cubes).
:mod:`~processing.contact.cloud`
    Point clouds from depth with the recording's calibration, ROI crop, voxel downsampling,
    support-plane removal, region growing, oriented normals, colour markers.

Allowed imports. ``processing`` reads session files only; it never imports ``acquire``, a
transport, an emulator or a driver's ``device.py``/``live.py``. The one exception made here,
on purpose, is :mod:`devices.kinect.calibration`: pure numpy camera geometry (Brown-Conrady
intrinsics, extrinsics, depth registration) with no driver, SDK or I/O, which both the
driver and processing need. It is imported explicitly where used. :mod:`devices.sessionfile`
(names of the session file) is imported too, as every reader does.
"""

from processing.contact.equations import (
    ArmCloud,
    PaperContact,
    PaperVelocity,
    Touch,
    arm_axes,
    mean_spacing_mm,
    paper_contact,
    paper_velocity,
    smoothed_velocity,
    touches,
)

__all__ = [
    "ArmCloud",
    "PaperContact",
    "PaperVelocity",
    "Touch",
    "arm_axes",
    "mean_spacing_mm",
    "paper_contact",
    "paper_velocity",
    "smoothed_velocity",
    "touches",
]
