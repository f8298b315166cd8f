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

from collections.abc import Mapping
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
    params = dict(params or {})
    toucher = toucher or Toucher()
    rng = np.random.default_rng(seed)
    placer = placer or _Placer(arm, hand, surface)
    lvl = level or "medium"
    if lvl not in LEVELS["depth_mm"] and gesture != "shake":
        raise ValueError(f"level {level!r} of gesture {gesture}: use low, medium or high")
    duration_s = max(1.5, float(duration_s))
    n = round(duration_s * RATE_HZ) + 1
    t = np.arange(n) / RATE_HZ
    transition, descend = 0.4, 0.3
    g0, g1 = transition + descend, duration_s - descend  # gesture window
    y_mid = arm.length_mm / 2
    scripted: dict[str, Any] = {"gesture": gesture, "level": level, "direction": direction}

    x = np.zeros(n)
    y = np.full(n, y_mid)
    depth = np.zeros(n)  # scripted depth (mm, > 0 into the arm) during the gesture
    if gesture == "stroke":
        posture = POSTURES[params.get("posture", "finger-pads")]
        speed = LEVELS["stroke_speed_mm_s"][lvl] * toucher.speed_scale
        speed = float(params.get("speed_mm_s", speed))
        along = direction or "longitudinal"
        if along not in {"longitudinal", "lateral"}:
            raise ValueError(f"stroke direction {direction!r}: longitudinal or lateral")
        half = 60.0 if along == "longitudinal" else 18.0
        turn = 0.15
        # smoothed square-wave velocity, integrated: back and forth over +-half
        period = 4 * half / speed + 2 * turn
        tg = np.clip(t - g0, 0, None)
        phase = (tg % period) / period
        vel = speed * np.tanh(np.sin(2 * np.pi * phase) * 12.0) / np.tanh(12.0)
        vel[(t < g0) | (t > g1)] = 0.0
        pos = np.cumsum(vel) / RATE_HZ
        pos -= (pos.max() + pos.min()) / 2 if pos.any() else 0.0
        if along == "longitudinal":
            y = y_mid + pos
        else:
            x = pos
        depth[:] = STROKE_DEPTH_MM * toucher.depth_scale
        scripted.update(speed_mm_s=speed, depth_mm=float(depth[0]), path_mm=2 * half)
    elif gesture == "tap":
        posture = POSTURES[params.get("posture", "fingertips")]
        d = LEVELS["depth_mm"][lvl] * toucher.depth_scale
        v = LEVELS["tap_speed_mm_s"][lvl] * toucher.speed_scale
        taps = int(params.get("taps", 4))
        travel = HOVER_MM / 2 + d
        t_tap = np.pi * travel / v  # raised-cosine tap: peak speed v
        gap = max(0.05, ((g1 - g0) - taps * t_tap) / max(taps, 1))
        depth[:] = -HOVER_MM / 2
        for k in range(taps):
            s = g0 + gap / 2 + k * (t_tap + gap) / toucher.tempo_scale
            m = (t >= s) & (t <= s + t_tap)
            depth[m] = -HOVER_MM / 2 + travel * (1 - np.cos(2 * np.pi * (t[m] - s) / t_tap)) / 2
        scripted.update(depth_mm=d, taps=taps, peak_speed_mm_s=v, tap_s=t_tap)
    elif gesture in {"hold", "squeeze"}:
        posture = POSTURES[params.get("posture", "whole-hand" if gesture == "hold"
                                      else "wrapped")]
        d = LEVELS["depth_mm"][lvl] * toucher.depth_scale
        tremor = toucher.tremor_mm * np.sin(2 * np.pi * 8.3 * t + rng.uniform(0, 6.3))
        depth[:] = d + tremor
        scripted.update(depth_mm=d)
    elif gesture == "press":
        fingers = params.get("fingers", "single")
        if fingers not in {"single", "multi"}:
            raise ValueError(f"press fingers {fingers!r}: single or multi")
        posture = POSTURES["index" if fingers == "single" else "four-fingers"]
        d = LEVELS["depth_mm"][lvl] * toucher.depth_scale
        ramp = np.clip((t - g0) / 0.4, 0, 1) * np.clip((g1 - t) / 0.4, 0, 1)
        depth[:] = d * _smoothstep(ramp) + toucher.tremor_mm * 0.5 * np.sin(
            2 * np.pi * 7.1 * t)
        scripted.update(depth_mm=d, fingers=fingers)
    elif gesture == "shake":
        posture = POSTURES[params.get("posture", "whole-hand")]
        comps = []
        for axis_amp in (14.0, 16.0, 1.2):
            f = rng.uniform(1.5, 6.0, 3) * toucher.tempo_scale
            a = rng.uniform(0.3, 1.0, 3)
            ph = rng.uniform(0, 2 * np.pi, 3)
            sig = (a[:, None] * np.sin(2 * np.pi * f[:, None] * t + ph[:, None])).sum(0)
            comps.append(axis_amp * toucher.speed_scale * sig / a.sum())
        x, y = comps[0], y_mid + comps[1]
        depth[:] = 2.0 * toucher.depth_scale + comps[2]
        scripted.update(depth_mm=2.0 * toucher.depth_scale)
    else:
        raise ValueError(f"unknown gesture {gesture!r}; known: {', '.join(GESTURES)}")

    # heights: touch height on a coarse path grid, interpolated; exact at the scripted depth
    z = np.empty(n)
    win = (t >= g0) & (t <= g1)
    key_idx = np.unique(np.linspace(0, n - 1, 40).astype(int))
    if gesture in {"tap", "hold", "squeeze", "press"}:
        d_ref = scripted["depth_mm"]
        z_ref = placer.height(posture, float(x[0]), float(y[0]), d_ref)
        z[:] = z_ref + d_ref - depth
    else:
        zk = np.array([placer.height(posture, float(x[i]), float(y[i]),
                                     float(np.clip(depth[i], 0.2, 8.0)))
                       + float(np.clip(depth[i], 0.2, 8.0)) for i in key_idx])
        z_touch = np.interp(np.arange(n), key_idx, zk)
        z[:] = z_touch - depth
    # approach and lift around the gesture window
    z_hover = z.copy()
    z_hover[:] = z[win].max() + HOVER_MM if win.any() else z.max() + HOVER_MM
    down = _smoothstep((t - transition) / descend)
    up = _smoothstep((duration_s - t) / descend)
    blend = np.minimum(down, up)
    if gesture == "tap":
        blend = np.minimum(_smoothstep((t - transition) / descend), 1.0)
    z = z_hover * (1 - blend) + z * blend
    x[t < g0] = x[win][0] if win.any() else x[0]
    y[t < g0] = y[win][0] if win.any() else y[0]
    last = np.flatnonzero(win)[-1] if win.any() else n - 1
    x[t > g1] = x[last]
    y[t > g1] = y[last]
    pose_pos = np.stack([placer.pose(posture, float(xi), float(yi), float(zi)).position_mm
                         for xi, yi, zi in zip(x, y, z, strict=True)])
    target = placer.pose(posture, 0.0, 0.0, 0.0)
    # transition from the start pose to the first hover pose
    u = _smoothstep(t / transition)[:, None]
    pose_pos = start.position_mm * (1 - u) + pose_pos * u
    pose_pos[:, 2] += 30.0 * np.sin(np.pi * u[:, 0])  # an arc over the arm, not through it
    key_rots = Rotation.from_matrix(np.stack([start.rotation, target.rotation]))
    rot = Slerp([0.0, 1.0], key_rots)(u[:, 0])
    flex = np.array(start.flexion) * (1 - u) + np.array(posture.flexion) * u
    return Motion(t, pose_pos, rot, flex, scripted, (g0, g1))
