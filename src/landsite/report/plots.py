"""Figures of grid layers and priors (the paper's figs 7-9) and label maps.

Every plot function takes data (and optionally an axis) and returns the figure; nothing here holds
state. Figures are drawn on matplotlib's Agg canvas without pyplot. Maps use ``origin='lower'`` with
the grid's extent, so north is up, east is right and the axes are world metres
(``docs/conventions.md``). :func:`save_figure` writes a figure atomically.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from landsite.errors import InputError, require

require("matplotlib", "plot")

from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from landsite.files import atomic_path  # noqa: E402
from landsite.grid import Grid  # noqa: E402
from landsite.labels import BY_ID, COLOURS, check_label_array, label_id  # noqa: E402

#: Axis labels of every map.
X_LABEL, Y_LABEL = "x, east (m)", "y, north (m)"


def new_figure(figsize: tuple[float, float] = (6.4, 4.8), dpi: float = 100.0) -> Figure:
    """A figure on its own Agg canvas, with constrained layout (no pyplot state)."""
    fig = Figure(figsize=figsize, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def figure_axes(ax, figsize=(6.4, 4.8)):
    """(figure, axis): those of ``ax``, or a new figure of ``figsize`` inches with one axis."""
    if ax is None:
        fig = new_figure(figsize)
        return fig, fig.add_subplot()
    return ax.figure, ax


def grid_extent(grid: Grid) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) in metres: the ``extent`` for ``imshow(..., origin='lower')``."""
    x_min, y_min, x_max, y_max = grid.bounds
    return (x_min, x_max, y_min, y_max)


def draw_map(ax, layer: np.ndarray, grid: Grid, title: str, **kwargs):
    """Draw a grid-ordered layer (rows, cols[, 3]) north-up on ``ax`` in world metres, with ``imshow``
    keyword arguments; returns the AxesImage."""
    im = ax.imshow(layer, origin="lower", extent=grid_extent(grid), interpolation="nearest", **kwargs)
    ax.set_xlabel(X_LABEL)
    ax.set_ylabel(Y_LABEL)
    ax.set_title(title)
    ax.set_aspect("equal")
    return im


def finite_layer(layer, grid: Grid, what: str) -> np.ndarray:
    """``layer`` as a float64 (rows, cols) array of ``grid``; :class:`InputError` naming ``what``
    otherwise."""
    arr = np.asarray(grid.check_layer(layer, what), dtype=np.float64)
    if arr.ndim != 2:
        raise InputError(f"{what} must be 2-D (rows, cols), got shape {arr.shape}")
    return arr


def plot_prior_curves(table: Mapping[str, tuple[float, float]], ax=None, *, kappa: float | None = None):
    """Prior Beta pdf per label (paper fig. 7), in the label colours, with a legend.

    Labels sharing the same (alpha, beta) are drawn once, named together in the legend.

    Parameters
    ----------
    table : mapping
        Label name -> (alpha, beta), both > 0.
    ax : matplotlib Axes, optional
        Where to draw; a new figure when omitted.
    kappa : float, optional
        Fitness threshold drawn as a vertical line.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from scipy import stats

    from landsite.belief.beta import check_shape_params

    fig, ax = figure_axes(ax)
    groups: dict[tuple[float, float], list[str]] = {}
    for name in sorted(table, key=label_id):
        a, b = check_shape_params(*table[name], names=(f"alpha of {name!r}", f"beta of {name!r}"))
        groups.setdefault((float(a), float(b)), []).append(name)
    k = np.linspace(0.0, 1.0, 401)[1:-1]
    top = 0.0
    for (a, b), names in groups.items():
        pdf = stats.beta.pdf(k, a, b)
        top = max(top, float(np.max(pdf[np.isfinite(pdf)])))
        ax.plot(k, pdf, color=COLOURS[label_id(names[0])] / 255.0, lw=2.0,
                label=f"{', '.join(names)}  (α={a:g}, β={b:g})")
    if kappa is not None:
        ax.axvline(kappa, color="0.3", ls="--", lw=1.0, label=f"κ = {kappa:g}")
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.05 * top if top > 0 else 1.0)
    ax.set_xlabel("fitness for landing K")
    ax.set_ylabel("prior density")
    ax.set_title("Prior Beta distribution per label")
    ax.legend(fontsize="small")
    return fig


def plot_alpha_beta(alpha, beta, grid: Grid):
    """The prior alpha and beta maps side by side, each with a colour bar (paper fig. 8).

    Parameters
    ----------
    alpha, beta : (rows, cols) array
        Grid-ordered Beta shape parameters.
    grid : Grid

    Returns
    -------
    matplotlib.figure.Figure
    """
    a = finite_layer(alpha, grid, "alpha")
    b = finite_layer(beta, grid, "beta")
    fig = new_figure((11.0, 4.8))
    for ax, layer, name in zip(fig.subplots(1, 2), (a, b), ("α", "β"), strict=True):
        im = draw_map(ax, layer, grid, f"Prior {name} per cell", cmap="viridis")
        fig.colorbar(im, ax=ax, label=f"prior {name}", shrink=0.85)
    return fig


def plot_exceedance(p, grid: Grid, kappa: float, ax=None):
    """Map of Pr(K > kappa) per cell with a 0..1 colour bar (paper fig. 9).

    Parameters
    ----------
    p : (rows, cols) array
        Grid-ordered probabilities in [0, 1].
    grid : Grid
    kappa : float
        The threshold the probabilities refer to (for the labels).
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    arr = finite_layer(p, grid, "exceedance")
    if np.any(~np.isfinite(arr) | (arr < 0) | (arr > 1)):
        raise InputError("exceedance map must hold probabilities in [0, 1]")
    fig, ax = figure_axes(ax)
    im = draw_map(ax, arr, grid, f"Prior landing probability Pr(K > {kappa:g})", cmap="RdYlGn",
              vmin=0.0, vmax=1.0)
    fig.colorbar(im, ax=ax, label=f"Pr(K > {kappa:g})")
    return fig


def plot_label_map(labels, grid: Grid, ax=None):
    """Label map in the label table's colours, with a legend of the labels present.

    Parameters
    ----------
    labels : (rows, cols) array of int
        Grid-ordered label ids.
    grid : Grid
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    ids = check_label_array(grid.check_layer(labels, "label map"), "label map")
    if ids.ndim != 2:
        raise InputError(f"label map must be 2-D (rows, cols), got shape {ids.shape}")
    fig, ax = figure_axes(ax, (7.6, 4.8))
    draw_map(ax, COLOURS[ids], grid, "Prior labels")
    present = np.unique(ids)
    handles = [Patch(facecolor=COLOURS[i] / 255.0, edgecolor="0.2", label=BY_ID[int(i)].name)
               for i in present]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small",
              title="label")
    return fig


def save_figure(fig, path: str | os.PathLike, *, dpi: float | None = None) -> Path:
    """Write ``fig`` to ``path`` atomically (format from the suffix, e.g. ``.png``); returns the path."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if not fmt:
        raise InputError(f"figure path {str(path)!r} has no suffix to choose the format from")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi if dpi is not None else fig.dpi)
    return path

