"""Gesture scripts of the virtual toucher: parameterised, seeded, physically plausible.

Levels (the paper controlled them behaviourally; these are the values the scene uses):

========================  =======  ========  =======
quantity                  low      medium    high
========================  =======  ========  =======
stroke speed (mm/s)       30       100       250
indentation depth (mm)    1.0      3.0       6.0
tap descent speed (mm/s)  120      220       350
========================  =======  ========  =======

Indentation applies to tapping, holding and pressing (force levels map to depth through the
skin's stiffness). Stroking keeps a light 1.5 mm indentation; shaking wanders between 0.5 and
4 mm.

Gestures (``gesture`` of a rig block; ``direction`` and ``level`` as in the paper's tables):

- ``stroke`` (longitudinal | lateral): finger pads back and forth along the axis at the level's
  speed, turning round in 0.15 s at the ends of the path;
- ``tap`` (vertical): four quick fingertip taps per trial down to the level's depth
  (``params: {taps: 4, posture: fingertips | palm | four-fingers}``);
- ``hold``: the whole hand resting on the forearm at the level's depth, with a 0.2 mm tremor;
- ``shake``: irregular whole-hand motion in contact: sums of sinusoids of 1.5 to 6 Hz in all
  three directions, different every seed;
- ``press`` (``params: {fingers: single | multi}``): the index fingertip, or the four finger
  pads, pressed to the level's depth and held for the trial (at least 3 s in the rigs);
- ``squeeze``: as hold, with the fingers wrapped further round the arm.

Every motion starts from the pose the hand was in, moves to a hover point 40 mm above its
start, descends, does its gesture, and lifts back to hover. A :class:`Toucher` scales speeds,
depths and tempo, so that the paper's first experiment (tap, stroke, hold/squeeze, shake by
different touchers) can be simulated.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from devices.sim.contact import measure_contact
from devices.sim.geometry import Arm, ArmSurface
from devices.sim.hand import Hand, HandPose

__all__ = ["GESTURES", "LEVELS", "POSTURES", "Motion", "Posture", "Toucher", "build_motion",
           "hover_pose"]

LEVELS: dict[str, dict[str, float]] = {
    "stroke_speed_mm_s": {"low": 30.0, "medium": 100.0, "high": 250.0},
    "depth_mm": {"low": 1.0, "medium": 3.0, "high": 6.0},
    "tap_speed_mm_s": {"low": 120.0, "medium": 220.0, "high": 350.0},
}
STROKE_DEPTH_MM = 1.5
HOVER_MM = 40.0
RATE_HZ = 1000.0  # motion arrays are sampled at 1 kHz and interpolated


@dataclass(frozen=True)
class Posture:
    """Orientation and finger flexion of the hand, and which part of it goes on the target.

    The mean of the ``anchor`` joints (hand frame, at this flexion) plus ``offset_mm`` is
    placed over the target point on the arm.
    """

    pitch_deg: float
    flexion: tuple[float, float, float, float, float]
    anchor: tuple[int, ...]
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 180.0  # fingers across the arm, towards -x

    def anchor_local(self, hand: Hand) -> np.ndarray:
        j = hand.joints_local(self.flexion)
        return j[list(self.anchor)].mean(0) + np.array(self.offset_mm) * hand.scale


POSTURES: dict[str, Posture] = {
    # fingers along the arm (towards the wrist), pads down: stroking
    "finger-pads": Posture(10.0, (0.3, 0.05, 0.05, 0.05, 0.05), (7, 11, 15, 19), yaw_deg=90.0),
    # three fingertips, fingers across the arm: tapping
    "fingertips": Posture(25.0, (0.5, 0.3, 0.3, 0.3, 0.3), (8, 12, 16)),
    # the flat hand along the arm, palm centred on it: holding, shaking
    "whole-hand": Posture(0.0, (0.3, 0.1, 0.1, 0.1, 0.1), (0, 9), (-20.0, 0.0, 0.0), 90.0),
    # as whole-hand, fingers and thumb curled further: squeezing
    "wrapped": Posture(0.0, (0.4, 0.2, 0.2, 0.2, 0.2), (0, 9), (-20.0, 0.0, 0.0), 90.0),
    # the palm, fingers straight: palm tapping
    "palm": Posture(0.0, (0.15, 0.03, 0.03, 0.03, 0.03), (0, 9), yaw_deg=90.0),
    # the index fingertip, the other fingers in a fist: single-finger pressing
    "index": Posture(40.0, (0.8, 0.05, 0.9, 0.9, 0.9), (8,)),
    # the four finger pads in a row along the arm: multiple-finger pressing and tapping
    "four-fingers": Posture(20.0, (0.6, 0.15, 0.15, 0.15, 0.15), (7, 11, 15, 19)),
}

GESTURES = ("stroke", "tap", "hold", "shake", "press", "squeeze")


@dataclass(frozen=True)
class Toucher:
    """A toucher's style: how fast, how deep, what tempo; 1.0 is the scripted level."""

    name: str = "trained"
    speed_scale: float = 1.0
    depth_scale: float = 1.0
    tempo_scale: float = 1.0
    tremor_mm: float = 0.2
    hand_scale: float = 1.0

    @staticmethod
    def seeded(index: int, seed: int = 0) -> Toucher:
        """The ``index``-th simulated toucher: styles drawn once from the seed."""
        rng = np.random.default_rng([seed, index])
        return Toucher(
            name=f"toucher-{index}",
            speed_scale=float(rng.lognormal(0.0, 0.3)),
            depth_scale=float(rng.lognormal(0.0, 0.25)),
            tempo_scale=float(rng.lognormal(0.0, 0.2)),
            tremor_mm=float(rng.uniform(0.1, 0.4)),
            hand_scale=float(rng.uniform(0.9, 1.1)),
        )


