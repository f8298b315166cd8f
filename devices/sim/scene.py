"""The virtual touch scene: one physical truth for every emulator.

A :class:`Scene` holds the forearm, the toucher's hand and the gesture timeline, on one true
time base (:class:`~devices.sim.clocks.SceneClock`). It is a
:class:`~devices.cues.TrialListener`: the session tells it when a trial starts and stops
(:meth:`Scene.begin_trial`, :meth:`Scene.end_trial`); the virtual toucher performs that
trial's gesture. Emulators ask it what their instrument would sense at scene time ``t``.

Scene API for emulators (all positions in mm, arm frame unless named otherwise):

- :meth:`Scene.pose`, :meth:`Scene.joints`, :meth:`Scene.mcp_velocity`: the hand;
- :meth:`Scene.contact`: the truth contact attributes (:mod:`devices.sim.contact`);
- :meth:`Scene.em_sensor`: position and orientation of an EM sensor taped on the back of the
  hand near the middle MCP joint;
- :meth:`Scene.laser_distance`: distance along a beam to the first surface (hand, arm or the
  cushion below);
- :meth:`Scene.indentation_at`: how far the hand is below given arm-surface points (pressure
  mats: pressure = stiffness x indentation);
- :meth:`Scene.hand_sdf`: the hand's signed distance at ``t``, for ray casting a depth image;
  :attr:`Scene.placement` puts the arm frame in the camera frame;
- :meth:`Scene.register_clock`: an emulator declares its clock and delivery, which the truth
  device records on ``/truth/clock/<device>``.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from devices.cues import TrialSpec
from devices.sim.clocks import Delivery, DeviceClock, SceneClock, device_seed
from devices.sim.contact import ContactState, measure_contact
from devices.sim.geometry import Arm, Placement
from devices.sim.gestures import Motion, Toucher, _Placer, build_motion, hover_pose
from devices.sim.hand import MIDDLE_MCP, Hand, HandPose

log = logging.getLogger(__name__)

__all__ = ["Scene", "TrialSpec"]

_RETURN_S = 0.4


class _Return:
    """Lift from wherever the hand was back to the rest pose."""

    def __init__(self, start: HandPose, rest: HandPose) -> None:
        self.start, self.rest = start, rest
        self.duration_s = _RETURN_S
        self.scripted: dict[str, Any] = {"gesture": "rest"}
        self.contact_window = (0.0, 0.0)

    def pose(self, t: float) -> HandPose:
        u = float(np.clip(t / _RETURN_S, 0.0, 1.0))
        u = u * u * (3 - 2 * u)
        pos = self.start.position_mm * (1 - u) + self.rest.position_mm * u
        pos = pos + np.array([0.0, 0.0, 25.0 * np.sin(np.pi * u)])
        flex = tuple(a * (1 - u) + b * u for a, b in zip(self.start.flexion, self.rest.flexion,
                                                         strict=True))
        rot = self.start.rotation if u < 0.5 else self.rest.rotation
        return HandPose(pos, rot, flex)  # type: ignore[arg-type]

    def velocity(self, t: float) -> np.ndarray:
        h = 1e-3
        return (self.pose(t + h).position_mm - self.pose(t - h).position_mm) / (2 * h)


class Scene:
    """The shared virtual scene.

    Parameters
    ----------
    seed
        Seed of every random choice (gestures, clocks, noise).
    speed
        Scene seconds per wall second (>1 runs faster than real time, for tests).
    arm, hand, placement
        Geometry; defaults are an adult forearm and hand under the camera.
    spacing_mm
        Spacing of the dense arm-surface samples of the contact truth.
    toucher
        Index of a simulated toucher style (None: the trained toucher of the validations).
    devices
        Names of the rig's simulated devices (their clocks appear on the truth streams).
    """

    def __init__(self, *, seed: int = 0, speed: float = 1.0, arm: Arm | None = None,
                 hand: Hand | None = None, placement: Placement | None = None,
                 spacing_mm: float = 1.25, toucher: int | None = None,
                 devices: Iterable[str] = ()) -> None:
        self.seed = seed
        self.clock = SceneClock(speed)
        self.arm = arm or Arm()
        self.toucher = Toucher() if toucher is None else Toucher.seeded(toucher, seed)
        self.hand = hand or Hand(scale=self.toucher.hand_scale)
        self.placement = placement or Placement()
        self.surface = self.arm.surface(spacing_mm)
        self.rest = hover_pose(self.arm, self.hand)
        self.devices = list(devices)
        self._placer = _Placer(self.arm, self.hand, self.surface)
        self._lock = threading.RLock()
        self._segments: list[tuple[float, Any, int]] = []  # (start t, motion, trial index)
        self._prepared: dict[int, Motion] = {}
        self._pending: set[int] = set()  # trials the preparer has still to script
        self._ready = threading.Condition(self._lock)
        self._prepare_thread: threading.Thread | None = None
        self.clocks: dict[str, dict[str, Any]] = {}
        self.trials: list[dict[str, Any]] = []
        self._dorsal_cache: dict[tuple[float, ...], np.ndarray] = {}

    @classmethod
    def from_config(cls, config: Mapping[str, Any], devices: Iterable[str] = ()) -> Scene:
        """Build from a rig's ``scene`` section (``seed``, ``speed``, ``toucher``...)."""
        kw = {k: v for k, v in config.items() if k in {"seed", "speed", "toucher",
                                                        "spacing_mm"}}
        return cls(**kw, devices=devices)

    # -- time and trials -----------------------------------------------------------------

    def now(self) -> float:
        """Scene time now, s."""
        return self.clock.now()

    def _build(self, spec: TrialSpec) -> Motion:
        return build_motion(
            spec.gesture, arm=self.arm, hand=self.hand, surface=self.surface,
            duration_s=spec.duration_s, start=self.rest, level=spec.level,
            direction=spec.direction, params=spec.params, toucher=self.toucher,
            seed=device_seed(self.seed, f"trial-{spec.index}"), placer=self._placer)

    @property
    def speed(self) -> float:
        """Scene seconds per second of the time base (the session scales trials by it)."""
        return float(self.clock.speed)

    def prepare(self, specs: Iterable[TrialSpec]) -> None:
        """Script the trials ahead, on a background thread (a trial waits for its script)."""
        todo = list(specs)
        with self._lock:
            self._pending.update(s.index for s in todo)

        def work() -> None:
            for spec in todo:
                try:
                    motion = self._build(spec)
                except Exception:
                    log.exception("scene: trial %d (%s) cannot be scripted", spec.index,
                                  spec.gesture)
                    motion = None
                with self._ready:
                    if motion is not None:
                        self._prepared.setdefault(spec.index, motion)
                    self._pending.discard(spec.index)
                    self._ready.notify_all()

        # computes only (never waits on the time base): it takes no part in a virtual clock
        self._prepare_thread = threading.Thread(target=work, name="scene-prepare",
                                                daemon=True)
        self._prepare_thread.start()

    def begin_trial(self, spec: TrialSpec, at: float | None = None) -> Motion:
        """Start performing ``spec`` at scene time ``at`` (now by default)."""
        with self._ready:
            # the preparer is scripting this trial: wait for it rather than script it twice
            self._ready.wait_for(lambda: spec.index not in self._pending, timeout=60.0)
            motion = self._prepared.pop(spec.index, None)
        if motion is None:
            motion = self._build(spec)
        t0 = self.now() if at is None else at
        with self._lock:
            self._segments.append((t0, motion, spec.index))
            self.trials.append({"index": spec.index, "start_s": t0, **motion.scripted})
        return motion

    def end_trial(self, at: float | None = None) -> None:
        """Stop the current gesture and return the hand to rest."""
        t = self.now() if at is None else at
        with self._lock:
            current = self.pose(t)
            self._segments.append((t, _Return(current, self.rest), -1))
            if self.trials:
                self.trials[-1]["end_s"] = t

    def _segment(self, t: float) -> tuple[float, Any, int] | None:
        with self._lock:
            for seg in reversed(self._segments):
                if seg[0] <= t:
                    return seg
        return None

    def trial_at(self, t: float) -> int:
        """Index of the trial being performed at ``t`` (-1 between trials)."""
        seg = self._segment(t)
        if seg is None or seg[2] < 0 or t > seg[0] + seg[1].duration_s:
            return -1
        return seg[2]

    # -- the hand ------------------------------------------------------------------------

    def pose(self, t: float) -> HandPose:
        """The hand's pose at scene time ``t``."""
        seg = self._segment(t)
        if seg is None:
            return self.rest
        t0, motion, _ = seg
        return motion.pose(t - t0)

    def joints(self, t: float) -> np.ndarray:
        """(21, 3) hand joints at ``t``, arm frame, mm."""
        return self.hand.joints(self.pose(t))

    def mcp_velocity(self, t: float) -> np.ndarray:
        """Velocity (mm/s, arm frame) of the middle MCP joint at ``t``."""
        seg = self._segment(t)
        if seg is None:
            return np.zeros(3)
        t0, motion, _ = seg
        return np.asarray(motion.velocity(t - t0))

    def hand_sdf(self, t: float) -> Callable[[np.ndarray], np.ndarray]:
        """The hand's signed distance (mm) at ``t``, as a function of arm-frame points."""
        pose = self.pose(t)
        return lambda p: self.hand.sdf(p, pose)

    def contact(self, t: float) -> ContactState:
        """Truth contact attributes at ``t``."""
        pose = self.pose(t)
        return measure_contact(self.surface, lambda p: self.hand.sdf(p, pose),
                               self.hand.bounds(pose))

    # -- instruments ---------------------------------------------------------------------

    def em_sensor(self, t: float, offset_mm: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
        """Position (mm) and orientation (quaternion x, y, z, w; hand frame to arm frame) of
        an EM sensor ``offset_mm`` above the back of the hand over the middle MCP joint."""
        pose = self.pose(t)
        key = (*(round(f, 3) for f in pose.flexion), offset_mm)
        local = self._dorsal_cache.get(key)
        if local is None:
            at_origin = HandPose(np.zeros(3), np.eye(3), pose.flexion)
            local = self.hand.dorsal_point(at_origin, offset_mm)
            self._dorsal_cache[key] = local
        position = pose.rotation @ local + pose.position_mm
        return position, _quaternion_xyzw(pose.rotation)

    def laser_distance(self, t: float, origin_mm: np.ndarray,
                       direction: np.ndarray | None = None, max_mm: float = 1000.0) -> float:
        """Distance (mm) from ``origin_mm`` along ``direction`` to the first surface: the
        hand, the forearm or the cushion plane under it; ``inf`` when nothing is hit."""
        o = np.asarray(origin_mm, dtype=float)
        d = np.asarray((0.0, 0.0, -1.0) if direction is None else direction, dtype=float)
        d = d / np.linalg.norm(d)
        hits = [self._ray_arm(o, d), self._ray_plane(o, d)]
        pose = self.pose(t)
        lo, hi = self.hand.bounds(pose, margin_mm=2.0)
        best: float = min(hits)
        s_box = _ray_box(o, d, lo, hi)
        if s_box is not None and s_box < min(best, max_mm):
            # sphere tracing with a floor on the step (a grazing ray would otherwise crawl),
            # then bisection of the crossing: exact to 1 um, at most ~60 evaluations
            s = s_box
            prev = s
            for _ in range(48):
                if s > min(best, max_mm):
                    break
                dist = self.hand.sdf_point(o + s * d, pose)
                if dist < 0.0:
                    a, b = prev, s
                    for _ in range(9):  # 0.3 mm / 2^9: better than 1 um
                        m = (a + b) / 2
                        if self.hand.sdf_point(o + m * d, pose) < 0:
                            b = m
                        else:
                            a = m
                    best = min(best, float(b))
                    break
                if dist < 1e-3:
                    best = min(best, float(s))
                    break
                prev = s
                s += max(dist, 0.3)
                p = o + s * d
                if np.any(p < lo) or np.any(p > hi):
                    break  # left the hand's box
        return best if best <= max_mm else float("inf")

    def _ray_arm(self, o: np.ndarray, d: np.ndarray) -> float:
        """Ray against the upper arm surface (sampled finely along the ray)."""
        if abs(d[0]) < 1e-12 and abs(d[1]) < 1e-12:  # a vertical beam: analytic
            z = float(np.nan_to_num(self.arm.top_z(o[0], o[1]), nan=np.inf))
            if not np.isfinite(z):
                return float("inf")
            s_hit = (z - o[2]) / d[2]
            return float(s_hit) if s_hit >= 0 else 0.0
        steps = np.linspace(0, 1000, 4001)
        p = o + steps[:, None] * d
        zs = self.arm.top_z(p[:, 0], p[:, 1])
        below = np.flatnonzero(np.nan_to_num(p[:, 2] - zs, nan=1.0) <= 0)
        if not len(below):
            return float("inf")
        i = below[0]
        if i == 0:
            return 0.0
        # refine between samples i-1 and i
        a, b = float(steps[i - 1]), float(steps[i])
        for _ in range(30):
            m = (a + b) / 2
            q = o + m * d
            gap = q[2] - float(np.nan_to_num(self.arm.top_z(q[0], q[1]), nan=-1e9))
            a, b = (m, b) if gap > 0 else (a, m)
        return float(b)

    def _ray_plane(self, o: np.ndarray, d: np.ndarray) -> float:
        z0 = self.arm.bottom_z_mm
        if abs(d[2]) < 1e-9:
            return float("inf")
        s = (z0 - o[2]) / d[2]
        return float(s) if s >= 0 else float("inf")

    def indentation_at(self, t: float, points_mm: np.ndarray) -> np.ndarray:
        """How far (mm, >= 0) the hand is below each given surface point at ``t``."""
        pose = self.pose(t)
        return np.maximum(0.0, -self.hand.sdf(np.asarray(points_mm), pose))

    # -- clocks --------------------------------------------------------------------------

    def register_clock(self, device: str, clock: DeviceClock, delivery: Delivery | None = None,
                       **extra: Any) -> None:
        """An emulator declares its clock (and delivery) for the truth streams."""
        with self._lock:
            self.clocks[device] = {"offset_s": clock.offset_s, "drift_ppm": clock.drift_ppm,
                                   **(delivery.describe() if delivery else {}), **extra}

    def default_clock(self, device: str) -> DeviceClock:
        """A seeded clock for a device whose URL gives none."""
        return DeviceClock.seeded(device_seed(self.seed, device))

    def describe(self) -> dict[str, Any]:
        """Geometry and settings for the truth streams."""
        return {
            "seed": self.seed, "speed": self.clock.speed,
            "t0_monotonic_ns": self.clock.t0_monotonic_ns,
            "arm": self.arm.describe(), "hand_scale": self.hand.scale,
            "toucher": self.toucher.name,
            "arm_to_camera": self.placement.matrix().tolist(),
            "cushion_z_mm": self.arm.bottom_z_mm,
            "surface_spacing_mm": self.surface.spacing_mm,
            "middle_mcp_joint": MIDDLE_MCP,
        }


def _ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float | None:
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2))
    tmax = np.nanmin(np.maximum(t1, t2))
    if tmax < max(tmin, 0):
        return None
    return float(max(tmin, 0.0))


def _quaternion_xyzw(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w, w >= 0) of a rotation matrix (Shepperd's method); plain
    numpy, several times faster than scipy's Rotation for one matrix."""
    m = r
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s,
                      (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s,
                      (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s,
                      (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s,
                      (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q
