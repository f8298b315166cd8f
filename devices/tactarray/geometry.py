"""Where each element of the mat lies on the forearm, and the mat's summary figures.

The Conformable TactArray is laid over the forearm, curved across it. Its elements keep their
flat spacing along the mat (the mat bends but does not stretch), so an element's position is
found by walking its arc length round the arm's cross-section from the mat's centre line,
and its longitudinal distance along the arm.

Arm frame (the scene's and the paper's): ``x`` lateral, ``y`` longitudinal (elbow to wrist),
``z`` up, origin on the arm's axis at the elbow; the forearm is a tapered elliptical tube
(:class:`devices.sim.geometry.Arm`). The arm's dimensions are settings: for a real rig, measure
the receiver's forearm.

Element ``(row, col)`` of the grid: by default the column index runs along the arm (towards the
wrist, +y) and the row index across it (towards +x); ``column_axis`` swaps them and
``flip_rows`` / ``flip_cols`` mirror them, to match how the mat was laid.

Summary figures of one frame (:func:`summarise`):

- contact area (mm^2): the summed area of the elements at or above the contact threshold;
- total force (N): the sum of pressure x element area over those elements;
- centre of pressure (mm, arm frame): the pressure-weighted mean of their positions (on a
  curved mat it lies slightly inside the arm surface), None without contact;
- peak pressure (kPa) over the used elements, and the counts of elements in contact and at
  saturation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from devices.errors import SettingsError

log = logging.getLogger(__name__)

__all__ = ["MatGeometry", "MatPlacement", "mat_geometry", "summarise", "summarise_many"]


class MatPlacement(BaseModel):
    """How the mat lies on the forearm (``settings.geometry``), in mm.

    The defaults are the paper's mat (7 x 14 cm) centred on the top of the scene's default
    forearm, halfway along it.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Extent of the mat across the arm (round the cross-section), mm.
    width_mm: float = Field(70.0, gt=0, le=500)
    #: Extent of the mat along the arm, mm.
    length_mm: float = Field(140.0, gt=0, le=1000)
    #: Longitudinal position of the mat's centre (distance from the elbow), mm.
    centre_y_mm: float = 125.0
    #: Arc length from the top of the arm to the mat's centre line, towards +x, mm.
    centre_lateral_mm: float = 0.0
    #: Axis along which the column index increases: ``longitudinal`` or ``lateral``.
    column_axis: Literal["longitudinal", "lateral"] = "longitudinal"
    #: Mirror the row index (row 0 on the +x side instead of the -x side).
    flip_rows: bool = False
    #: Mirror the column index (column 0 at the wrist end instead of the elbow end).
    flip_cols: bool = False
    #: Sensing area of one element, mm^2 (None: the element pitch, width x length).
    element_area_mm2: float | None = Field(None, gt=0)
    #: The forearm: elbow to wrist, mm.
    arm_length_mm: float = Field(250.0, gt=0)
    #: Mean radius of the cross-section at the elbow and at the wrist, mm.
    arm_radius_elbow_mm: float = Field(35.0, gt=0)
    arm_radius_wrist_mm: float = Field(25.0, gt=0)
    #: Ratio of the lateral to the vertical semi-axis.
    arm_ellipticity: float = Field(1.2, gt=0)


@dataclass(frozen=True)
class MatGeometry:
    """Element positions of one mat on the arm.

    Attributes
    ----------
    rows, cols
        Grid shape.
    positions_mm
        (rows, cols, 3) element centres, arm frame, mm.
    normals
        (rows, cols, 3) outward unit normals of the arm surface there.
    areas_mm2
        (rows, cols) sensing area of each element, mm^2.
    pitch_mm
        (row pitch, column pitch): centre-to-centre distance along the mat between rows and
        between columns, mm.
    mat_mm
        (rows, cols, 2) flat mat coordinates (across, along the arm) from the mat's centre, mm.
    """

    rows: int
    cols: int
    positions_mm: np.ndarray
    normals: np.ndarray
    areas_mm2: np.ndarray
    pitch_mm: tuple[float, float]
    mat_mm: np.ndarray

    def describe(self) -> dict[str, Any]:
        """JSON-ready description (attached to the session as ``geometry.json``)."""
        return {
            "frame_id": "arm", "rows": self.rows, "cols": self.cols,
            "pitch_mm": list(self.pitch_mm),
            "positions_mm": np.round(self.positions_mm, 3).tolist(),
            "normals": np.round(self.normals, 5).tolist(),
            "areas_mm2": np.round(self.areas_mm2, 4).tolist(),
            "mat_mm": np.round(self.mat_mm, 3).tolist(),
        }


