"""The mission report: a self-contained HTML page and an animated GIF of the descent.

:func:`mission_figures` draws the figures of one mission (city preview, prior map, exceedance after
each level and the trajectory, both zoomed on the flown region with the whole area as an inset, the
chosen site with a zoomed truth view) from the mission record and arrays; :func:`write_report`
inlines them as base64 PNG into ``report.html`` with the numbers, written for people (13.7 kJ, one
column per reason a cell was kept or dropped);
:func:`write_descent_gif` strings the captured images into ``descent.gif`` (one palette for all
frames, mapped with a NumPy lookup table). Truth (the city) is used here for display only, after the
mission ended.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from pathlib import Path

import numpy as np

from landsite.errors import InputError, require

require("matplotlib", "plot")

from matplotlib.patches import Patch, Rectangle  # noqa: E402

from landsite.files import write_bytes_atomic, write_json_atomic, write_text_atomic  # noqa: E402
from landsite.grid import Grid  # noqa: E402
from landsite.labels import BY_ID, COLOURS  # noqa: E402
from landsite.mission.states import REASON_TEXT, Reason  # noqa: E402
from landsite.report.plots import X_LABEL, Y_LABEL, grid_extent, new_figure, plot_label_map  # noqa: E402
from landsite.report.quantities import MISSING, number, probability, quantity  # noqa: E402

#: Colours of the levels in the trajectory plot (cycled).
LEVEL_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    return buf.getvalue()


def _preview(city, max_px: int = 900) -> tuple[np.ndarray, Grid]:
    """The city's albedo, shaded by height, down-sampled to at most ``max_px`` (display only)."""
    step = max(1, int(np.ceil(max(city.grid.shape) / max_px)))
    a = city.albedo[::step, ::step].astype(np.float32)
    h = city.height[::step, ::step]
    shade = 0.75 + 0.25 * np.clip(h / max(float(h.max()), 1.0), 0, 1)
    img = np.clip(a * shade[..., None], 0, 255).astype(np.uint8)
    g = city.grid
    return img, Grid(g.x0, g.y0, g.cell_size * step, img.shape[0], img.shape[1], g.crs)


def _verdict_colour(td: dict) -> str:
    """Green for a safe touchdown, red for an unsafe one, grey when it was not judged."""
    return {True: "lime", False: "red"}.get(td.get("site_safe"), "0.6")


def _site_patch(site: dict, cell: float, x0: float, y0: float, **kw) -> Rectangle:
    return Rectangle((x0 + site["j0"] * cell, y0 + site["i0"] * cell), site["k"] * cell, site["k"] * cell,
                     fill=False, **kw)


