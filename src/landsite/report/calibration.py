"""Figures and report of a calibration (``landsite calibrate``): observed against predicted success
per level and label, the altitude curve, and the site model.

Each figure function takes the data and an optional axis and returns the figure; :func:`write_report`
writes the Markdown report beside the fragment.
"""

from __future__ import annotations

import numpy as np

from landsite.errors import require

require("matplotlib", "plot")

from landsite.report.plots import figure_axes, new_figure  # noqa: E402


def plot_success_by_level(table: dict[str, np.ndarray], altitudes, ax=None):
    """Observed (markers, 95% intervals) and predicted (lines) success frequency of the trials at
    each level, per prior label: ``table`` is :func:`~landsite.experiments.sensor_fit.success_by_level`."""
    from scipy import stats

    fig, ax = figure_axes(ax, (7.0, 4.6))
    alts = np.asarray(altitudes, dtype=float)
    for name, rows in table.items():
        obs, pred, n = rows[:, 0], rows[:, 1], rows[:, 2]
        k = np.round(obs * n)
        lo = np.where(k > 0, stats.beta.ppf(0.025, k, n - k + 1), 0.0)
        hi = np.where(k < n, stats.beta.ppf(0.975, k + 1, n - k), 1.0)
        line = ax.plot(alts, pred, lw=1.2, label=f"{name} (model)")[0]
        ax.errorbar(alts, obs, yerr=[obs - lo, hi - obs], fmt="o", ms=4, capsize=3,
                    color=line.get_color(), label=f"{name} (observed)")
    _altitude_axes(ax, "success frequency of a trial", "Trials: observed against the fitted model")
    return fig


def _altitude_axes(ax, ylabel: str, title: str) -> None:
    """Level altitude on x, highest first; a share in [0, 1] on y."""
    ax.set_xlabel("level altitude (m)")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1)
    ax.invert_xaxis()
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="x-small", ncol=2)
    ax.set_title(title)


def plot_altitude_curve(provenance: dict, ax=None):
    """Hit and false-alarm rate per level, per sensor group, with 95% intervals (figure 14 style)."""
    fig, ax = figure_axes(ax, (7.0, 4.6))
    alts = np.asarray(provenance["altitudes_m"], dtype=float)
    for name, g in provenance["groups"].items():
        for key, style in (("hit", "-o"), ("false_alarm", "--s")):
            v = np.asarray(g[key])
            ci = np.asarray(g.get(f"{key}_ci95", np.column_stack([v, v])))
            ax.errorbar(alts, v, yerr=[v - ci[:, 0], ci[:, 1] - v], fmt=style, ms=4, capsize=3,
                        label=f"{name} {key.replace('_', ' ')}")
    _altitude_axes(ax, "rate", "Sensor model by altitude")
    return fig


def plot_site_model(provenance: dict):
    """The site models, one panel per site size: observed safe-touchdown and wholly-clear
    frequencies of calibration sites per bin of the union bound U (90% intervals), and the knots of
    P(touchdown footprint safe) g and of P(site clear)."""
    sizes = provenance["site_model"]["sizes"]
    fig = new_figure((5.2 * len(sizes), 4.6))
    axes = fig.subplots(1, len(sizes), squeeze=False)[0]
    for ax, site in zip(axes, sizes.values(), strict=True):
        b = site["bins"]
        x = np.array([v["mean_u"] for v in b])
        y = np.array([v["safe"] / v["sites"] for v in b])
        ax.errorbar(x, y, yerr=[y - np.array([v["lower"] for v in b]),
                                np.array([v["upper"] for v in b]) - y],
                    fmt="o", ms=4, capsize=3, label="calibration sites (90% interval)")
        k = np.asarray(site["knots"])
        ax.plot(k[:, 0], k[:, 1], "-", lw=1.5, label="g(U): P(touchdown footprint safe)")
        c = site["clear"]
        cx = np.array([v["mean_u"] for v in c["bins"]])
        cy = np.array([v["safe"] / v["sites"] for v in c["bins"]])
        ax.plot(cx, cy, "s", ms=3, color="C2", label="calibration sites wholly clear at the touchdown")
        ck = np.asarray(c["knots"])
        ax.plot(ck[:, 0], ck[:, 1], "-", lw=1.5, color="C2", label="P(site clear)")
        ax.set_xlabel(f"union bound U over the site's {site['k']} x {site['k']} cells")
        ax.set_ylabel("probability")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", loc="upper left")
        ax.set_title(f"Site model, {site['k']} x {site['k']} sites")
    return fig