def _semi_axes(p: MatPlacement, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    yc = np.clip(y, 0.0, p.arm_length_mm)
    r = p.arm_radius_elbow_mm + (p.arm_radius_wrist_mm - p.arm_radius_elbow_mm) * (
        yc / p.arm_length_mm)
    k = np.sqrt(p.arm_ellipticity)
    return r * k, r / k


def mat_geometry(rows: int, cols: int, placement: MatPlacement | None = None, *,
                 device: str = "tactarray") -> MatGeometry:
    """Element positions of a ``rows`` x ``cols`` mat laid as ``placement`` says.

    Raises
    ------
    SettingsError
        When the mat would reach past the sides of the arm or beyond its ends.
    """
    p = placement or MatPlacement()
    across_n, along_n = (rows, cols) if p.column_axis == "longitudinal" else (cols, rows)
    pitch_across = p.width_mm / across_n
    pitch_along = p.length_mm / along_n
    s = (np.arange(across_n) - (across_n - 1) / 2) * pitch_across  # arc offset, mm
    u = (np.arange(along_n) - (along_n - 1) / 2) * pitch_along
    y = p.centre_y_mm + u
    if y[0] - pitch_along / 2 < 0 or y[-1] + pitch_along / 2 > p.arm_length_mm:
        raise SettingsError(
            device, f"the mat spans y = {y[0] - pitch_along / 2:.0f} to "
            f"{y[-1] + pitch_along / 2:.0f} mm, beyond the forearm (0 to "
            f"{p.arm_length_mm:.0f} mm)", setting="settings.geometry.centre_y_mm",
            fix="Move the mat's centre or give the forearm's length")
    arc = p.centre_lateral_mm + s
    a, b = _semi_axes(p, y)  # (along_n,)
    # arc length from the top (phi = 0) of x = a sin(phi), z = b cos(phi)
    phi = np.linspace(-np.pi / 2, np.pi / 2, 4001)
    speed = np.sqrt((a[:, None] * np.cos(phi)) ** 2 + (b[:, None] * np.sin(phi)) ** 2)
    cum = np.concatenate([np.zeros((len(y), 1)),
                          np.cumsum((speed[:, 1:] + speed[:, :-1]) / 2 * np.diff(phi), 1)], 1)
    cum -= cum[:, [len(phi) // 2]]
    edge = np.abs(arc).max() + pitch_across / 2
    if edge > cum[:, -1].min():
        raise SettingsError(
            device, f"the mat reaches {edge:.0f} mm round the arm from its top, past the side "
            f"of the forearm ({cum[:, -1].min():.0f} mm)", setting="settings.geometry.width_mm",
            fix="Check the mat's width and centre_lateral_mm, or the forearm's radii")
    ph = np.stack([np.interp(arc, cum[j], phi) for j in range(len(y))], 1)  # (across, along)
    A, B = a[None, :], b[None, :]  # noqa: N806 - semi-axes
    x = A * np.sin(ph)
    z = B * np.cos(ph)
    yy = np.broadcast_to(y[None, :], x.shape)
    pos = np.stack([x, yy, z], -1)
    n = np.stack([x / A**2, np.zeros_like(x), z / B**2], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    flat = np.stack(np.broadcast_arrays(s[:, None] + p.centre_lateral_mm, u[None, :]), -1)
    if p.column_axis == "lateral":  # grid rows run along the arm
        pos, n, flat = (np.swapaxes(v, 0, 1) for v in (pos, n, flat))
    if p.flip_rows:
        pos, n, flat = pos[::-1], n[::-1], flat[::-1]
    if p.flip_cols:
        pos, n, flat = pos[:, ::-1], n[:, ::-1], flat[:, ::-1]
    area = p.element_area_mm2 or pitch_across * pitch_along
    pitch = (pitch_across, pitch_along) if p.column_axis == "longitudinal" else \
        (pitch_along, pitch_across)
    return MatGeometry(rows, cols, np.ascontiguousarray(pos), np.ascontiguousarray(n),
                       np.full((rows, cols), float(area)), pitch, np.ascontiguousarray(flat))


def summarise_many(pressure_kpa: np.ndarray, geometry: MatGeometry, *, threshold_kpa: float,
                   saturation_kpa: float) -> dict[str, np.ndarray]:
    """Summary figures of many frames at once (see the module docstring).

    Parameters
    ----------
    pressure_kpa
        (frames, rows, cols) pressure in kPa, NaN for elements without calibration.
    geometry
        The mat's element positions and areas.
    threshold_kpa
        Pressure at or above which an element is in contact, kPa.
    saturation_kpa
        The mat's range, kPa; elements at or above it are counted as saturated.

    Returns
    -------
    dict
        Arrays over frames: ``contact_area_mm2``, ``total_force_n``, ``cop_mm`` (frames, 3;
        NaN without contact), ``peak_pressure_kpa``, ``contact_elements``,
        ``saturated_elements``.
    """
    p = np.nan_to_num(np.asarray(pressure_kpa, dtype=np.float64), nan=0.0)
    contact = p >= threshold_kpa
    area = geometry.areas_mm2[None]
    w = np.where(contact, p * area, 0.0)  # kPa mm^2 = mN
    force_mn = w.sum((1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        cop = np.einsum("frc,rck->fk", w, geometry.positions_mm) / force_mn[:, None]
    cop[force_mn <= 0] = np.nan
    used = ~np.isnan(np.asarray(pressure_kpa, dtype=np.float64))
    peak = np.where(used, p, -np.inf).max((1, 2))
    peak[~np.isfinite(peak)] = 0.0
    return {
        "contact_area_mm2": np.where(contact, area, 0.0).sum((1, 2)),
        "total_force_n": force_mn / 1000.0,
        "cop_mm": cop,
        "peak_pressure_kpa": peak,
        "contact_elements": contact.sum((1, 2)),
        "saturated_elements": (p >= saturation_kpa * 0.995).sum((1, 2)),
    }


def summarise(pressure_kpa: np.ndarray, geometry: MatGeometry, *, threshold_kpa: float,
              saturation_kpa: float) -> dict[str, Any]:
    """Summary figures of one frame, JSON-ready (``/<mat>/summary``).

    Parameters
    ----------
    pressure_kpa
        (rows, cols) pressure, kPa, NaN for elements without calibration.
    geometry, threshold_kpa, saturation_kpa
        As :func:`summarise_many`.
    """
    s = summarise_many(np.asarray(pressure_kpa)[None], geometry, threshold_kpa=threshold_kpa,
                       saturation_kpa=saturation_kpa)
    return summary_row(s, 0)


def summary_row(s: dict[str, np.ndarray], i: int) -> dict[str, Any]:
    """Frame ``i`` of :func:`summarise_many`'s arrays as a JSON-ready mapping."""
    cop = s["cop_mm"][i]
    return {
        "contact_area_mm2": round(float(s["contact_area_mm2"][i]), 3),
        "total_force_n": round(float(s["total_force_n"][i]), 5),
        "cop_mm": None if np.isnan(cop[0]) else [round(float(v), 3) for v in cop],
        "peak_pressure_kpa": round(float(s["peak_pressure_kpa"][i]), 4),
        "contact_elements": int(s["contact_elements"][i]),
        "saturated_elements": int(s["saturated_elements"][i]),
    }
