"""The ``truth`` device: records the virtual scene's ground truth into the session.

Streams (topics ``/<name>/...``, normally ``/truth/...``):

- ``hand``: the 21 joints (arm frame, mm), the middle MCP joint and its velocity (mm/s);
- ``contact``: contact flag, area (mm^2), indentation depth (max and mean, mm) and the MCP
  velocity in the arm axes (absolute, vertical, longitudinal, lateral; mm/s);
- ``touch``: one message per touch when it ends: start, end and duration, with boundaries
  refined to 1 ms by bisection between contact samples;
- ``scene``: the geometry (arm, hand scale, arm-to-camera transform), the scene clock's
  anchor (host monotonic ns at scene time 0, speed) and the trials as scripted;
- ``clock/<device>``: each emulator's true clock offset and drift and its delivery model.

Device time is scene time; host time is the exact host monotonic time of that scene time, so
``log_time`` of a truth message is when it was true.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from devices import timebase
from devices.base import Device, DeviceSettings, Sample, StreamSpec
from devices.errors import DeviceInitError
from devices.schemas import json_schema
from devices.sim.scene import Scene

log = logging.getLogger(__name__)

__all__ = ["Truth", "TruthSettings"]

_NUM = {"type": "number"}
_VEC = {"type": "array", "items": _NUM}

HAND = json_schema("touchrig.truth.Hand", {
    "joints_mm": {"type": "array", "items": _VEC, "description": "21 joints, arm frame"},
    "mcp_mm": _VEC, "mcp_velocity_mm_s": _VEC, "trial": {"type": "integer"}},
    title="Truth: hand joints in the arm frame")
CONTACT = json_schema("touchrig.truth.Contact", {
    "contact": {"type": "boolean"}, "area_mm2": _NUM, "depth_max_mm": _NUM,
    "depth_mean_mm": _NUM, "velocity_abs_mm_s": _NUM, "velocity_vertical_mm_s": _NUM,
    "velocity_longitudinal_mm_s": _NUM, "velocity_lateral_mm_s": _NUM,
    "trial": {"type": "integer"}}, title="Truth: contact attributes")
TOUCH = json_schema("touchrig.truth.Touch", {
    "touch": {"type": "integer"}, "trial": {"type": "integer"}, "start_s": _NUM,
    "end_s": _NUM, "duration_s": _NUM}, title="Truth: one touch (contiguous contact)")
SCENE = json_schema("touchrig.truth.Scene", {"scene": {"type": "object"},
                                             "trials": {"type": "array"}},
                    title="Truth: scene geometry, clock anchor and trials")
CLOCK = json_schema("touchrig.truth.Clock", {
    "offset_s": _NUM, "drift_ppm": _NUM, "registered": {"type": "boolean"}},
    title="Truth: an emulator's clock and delivery")


class TruthSettings(DeviceSettings):
    """Settings of the truth device."""

    #: Rate of ``hand``, Hz.
    hand_rate_hz: float = Field(100.0, gt=0, le=1000)
    #: Rate of ``contact``, Hz (each sample evaluates the dense geometry).
    contact_rate_hz: float = Field(30.0, gt=0, le=500)
    #: Period of ``scene`` and ``clock/*``, s.
    clock_interval_s: float = Field(1.0, gt=0, le=60)


class Truth(Device):
    """Ground truth of the virtual scene (simulated rigs only)."""

    plugin: ClassVar[str] = "truth"
    Settings: ClassVar[type[DeviceSettings]] = TruthSettings
    default_url: ClassVar[str | None] = "sim://truth"
    needs_transport: ClassVar[bool] = False
    settings: TruthSettings

    def _describe(self) -> list[StreamSpec]:
        s = self.settings
        specs = [
            StreamSpec("hand", HAND, s.hand_rate_hz, {"joints_mm": "mm", "mcp_mm": "mm",
                                                      "mcp_velocity_mm_s": "mm/s"}, "arm"),
            StreamSpec("contact", CONTACT, s.contact_rate_hz,
                       {"area_mm2": "mm^2", "depth_max_mm": "mm", "depth_mean_mm": "mm",
                        "velocity_abs_mm_s": "mm/s"}, "arm"),
            StreamSpec("touch", TOUCH, None, {"duration_s": "s"}, "arm"),
            StreamSpec("scene", SCENE, None, {}, "arm"),
        ]
        for dev in self._sim_devices():
            specs.append(StreamSpec(f"clock/{dev}", CLOCK, None,
                                    {"offset_s": "s", "drift_ppm": "ppm"}))
        return specs

    def _sim_devices(self) -> list[str]:
        if not isinstance(self.sim, Scene):
            return []
        return [d for d in self.sim.devices if d != self.name]

    def _open(self) -> None:
        if not isinstance(self.sim, Scene):
            raise DeviceInitError(self.name, "the truth device needs a virtual scene",
                                  setting="scene",
                                  fix="Add a scene: section to the rig (scene: {seed: 1})")
        self._seq: dict[str, int] = {}
        self._touch = 0
        self._in_contact = False
        self._touch_start = 0.0
        self._last_contact_t = 0.0

    def _start(self) -> None:
        now = self.sim.now()
        s = self.settings
        self._next = {"hand": now, "contact": now, "meta": now}
        self._periods = {"hand": 1 / s.hand_rate_hz, "contact": 1 / s.contact_rate_hz,
                         "meta": s.clock_interval_s}

    def _sample(self, stream: str, t: float, payload: Any) -> Sample:
        seq = self._seq.get(stream, 0)
        self._seq[stream] = seq + 1
        return Sample(stream, seq, round(t * 1e9), self.sim.clock.to_monotonic_ns(t), payload)

    def _contact_at(self, t: float) -> bool:
        return bool(self.sim.contact(t).contact)

    def _refine(self, t_a: float, t_b: float, state_b: bool) -> float:
        """Time (s) in [t_a, t_b] where contact changes to ``state_b``, to 1 ms."""
        while t_b - t_a > 1e-3:
            m = (t_a + t_b) / 2
            if self._contact_at(m) == state_b:
                t_b = m
            else:
                t_a = m
        return t_b

    def _read_internal(self, timeout_s: float) -> Sequence[Sample]:
        sim = self.sim
        now = sim.now()
        due = min(self._next.values())
        if due > now:
            wait = min(timeout_s, (due - now) / sim.clock.speed)
            timebase.sleep(max(0.0, wait))
            return ()
        out: list[Sample] = []
        while self._next["hand"] <= now:
            t = self._next["hand"]
            self._next["hand"] += self._periods["hand"]
            j = sim.joints(t)
            v = sim.mcp_velocity(t)
            out.append(self._sample("hand", t, {
                "joints_mm": np.round(j, 3), "mcp_mm": np.round(j[9], 3),
                "mcp_velocity_mm_s": np.round(v, 3), "trial": sim.trial_at(t)}))
        while self._next["contact"] <= now:
            t = self._next["contact"]
            self._next["contact"] += self._periods["contact"]
            c = sim.contact(t)
            v = sim.mcp_velocity(t)
            out.append(self._sample("contact", t, {
                "contact": c.contact, "area_mm2": round(c.area_mm2, 3),
                "depth_max_mm": round(c.depth_max_mm, 4),
                "depth_mean_mm": round(c.depth_mean_mm, 4),
                "velocity_abs_mm_s": round(float(np.linalg.norm(v)), 3),
                "velocity_vertical_mm_s": round(float(v[2]), 3),
                "velocity_longitudinal_mm_s": round(float(v[1]), 3),
                "velocity_lateral_mm_s": round(float(v[0]), 3),
                "trial": sim.trial_at(t)}))
            if c.contact != self._in_contact:
                edge = self._refine(self._last_contact_t, t, c.contact)
                if c.contact:
                    self._touch_start = edge
                else:
                    out.append(self._sample("touch", edge, {
                        "touch": self._touch, "trial": sim.trial_at(self._touch_start),
                        "start_s": round(self._touch_start, 4), "end_s": round(edge, 4),
                        "duration_s": round(edge - self._touch_start, 4)}))
                    self._touch += 1
                self._in_contact = c.contact
            self._last_contact_t = t
        while self._next["meta"] <= now:
            t = self._next["meta"]
            self._next["meta"] += self._periods["meta"]
            out.append(self._sample("scene", t, {
                "scene": json.loads(json.dumps(sim.describe())),
                "trials": list(sim.trials)}))
            for dev in self._sim_devices():
                info = sim.clocks.get(dev)
                out.append(self._sample(f"clock/{dev}", t, {
                    "offset_s": info["offset_s"] if info else 0.0,
                    "drift_ppm": info["drift_ppm"] if info else 0.0,
                    "registered": info is not None,
                    **({k: v for k, v in info.items() if k not in {"offset_s", "drift_ppm"}}
                       if info else {})}))
        out.sort(key=lambda s: s.device_time_ns)
        return out