def _site_model_lines(s: dict) -> list[str]:
    """The report's site model section: per site size, the bins and knots of both maps, and the same
    sites scored on their survey and confirm trials alone against g."""
    from landsite.belief.decision import SiteModel

    lines = ["", "## Site model", "", f"Touchdown error: {s['touchdown_model']}."]
    for size in s["sizes"].values():
        direct = size.get("direct")
        parts = (("P(touchdown footprint safe): the footprint where the drone touches down", size),
                 ("P(site clear): every cell of the site truly safe at the touchdown", size["clear"]))
        for title, part in parts:
            lines += ["", f"{title}, {size['k']} x {size['k']} sites:", "",
                      "| U bin | mean U | sites | frequency [90%] | knot |", "|---|---|---|---|---|"]
            for b, k in zip(part["bins"], part["knots"][-len(part["bins"]):], strict=True):
                lines.append(f"| [{b['lo']:g}, {b['hi']:g}) | {b['mean_u']:.3f} | {b['sites']:.0f} | "
                             f"{b['safe'] / b['sites']:.4f} [{b['lower']:.4f}, {b['upper']:.4f}] | "
                             f"{k[1]:.4f} |")
        if direct:
            g = SiteModel(size["knots"])
            lines += ["", f"The same {size['k']} x {size['k']} sites scored on their survey and confirm "
                      "trials alone (a site the descent takes straight to its confirm view), against g at "
                      "their U:",
                      "", "| U bin | mean U | sites | safe [90%] | g(mean U) |", "|---|---|---|---|---|"]
            for b in direct["bins"]:
                lines.append(f"| [{b['lo']:g}, {b['hi']:g}) | {b['mean_u']:.3f} | {b['sites']:.0f} | "
                             f"{b['safe'] / b['sites']:.4f} [{b['lower']:.4f}, {b['upper']:.4f}] | "
                             f"{float(g.probability(b['mean_u'])):.4f} |")
    return lines


def report_markdown(provenance: dict, fragment_name: str) -> str:
    """The calibration report (Markdown): what was fitted, with intervals and counts."""
    p = provenance
    lines = [f"# Calibration of the `{p['sensor']}` sensor", "", f"Command: `{p['command']}`", "",
             f"Weights SHA-256: `{p['weights_sha256']}`" if p["weights_sha256"] else "Sensor: the oracle",
             "", f"Cities: {len(p['cities'])} ({p['cities'][0]}-{p['cities'][-1]}); levels "
             f"{', '.join(f'{a:g}' for a in p['altitudes_m'])} m; {p['cells']['fitted']} cells fitted, "
             f"{p['cells']['left_out_truth_changed']} left out (truth changed between trials).", "",
             f"The fragment is `{fragment_name}`.", "", "## Sensor, per group and level", "",
             "| group | altitude (m) | hit d [95%] | false alarm f [95%] | theta [95%] "
             "| trials safe / unsafe |",
             "|---|---|---|---|---|---|"]
    for name, g in [*p["groups"].items(), ("pooled", p["pooled"])]:
        for n, a in enumerate(p["altitudes_m"]):
            def ci(key, n=n, g=g):
                v, c = g[key][n], g.get(f"{key}_ci95", [[None, None]] * len(g[key]))[n]
                known = c[0] is not None and c[0] == c[0]  # None or NaN: no interval
                return f"{v:.3f}" + (f" [{c[0]:.3f}, {c[1]:.3f}]" if known else "")
            lines.append(f"| {name} | {a:g} | {ci('hit')} | {ci('false_alarm')} | "
                         f"{'-' if n == 0 else ci('theta')} | {g['trials_safe_unsafe'][n][0]} / "
                         f"{g['trials_safe_unsafe'][n][1]} |")
    lr = p["likelihood_ratio_test"]
    lines += ["", f"Grouped against pooled sensor: likelihood-ratio statistic {lr['statistic']:.1f} on "
              f"{lr['df']} degrees of freedom, p = {lr['p_value']:.3g}.", "", "## Priors", "",
              "| label | Pr(safe) pi [95%] | safe / cells | across cities Beta(a, b) |", "|---|---|---|---|"]
    for nm, v in p["priors"].items():
        cb = v["city_beta"]
        lines.append(f"| {nm} | {v['pi']:.4f} [{v['pi_ci95'][0]:.4f}, {v['pi_ci95'][1]:.4f}] | "
                     f"{v['safe_total'][0]} / {v['safe_total'][1]} | "
                     + ("-" if cb is None else f"Beta({cb[0]:.1f}, {cb[1]:.1f})") + " |")
    lines += _site_model_lines(p["site_model"])
    against = p.get("against_configuration")
    if against:
        tol = against["tolerance"]
        lines += ["", "## Measured trial rates against the configured sensor model", "",
                  f"The share of trials that succeeded on these cities, beside the rates the configuration "
                  f"they were flown with predicts (pooled: weighted by the trials of each label); a "
                  f"difference over {tol:g} is marked **.", "",
                  "| group | altitude (m) | hit measured | hit configured | diff | false alarm measured "
                  "| false alarm configured | diff | trials safe / unsafe |", "|---" * 9 + "|"]

        def cell(v, ref) -> str:
            if v is None or v != v:
                return "- | - "
            d = v - ref
            return f"{v:.3f} | {ref:.3f} | " + (f"**{d:+.3f}**" if abs(d) > tol else f"{d:+.3f}")

        for name, g in against["groups"].items():
            for n, a in enumerate(p["altitudes_m"]):
                lines.append(f"| {name} | {a:g} | {cell(g['hit'][n], g['hit_configured'][n])} | "
                             f"{cell(g['false_alarm'][n], g['false_alarm_configured'][n])} | "
                             f"{g['safe'][n]} / {g['unsafe'][n]} |")
    rec = p.get("recovery") or {}
    if rec:
        covered = sum(r["covered"] for rows in rec.values() for r in rows)
        total = sum(len(rows) for rows in rec.values())
        lines += ["", "## Parameter recovery", "", f"Histories drawn from the fitted values and fitted "
                  f"again: {covered} of {total} true values inside their 95% intervals."]
    lines += ["", "Figures: `success_by_level.png`, `altitude_curve.png`, `site_model.png`.", ""]
    return "\n".join(lines)
