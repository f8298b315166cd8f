"""Per-trial summaries of a simulated session's truth streams (``/truth/...``).

Used by ``touchrig demo`` to show what the virtual toucher did, and by tests to check the
truth against what each trial scripted.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from processing.load import read_messages, scan

__all__ = ["TrialTruth", "summarise_truth"]


@dataclass(frozen=True)
class TrialTruth:
    """Truth of one trial, over its contact samples.

    Velocities are means of absolute values in mm/s, area the mean over contact in mm^2,
    depth the largest and the mean of the per-sample maximum depth in mm.
    """

    trial: int
    label: str
    gesture: str
    level: str
    contact_fraction: float
    v_abs_mm_s: float
    v_longitudinal_mm_s: float
    v_lateral_mm_s: float
    v_vertical_mm_s: float
    area_mm2: float
    depth_max_mm: float
    depth_mm: float
    touches: int
    touch_s: float

    def as_row(self) -> list[str]:
        return [str(self.trial), self.label, f"{self.contact_fraction:.2f}",
                f"{self.v_abs_mm_s:.0f}", f"{self.v_longitudinal_mm_s:.0f}",
                f"{self.v_lateral_mm_s:.0f}", f"{self.v_vertical_mm_s:.0f}",
                f"{self.area_mm2 / 100:.1f}", f"{self.depth_max_mm:.2f}", str(self.touches),
                f"{self.touch_s:.2f}"]


HEADER = ["trial", "label", "contact", "|v| mm/s", "|v_lg|", "|v_lt|", "|v_vt|", "area cm2",
          "depth mm", "touches", "touch s"]


def summarise_truth(path: str | Path, device: str = "truth") -> list[TrialTruth]:
    """Summarise ``/<device>/contact`` and ``/<device>/touch`` per trial of a session."""
    trials: dict[int, dict[str, Any]] = {}
    for e in scan(path).events:
        if e["kind"] == "trial_start":
            trials[int(e["trial"])] = {"label": e.get("label", ""), "gesture": e["gesture"],
                                       "level": e.get("level", "")}
    rows: dict[int, list[dict[str, Any]]] = {k: [] for k in trials}
    touches: dict[int, list[float]] = {k: [] for k in trials}
    for m in read_messages(path, [f"/{device}/contact", f"/{device}/touch"]):
        msg = m.message
        k = int(msg["trial"])
        if k not in trials:
            continue
        if m.topic.endswith("/touch"):
            touches[k].append(float(msg["duration_s"]))
        else:
            rows[k].append(msg)
    out = []
    for k, info in sorted(trials.items()):
        samples = rows[k]
        c = [s for s in samples if s["contact"]]

        def mean(key: str, c: list[dict[str, Any]] = c) -> float:
            return float(np.mean([abs(s[key]) for s in c])) if c else 0.0

        out.append(TrialTruth(
            k, info["label"], info["gesture"], info["level"],
            len(c) / len(samples) if samples else 0.0,
            mean("velocity_abs_mm_s"), mean("velocity_longitudinal_mm_s"),
            mean("velocity_lateral_mm_s"), mean("velocity_vertical_mm_s"),
            mean("area_mm2"), max((s["depth_max_mm"] for s in c), default=0.0),
            mean("depth_max_mm"), len(touches[k]), float(sum(touches[k]))))
    return out
