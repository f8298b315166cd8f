"""The paper's contact equations (Xu et al. 2022, section 2.2, eq. 1-10) on plain arrays.

Everything is in millimetres and seconds; velocities in mm/s, areas in mm^2.

Equation 1, as implemented. The text says a contact is detected "when at least one vertex
point of the hand mesh was underneath the arm surface", a vertex being underneath when the
angle between ``p_hand - p_arm`` and ``n_arm`` (its nearest arm point's normal) is at least
90 degrees, i.e. ``(p_hand - p_arm) . n_arm <= 0``. The typeset equation 1 reads the other way
(contact only when *all* vertices are under, none when *any* is above), which would never
detect a real touch. We implement the text: ``F_contact = 1`` when any vertex is under.

The normals must point out of the arm (towards the camera that sees the arm's top): with
inward normals every hand vertex above the arm counts as "under" (the sign bug of a previous
port, see ``../shared/reference/prior-implementations.md``). :func:`paper_contact` does not
re-orient them; :func:`processing.contact.cloud.estimate_normals` orients them and checks it.

A hand vertex whose nearest arm point is on the cloud's rim is still tested against that rim
point's normal (as the text says); callers restrict the hand to the arm's reach
(``reach_mm``) so that a hand beside the arm is not read as under it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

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


def mean_spacing_mm(points_mm: np.ndarray, tree: cKDTree | None = None) -> float:
    """Mean distance of each point to its nearest other point (``l_nbr`` of eq. 3), mm."""
    pts = np.asarray(points_mm, dtype=np.float64)
    if len(pts) < 2:
        return float("nan")
    t = tree if tree is not None else cKDTree(pts)
    d, _ = t.query(pts, k=2)
    return float(np.mean(d[:, 1]))


def _cell_key(cells: np.ndarray) -> np.ndarray:
    c = cells + (1 << 20)
    return np.asarray((c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2])


@dataclass
class ArmCloud:
    """An arm point cloud ready for per-frame queries: its KD-tree and spacing built once.

    Attributes
    ----------
    points_mm
        (N, 3) arm points, mm.
    normals
        (N, 3) unit normals pointing out of the arm.
    tree
        KD-tree of the points.
    spacing_mm
        Mean nearest-neighbour distance (eq. 3).
    patch_area_mm2
        (N,) area each point stands for (used by the ``sdf`` method); None until computed.
    """

    points_mm: np.ndarray
    normals: np.ndarray
    tree: cKDTree = field(repr=False)
    spacing_mm: float
    patch_area_mm2: np.ndarray | None = field(default=None, repr=False)
    _cells: dict[float, np.ndarray] = field(default_factory=dict, repr=False)

    def near_mask(self, points_mm: np.ndarray, reach_mm: float) -> np.ndarray:
        """A cheap superset test: which points may lie within ``reach_mm`` of an arm point
        (their ``reach_mm`` grid cell touches a cell holding arm points)."""
        keys = self._cells.get(reach_mm)
        if keys is None:
            c = np.floor(self.points_mm / reach_mm).astype(np.int64)
            off = np.stack(np.meshgrid(*([np.arange(-1, 2)] * 3), indexing="ij"), -1)
            cells = (c[:, None, :] + off.reshape(1, 27, 3)).reshape(-1, 3)
            keys = np.unique(_cell_key(cells))
            self._cells[reach_mm] = keys
        q = _cell_key(np.floor(np.asarray(points_mm) / reach_mm).astype(np.int64))
        i = np.searchsorted(keys, q)
        i[i >= len(keys)] = 0
        return np.asarray(keys[i] == q) if len(keys) else np.zeros(len(q), dtype=bool)

    @classmethod
    def build(cls, points_mm: np.ndarray, normals: np.ndarray) -> ArmCloud:
        """Index an arm cloud (points mm, outward unit normals)."""
        pts = np.ascontiguousarray(points_mm, dtype=np.float64)
        nrm = np.ascontiguousarray(normals, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or nrm.shape != pts.shape:
            raise ValueError(f"arm points {pts.shape} and normals {nrm.shape} must both be "
                             "(N, 3)")
        tree = cKDTree(pts)
        return cls(pts, nrm, tree, mean_spacing_mm(pts, tree))

    def moved(self, offset_mm: np.ndarray) -> ArmCloud:
        """The same shape translated by ``offset_mm`` (the arm marker moved)."""
        off = np.asarray(offset_mm, dtype=np.float64).reshape(3)
        pts = self.points_mm + off
        return ArmCloud(pts, self.normals, cKDTree(pts), self.spacing_mm, self.patch_area_mm2)


@dataclass(frozen=True)
class PaperContact:
    """Equations 1-3 for one frame.

    Attributes
    ----------
    contact
        F_contact (text of eq. 1): at least one hand vertex under the arm surface.
    n_contact
        N_C, the number of hand vertices under the surface.
    mask
        (M,) which hand vertices are under.
    depth_mm
        Eq. 2: sum of the contacting vertices' distances to their nearest arm points over
        2 N_C; NaN without contact (there is no indentation to measure).
    area_mm2
        Eq. 3: 3 N_C l^2, l the arm cloud's mean nearest-neighbour spacing; 0 without contact.
    nearest
        (M,) index of each hand vertex's nearest arm point.
    distance_mm
        (M,) distance of each hand vertex to that point.
    """

    contact: bool
    n_contact: int
    mask: np.ndarray
    depth_mm: float
    area_mm2: float
    nearest: np.ndarray
    distance_mm: np.ndarray


def paper_contact(arm_points_mm: np.ndarray | ArmCloud, arm_normals: np.ndarray | None,
                  hand_points_mm: np.ndarray) -> PaperContact:
    """Contact flag, N_C, depth and area of equations 1-3.

    Parameters
    ----------
    arm_points_mm
        (N, 3) arm points, mm, or an :class:`ArmCloud` (then ``arm_normals`` is ignored).
    arm_normals
        (N, 3) unit normals of the arm points, pointing out of the arm.
    hand_points_mm
        (M, 3) hand vertices, mm, in the same frame.

    Returns
    -------
    PaperContact
    """
    if isinstance(arm_points_mm, ArmCloud):
        arm = arm_points_mm
    else:
        if arm_normals is None:
            raise ValueError("arm_normals are needed with an array of arm points")
        arm = ArmCloud.build(arm_points_mm, arm_normals)
    hand = np.asarray(hand_points_mm, dtype=np.float64).reshape(-1, 3)
    if len(hand) == 0 or len(arm.points_mm) == 0:
        empty = np.zeros(len(hand), dtype=bool)
        return PaperContact(False, 0, empty, float("nan"), 0.0,
                            np.zeros(len(hand), dtype=np.intp), np.full(len(hand), np.inf))
    dist, idx = arm.tree.query(hand, k=1)
    diff = hand - arm.points_mm[idx]
    under = np.einsum("ij,ij->i", diff, arm.normals[idx]) <= 0.0
    n_c = int(np.count_nonzero(under))
    if n_c == 0:
        return PaperContact(False, 0, under, float("nan"), 0.0, idx, dist)
    depth = float(np.sum(dist[under]) / (2 * n_c))
    area = 3.0 * n_c * arm.spacing_mm ** 2
    return PaperContact(True, n_c, under, depth, area, idx, dist)


def arm_axes(vertical: Sequence[float] | np.ndarray,
             camera_y: Sequence[float] | np.ndarray = (0.0, 1.0, 0.0)
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The arm coordinate axes of eq. 5-8: (i_vt, i_lg, i_lt), unit vectors.

    Parameters
    ----------
    vertical
        (3,) or (N, 3): the upward vertical (a table's or the arm top's outward normal),
        normalised here.
    camera_y
        The camera's y axis in the same frame (the arm runs along the image's y axis).

    Returns
    -------
    i_vt, i_lg, i_lt
        Vertical; longitudinal (eq. 6, camera y projected off the vertical); lateral
        (eq. 8, ``i_lg x i_vt``). NaN where camera y is parallel to the vertical.
    """
    v = np.asarray(vertical, dtype=np.float64)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    y = np.broadcast_to(np.asarray(camera_y, dtype=np.float64), v.shape)
    proj = y - np.sum(y * v, axis=-1, keepdims=True) * v
    n = np.linalg.norm(proj, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        lg = np.where(n > 1e-9, proj / n, np.nan)
    lt = np.cross(lg, v)
    return v, lg, lt


@dataclass(frozen=True)
class PaperVelocity:
    """Equations 4-9 per frame, mm/s (NaN on the first frame and next to a missing MCP)."""

    v_abs: np.ndarray
    v_vt: np.ndarray
    v_lg: np.ndarray
    v_lt: np.ndarray


def paper_velocity(mcp_mm: np.ndarray, t_s: np.ndarray, vertical: Sequence[float] | np.ndarray,
                   camera_y: Sequence[float] | np.ndarray = (0.0, 1.0, 0.0)) -> PaperVelocity:
    """Hand velocity of equations 4-9 from the middle MCP joint's positions.

    The velocity at frame ``t`` is the backward difference ``(p_t - p_{t-1}) / (t_t -
    t_{t-1})`` (eq. 4), with the actual frame times (so a dropped frame widens the step rather
    than inflating the speed). Frame 0 and any frame next to a NaN position get NaN.

    Parameters
    ----------
    mcp_mm
        (N, 3) middle MCP joint per camera frame, mm (NaN rows where the hand was not found).
    t_s
        (N,) frame times, s, increasing.
    vertical
        (3,) or (N, 3) upward vertical (eq. 5).
    camera_y
        Camera y axis in the same frame (eq. 6).

    Returns
    -------
    PaperVelocity
        ``v_abs`` (eq. 4), ``v_vt`` (eq. 5), ``v_lg`` (eq. 7), ``v_lt`` (eq. 9), (N,) each.
    """
    p, t = _track(mcp_mm, t_s)
    vel = np.full_like(p, np.nan)
    if len(p) > 1:
        vel[1:] = np.diff(p, axis=0) / np.diff(t)[:, None]
    return _on_axes(vel, vertical, camera_y)


def _track(mcp_mm: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) positions and (N,) times as float64, checked: as many of each, times
    increasing."""
    p = np.asarray(mcp_mm, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    if len(t) != len(p):
        raise ValueError(f"{len(p)} MCP positions but {len(t)} times")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("frame times must increase")
    return p, t


def _on_axes(vel: np.ndarray, vertical: Sequence[float] | np.ndarray,
             camera_y: Sequence[float] | np.ndarray) -> PaperVelocity:
    """Eq. 4-9's magnitude and arm-axis components of (N, 3) velocities."""
    i_vt, i_lg, i_lt = arm_axes(vertical, camera_y)
    if i_vt.ndim == 1:
        i_vt, i_lg, i_lt = (np.broadcast_to(a, vel.shape) for a in (i_vt, i_lg, i_lt))
    return PaperVelocity(np.linalg.norm(vel, axis=1), np.sum(vel * i_vt, axis=1),
                         np.sum(vel * i_lg, axis=1), np.sum(vel * i_lt, axis=1))


def _runs(ok: np.ndarray, t: np.ndarray, gap_factor: float = 1.5) -> list[tuple[int, int]]:
    """[start, stop) of the runs of ``ok`` frames that have no time gap (a dropped frame:
    a step over ``gap_factor`` times the median step) inside them."""
    if len(t) > 1:
        step = np.diff(t)
        dt = float(np.median(step))
        cut = np.concatenate([[False], step > gap_factor * dt])
    else:
        cut = np.zeros(len(t), dtype=bool)
    out, start = [], None
    for i, good in enumerate(ok):
        if start is not None and (not good or cut[i]):
            out.append((start, i))
            start = None
        if good and start is None:
            start = i
    if start is not None:
        out.append((start, len(ok)))
    return out


def smoothed_velocity(mcp_mm: np.ndarray, t_s: np.ndarray,
                      vertical: Sequence[float] | np.ndarray,
                      camera_y: Sequence[float] | np.ndarray = (0.0, 1.0, 0.0), *,
                      window: int = 7, order: int = 3) -> PaperVelocity:
    """Hand velocity of equations 5-9 with eq. 4's difference replaced by a centred
    Savitzky-Golay derivative (``scipy.signal.savgol_filter``).

    Eq. 4's backward difference is the velocity half a frame earlier than the frame it is
    given to (16.7 ms at 30 fps: most of the error on taps and shaking) and doubles the
    position noise at every frame (1 mm of marker noise is ~40 mm/s of speed). A cubic fitted
    over ``window`` frames (7: 233 ms at 30 fps) and differentiated at its centre has no lag,
    passes the motion up to about 6 Hz and averages the noise away. It is applied to each run
    of frames with a position and no dropped frame; a run shorter than ``window`` uses the
    longest odd window it has (at least ``order`` + 2 frames), a run of 2 to ``order`` + 1
    frames ``numpy.gradient``, a lone frame gets NaN.

    Parameters
    ----------
    mcp_mm, t_s, vertical, camera_y
        As :func:`paper_velocity` (positions in mm, NaN where the hand was not found; times
        in s).
    window, order
        Savitzky-Golay window (odd, frames) and polynomial order.

    Returns
    -------
    PaperVelocity
        ``v_abs``, ``v_vt``, ``v_lg``, ``v_lt``, (N,) each, mm/s.
    """
    from scipy.signal import savgol_filter

    if window < 3 or window % 2 == 0 or not 1 <= order < window:
        raise ValueError(f"Savitzky-Golay window {window} and order {order}: the window must "
                         "be odd and at least 3 frames, the order from 1 to window - 1")
    p, t = _track(mcp_mm, t_s)
    vel = np.full_like(p, np.nan)
    for a, b in _runs(np.all(np.isfinite(p), axis=1), t):
        n = b - a
        w = min(window, n if n % 2 else n - 1)
        if w >= order + 2:
            dt = float(np.mean(np.diff(t[a:b])))
            vel[a:b] = savgol_filter(p[a:b], w, order, deriv=1, delta=dt, axis=0,
                                     mode="interp")
        elif n >= 2:
            vel[a:b] = np.gradient(p[a:b], t[a:b], axis=0)
    return _on_axes(vel, vertical, camera_y)


@dataclass(frozen=True)
class Touch:
    """One touch: a run of contact frames (eq. 10)."""

    start_s: float
    stop_s: float
    n_frames: int
    duration_s: float


def touches(contact: np.ndarray, t_s: np.ndarray, rate_hz: float,
            valid: np.ndarray | None = None) -> list[Touch]:
    """Touches as runs of contact frames, each with the duration of eq. 10 (N_f / f).

    Parameters
    ----------
    contact
        (N,) F_contact per camera frame.
    t_s
        (N,) frame times, s.
    rate_hz
        The camera rate f of eq. 10.
    valid
        (N,) frames whose contact is known; an unknown frame ends no touch and adds nothing
        (it is neither contact nor not).

    Returns
    -------
    list of Touch
        ``start_s``/``stop_s`` are the first and last contact frames' times.
    """
    c = np.asarray(contact, dtype=bool)
    t = np.asarray(t_s, dtype=np.float64)
    ok = np.ones(len(c), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    out: list[Touch] = []
    start = -1
    last = -1
    n = 0
    for i in range(len(c)):
        if not ok[i]:
            continue
        if c[i]:
            if start < 0:
                start, n = i, 0
            n += 1
            last = i
        elif start >= 0:
            out.append(Touch(float(t[start]), float(t[last]), n, n / rate_hz))
            start = -1
    if start >= 0:
        out.append(Touch(float(t[start]), float(t[last]), n, n / rate_hz))
    return out
