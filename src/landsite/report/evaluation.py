"""Figures of an evaluation (``landsite evaluate``): time to land, reliability, outcomes, failures,
where the touchdowns fell.

Each function takes the data (rows of ``results.parquet``, or what
:mod:`landsite.experiments.summary` computed from them) and an optional axis, and returns the figure.
"""

from __future__ import annotations

import math

import numpy as np

from landsite.errors import require

require("matplotlib", "plot")

from matplotlib import colormaps  # noqa: E402

from landsite.report.plots import figure_axes, new_figure  # noqa: E402

#: Colours of the outcome classes (the summaries' ``counts`` keys, landsite.experiments.summary.OUTCOMES).
OUTCOME_COLOURS = {"landed_safe": "#2ca02c", "landed_unsafe": "#d62728", "no_site": "#7f7f7f",
                   "aborted": "#ff7f0e", "collision": "#000000", "error": "#9467bd"}


def plot_time_to_land(rows: list[dict], ax=None):
    """Empirical CDF of the flight time to touchdown per strategy, over all its missions.

    A strategy's curve ends below 1 by the share of its missions that never landed.
    """
    fig, ax = figure_axes(ax, (7.0, 4.6))
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        mine = [r for r in rows if r["strategy"] == strategy]
        t = np.sort([r["flight_time_s"] for r in mine if r["outcome"] == "landed"])
        if not t.size:
            continue
        y = np.arange(1, t.size + 1) / len(mine)
        ax.step(np.concatenate([[t[0]], t]), np.concatenate([[0.0], y]), where="post",
                label=f"{strategy} ({t.size}/{len(mine)} landed)")
    ax.set_xscale("log")
    ax.set_xlabel("flight time to touchdown (s)")
    ax.set_ylabel("share of missions landed")
    ax.set_ylim(0, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="lower right")
    ax.set_title("Time to land")
    return fig


def plot_reliability(bins: dict, ax=None):
    """Reliability diagram: each bin's mean declared score against the observed truly-safe frequency
    of its touchdowns, with 95% Clopper-Pearson intervals; the diagonal is perfect calibration. The
    axes zoom on the scores and intervals when all lie above 0.5 (declared probabilities near 1).

    ``bins`` is :func:`landsite.experiments.summary.reliability`'s result.
    """
    fig, ax = figure_axes(ax, (5.6, 5.2))
    low = min((min(b.mean_declared, b.interval[0]) for group in bins.values() for b in group), default=0.0)
    start = 0.0 if low < 0.5 else math.floor((low - 0.02) * 50.0) / 50.0  # zoom on high scores
    ax.plot([start, 1], [start, 1], color="0.6", lw=1, ls="--", label="calibrated")
    for strategy, group in bins.items():
        x = np.array([b.mean_declared for b in group])
        y = np.array([b.observed for b in group])
        lo = np.array([b.interval[0] for b in group])
        hi = np.array([b.interval[1] for b in group])
        ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", ms=4, capsize=3, lw=1,
                    label=f"{strategy} ({sum(b.n for b in group)} landings)")
    if not bins:
        ax.text(0.5, 0.5, "no declared scores", ha="center", va="center", transform=ax.transAxes)
    pad = 0.02 * (1.0 - start)
    ax.set_xlim(start - pad, 1.0 + pad)
    ax.set_ylim(start - pad, 1.0 + pad)
    ax.set_xlabel("declared score (bin mean)")
    ax.set_ylabel("observed truly-safe touchdowns")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="upper left")
    ax.set_title("Reliability of the declared score")
    return fig


def plot_outcomes(summaries: list, ax=None):
    """Stacked bars of the outcome shares per strategy (:class:`landsite.experiments.summary.StrategySummary`
    list: each strategy's ``counts`` of every outcome class, in the order the bars stack them)."""
    fig, ax = figure_axes(ax, (7.0, 0.6 * max(len(summaries), 2) + 1.4))
    names = [s.strategy for s in summaries]
    left = np.zeros(len(summaries))
    for outcome in summaries[0].counts if summaries else ():
        share = np.array([s.rate(outcome) for s in summaries])
        if not share.any():
            continue
        ax.barh(names, share, left=left, color=OUTCOME_COLOURS[outcome], label=outcome.replace("_", " "))
        left += share
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of missions")
    ax.legend(fontsize="small", ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.25))
    ax.set_title("Outcomes")
    return fig


def plot_failures(why: dict):
    """Stacked bars, per strategy, of the truth tests failed by its unsafe touchdowns (left) and by the
    cells of its declared sites that were not wholly safe (right): ``why`` is
    :func:`landsite.experiments.summary.failures`'s result. One touchdown or site may fail several
    tests, so a bar may be longer than the count it stands for (given beside it)."""
    from landsite.world.truth import FOOTPRINT_TESTS

    strategies = list(dict.fromkeys([*why["touchdowns"], *why["sites"]])) or ["(none)"]
    fig = new_figure((10.0, 0.6 * max(len(strategies), 2) + 1.6))
    axes = fig.subplots(1, 2, sharey=True)
    for ax, (kind, title) in zip(axes, (("touchdowns", "Unsafe touchdowns"),
                                        ("sites", "Declared sites not wholly safe")), strict=True):
        left = np.zeros(len(strategies))
        for n, test in enumerate(FOOTPRINT_TESTS):
            counts = np.array([why[kind].get(s, {}).get(test, 0) for s in strategies], dtype=float)
            ax.barh(strategies, counts, left=left, color=colormaps["tab10"](n), label=test.replace("_", " "))
            left += counts
        for y, s in enumerate(strategies):
            if s in why[kind]:
                ax.text(left[y], y, f"  {why[kind][s]['n']}", va="center", fontsize="small")
        ax.set_title(title)
        ax.set_xlabel("failed tests (the number: how many)")
    axes[0].invert_yaxis()
    axes[0].legend(fontsize="small", ncol=5, loc="upper center", bbox_to_anchor=(1.05, -0.3))
    return fig


def plot_touchdowns(found: list):
    """Where the touchdowns fell against the ground aimed at, one panel per strategy
    (:func:`landsite.experiments.touchdown.spreads`' result): each touchdown's offset (m), with
    circles of 0.5, 1 and 2 m."""
    n = max(len(found), 1)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig = new_figure((3.4 * cols + 0.6, 3.4 * rows + 0.6))
    axes = fig.subplots(rows, cols, sharex=True, sharey=True, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    reach = max([2.2, *(float(np.abs(s.offsets).max()) * 1.05 for s in found)])
    t = np.linspace(0.0, 2.0 * math.pi, 181)
    for ax, s in zip(axes[:n], found or [None], strict=True):
        for r in (0.5, 1.0, 2.0):
            ax.plot(r * np.cos(t), r * np.sin(t), color="0.7", lw=0.8)
        if s is None:
            ax.text(0.5, 0.5, "no touchdown measured", ha="center", va="center", transform=ax.transAxes)
        else:
            ax.scatter(s.offsets[:, 0], s.offsets[:, 1], s=8, alpha=0.6)
            ax.set_title(f"{s.strategy} ({s.n})", fontsize="medium")
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-reach, reach)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
    for ax in axes[(rows - 1) * cols:n]:
        ax.set_xlabel("x offset (m)")
    for ax in axes[:n:cols]:
        ax.set_ylabel("y offset (m)")
    fig.suptitle("Where the touchdowns fell against the ground aimed at")
    return fig
