"""Figures of the paper's experiments (``landsite experiment``): figure 14 and figures 10-11.

Each function takes the data (what :mod:`landsite.experiments.paper` computed) and an optional axis
where it draws one panel, and returns the figure.
"""

from __future__ import annotations

import numpy as np

from landsite.errors import InputError, require

require("matplotlib", "plot")

from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from landsite.report.plots import draw_map, figure_axes, finite_layer, new_figure  # noqa: E402

#: Bar colours of the sensors.
SENSOR_COLOURS = {"bisenet": "#1f77b4", "oracle": "#ff7f0e"}


def plot_altitude_trials(altitudes, success_frequency: dict, views: dict | None = None,
                         control: dict | None = None, ax=None):
    """Histogram of the success frequency of the booth cells' trials against altitude (paper fig. 14).

    Parameters
    ----------
    altitudes : sequence of float
        Camera altitudes (m), increasing.
    success_frequency : dict
        Sensor name -> share of the booth cells whose trial succeeded at each altitude (None: no
        view there); one bar per sensor and altitude, side by side.
    views : dict, optional
        Sensor name -> booth cells with a view at each altitude (for the legend).
    control : dict, optional
        Sensor name -> success frequency of the control cells (the same ground without a booth) at
        each altitude, drawn as a line over the bars.
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    h = np.asarray(altitudes, dtype=np.float64)
    if h.ndim != 1 or not h.size:
        raise InputError(f"altitudes must be a non-empty sequence, got {altitudes!r}")
    for name, freq in success_frequency.items():
        if len(freq) != h.size:
            raise InputError(f"success_frequency[{name!r}] has {len(freq)} values for {h.size} altitudes")
    fig, ax = figure_axes(ax, (10.0, 4.6))
    step = float(np.min(np.diff(h))) if h.size > 1 else 10.0
    n = max(len(success_frequency), 1)
    width = 0.8 * step / n
    for k, (name, freq) in enumerate(success_frequency.items()):
        y = np.array([np.nan if f is None else f for f in freq], dtype=np.float64)
        most = max(views[name]) if views and views.get(name) else None
        label = name + (f" ({most} booth cells)" if most is not None else "")
        ax.bar(h + (k - (n - 1) / 2) * width, np.nan_to_num(y), width=width, label=label,
               color=SENSOR_COLOURS.get(name), edgecolor="0.25", linewidth=0.5)
    for name, freq in (control or {}).items():
        y = np.array([np.nan if f is None else f for f in freq], dtype=np.float64)
        ax.plot(h, y, marker="o", ms=3, lw=1, ls="--", color=SENSOR_COLOURS.get(name, "0.3"),
                markeredgecolor="0.2", label=f"{name}, control cells (no booth)")
    ax.set_xticks(h)
    ax.tick_params(axis="x", labelrotation=90)
    ax.set_xlim(h[0] - step, h[-1] + step)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("altitude (m)")
    ax.set_ylabel("success frequency (booth cell looks landable)")
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set_title("Altitude-based Bernoulli trials of phone-booth cells")
    return fig


def plot_single_altitude(prior, posterior, outcomes, grid, kappa: float, altitude: float):
    """Prior and posterior Pr(K > kappa) maps and the trials of one level (paper figs 10-11).

    Parameters
    ----------
    prior, posterior : (rows, cols) array
        Grid-ordered probabilities in [0, 1], before and after the level.
    outcomes : (rows, cols) array of int
        Each cell's trial: 1 success, 0 failure, -1 none.
    grid : Grid
        The grid of the three layers (e.g. the window flown over).
    kappa, altitude : float
        The threshold of the maps and the level's altitude (m), for the titles.

    Returns
    -------
    matplotlib.figure.Figure
    """
    before = finite_layer(prior, grid, "prior exceedance")
    after = finite_layer(posterior, grid, "posterior exceedance")
    trials = np.asarray(grid.check_layer(outcomes, "trial outcomes"))
    for arr in (before, after):
        if np.any((arr < 0) | (arr > 1)):
            raise InputError("exceedance maps must hold probabilities in [0, 1]")
    if not np.isin(trials, (-1, 0, 1)).all():
        raise InputError("trial outcomes must be 1, 0 or -1")
    fig = new_figure((16.0, 5.0))
    axes = fig.subplots(1, 3)
    for ax, layer, when in ((axes[0], before, "prior"),
                            (axes[1], after, f"after one level at {altitude:g} m")):
        im = draw_map(ax, layer, grid, f"Pr(K > {kappa:g}), {when}", cmap="RdYlGn", vmin=0.0, vmax=1.0)
    fig.colorbar(im, ax=axes[:2], label=f"Pr(K > {kappa:g})", shrink=0.85)
    colours = ListedColormap(["0.85", "#d62728", "#2ca02c"])
    draw_map(axes[2], trials + 1, grid, "one trial per cell", cmap=colours, vmin=-0.5, vmax=2.5)
    axes[2].legend(handles=[Patch(facecolor=c, edgecolor="0.3", label=t) for c, t in
                            (("#2ca02c", "success"), ("#d62728", "failure"), ("0.85", "no trial"))],
                   loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small")
    return fig
