"""Trial plans: the protocol section of a rig turned into a list of trials.

A plan is data: :func:`plan_trials` needs no hardware, so ``touchrig check`` prints it (a dry
run) and tests compare it as a list.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from acquire.config import BlockConfig, ProtocolConfig

__all__ = ["Trial", "cue_text", "plan_trials", "trial_label"]

#: What a level measures, per gesture, for the cue ("low velocity", "high force").
_LEVEL_NOUN = {"stroke": "velocity", "tap": "force", "hold": "force", "press": "force",
               "press-single": "force", "press-multi": "force", "squeeze": "force"}


@dataclass(frozen=True)
class Trial:
    """One cued trial.

    Attributes
    ----------
    index
        1-based position in the session.
    block
        0-based index of its block in the rig.
    label
        What the operator is asked to do ("Stroke, longitudinal, low velocity").
    gesture, direction, level
        From the block.
    repeat, repeats
        This is repeat ``repeat`` of ``repeats`` for its (block, level).
    duration_s
        Length in s, or None for an operator-paced trial (Enter to stop).
    rest_s
        Pause after the trial, in s.
    params
        Gesture parameters for simulated scenes.
    """

    index: int
    block: int
    label: str
    gesture: str
    direction: str | None
    level: str | None
    repeat: int
    repeats: int
    duration_s: float | None
    rest_s: float = 0.0
    params: Mapping[str, Any] = field(default_factory=dict)

    def as_metadata(self) -> dict[str, str]:
        """Flat string fields for the trial's events."""
        out = {"trial": str(self.index), "block": str(self.block), "label": self.label,
               "gesture": self.gesture, "repeat": str(self.repeat),
               "repeats": str(self.repeats)}
        if self.direction:
            out["direction"] = self.direction
        if self.level:
            out["level"] = self.level
        if self.duration_s is not None:
            out["duration_s"] = f"{self.duration_s:g}"
        return out


def trial_label(block: BlockConfig, level: str | None) -> str:
    """The cue of a block at a level."""
    if block.label:
        return block.label + (f", {level}" if level and level not in block.label else "")
    parts = [block.gesture.replace("-", " ").capitalize()]
    if block.direction:
        parts.append(block.direction)
    if level:
        noun = _LEVEL_NOUN.get(block.gesture)
        parts.append(f"{level} {noun}" if noun else level)
    return ", ".join(parts)


def plan_trials(protocol: ProtocolConfig | None) -> list[Trial]:
    """Expand a protocol into its trials, shuffled reproducibly when asked.

    Within a block, each level gets ``repeats`` trials; with ``order: shuffled`` the trials of
    a block are shuffled (seeded by ``seed``), and with ``shuffle_blocks`` the blocks too.
    """
    if protocol is None:
        return []
    rng = random.Random(protocol.seed)
    block_order = list(range(len(protocol.blocks)))
    if protocol.shuffle_blocks:
        rng.shuffle(block_order)
    raw: list[tuple[int, BlockConfig, str | None, int]] = []
    for b in block_order:
        block = protocol.blocks[b]
        levels: list[str | None] = list(block.levels) if block.levels else [block.level]
        items = [(b, block, lvl, r) for lvl in levels for r in range(1, block.repeats + 1)]
        if protocol.order == "shuffled":
            rng.shuffle(items)
        raw.extend(items)
    # number repeats in the order they will be done, so the cue reads 1 of 3, 2 of 3...
    seen: dict[tuple[int, str | None], int] = {}
    trials = []
    for i, (b, block, lvl, _r) in enumerate(raw, start=1):
        seen[(b, lvl)] = seen.get((b, lvl), 0) + 1
        trials.append(Trial(
            index=i, block=b, label=trial_label(block, lvl), gesture=block.gesture,
            direction=block.direction, level=lvl, repeat=seen[(b, lvl)],
            repeats=block.repeats, duration_s=None if block.operator_paced else block.duration_s,
            rest_s=block.rest_s, params=dict(block.params),
        ))
    return trials


def cue_text(trial: Trial, total: int) -> str:
    """The terminal cue for a trial."""
    pace = "Enter to start" if trial.duration_s is not None else "Enter to start, Enter to stop"
    return (f"[{trial.index}/{total}] {trial.label}: trial {trial.repeat} of {trial.repeats}"
            f" — {pace}")
