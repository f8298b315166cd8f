"""The figures of the paper's Figures 6 to 8, per compared attribute (matplotlib, Agg)."""

from __future__ import annotations

from typing import Any

import numpy as np

from processing.validate import AttributeResult

__all__ = ["errors_figure", "means_figure", "sync_figure", "timeseries_figure"]

REF_COLOUR, MEAS_COLOUR = "#1f77b4", "#d62728"


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _margins(fig: Any, left_in: float = 0.7) -> None:
    """Fixed margins in inches (tight_layout would draw every figure twice)."""
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=left_in / w, right=1 - 0.15 / w, bottom=0.7 / h, top=1 - 0.3 / h)


def _label(res: AttributeResult, which: str) -> str:
    s = res.spec
    dev = s.reference if which == "ref" else s.measured
    units = res.reference_units if which == "ref" else res.measured_units
    return f"{dev} ({units})"


def timeseries_figure(res: AttributeResult, trials: dict[int, tuple[str, str]]) -> Any | None:
    """Both systems over time, one trial per gesture and level (Figures 6C, 7B, 8B, 8F).

    ``trials`` maps trial index -> (gesture, level). Grey bands: contact.
    """
    plt = _plt()
    chosen: dict[tuple[str, str], int] = {}
    for k in sorted(res.traces):
        key = trials.get(k)
        if key is not None and key not in chosen:
            chosen[key] = k
    if not chosen:
        return None
    gestures = list(dict.fromkeys(g for g, _ in chosen))
    levels = list(dict.fromkeys(lv for _, lv in chosen))
    fig, axes = plt.subplots(len(gestures), len(levels), squeeze=False,
                             figsize=(3.2 * len(levels) + 0.8, 2.0 * len(gestures) + 0.6),
                             sharey=res.mode == "agreement")
    for i, g in enumerate(gestures):
        for j, lv in enumerate(levels):
            ax = axes[i][j]
            got = chosen.get((g, lv))
            if got is None:
                ax.set_axis_off()
                continue
            k = got
            t, r, m, c = res.traces[k]
            if c.any():
                ax.fill_between(t, 0, 1, where=c, color="0.9", step="mid",
                                transform=ax.get_xaxis_transform(), linewidth=0)
            ax.plot(t, r, color=REF_COLOUR, lw=1.2, label=_label(res, "ref"))
            axm = ax
            if res.mode == "correlation":
                axm = ax.twinx()
                axm.tick_params(labelsize=7)
            axm.plot(t, m, color=MEAS_COLOUR, lw=1.0, ls="--", label=_label(res, "meas"))
            ax.set_title(f"trial {k}: {g}, {lv or '-'}", fontsize=8)
            ax.tick_params(labelsize=7)
            if i == len(gestures) - 1:
                ax.set_xlabel("time in trial (s)", fontsize=8)
    handles = [plt.Line2D([], [], color=REF_COLOUR, lw=1.2),
               plt.Line2D([], [], color=MEAS_COLOUR, lw=1.0, ls="--")]
    fig.legend(handles, [_label(res, "ref"), _label(res, "meas")], loc="upper right",
               fontsize=8, ncol=2)
    fig.suptitle(res.title, fontsize=9, x=0.02, ha="left")
    # fixed margins: tight_layout draws the figure once more (a third of the report's time)
    w, h = fig.get_size_inches()
    fig.subplots_adjust(left=0.6 / w, right=1 - 0.5 / w, bottom=0.45 / h, top=1 - 0.55 / h,
                        wspace=0.25, hspace=0.55)
    return fig


def _groups(res: AttributeResult) -> tuple[str, list[str]]:
    by = res.tests[0]["between"] if res.tests else (
        "level" if res.spec.quantity == "depth" else "gesture")
    names = list(dict.fromkeys(g[by] for g in res.per_group if g.get("n")))
    return by, names