@dataclass
class Motion:
    """A hand trajectory sampled at 1 kHz, with what it was scripted to do.

    Attributes
    ----------
    t
        Sample times from the motion's start, s.
    position
        (n, 3) middle MCP positions in the arm frame, mm.
    rotation
        Hand orientations at the samples (scipy Rotation of length n).
    flexion
        (n, 5) finger flexion.
    scripted
        What the script asked for (``speed_mm_s``, ``depth_mm``, ``direction``, ...).
    contact_window
        (start, end) of the part where the gesture is performed, s.
    """

    t: np.ndarray
    position: np.ndarray
    rotation: Rotation
    flexion: np.ndarray
    scripted: dict[str, Any] = field(default_factory=dict)
    contact_window: tuple[float, float] = (0.0, 0.0)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def _index(self, t_s: float) -> tuple[int, float]:
        x = np.clip(t_s, 0.0, self.duration_s) * RATE_HZ
        i = min(int(x), len(self.t) - 2)
        return i, x - i

    def pose(self, t_s: float) -> HandPose:
        """The hand's pose ``t_s`` seconds into the motion (held after the end)."""
        i, f = self._index(t_s)
        pos = self.position[i] * (1 - f) + self.position[i + 1] * f
        rot = self.rotation[i] if f < 0.5 else self.rotation[i + 1]
        flex = self.flexion[i] * (1 - f) + self.flexion[i + 1] * f
        return HandPose(pos, rot.as_matrix(), tuple(float(v) for v in flex))  # type: ignore[arg-type]

    def velocity(self, t_s: float) -> np.ndarray:
        """Velocity of the middle MCP joint, mm/s, arm frame."""
        i, f = self._index(t_s)
        v = np.gradient(self.position[max(0, i - 1): i + 3], 1.0 / RATE_HZ, axis=0)
        k = 1 if i > 0 else 0
        return v[k] * (1 - f) + v[k + 1] * f


