"""TEMPORARY stand-in for processing.load.open_session until the proc branch lands."""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from devices.sessionfile import EV_TRIAL_START, EV_TRIAL_STOP
from processing.load import read_messages, scan


@dataclass
class Stream:
    topic: str
    t_ns: Any
    fields: dict[str, Any] = field(default_factory=dict)

    def __getitem__(self, k: str) -> Any:
        return self.fields[k]


def _flatten(d: Any, prefix: str, out: dict[str, Any]) -> None:
    if isinstance(d, dict):
        for k, v in d.items():
            _flatten(v, f"{prefix}{k}.", out)
    else:
        out[prefix[:-1]] = d


class Session:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.summary = scan(path)
        self.topics = [s.topic for s in self.summary.streams]
        self.metadata = self.summary.metadata
        self.events = self.summary.events
        starts: dict[int, dict[str, Any]] = {}
        rows = []
        for e in self.events:
            if e["kind"] == EV_TRIAL_START:
                starts[int(e["trial"])] = e
            elif e["kind"] == EV_TRIAL_STOP and int(e["trial"]) in starts:
                s = starts[int(e["trial"])]
                rows.append({"trial": int(e["trial"]), "block": int(e.get("block", 0)),
                             "label": s.get("label", ""), "gesture": s.get("gesture", ""),
                             "level": s.get("level", ""), "direction": s.get("direction", ""),
                             "start_ns": s["time_ns"], "stop_ns": e["time_ns"],
                             "completed": e.get("completed", "")})
        self.trials = rows
        self._cache: dict[str, Stream] = {}

    def stream(self, topic: str) -> Stream:
        if topic in self._cache:
            return self._cache[topic]
        from google.protobuf.json_format import MessageToDict

        cols: dict[str, list[Any]] = defaultdict(list)
        ts: list[int] = []
        for m in read_messages(self.path, [topic]):
            msg = m.message
            if not isinstance(msg, dict):
                msg = MessageToDict(msg, preserving_proto_field_name=True)
            ts_d = msg.get("timestamp")
            if isinstance(ts_d, dict) and "sec" in ts_d:
                t = int(ts_d["sec"]) * 1_000_000_000 + int(ts_d["nsec"])
            elif isinstance(ts_d, str):
                import datetime as dt

                t = int(dt.datetime.fromisoformat(ts_d.replace("Z", "+00:00")).timestamp()
                        * 1e9)
            else:
                t = m.log_time_ns
            ts.append(t)
            flat: dict[str, Any] = {}
            _flatten({k: v for k, v in msg.items() if k != "timestamp"}, "", flat)
            for k in set(cols) | set(flat):
                cols[k].append(flat.get(k))
        fields = {}
        for k, v in cols.items():
            try:
                fields[k] = np.array([np.nan if x is None else x for x in v], dtype=float)
            except (TypeError, ValueError):
                fields[k] = np.array(v, dtype=object)
        s = Stream(topic, np.array(ts, dtype=np.int64), fields)
        self._cache[topic] = s
        return s

    def rig(self) -> dict[str, Any]:
        return dict(json.loads(self.metadata.get("rig", {}).get("resolved", "{}")))


def open_session(path: str | Path) -> Session:
    return Session(path)


# -- temporary metrics / resample / align (until processing.metrics etc. land) ------------

@dataclass
class Agreement:
    n: int
    mae: float
    rmse: float
    bias: float
    loa_low: float
    loa_high: float
    pearson_r: float
    spearman_r: float


def agreement(reference: Any, measured: Any) -> Agreement:
    from scipy import stats

    r, m = np.asarray(reference, float), np.asarray(measured, float)
    ok = np.isfinite(r) & np.isfinite(m)
    r, m = r[ok], m[ok]
    n = len(r)
    if n == 0:
        nan = float("nan")
        return Agreement(0, nan, nan, nan, nan, nan, nan, nan)
    d = m - r
    bias = float(d.mean())
    sd = float(d.std(ddof=1)) if n > 1 else float("nan")
    pr = float(stats.pearsonr(r, m)[0]) if n > 2 and r.std() > 0 and m.std() > 0 else float("nan")
    sr = float(stats.spearmanr(r, m)[0]) if n > 2 and r.std() > 0 and m.std() > 0 else float("nan")
    return Agreement(n, float(np.abs(d).mean()), float(np.sqrt((d ** 2).mean())), bias,
                     bias - 1.96 * sd, bias + 1.96 * sd, pr, sr)


@dataclass
class MWU:
    u: float
    p: float


def mann_whitney(a: Any, b: Any) -> MWU:
    from scipy import stats

    r = stats.mannwhitneyu(a, b, alternative="two-sided")
    return MWU(float(r.statistic), float(r.pvalue))


def resample(t_src_ns: Any, values: Any, t_ref_ns: Any, *, kind: str = "linear",
             antialias: bool = True, max_gap_s: float | None = None) -> Any:
    t = np.asarray(t_src_ns, float)
    v = np.asarray(values, float)
    tr = np.asarray(t_ref_ns, float)
    if kind == "nearest":
        i = np.clip(np.searchsorted(t, tr), 1, len(t) - 1)
        j = np.where(np.abs(t[i - 1] - tr) <= np.abs(t[i] - tr), i - 1, i)
        out = v[j]
    else:
        if antialias and len(t) > 20:
            from scipy.signal import butter, sosfiltfilt

            fs = (len(t) - 1) / ((t[-1] - t[0]) / 1e9)
            fr = (len(tr) - 1) / ((tr[-1] - tr[0]) / 1e9) if len(tr) > 1 else fs
            if fs > 1.5 * fr:
                sos = butter(4, 0.4 * fr / (fs / 2), output="sos")
                good = np.isfinite(v)
                vv = np.interp(t, t[good], v[good]) if good.any() else v
                v = sosfiltfilt(sos, vv)
                v[~good] = np.nan
        ok = np.isfinite(v)
        out = np.interp(tr, t[ok], v[ok]) if ok.sum() > 1 else np.full(len(tr), np.nan)
    out = np.asarray(out, float)
    out[(tr < t[0]) | (tr > t[-1])] = np.nan
    if max_gap_s is not None:
        i = np.clip(np.searchsorted(t, tr), 1, len(t) - 1)
        out[(t[i] - t[i - 1]) > max_gap_s * 1e9] = np.nan
    return out


@dataclass
class Alignment:
    path: Any
    distance: float


def dtw(a: Any, b: Any, *, window: int | None = None, psi: int | None = None) -> Alignment:
    from dtaidistance import dtw as d

    path = d.warping_path(np.asarray(a, float), np.asarray(b, float), window=window)
    return Alignment(np.asarray(path), float("nan"))