def means_figure(res: AttributeResult) -> Any | None:
    """Means of both systems per gesture (per level for depth), with Mann-Whitney U marks
    between neighbouring groups of the measured system (Figures 6D, 7C, 8C, 8G)."""
    if not len(res.measured):
        return None
    plt = _plt()
    by, names = _groups(res)
    by_trial = {row["trial"]: row for row in res.per_trial}
    labels = np.array([by_trial[int(k)][by] for k in res.trial], dtype=object)
    ref_means, meas_means, ref_sd, meas_sd = [], [], [], []
    for n in names:
        sel = labels == n
        ref_means.append(float(np.mean(res.reference[sel])))
        meas_means.append(float(np.mean(res.measured[sel])))
        ref_sd.append(float(np.std(res.reference[sel])))
        meas_sd.append(float(np.std(res.measured[sel])))
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(3.5, 1.1 * len(names) + 1.5), 2.8))
    w = 0.38
    if res.mode == "correlation":
        ax.bar(x, meas_means, w * 2, yerr=meas_sd, color=MEAS_COLOUR, alpha=0.8,
               label=_label(res, "meas"))
        top = np.array(meas_means) + np.array(meas_sd)
    else:
        ax.bar(x - w / 2, ref_means, w, yerr=ref_sd, color=REF_COLOUR, alpha=0.8,
               label=_label(res, "ref"))
        ax.bar(x + w / 2, meas_means, w, yerr=meas_sd, color=MEAS_COLOUR, alpha=0.8,
               label=_label(res, "meas"))
        top = np.maximum(np.array(ref_means) + ref_sd, np.array(meas_means) + meas_sd)
    span = float(np.nanmax(top)) if len(top) and np.isfinite(top).any() else 1.0
    for i, t in enumerate(res.tests):
        if not t.get("stars"):
            continue
        y = float(max(top[i], top[i + 1])) + 0.06 * span * (1 + i % 2)
        ax.plot([i + w / 2, i + 1 - w / 2], [y, y], color="k", lw=0.8)
        ax.text(i + 0.5, y, t["stars"], ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, [str(n) or "-" for n in names], fontsize=8, rotation=20)
    ax.set_ylim(0, span * 1.35 if span > 0 else 1)
    ax.tick_params(labelsize=7)
    ax.set_title(f"mean {res.title} per {by}", fontsize=9)
    ax.legend(fontsize=7)
    _margins(fig)
    return fig


def errors_figure(res: AttributeResult) -> Any | None:
    """Distribution of measured minus reference per gesture (per level for depth), with the
    Bland-Altman limits of agreement (Figures 6E, 7D, 8D)."""
    if not len(res.measured) or res.mode != "agreement":
        return None
    plt = _plt()
    by, names = _groups(res)
    by_trial = {row["trial"]: row for row in res.per_trial}
    labels = np.array([by_trial[int(k)][by] for k in res.trial], dtype=object)
    err = res.measured - res.reference
    data = [err[labels == n] for n in names]
    fig, ax = plt.subplots(figsize=(max(3.5, 1.0 * len(names) + 1.5), 2.8))
    ax.boxplot(data, showfliers=False)
    ax.set_xticks(np.arange(1, len(names) + 1), [str(n) or "-" for n in names], fontsize=8,
                  rotation=20)
    ax.axhline(0, color="0.5", lw=0.8)
    o = res.overall
    for key in ("loa_low", "loa_high"):
        if o.get(key) is not None:
            ax.axhline(o[key], color=MEAS_COLOUR, lw=0.8, ls=":")
    ax.tick_params(labelsize=7)
    ax.set_ylabel(f"{res.spec.measured} - {res.spec.reference} ({res.units})", fontsize=8)
    ax.set_title(f"error of {res.title} per {by}", fontsize=9)
    _margins(fig)
    return fig


def sync_figure(streams: list[dict[str, Any]]) -> Any | None:
    """Per stream: residual of the clock refit and, in a simulated session, the sync error
    against the truth (ms)."""
    rows = [s for s in streams if s.get("residual_ms_rms") is not None
            or s.get("sync_error_ms_rms") is not None]
    if not rows:
        return None
    plt = _plt()
    names = [s["topic"] for s in rows]
    y = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(6, 0.3 * len(rows) + 1.2))
    res = [s.get("residual_ms_rms") or 0.0 for s in rows]
    err = [s.get("sync_error_ms_rms") or 0.0 for s in rows]
    ax.barh(y - 0.2, res, 0.4, label="refit residual RMS (ms)", color=REF_COLOUR)
    ax.barh(y + 0.2, err, 0.4, label="sync error vs truth RMS (ms)", color=MEAS_COLOUR)
    ax.set_yticks(y, names, fontsize=7)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)
    _margins(fig, left_in=1.6)
    return fig