class _Placer:
    """Finds the MCP height that puts a posture at a given depth over an arm point."""

    def __init__(self, arm: Arm, hand: Hand, surface: ArmSurface) -> None:
        self.arm, self.hand, self.surface = arm, hand, surface
        self._cache: dict[tuple[Any, ...], float] = {}

    def pose(self, posture: Posture, x: float, y: float, z: float) -> HandPose:
        base = HandPose.palm_down(np.zeros(3), posture.yaw_deg, posture.pitch_deg, 0.0,
                                  posture.flexion)
        anchor = base.rotation @ posture.anchor_local(self.hand)
        return HandPose(np.array([x, y, z]) - anchor * np.array([1, 1, 0]), base.rotation,
                        posture.flexion)

    def penetration(self, posture: Posture, x: float, y: float, z: float) -> float:
        pose = self.pose(posture, x, y, z)
        c = measure_contact(self.surface, lambda p: self.hand.sdf(p, pose),
                            self.hand.bounds(pose))
        return c.depth_max_mm if c.contact else -min(c.clearance_mm, 50.0)

    def height(self, posture: Posture, x: float, y: float, depth_mm: float) -> float:
        """MCP height (mm) at which the hand's deepest penetration is ``depth_mm``."""
        key = (posture, round(x, 2), round(y, 2), round(depth_mm, 3))
        if key in self._cache:
            return self._cache[key]
        top = float(np.nan_to_num(self.arm.top_z(x, y), nan=0.0))
        pose0 = self.pose(posture, x, y, 0.0)
        lowest = float(self.hand.joints(pose0)[:, 2].min()) - 12.0 * self.hand.scale
        z = top - lowest + 2.0 * self.hand.scale - depth_mm
        for _ in range(30):
            pen = self.penetration(posture, x, y, z)
            if pen <= 0:  # not touching yet: the clearance says how far to go down
                z -= max(0.5, -pen)
                continue
            err = pen - depth_mm
            if abs(err) < 0.005:
                break
            z += err
        self._cache[key] = z
        return z


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


def hover_pose(arm: Arm, hand: Hand) -> HandPose:
    """Where the hand waits between trials: palm down, 60 mm over the middle of the arm."""
    top = float(arm.top_z(0.0, arm.length_mm / 2))
    return HandPose.palm_down(np.array([10.0, arm.length_mm / 2, top + 75.0]), 180.0, 0.0,
                              0.0, POSTURES["whole-hand"].flexion)


@dataclass(frozen=True)
class _Script:
    """What every gesture builder reads: the sample grid, the gesture window and the style."""

    t: np.ndarray
    g0: float  # start of the gesture window, s
    g1: float  # end of the gesture window, s
    y_mid: float  # middle of the arm along its length, mm
    lvl: str
    direction: str | None
    params: dict[str, Any]
    toucher: Toucher
    rng: np.random.Generator

    @property
    def n(self) -> int:
        return len(self.t)


@dataclass
class _Path:
    """A gesture's path over the arm: where (x, y, mm) and how deep (mm, > 0 into the arm)."""

    posture: Posture
    x: np.ndarray
    y: np.ndarray
    depth: np.ndarray
    scripted: dict[str, Any]


def _rest_path(s: _Script, posture: Posture) -> _Path:
    """A path over the middle of the arm with no depth yet: builders fill in what they move."""
    return _Path(posture, np.zeros(s.n), np.full(s.n, s.y_mid), np.zeros(s.n), {})


def _stroke(s: _Script) -> _Path:
    path = _rest_path(s, POSTURES[s.params.get("posture", "finger-pads")])
    speed = LEVELS["stroke_speed_mm_s"][s.lvl] * s.toucher.speed_scale
    speed = float(s.params.get("speed_mm_s", speed))
    along = s.direction or "longitudinal"
    if along not in {"longitudinal", "lateral"}:
        raise ValueError(f"stroke direction {s.direction!r}: longitudinal or lateral")
    half = 60.0 if along == "longitudinal" else 18.0
    turn = 0.15
    # smoothed square-wave velocity, integrated: back and forth over +-half
    period = 4 * half / speed + 2 * turn
    tg = np.clip(s.t - s.g0, 0, None)
    phase = (tg % period) / period
    vel = speed * np.tanh(np.sin(2 * np.pi * phase) * 12.0) / np.tanh(12.0)
    vel[(s.t < s.g0) | (s.t > s.g1)] = 0.0
    pos = np.cumsum(vel) / RATE_HZ
    pos -= (pos.max() + pos.min()) / 2 if pos.any() else 0.0
    if along == "longitudinal":
        path.y = s.y_mid + pos
    else:
        path.x = pos
    path.depth[:] = STROKE_DEPTH_MM * s.toucher.depth_scale
    path.scripted.update(speed_mm_s=speed, depth_mm=float(path.depth[0]), path_mm=2 * half)
    return path


