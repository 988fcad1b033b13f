"""The ``landsite`` command line: one subcommand per job.

Each subcommand is an ``_add_<name>(subparsers)`` function below that declares its arguments and
sets ``func``; heavy modules are imported inside the handlers so that ``--help`` stays instant.
Errors of the :class:`~landsite.errors.LandsiteError` family are printed as one line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from landsite.errors import LandsiteError


def _add_config(sub) -> None:
    p = sub.add_parser(
        "config",
        help="print or check the effective configuration",
        description="Validate a TOML configuration overlaid on the defaults and print the result "
                    "with the unit, allowed range and description of every parameter.",
    )
    p.add_argument("--config", type=Path, help="TOML file overlaid on the defaults")
    p.add_argument("--show", action="store_true",
                   help="print the effective configuration as commented TOML")

    def run(args) -> int:
        from landsite.config import format_config, load_config

        cfg = load_config(args.config)
        if args.show:
            sys.stdout.write(format_config(cfg))
        else:
            print(f"configuration OK{f' ({args.config})' if args.config else ' (defaults)'}")
        return 0

    p.set_defaults(func=run)


def _add_prior(sub) -> None:
    p = sub.add_parser(
        "prior",
        help="build the prior belief maps from a label (and height) raster",
        description="Turn an operator's label raster (and optional DSM heights) into per-cell prior "
                    "Beta(alpha, beta) maps, the prior landing probability Pr(K > kappa) and the "
                    "obstacle-height map. Writes alpha.tif, beta.tif, exceedance.tif (obstacles.tif "
                    "with --heights) as north-up GeoTIFF, and alpha_beta.png, exceedance.png, "
                    "prior_curves.png, labels.png (the paper's figs 7-9). Rasters are GeoTIFF "
                    "(georeferenced) or .npy (grid order, row 0 south, cells of grid.cell_size m, "
                    "origin 0, 0).",
    )
    p.add_argument("--labels", type=Path, required=True, metavar="FILE",
                   help="label-id raster (.tif/.tiff or .npy), ids of landsite.labels")
    p.add_argument("--heights", type=Path, metavar="FILE",
                   help="surface-height raster (m above ground) on the same grid")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument("--kappa", type=float, metavar="K",
                   help="fitness threshold in (0, 1) of the Pr(K > kappa) map (default: mission.kappa "
                        "of the configuration, 0.5 as in the paper's fig. 9)")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="TOML file overlaid on the defaults ([prior.table] overrides the priors)")

    def run(args) -> int:
        import numpy as np

        from landsite.belief.beta import check_kappa, exceedance
        from landsite.config import load_config
        from landsite.errors import InputError
        from landsite.files import check_writable_dir
        from landsite.labels import LABELS
        from landsite.prior import prior_layers, prior_table, read_raster, write_geotiff

        cfg = load_config(args.config)
        kappa = float(check_kappa(cfg.mission.kappa if args.kappa is None else args.kappa))
        table = prior_table(cfg.prior.table)
        out = check_writable_dir(args.out)

        labels, grid = read_raster(args.labels, cell_size=cfg.grid.cell_size)
        heights = None
        if args.heights is not None:
            heights, hgrid = read_raster(args.heights, cell_size=grid.cell_size, x0=grid.x0,
                                         y0=grid.y0, crs=grid.crs)
            if hgrid.shape != grid.shape or hgrid.crs != grid.crs or not np.allclose(
                    (hgrid.x0, hgrid.y0, hgrid.cell_size), (grid.x0, grid.y0, grid.cell_size),
                    rtol=0.0, atol=1e-6 * grid.cell_size):
                raise InputError(f"height raster grid {hgrid} does not match the label raster grid {grid}")
        alpha, beta, obstacles = prior_layers(labels, heights, table)
        p_exceed = exceedance(alpha, beta, kappa)

        from landsite.report.plots import (
            plot_alpha_beta,
            plot_exceedance,
            plot_label_map,
            plot_prior_curves,
            save_figure,
        )

        written = [write_geotiff(out / "alpha.tif", alpha, grid),
                   write_geotiff(out / "beta.tif", beta, grid),
                   write_geotiff(out / "exceedance.tif", p_exceed, grid)]
        if heights is not None:
            written.append(write_geotiff(out / "obstacles.tif", obstacles, grid))
        ids = labels.astype(np.int64)
        counts = np.bincount(ids.ravel(), minlength=len(LABELS))
        present = {lab.name: table[lab.name] for lab in LABELS if counts[lab.id]}
        written += [save_figure(plot_alpha_beta(alpha, beta, grid), out / "alpha_beta.png"),
                    save_figure(plot_exceedance(p_exceed, grid, kappa), out / "exceedance.png"),
                    save_figure(plot_prior_curves(present, kappa=kappa), out / "prior_curves.png"),
                    save_figure(plot_label_map(labels, grid), out / "labels.png")]

        crs = grid.crs or "local frame"
        print(f"prior map: {grid.rows} x {grid.cols} cells of {grid.cell_size:g} m "
              f"({grid.width:g} m x {grid.height:g} m), south-west corner ({grid.x0:g}, {grid.y0:g}) m, "
              f"{crs}")
        print(f"{'label':<18}{'cells':>8}{'share':>8}{'alpha':>7}{'beta':>6}{f'Pr(K>{kappa:g})':>11}")
        for lab in LABELS:
            if counts[lab.id]:
                a, b = table[lab.name]
                print(f"{lab.name:<18}{counts[lab.id]:>8d}{counts[lab.id] / grid.size:>8.1%}"
                      f"{a:>7g}{b:>6g}{exceedance(a, b, kappa):>11.3f}")
        print(f"cells with Pr(K > {kappa:g}) > 0.5: {np.mean(p_exceed > 0.5):.1%}; "
              f"mean Pr(K > {kappa:g}): {np.mean(p_exceed):.3f}")
        if heights is not None:
            print(f"obstacles: tallest {obstacles.max():.1f} m, "
                  f"{np.mean(obstacles > 0):.1%} of cells above ground")
        print(f"wrote {len(written)} files to {out}: {', '.join(w.name for w in written)}")
        return 0

    p.set_defaults(func=run)


#: Every subcommand, in the order ``--help`` lists them.
COMMANDS = [_add_config, _add_prior]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="landsite",
        description="Find a safe landing site for a drone in a dense city "
                    "(multi-resolution probabilistic descent).",
    )
    from landsite import __version__

    parser.add_argument("--version", action="version", version=f"landsite {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``landsite`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except LandsiteError as exc:
        print(f"landsite {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"landsite {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
