"""Trial plans are data: listed without hardware, reproducible by seed."""

from __future__ import annotations

from acquire.config import ProtocolConfig
from acquire.trials import cue_text, plan_trials


def proto(**kw) -> ProtocolConfig:
    base = {"blocks": [
        {"gesture": "stroke", "direction": "longitudinal", "levels": ["low", "medium", "high"],
         "repeats": 3, "duration_s": 6},
        {"gesture": "hold", "repeats": 1, "operator_paced": True},
    ]}
    return ProtocolConfig.model_validate({**base, **kw})


def test_sequential_plan_lists_every_trial() -> None:
    trials = plan_trials(proto())
    assert len(trials) == 10
    assert [t.index for t in trials] == list(range(1, 11))
    assert [(t.level, t.repeat) for t in trials[:4]] == [
        ("low", 1), ("low", 2), ("low", 3), ("medium", 1)]
    assert trials[0].label == "Stroke, longitudinal, low velocity"
    assert trials[-1].duration_s is None and trials[-1].label == "Hold"
    assert cue_text(trials[1], 10) == (
        "[2/10] Stroke, longitudinal, low velocity: trial 2 of 3 — Enter to start")


def test_shuffled_plan_is_reproducible_and_a_permutation() -> None:
    a = plan_trials(proto(order="shuffled", seed=1))
    b = plan_trials(proto(order="shuffled", seed=1))
    c = plan_trials(proto(order="shuffled", seed=2))
    seq = plan_trials(proto())
    assert [(t.level, t.block) for t in a] == [(t.level, t.block) for t in b]
    assert [(t.level, t.block) for t in a] != [(t.level, t.block) for t in c]
    assert sorted((t.level or "", t.block) for t in a) == \
        sorted((t.level or "", t.block) for t in seq)
    # repeats are numbered in the order they are done
    for level in ("low", "medium", "high"):
        assert [t.repeat for t in a if t.level == level] == [1, 2, 3]
    # shuffling stays within blocks unless asked
    assert [t.block for t in a] == [0] * 9 + [1]


def test_shuffle_blocks() -> None:
    orders = {tuple(t.block for t in plan_trials(proto(shuffle_blocks=True, seed=s)))
              for s in range(10)}
    assert len(orders) == 2


def test_no_protocol_is_an_empty_plan() -> None:
    assert plan_trials(None) == []