def _tap(s: _Script) -> _Path:
    path = _rest_path(s, POSTURES[s.params.get("posture", "fingertips")])
    t = s.t
    d = LEVELS["depth_mm"][s.lvl] * s.toucher.depth_scale
    v = LEVELS["tap_speed_mm_s"][s.lvl] * s.toucher.speed_scale
    taps = int(s.params.get("taps", 4))
    travel = HOVER_MM / 2 + d
    t_tap = np.pi * travel / v  # raised-cosine tap: peak speed v
    gap = max(0.05, ((s.g1 - s.g0) - taps * t_tap) / max(taps, 1))
    path.depth[:] = -HOVER_MM / 2
    for k in range(taps):
        start = s.g0 + gap / 2 + k * (t_tap + gap) / s.toucher.tempo_scale
        m = (t >= start) & (t <= start + t_tap)
        path.depth[m] = -HOVER_MM / 2 + travel * (
            1 - np.cos(2 * np.pi * (t[m] - start) / t_tap)) / 2
    path.scripted.update(depth_mm=d, taps=taps, peak_speed_mm_s=v, tap_s=t_tap)
    return path


def _resting_hand(s: _Script, posture_name: str) -> _Path:
    """Hold and squeeze: the hand resting at the level's depth, with the toucher's tremor."""
    path = _rest_path(s, POSTURES[s.params.get("posture", posture_name)])
    d = LEVELS["depth_mm"][s.lvl] * s.toucher.depth_scale
    tremor = s.toucher.tremor_mm * np.sin(2 * np.pi * 8.3 * s.t + s.rng.uniform(0, 6.3))
    path.depth[:] = d + tremor
    path.scripted.update(depth_mm=d)
    return path


def _hold(s: _Script) -> _Path:
    return _resting_hand(s, "whole-hand")


def _squeeze(s: _Script) -> _Path:
    return _resting_hand(s, "wrapped")


def _press(s: _Script) -> _Path:
    fingers = s.params.get("fingers", "single")
    if fingers not in {"single", "multi"}:
        raise ValueError(f"press fingers {fingers!r}: single or multi")
    path = _rest_path(s, POSTURES["index" if fingers == "single" else "four-fingers"])
    t = s.t
    d = LEVELS["depth_mm"][s.lvl] * s.toucher.depth_scale
    ramp = np.clip((t - s.g0) / 0.4, 0, 1) * np.clip((s.g1 - t) / 0.4, 0, 1)
    path.depth[:] = d * _smoothstep(ramp) + s.toucher.tremor_mm * 0.5 * np.sin(
        2 * np.pi * 7.1 * t)
    path.scripted.update(depth_mm=d, fingers=fingers)
    return path


def _shake(s: _Script) -> _Path:
    path = _rest_path(s, POSTURES[s.params.get("posture", "whole-hand")])
    comps = []
    for axis_amp in (14.0, 16.0, 1.2):
        f = s.rng.uniform(1.5, 6.0, 3) * s.toucher.tempo_scale
        a = s.rng.uniform(0.3, 1.0, 3)
        ph = s.rng.uniform(0, 2 * np.pi, 3)
        sig = (a[:, None] * np.sin(2 * np.pi * f[:, None] * s.t + ph[:, None])).sum(0)
        comps.append(axis_amp * s.toucher.speed_scale * sig / a.sum())
    path.x, path.y = comps[0], s.y_mid + comps[1]
    path.depth[:] = 2.0 * s.toucher.depth_scale + comps[2]
    path.scripted.update(depth_mm=2.0 * s.toucher.depth_scale)
    return path


_BUILDERS: dict[str, Callable[[_Script], _Path]] = {
    "stroke": _stroke, "tap": _tap, "hold": _hold, "shake": _shake, "press": _press,
    "squeeze": _squeeze,
}
# gestures done in one place: the touch height is solved once, at the scripted depth
_IN_PLACE = frozenset({"tap", "hold", "squeeze", "press"})


def _touch_z(gesture: str, path: _Path, placer: Any) -> np.ndarray:
    """MCP heights (mm) of the path: touch heights on a coarse grid, interpolated.

    Exact at the scripted depth for the gestures done in place.
    """
    n = len(path.depth)
    if gesture in _IN_PLACE:
        d_ref = path.scripted["depth_mm"]
        z_ref = placer.height(path.posture, float(path.x[0]), float(path.y[0]), d_ref)
        return np.asarray(z_ref + d_ref - path.depth)
    key_idx = np.unique(np.linspace(0, n - 1, 40).astype(int))
    depth_k = [float(np.clip(path.depth[i], 0.2, 8.0)) for i in key_idx]
    zk = np.array([placer.height(path.posture, float(path.x[i]), float(path.y[i]), dk) + dk
                   for i, dk in zip(key_idx, depth_k, strict=True)])
    z_touch = np.interp(np.arange(n), key_idx, zk)
    return np.asarray(z_touch - path.depth)


