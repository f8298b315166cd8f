"""Time in the virtual scene: one true time base, and each instrument's view of it.

The scene runs on true time ``t`` (seconds since the scene started, ``speed`` scene seconds
per wall second). Each emulator samples the scene on its own :class:`DeviceClock`, an offset
plus a rate error in ppm, and delivers samples through a :class:`Delivery` model: a minimum
latency, USB-serial-like bursts (a sample waits for the next burst, 1 to 16 ms apart) and
occasional drops. All of it is seeded.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from devices import timebase

__all__ = ["Delivery", "DeviceClock", "SceneClock", "device_seed"]


def device_seed(seed: int, device: str) -> int:
    """A per-device seed derived from the scene's seed and the device's name."""
    return (seed * 1_000_003 + zlib.crc32(device.encode())) & 0xFFFFFFFF


@dataclass
class SceneClock:
    """True time of the scene against the host's monotonic clock.

    Attributes
    ----------
    t0_monotonic_ns
        Host monotonic time at scene time 0.
    speed
        Scene seconds per wall-clock second (1: real time; >1: faster, for tests).
    """

    speed: float = 1.0
    t0_monotonic_ns: int = field(default_factory=timebase.now_ns)

    def now(self) -> float:
        """Scene time now, s."""
        return (timebase.now_ns() - self.t0_monotonic_ns) / 1e9 * self.speed

    def to_monotonic_ns(self, t_s: float) -> int:
        """Host monotonic ns at scene time ``t_s``."""
        return self.t0_monotonic_ns + round(t_s / self.speed * 1e9)

    def sleep_until(self, t_s: float) -> None:
        """Sleep until scene time ``t_s``."""
        left = (self.to_monotonic_ns(t_s) - timebase.now_ns()) / 1e9
        if left > 0:
            timebase.sleep(left)


@dataclass(frozen=True)
class DeviceClock:
    """An instrument's own clock: ``device = offset_s + (1 + drift_ppm * 1e-6) * t``.

    Attributes
    ----------
    offset_s
        Device clock reading at scene time 0, s.
    drift_ppm
        Rate error of the oscillator, parts per million (positive: runs fast).
    """

    offset_s: float = 0.0
    drift_ppm: float = 0.0

    def device_time(self, t_s: np.ndarray | float) -> np.ndarray:
        """Device clock reading (s) at scene time ``t_s``."""
        return self.offset_s + (1.0 + self.drift_ppm * 1e-6) * np.asarray(t_s, dtype=float)

    def scene_time(self, device_s: np.ndarray | float) -> np.ndarray:
        """Scene time (s) at which the device clock reads ``device_s``."""
        return (np.asarray(device_s, dtype=float) - self.offset_s) / (
            1.0 + self.drift_ppm * 1e-6)

    @staticmethod
    def seeded(seed: int, *, max_offset_s: float = 100.0, max_drift_ppm: float = 50.0) \
            -> DeviceClock:
        """A plausible random clock."""
        rng = np.random.default_rng(seed)
        return DeviceClock(float(rng.uniform(0, max_offset_s)),
                           float(rng.uniform(-max_drift_ppm, max_drift_ppm)))


@dataclass
class Delivery:
    """How samples reach the host: latency, bursts, drops.

    Parameters
    ----------
    latency_ms
        Minimum transport latency.
    burst_ms
        (low, high): bursts are spaced uniformly in this range (USB-serial adapters: 1 to 16).
        (0, 0) delivers each sample as soon as its latency has passed.
    drop_prob
        Probability that a sample is lost.
    seed
        Seed of the burst spacing and the drops.
    """

    latency_ms: float = 0.5
    burst_ms: tuple[float, float] = (1.0, 16.0)
    drop_prob: float = 0.0
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False)
    _next_burst: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    def dropped(self) -> bool:
        """Whether the next sample is lost."""
        return bool(self.drop_prob) and bool(self._rng.random() < self.drop_prob)

    def release_time(self, t_s: float) -> float:
        """Scene time at which a sample taken at ``t_s`` is delivered (burst boundary)."""
        ready = t_s + self.latency_ms / 1000.0
        lo, hi = self.burst_ms
        if hi <= 0:
            return ready
        while self._next_burst < ready:
            self._next_burst += float(self._rng.uniform(lo, hi)) / 1000.0
        return self._next_burst

    def describe(self) -> dict[str, float]:
        """Parameters for the truth stream."""
        return {"latency_ms": self.latency_ms, "burst_min_ms": self.burst_ms[0],
                "burst_max_ms": self.burst_ms[1], "drop_prob": self.drop_prob}