def flown_region(record: dict, grid: Grid, footprint: float = 1.0) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) m of the region a mission flew: its path, captures, destination,
    site and touchdown, widened by the ground the highest capture saw (its altitude x ``footprint``,
    the tangent of half the camera's field of view), made square and kept inside the grid."""
    pts = [p[1:3] for p in record.get("trajectory") or []]
    pts += [(f["x"], f["y"]) for f in record.get("frames", [])]
    site, td = record.get("site"), record.get("touchdown")
    pts += [record["destination"]] if record.get("destination") else []
    pts += [(site["x"], site["y"])] if site else []
    pts += [td["true"][:2]] if td else []
    x_min, y_min, x_max, y_max = grid.bounds
    if not pts:
        return x_min, x_max, y_min, y_max
    xy = np.asarray(pts, dtype=np.float64)
    seen = max((f.get("altitude", 0.0) for f in record.get("frames", [])), default=0.0) * footprint
    pad = max(seen, 20.0)
    half = (xy.max(axis=0) - xy.min(axis=0)).max() / 2 + pad
    half = min(half, max(x_max - x_min, y_max - y_min) / 2)
    cx, cy = (xy.max(axis=0) + xy.min(axis=0)) / 2
    cx = min(max(cx, x_min + half), x_max - half) if 2 * half <= x_max - x_min else (x_min + x_max) / 2
    cy = min(max(cy, y_min + half), y_max - half) if 2 * half <= y_max - y_min else (y_min + y_max) / 2
    return cx - half, cx + half, cy - half, cy + half


def zoom_with_inset(ax, region, grid: Grid, whole, **imshow) -> None:
    """Zoom ``ax`` on ``region`` (x_min, x_max, y_min, y_max) m; when it is smaller than the area,
    draw ``whole`` (a layer of ``grid``, with ``imshow`` keywords) as an inset in the upper right, the
    region outlined on it."""
    ax.set_xlim(region[0], region[1])
    ax.set_ylim(region[2], region[3])
    x_min, y_min, x_max, y_max = grid.bounds
    if region[1] - region[0] >= 0.8 * (x_max - x_min) and region[3] - region[2] >= 0.8 * (y_max - y_min):
        return
    inset = ax.inset_axes((0.69, 0.69, 0.3, 0.3))
    step = max(1, max(grid.shape) // 200)
    inset.imshow(whole[::step, ::step], origin="lower", extent=grid_extent(grid), interpolation="nearest",
                 **imshow)
    inset.add_patch(Rectangle((region[0], region[2]), region[1] - region[0], region[3] - region[2],
                              fill=False, ec="k", lw=1.2))
    inset.set_xticks([])
    inset.set_yticks([])


def mission_figures(record: dict, arrays: dict, grid: Grid, city=None,
                    footprint: float = 1.0) -> dict[str, bytes]:
    """PNG bytes of every figure of the report, by name.

    Parameters
    ----------
    record : dict
        The mission record (mission.json).
    arrays : dict
        ``prior_label`` (rows, cols), ``level_maps`` (n, rows, cols) exceedance after each level close,
        and optionally ``obstacles``.
    grid : Grid
        The belief grid.
    city : City, optional
        The true world, for the preview and the zoomed truth view (display only).
    footprint : float
        Tangent of half the camera's field of view (1 at 90 deg): how far around the captures the
        zoomed maps reach (:func:`flown_region`).
    """
    out: dict[str, bytes] = {}
    region = flown_region(record, grid, footprint)
    if city is not None:
        out["city"] = _city_figure(record, city)
    out["prior"] = _png(plot_label_map(arrays["prior_label"], grid))
    if len(arrays["level_maps"]):
        out["exceedance"] = _exceedance_figure(record, np.asarray(arrays["level_maps"]), grid, region)
    out["trajectory"] = _trajectory_figure(record, arrays["prior_label"], grid, region)
    if record.get("site") and city is not None:
        out["site"] = _site_figure(record, grid, city)
    return out


def _city_figure(record: dict, city) -> bytes:
    """The true city's preview with the destination (display only)."""
    dest = record.get("destination")
    img, pg = _preview(city)
    fig = new_figure((6.4, 6.0))
    ax = fig.add_subplot()
    ax.imshow(img, origin="lower", extent=grid_extent(pg), interpolation="bilinear")
    if dest:
        ax.plot(*dest, marker="*", ms=14, color="gold", mec="k", label="destination")
        ax.legend(loc="upper right", fontsize="small")
    ax.set_xlabel(X_LABEL)
    ax.set_ylabel(Y_LABEL)
    ax.set_title(f"City (seed {record.get('seed')})")
    return _png(fig)


def _exceedance_figure(record: dict, maps: np.ndarray, grid: Grid, region) -> bytes:
    """Pr(K > kappa) after the last batch of each level, in the order the levels were left (up to 9)."""
    info = record.get("level_closes", [])
    kappa = record.get("reachability", {}).get("kappa", 0.5)
    last = {}
    for m in range(len(maps)):
        meta = info[m] if m < len(info) else {}
        last.pop(meta.get("level"), None)
        last[meta.get("level")] = m
    shown = sorted(last.values())[-9:]
    n = len(shown)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig = new_figure((4.2 * cols, 3.8 * rows))
    for slot, m in enumerate(shown):
        ax = fig.add_subplot(rows, cols, slot + 1)
        im = ax.imshow(maps[m], origin="lower", extent=grid_extent(grid), cmap="RdYlGn", vmin=0,
                       vmax=1, interpolation="nearest")
        meta = info[m] if m < len(info) else {}
        ax.set_title(f"batch {meta.get('batch', '?')}, level {meta.get('level', '?')} "
                     f"({meta.get('altitude_m', 0):g} m): {meta.get('trials', 0)} trials",
                     fontsize="small")
        ax.tick_params(labelsize="x-small")
        ax.set_aspect("equal")
        zoom_with_inset(ax, region, grid, maps[m], cmap="RdYlGn", vmin=0, vmax=1)
    fig.colorbar(im, ax=fig.axes, label=f"Pr(K > {kappa:g})", shrink=0.8)
    return _png(fig)


def _trajectory_figure(record: dict, prior_label: np.ndarray, grid: Grid, region) -> bytes:
    """The path, the captures by level, the confirm captures, the site and the true touchdown over the
    prior map."""
    dest, site, td = record.get("destination"), record.get("site"), record.get("touchdown")
    fig = new_figure((7.0, 6.4))
    ax = fig.add_subplot()
    ax.imshow(COLOURS[np.asarray(prior_label)], origin="lower", extent=grid_extent(grid),
              interpolation="nearest", alpha=0.55)
    traj = np.asarray(record.get("trajectory") or np.zeros((0, 4)), dtype=np.float64).reshape(-1, 4)
    if len(traj):
        ax.plot(traj[:, 1], traj[:, 2], color="k", lw=0.8, alpha=0.8, label="path")
    frames = record.get("frames", [])
    levels = sorted({f["level"] for f in frames if f.get("level")})
    for lv in levels:
        pts = np.array([[f["x"], f["y"]] for f in frames if f.get("level") == lv])
        alt = next(f["altitude"] for f in frames if f.get("level") == lv)
        ax.scatter(pts[:, 0], pts[:, 1], s=18, color=LEVEL_COLOURS[(lv - 1) % len(LEVEL_COLOURS)],
                   edgecolor="k", lw=0.3, zorder=3, label=f"level {lv} (~{alt:.0f} m)")
    conf = np.array([[f["x"], f["y"]] for f in frames if f.get("purpose") == "confirm"]).reshape(-1, 2)
    if len(conf):
        ax.scatter(conf[:, 0], conf[:, 1], s=60, marker="s", facecolor="none", edgecolor="m", lw=1.5,
                   zorder=4, label="confirm captures")
    if dest:
        ax.plot(*dest, marker="*", ms=14, color="gold", mec="k", zorder=5, label="destination")
    if site:
        ax.add_patch(_site_patch(site, grid.cell_size, grid.x0, grid.y0, ec="blue", lw=2))
    if td:
        ax.plot(td["true"][0], td["true"][1], marker="v", ms=9, color=_verdict_colour(td), mec="k",
                zorder=6, label="touchdown (true)")
    ax.set_aspect("equal")
    zoom_with_inset(ax, region, grid, COLOURS[np.asarray(prior_label)])
    ax.set_xlabel(X_LABEL)
    ax.set_ylabel(Y_LABEL)
    ax.set_title(f"Trajectory and captures: {record.get('outcome')}")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    return _png(fig)


def _site_figure(record: dict, grid: Grid, city) -> bytes:
    """The declared site zoomed over the true surface and labels, with the true touchdown footprint."""
    site, td = record["site"], record.get("touchdown")
    cx, cy = (td["true"][0], td["true"][1]) if td else (site["x"], site["y"])
    half = max(15.0, site["k"] * grid.cell_size * 2.5)
    cg = city.grid
    t = cg.cell_size
    j0 = max(int((cx - half - cg.x0) / t), 0)
    j1 = min(int((cx + half - cg.x0) / t) + 1, cg.cols)
    i0 = max(int((cy - half - cg.y0) / t), 0)
    i1 = min(int((cy + half - cg.y0) / t) + 1, cg.rows)
    ext = (cg.x0 + j0 * t, cg.x0 + j1 * t, cg.y0 + i0 * t, cg.y0 + i1 * t)
    fig = new_figure((10.0, 4.8))
    ax1 = fig.add_subplot(1, 2, 1)
    ax1.imshow(city.albedo[i0:i1, j0:j1], origin="lower", extent=ext, interpolation="nearest")
    ax1.set_title("true surface (albedo)")
    ax2 = fig.add_subplot(1, 2, 2)
    lab = city.label[i0:i1, j0:j1]
    ax2.imshow(COLOURS[lab], origin="lower", extent=ext, interpolation="nearest")
    ax2.set_title("true labels")
    for ax in (ax1, ax2):
        ax.add_patch(_site_patch(site, grid.cell_size, grid.x0, grid.y0, ec="blue", lw=2))
        if td:
            r = record.get("drone_radius", 0.5)
            ax.add_patch(Rectangle((td["true"][0] - r, td["true"][1] - r), 2 * r, 2 * r, fill=False,
                                   ec=_verdict_colour(td), lw=2))
            ax.plot(*td["commanded"], marker="+", ms=12, color="k")
        ax.set_xlabel(X_LABEL)
        ax.set_ylabel(Y_LABEL)
    present = np.unique(lab)
    ax2.legend(handles=[Patch(facecolor=COLOURS[i] / 255, edgecolor="0.2", label=BY_ID[int(i)].name)
                        for i in present], loc="upper left", bbox_to_anchor=(1.01, 1), fontsize="small")
    verdict = ("none" if not td else "not judged" if td.get("site_safe") is None
               else "SAFE" if td["site_safe"] else "UNSAFE " + ", ".join(td.get("failed", [])))
    fig.suptitle(f"Site: blue = declared block, square = true touchdown footprint; truth: {verdict}")
    return _png(fig)


def _fmt(v) -> str:
    """A table cell for people: numbers without exponents, (x, y) pairs, yes / no, — for nothing."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return MISSING
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        return number(v, 4)
    if isinstance(v, list | tuple):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    return str(v)


def _table(rows: list[tuple[str, object]]) -> str:
    return "<table>" + "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(_fmt(v))}</td></tr>"
                               for k, v in rows) + "</table>"


def _grid_table(header: list, rows: list[list]) -> str:
    """An HTML table; a header is its text, or (text, tooltip)."""
    head = "".join(f'<th title="{html.escape(h[1])}">{html.escape(h[0])}</th>' if isinstance(h, tuple)
                   else f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _point(x, y) -> str:
    """A point (x, y) m for people."""
    return f"({number(x, 4)}, {number(y, 4)}) m"


def _reason_columns(batches: list[dict]) -> list[Reason]:
    """The reasons any batch counted cells for (its ``cells``), in the order of :class:`Reason`."""
    present = {name for b in batches for name in (b.get("cells") or {})}
    return [r for r in Reason if r.name.lower() in present]


def figure_html(figures: dict[str, bytes], name: str, caption: str) -> str:
    """The HTML figure of PNG ``figures[name]`` inlined as base64 with ``caption`` ("" without it)."""
    if name not in figures:
        return ""
    b64 = base64.b64encode(figures[name]).decode("ascii")
    return (f'<figure><img alt="{html.escape(name)}" src="data:image/png;base64,{b64}">'
            f"<figcaption>{html.escape(caption)}</figcaption></figure>")


#: The report page's style sheet.
_STYLE = ("body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px}"
          "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;"
          "padding:3px 8px;font-size:13px;text-align:left;vertical-align:top}"
          "figure{margin:1em 0}img{max-width:100%}figcaption{color:#555;font-size:13px}")


def render_html(record: dict, figures: dict[str, bytes]) -> str:
    """The report page: figures inlined as base64 PNG, and the numbers."""
    def img(name: str, caption: str) -> str:
        return figure_html(figures, name, caption)

    cs = record.get("compute_s", {})
    summary = _summary_table(record)
    levels = _batches_table(record.get("batches", []))
    phases = _grid_table(["phase", "planned", "flown", "to the first capture"],
                         [[p.get("phase"), quantity(p.get("planned_s"), "s"),
                           quantity(p.get("flown_s"), "s"), quantity(p.get("to_first_capture_s"), "s")]
                          for p in record.get("phases", [])])
    compute = _grid_table(list(cs), [[quantity(cs[k], "s") for k in cs]])
    trans = _grid_table(["time", "from", "event", "to", "why"],
                        [[quantity(t.get("time_s"), "s"), t.get("from"), t.get("event"), t.get("to"),
                          t.get("why")] for t in record.get("decisions", {}).get("transitions", [])])
    sites = _sites_table(record.get("decisions", {}).get("sites", []))
    reach = record.get("reachability", {})
    reach_t = _grid_table(["label", "Pr prior", "Pr best", "site prior (declared)", "site best (declared)",
                           "P(touchdown footprint safe) at best", "P(site clear) at best"],
                          [[r["label"], *(probability(r.get(k)) for k in (
                              "prior_exceedance", "best_exceedance", "prior_site_probability",
                              "best_site_probability", "best_footprint_probability",
                              "best_clear_probability"))]
                           for r in reach.get("labels", []) if not r.get("transient")])
    outcome = html.escape(str(record.get("outcome")))
    cap_exc = ("Pr(K > kappa) of every cell after the last batch of each level (up to nine), zoomed on the "
               "flown region (the whole area in the inset): the candidates shrink as the drone descends.")
    cap_traj = ("The flight over the prior map, zoomed on the flown region (the whole area in the inset): "
                "capture points by level, the declared site and the touchdown.")
    reach_h = (f"kappa {reach.get('kappa')}, {reach.get('levels')} levels, k = {reach.get('k')}, declared at "
               f">= {1 - reach.get('risk', 0):g}")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>landsite mission: {outcome}</title>
<style>{_STYLE}</style></head><body>
<h1>landsite mission — {outcome}</h1>
{summary}
{img('city', 'The city (truth, for display): the destination is the star.')}
{img('prior', "The operator's prior map at cell resolution: what the planner knows before flying.")}
<h2>Batches</h2>
{levels}
<h3>Planned and flown time per phase</h3>
{phases}
{img('exceedance', cap_exc)}
{img('trajectory', cap_traj)}
{img('site', 'The chosen site, zoomed, against the truth.')}
<h2>Decisions</h2>
{trans}
<h3>Sites</h3>
{sites}
<h3>Site reachability ({reach_h})</h3>
{reach_t}
<h2>Compute time per stage</h2>
{compute}
</body></html>
"""


def _summary_table(record: dict) -> str:
    """The report's headline table: outcome, truth, sensor, the declared site and the flight."""
    fl = record.get("flight", {})
    site = record.get("site") or {}
    td = record.get("touchdown") or {}
    verdict = {True: "SAFE", False: "UNSAFE", None: "not judged"}
    return _table([
        ("outcome", record.get("outcome")),
        ("truth at the touchdown", verdict.get(record.get("site_safe"), record.get("site_safe"))),
        ("sensor", record.get("sensor")), ("belief", record.get("belief")), ("seed", record.get("seed")),
        ("P(touchdown footprint safe), declared", probability(site.get("p_footprint")) if site else None),
        ("P(site clear): every cell truly safe at the touchdown, declared",
         probability(site.get("p_clear")) if site else None),
        ("union bound over the site's cells", probability(site.get("union_bound")) if site else None),
        ("site centre", _point(site["x"], site["y"]) if site else None),
        ("touchdown error", quantity(td.get("error_m"), "m") if td else None),
        ("distance to the destination",
         quantity(td.get("distance_to_destination_m"), "m") if td else None),
        ("flight time", quantity(fl.get("time_s"), "s")),
        ("path length", quantity(fl.get("path_length_m"), "m")),
        ("energy", quantity(fl.get("energy_j"), "J")), ("frames", fl.get("frames")),
        ("error", record.get("error")),
    ])


def _batches_table(batches: list[dict]) -> str:
    """One row per batch: kind, level, altitude, frames, cells, trials, budget and the cells' reasons."""
    reasons = _reason_columns(batches)
    lv_rows = [[r.get("batch"), r.get("kind"), r.get("level"), quantity(r.get("altitude_m"), "m"),
                r.get("frames"), r.get("required"), r.get("trials"), r.get("budget_cut"),
                quantity(r.get("estimated_time_s"), "s"),
                *[(r.get("cells") or {}).get(c.name.lower(), 0) for c in reasons]] for r in batches]
    return _grid_table(["batch", "kind", "level", "altitude", "frames", "cells to cover", "trials",
                        "budget cut", "planned time",
                        *[(f"cells {c.name.lower().replace('_', ' ')}", REASON_TEXT[c]) for c in reasons]],
                       lv_rows)


def _sites_table(sites: list[dict]) -> str:
    """One row per site judged at its confirm capture: block, centre, probabilities, verdict and why."""
    return _grid_table(["batch", "block (i0, j0, k)", "centre", "P(touchdown footprint safe)",
                        "P(site clear)", "union bound", "min Pr", "declared", "why"],
                       [[s.get("batch"), [s.get("i0"), s.get("j0"), s.get("k")],
                         _point(s.get("x"), s.get("y")), probability(s.get("p_footprint")),
                         probability(s.get("p_clear")), probability(s.get("union_bound")),
                         probability(s.get("min_exceedance")), s.get("declared"), s.get("why")]
                        for s in sites])


def write_report(path: str | os.PathLike, record: dict, arrays: dict, grid: Grid, city=None,
                 footprint: float = 1.0) -> Path:
    """Write the self-contained ``report.html`` of a mission atomically (``footprint``: see
    :func:`mission_figures`); returns the path."""
    path = Path(path)
    write_text_atomic(path, render_html(record, mission_figures(record, arrays, grid, city, footprint)))
    return path


#: Height (px) of the caption bar above each image of the descent GIF.
CAPTION_PX = 16
#: The caption bar's colour and its text's; both are in every GIF palette exactly.
CAPTION_BAR, CAPTION_TEXT = (0, 0, 0), (255, 255, 255)
#: Palette entries kept for the caption: its two colours and evenly spaced blends between them.
CAPTION_RAMP = 16
_LUT_BITS = 6  # bits per channel of the RGB -> palette lookup table
_PALETTE_SAMPLE = 120_000  # pixels sampled from all frames to adapt the palette to


def gif_palette(frames: np.ndarray, colours: int = 256) -> np.ndarray:
    """One GIF palette for all of ``frames`` ((N, H, W, 3) uint8): (colours, 3) uint8.

    The caption colours (:data:`CAPTION_BAR`, :data:`CAPTION_TEXT`) come first, exactly, then
    :data:`CAPTION_RAMP` - 2 blends of the two (the anti-aliased text's edges); the rest are the
    colours (fast octree) of an even subsample of all frames' pixels.
    """
    from PIL import Image

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or frames.size == 0:
        raise InputError(f"frames must be a non-empty (N, H, W, 3) uint8 array, got {frames.dtype} "
                         f"{frames.shape}")
    if not CAPTION_RAMP < int(colours) <= 256:
        raise InputError(f"a GIF palette here has {CAPTION_RAMP + 1} to 256 colours, got {colours!r}")
    pixels = frames.reshape(-1, 3)
    step = max(1, pixels.shape[0] // _PALETTE_SAMPLE)
    sample = Image.fromarray(np.ascontiguousarray(pixels[::step][None]))
    bar, text = np.array(CAPTION_BAR, dtype=float), np.array(CAPTION_TEXT, dtype=float)
    blends = [bar + (text - bar) * k / (CAPTION_RAMP - 1) for k in range(1, CAPTION_RAMP - 1)]
    fixed = np.rint([bar, text, *blends]).astype(np.uint8)
    adapted = sample.quantize(colors=int(colours) - len(fixed), method=Image.Quantize.FASTOCTREE,
                              dither=Image.Dither.NONE)
    table = np.array(adapted.getpalette(), dtype=np.uint8).reshape(-1, 3)
    adaptive = table[np.unique(np.asarray(adapted))]
    palette = np.zeros((int(colours), 3), dtype=np.uint8)  # unused entries stay black
    palette[:len(fixed)] = fixed
    palette[len(fixed):len(fixed) + len(adaptive)] = adaptive
    return palette


def palette_indices(frames: np.ndarray, palette: np.ndarray, exact=()) -> np.ndarray:
    """Index of the nearest ``palette`` colour of every pixel of ``frames`` ((..., 3) uint8): uint8.

    Nearest (Euclidean in RGB) to the centre of the pixel's cell of a 64^3 lookup table (cells of
    4 levels a side), computed for the occupied cells only. The cells holding the colours of the
    palette entries ``exact`` map to those entries, so pixels of exactly those colours keep them.
    """
    frames = np.asarray(frames)
    palette = np.asarray(palette)
    if frames.ndim < 1 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise InputError(f"frames must be a (..., 3) uint8 array, got {frames.dtype} {frames.shape}")
    if palette.ndim != 2 or palette.shape[1] != 3 or not 1 <= palette.shape[0] <= 256:
        raise InputError(f"palette must be (K <= 256, 3), got {palette.shape}")
    shift = 8 - _LUT_BITS
    c = (frames >> shift).astype(np.int32)
    key = (c[..., 0] << (2 * _LUT_BITS)) | (c[..., 1] << _LUT_BITS) | c[..., 2]
    cells = np.flatnonzero(np.bincount(key.ravel(), minlength=1 << (3 * _LUT_BITS)))
    mask = (1 << _LUT_BITS) - 1
    centres = np.stack([cells >> (2 * _LUT_BITS), (cells >> _LUT_BITS) & mask, cells & mask], axis=1)
    centres = (centres << shift) + ((1 << shift) - 1) / 2.0
    pal = palette.astype(np.float64)
    lut = np.zeros(1 << (3 * _LUT_BITS), dtype=np.uint8)
    for n in range(0, cells.size, 8192):  # (8192, K) distances at a time
        part = centres[n:n + 8192]
        d = (pal * pal).sum(axis=1)[None] - 2.0 * part @ pal.T
        lut[cells[n:n + 8192]] = np.argmin(d, axis=1)
    for k in exact:
        r, g, b = (palette[k].astype(np.int64) >> shift).tolist()
        lut[(r << (2 * _LUT_BITS)) | (g << _LUT_BITS) | b] = k
    return lut[key]


def write_descent_gif(path: str | os.PathLike, thumbs: list[np.ndarray], captions: list[str],
                      seconds_per_frame: float = 0.6) -> Path:
    """An animated GIF of the captured images with a caption bar each; written atomically.

    ``thumbs`` are (h, w, 3) uint8 images (the largest sets the frame size, smaller ones sit at the
    top left), each with a :data:`CAPTION_PX` px bar holding its caption above it. All frames share
    one palette (:func:`gif_palette`) and are mapped to it at once (:func:`palette_indices`), without
    dithering; the GIF loops, ``seconds_per_frame`` s per frame (rounded to 10 ms).
    """
    from PIL import Image, ImageDraw

    if not thumbs:
        raise InputError("no captured images to make a GIF of")
    if len(captions) != len(thumbs):
        raise InputError(f"{len(captions)} captions for {len(thumbs)} images")
    try:
        spf = float(seconds_per_frame)
    except (TypeError, ValueError):
        spf = float("nan")
    if isinstance(seconds_per_frame, bool) or not 0.01 <= spf <= 600:
        raise InputError(f"seconds_per_frame must be in [0.01, 600] s, got {seconds_per_frame!r}")
    h = max(t.shape[0] for t in thumbs)
    w = max(t.shape[1] for t in thumbs)
    frames = np.empty((len(thumbs), h + CAPTION_PX, w, 3), dtype=np.uint8)
    for n, (t, cap) in enumerate(zip(thumbs, captions, strict=True)):
        canvas = Image.new("RGB", (w, h + CAPTION_PX), CAPTION_BAR)
        canvas.paste(Image.fromarray(np.asarray(t, dtype=np.uint8)), (0, CAPTION_PX))
        ImageDraw.Draw(canvas).text((3, 2), cap, fill=CAPTION_TEXT)
        frames[n] = np.asarray(canvas)
    palette = gif_palette(frames)
    index = palette_indices(frames, palette, exact=(0, 1))
    images = []
    for ix in index:
        im = Image.fromarray(ix)
        im.putpalette(palette.tobytes())
        images.append(im)
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], optimize=False,
                   duration=round(spf * 100) * 10, loop=0)
    write_bytes_atomic(path, buf.getvalue())
    return Path(path)


def camera_footprint(cfg) -> float:
    """Tangent of half the camera's horizontal field of view (``camera.hfov_deg``)."""
    return math.tan(math.radians(cfg.camera.hfov_deg) / 2)


def write_outputs(out: str | os.PathLike, mission, record: dict | None = None, city=None) -> dict[str, Path]:
    """Write ``mission.json``, ``report.html`` and ``descent.gif`` of a finished mission into ``out``.

    ``record`` is the record to write (default ``mission.record()``), normally with the evaluator's
    verdicts already in it (``landsite.app.verdict.judge``): mission.json is written
    once, atomically. ``city`` (optional) is the true world, for the preview and the zoomed truth
    view (display only). Returns the paths written, by name.
    """
    out = Path(out)
    record = dict(mission.record() if record is None else record)
    record["drone_radius"] = mission.cfg.flight.drone_radius
    paths = {"mission": write_json_atomic(out / "mission.json", record), "report": out / "report.html"}
    write_report(paths["report"], record, mission.report_arrays(), mission.grid, city,
                 footprint=camera_footprint(mission.cfg))
    if mission.thumbs:
        caps = []
        for f in record["frames"]:
            what = f"{f.get('purpose', 'level')} level {f['level']}"
            caps.append(f"#{f['frame_id']} {what} {f['altitude']:.0f} m  t={f['t']:.0f} s")
        paths["gif"] = write_descent_gif(out / "descent.gif", mission.thumbs, caps)
    return paths