def _approach(gesture: str, s: _Script, path: _Path, z: np.ndarray, transition: float,
              descend: float) -> np.ndarray:
    """Heights with the descent before and the lift after the gesture window, mm.

    Also holds ``path.x``/``path.y`` at their first and last window values outside it.
    """
    t, n = s.t, s.n
    duration_s = float(t[-1])
    win = (t >= s.g0) & (t <= s.g1)
    z_hover = z.copy()
    z_hover[:] = z[win].max() + HOVER_MM if win.any() else z.max() + HOVER_MM
    down = _smoothstep((t - transition) / descend)
    up = _smoothstep((duration_s - t) / descend)
    blend = np.minimum(down, up)
    if gesture == "tap":
        blend = np.minimum(_smoothstep((t - transition) / descend), 1.0)
    z = z_hover * (1 - blend) + z * blend
    x, y = path.x, path.y
    x[t < s.g0] = x[win][0] if win.any() else x[0]
    y[t < s.g0] = y[win][0] if win.any() else y[0]
    last = np.flatnonzero(win)[-1] if win.any() else n - 1
    x[t > s.g1] = x[last]
    y[t > s.g1] = y[last]
    return np.asarray(z)


def build_motion(
    gesture: str,
    *,
    arm: Arm,
    hand: Hand,
    surface: ArmSurface,
    duration_s: float,
    start: HandPose,
    level: str | None = None,
    direction: str | None = None,
    params: Mapping[str, Any] | None = None,
    toucher: Toucher | None = None,
    seed: int = 0,
    placer: Any = None,
) -> Motion:
    """Script one trial's hand motion.

    Parameters
    ----------
    gesture
        One of :data:`GESTURES`.
    duration_s
        Length of the trial, s (at least 1.5 s).
    start
        The pose the hand is in when the trial starts.
    level, direction, params
        From the rig's protocol block.
    toucher
        Style; the trained toucher of the validation experiments when None.
    seed
        Seed of the irregular parts (shake, tremor).
    placer
        A shared height solver (caches touch heights across trials).
    """
    placer = placer or _Placer(arm, hand, surface)
    lvl = level or "medium"
    if lvl not in LEVELS["depth_mm"] and gesture != "shake":
        raise ValueError(f"level {level!r} of gesture {gesture}: use low, medium or high")
    if gesture not in _BUILDERS:
        raise ValueError(f"unknown gesture {gesture!r}; known: {', '.join(GESTURES)}")
    duration_s = max(1.5, float(duration_s))
    n = round(duration_s * RATE_HZ) + 1
    t = np.arange(n) / RATE_HZ
    transition, descend = 0.4, 0.3
    script = _Script(t, transition + descend, duration_s - descend, arm.length_mm / 2, lvl,
                     direction, dict(params or {}), toucher or Toucher(),
                     np.random.default_rng(seed))
    path = _BUILDERS[gesture](script)
    scripted: dict[str, Any] = {"gesture": gesture, "level": level, "direction": direction,
                                **path.scripted}
    path.scripted = scripted
    z = _approach(gesture, script, path, _touch_z(gesture, path, placer), transition, descend)
    posture = path.posture
    pose_pos = np.stack([placer.pose(posture, float(xi), float(yi), float(zi)).position_mm
                         for xi, yi, zi in zip(path.x, path.y, z, strict=True)])
    target = placer.pose(posture, 0.0, 0.0, 0.0)
    # transition from the start pose to the first hover pose
    u = _smoothstep(t / transition)[:, None]
    pose_pos = start.position_mm * (1 - u) + pose_pos * u
    pose_pos[:, 2] += 30.0 * np.sin(np.pi * u[:, 0])  # an arc over the arm, not through it
    key_rots = Rotation.from_matrix(np.stack([start.rotation, target.rotation]))
    rot = Slerp([0.0, 1.0], key_rots)(u[:, 0])
    flex = np.array(start.flexion) * (1 - u) + np.array(posture.flexion) * u
    return Motion(t, pose_pos, rot, flex, scripted, (script.g0, script.g1))
