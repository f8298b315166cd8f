"""Numbering of counterless streams from arrival times (devices/derived_time.py).

The arrivals are made by hand: value ``j`` is measured at ``j / rate`` (plus a clock drift),
leaves the instrument ``lag`` later in bursts, and is read by a host that may stall; the
expected index of every value is its true ``j``, known by construction.
"""

from __future__ import annotations

import numpy as np

from devices.derived_time import EV_SAMPLES_LOST, ArrivalIndexer

RATE = 1500.0
P_NS = 1e9 / RATE


def _arrivals(n: int, *, seed: int = 0, drift_ppm: float = 40.0, stall: tuple[float, float]
              | None = None, capacity: int | None = None,
              lose: tuple[int, int] | None = None) -> list[tuple[int, list[int]]]:
    """Reads as (host_ns, true indices): bursts every 1-16 ms, reads prompt unless stalled.

    ``stall`` = (from_s, to_s): no read in between; with ``capacity`` values buffered at
    most, later ones are lost (a full buffer keeps its oldest bytes). ``lose`` = (first,
    count): values lost on the line, silently.
    """
    rng = np.random.default_rng(seed)
    t_meas = np.arange(n) / RATE / (1 + drift_ppm * 1e-6) + 1.0
    reads: list[tuple[int, list[int]]] = []
    buffered: list[int] = []
    t = 1.0
    j = 0
    while j < n:
        t += rng.uniform(0.001, 0.016)  # the next USB burst
        ready = []
        while j < n and t_meas[j] + 4 / RATE <= t:
            ready.append(j)
            j += 1
        if lose is not None:
            ready = [k for k in ready if not lose[0] <= k < lose[0] + lose[1]]
        stalled = stall is not None and stall[0] <= t < stall[1]
        ending = (stall is not None and not stalled and bool(reads)
                  and reads[-1][0] < stall[0] * 1e9 <= t * 1e9)  # the first read after it
        for k in ready:
            if capacity is None or len(buffered) < capacity or not (stalled or ending):
                buffered.append(k)
        if stalled:
            continue
        if buffered:
            reads.append((int((t + rng.uniform(0, 0.0002)) * 1e9), buffered))
            buffered = []
    return reads


def _run(reads: list[tuple[int, list[int]]],
         parser_breaks: frozenset[int] | set[int] = frozenset()) \
        -> tuple[ArrivalIndexer[int], list[tuple[int, int]]]:
    idx: ArrivalIndexer[int] = ArrivalIndexer(RATE, stream="distance")
    out: list[tuple[int, int]] = []
    pidx = 0
    for host, js in reads:
        values = []
        for j in js:
            if j in parser_breaks:
                pidx += 1  # the parser counted a stray byte as a lost value
            values.append((pidx, j))
            pidx += 1
        idx.push(values, host)
        out.extend(idx.pop_ready(host))
    out.extend(idx.pop_ready(0, flush=True))
    return idx, out


def test_nothing_lost_numbers_contiguously() -> None:
    idx, out = _run(_arrivals(6000))
    assert [i for i, _ in out] == [j for _, j in out] == list(range(6000))
    assert idx.dropped == 0
    assert idx.pop_events() == []


def test_values_lost_on_the_line_are_found_and_placed_at_the_parsers_break() -> None:
    """Bytes lost mid-word leave a break in the parser: the gap goes exactly there."""
    idx, out = _run(_arrivals(6000, lose=(2000, 37)), parser_breaks={2037})
    assert idx.parser_dropped == 1  # the parser's own count of the break
    assert idx.dropped == 36  # and the rest, from arrival times
    assert all(i == j for i, j in out), [(i, j) for i, j in out if i != j][:3]
    ev = idx.pop_events()
    assert len(ev) == 1 and ev[0]["kind"] == EV_SAMPLES_LOST
    assert ev[0]["count"] == 36 and ev[0]["at_seq"] == 2037
    assert idx.phantom_breaks == 0


def test_values_lost_whole_are_found_within_their_read() -> None:
    """Whole words lost leave no trace in the bytes: only the read holding the gap (it
    arrived at once) may be misnumbered, every other value is exact."""
    reads = _arrivals(6000, lose=(2000, 37))
    idx, out = _run(reads)
    assert idx.dropped == 37
    holding = {j for _, js in reads if js[0] < 2000 < js[-1] for j in js}
    wrong = {j for i, j in out if i != j}
    assert wrong <= holding


def test_a_stray_byte_is_no_lost_value() -> None:
    """The parser's suspicion alone (a break with nothing missing) is undone once arrival
    times show the values after it came a period too early (from 2 s on: the floor and the
    window need a second each)."""
    idx, out = _run(_arrivals(8000), parser_breaks={2500, 4000, 5000})
    assert idx.dropped == 0 and idx.parser_dropped == 0
    assert [i for i, _ in out] == list(range(8000))
    assert idx.phantom_breaks == 3


def test_a_stalled_reader_without_overflow_loses_nothing() -> None:
    idx, out = _run(_arrivals(7500, stall=(2.0, 3.5)))
    assert idx.dropped == 0
    assert all(i == j for i, j in out)


def test_a_stalled_reader_with_overflow_declares_the_loss_after_the_buffer() -> None:
    reads = _arrivals(9000, stall=(2.0, 4.0), capacity=2048)
    sent = {j for _, js in reads for j in js}
    true_lost = 9000 - len(sent)
    assert true_lost > 500  # the scenario does overflow
    idx, out = _run(reads)
    assert idx.dropped == true_lost
    assert all(i == j for i, j in out), [(i, j) for i, j in out if i != j][:3]


def test_several_items_of_one_cycle_share_its_index_across_reads() -> None:
    """A trakSTAR cycle is one record per sensor; a read may end between them."""
    reads = _arrivals(6000, lose=(3000, 25))
    split: list[tuple[int, list[tuple[int, int]]]] = []
    carry: list[tuple[int, int]] = []
    for k, (host, js) in enumerate(reads):
        items = carry + [(j, sensor) for j in js for sensor in (0, 1)]
        carry = [items.pop()] if k % 2 else []  # the cycle's second record comes later
        split.append((host, items))
    idx: ArrivalIndexer[tuple[int, int]] = ArrivalIndexer(RATE, stream="pose")
    out: list[tuple[int, tuple[int, int]]] = []
    parser = {j: k for k, j in enumerate(sorted({j for _, js in reads for j in js}))}
    for host, items in split:  # the parser saw nothing of the loss: contiguous cycles
        idx.push([(parser[j], (j, sensor)) for j, sensor in items], host)
        out.extend(idx.pop_ready(host))
    out.extend(idx.pop_ready(0, flush=True))
    assert idx.dropped == 25
    assert len(out) == 2 * (6000 - 25) - len(carry)
    assert all(i == j for i, (j, _) in out)
