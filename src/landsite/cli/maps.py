"""The subcommands about maps and the world: ``config``, ``prior``, ``city``, ``capture``, ``cache``."""

from __future__ import annotations

import sys

from landsite.cli.arguments import _out_arguments, _path, _seed


def _add_config(sub) -> None:
    p = sub.add_parser(
        "config",
        help="print or check the effective configuration",
        description="Validate a TOML configuration overlaid on the defaults (the files it names "
                    "must be regular files) and print the result with the unit, allowed range and "
                    "description of every parameter.",
    )
    p.add_argument("--config", type=_path, help="TOML file overlaid on the defaults")
    p.add_argument("--show", action="store_true",
                   help="print the effective configuration as commented TOML")

    def run(args) -> int:
        from landsite.config import check_named_files, format_config, load_config
        from landsite.errors import ConfigError
        from landsite.mission.reachability import reachability
        from landsite.prior import prior_table

        cfg = load_config(args.config)
        check_named_files(cfg)
        reach = reachability(cfg, prior_table(cfg.prior.table))
        if args.show:
            sys.stdout.write(format_config(cfg))
            sys.stdout.write("\n" + "".join(f"# {line}\n" for line in reach.format().splitlines()))
        if reach.problems():
            raise ConfigError("; ".join(reach.problems()))
        if not args.show:
            what = ("touchdowns unsafe" if cfg.mission.declare_on == "footprint" else
                    "sites with a cell not truly safe at the touchdown")
            print(f"configuration OK{f' ({args.config})' if args.config else ' (defaults)'}: a site is "
                  f"declared only when its {reach.declared} >= {1 - cfg.mission.risk:g} (mission.risk "
                  f"{cfg.mission.risk:g}: at most {cfg.mission.risk * 100:g} in 100 declared {what}); the "
                  f"best reachable site, {reach.best.label}, reaches {reach.best.best_site_probability:.4f}")
        return 0

    p.set_defaults(func=run)


#: The files of one ``landsite prior`` set (obstacles.tif only with --heights).
PRIOR_FILES = ("alpha.tif", "beta.tif", "exceedance.tif", "obstacles.tif", "alpha_beta.png",
               "exceedance.png", "prior_curves.png", "labels.png")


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
    p.add_argument("--labels", type=_path, required=True, metavar="FILE",
                   help="label-id raster (.tif/.tiff or .npy), ids of landsite.labels")
    p.add_argument("--heights", type=_path, metavar="FILE",
                   help="surface-height raster (m above ground) on the same grid")
    _out_arguments(p, "output directory")
    p.add_argument("--kappa", type=float, metavar="K",
                   help="fitness threshold in (0, 1) of the Pr(K > kappa) map (default: mission.kappa "
                        "of the configuration, 0.5 as in the paper's fig. 9)")
    p.add_argument("--config", type=_path, metavar="FILE",
                   help="TOML file overlaid on the defaults ([prior.table] overrides the priors)")

    def run(args) -> int:
        import numpy as np

        from landsite.belief.beta import check_kappa, exceedance
        from landsite.config import load_config
        from landsite.files import output_dir, staged_set
        from landsite.labels import LABELS
        from landsite.prior import prior_layers, prior_table, read_prior_map, write_geotiff

        cfg = load_config(args.config)
        kappa = float(check_kappa(cfg.mission.kappa if args.kappa is None else args.kappa))
        table = prior_table(cfg.prior.table)

        with output_dir(args.out, command="prior", owns=PRIOR_FILES, overwrite=args.overwrite,
                        inputs=[args.labels, args.heights]) as out:  # checked before any work
            prior = read_prior_map(args.labels, args.heights, cell_size=cfg.grid.cell_size)
            labels, grid = prior.label, prior.grid
            heights = None if args.heights is None else prior.height
            alpha, beta, obstacles = prior_layers(labels, heights, table)
            p_exceed = exceedance(alpha, beta, kappa)

            from landsite.report.plots import (
                plot_alpha_beta,
                plot_exceedance,
                plot_label_map,
                plot_prior_curves,
                save_figure,
            )

            ids = labels.astype(np.int64)
            counts = np.bincount(ids.ravel(), minlength=len(LABELS))
            present = {lab.name: table[lab.name] for lab in LABELS if counts[lab.id]}
            with staged_set(out, PRIOR_FILES) as stage:
                written = [write_geotiff(stage / "alpha.tif", alpha, grid),
                           write_geotiff(stage / "beta.tif", beta, grid),
                           write_geotiff(stage / "exceedance.tif", p_exceed, grid)]
                if heights is not None:
                    written.append(write_geotiff(stage / "obstacles.tif", obstacles, grid))
                written += [save_figure(plot_alpha_beta(alpha, beta, grid), stage / "alpha_beta.png"),
                            save_figure(plot_exceedance(p_exceed, grid, kappa), stage / "exceedance.png"),
                            save_figure(plot_prior_curves(present, kappa=kappa), stage / "prior_curves.png"),
                            save_figure(plot_label_map(labels, grid), stage / "labels.png")]

        crs = grid.crs or "local frame"
        print(f"prior map: {grid.rows} x {grid.cols} cells of {grid.cell_size:g} m "
              f"({grid.width:g} m x {grid.height:g} m), south-west corner ({grid.x0:g}, {grid.y0:g}) m, "
              f"{crs}")
        # alpha and beta may be tiny (the two-point priors of a calibration): a space always parts them
        print(f"{'label':<18}{'cells':>8}{'share':>8} {'alpha':>11} {'beta':>11}{f'Pr(K>{kappa:g})':>11}")
        for lab in LABELS:
            if counts[lab.id]:
                a, b = table[lab.name]
                print(f"{lab.name:<18}{counts[lab.id]:>8d}{counts[lab.id] / grid.size:>8.1%}"
                      f" {a:>11.6g} {b:>11.6g}{exceedance(a, b, kappa):>11.3f}")
        print(f"cells with Pr(K > {kappa:g}) > 0.5: {np.mean(p_exceed > 0.5):.1%}; "
              f"mean Pr(K > {kappa:g}): {np.mean(p_exceed):.3f}")
        if heights is not None:
            print(f"obstacles: tallest {obstacles.max():.1f} m, "
                  f"{np.mean(obstacles > 0):.1%} of cells above ground")
        print(f"wrote {len(written)} files to {out}: {', '.join(w.name for w in written)}")
        return 0

    p.set_defaults(func=run)


#: The files of one ``landsite city`` set.
CITY_FILES = ("dsm.tif", "labels.tif", "prior_labels.tif", "prior_heights.tif", "preview.png")


def _add_city(sub) -> None:
    p = sub.add_parser(
        "city",
        help="generate a procedural city and write its rasters, prior map and preview",
        description="Generate (or load from the cache) the procedural city of a seed and write its "
                    "truth layers at full texel resolution as north-up GeoTIFF (dsm.tif: surface "
                    "height in m; labels.tif: label ids), the operator's prior map at cell "
                    "resolution (prior_labels.tif, prior_heights.tif) and preview.png, a colour "
                    "label map with a legend.",
    )
    p.add_argument("--seed", type=_seed, required=True, help="city seed (same seed, same city)")
    _out_arguments(p, "output directory")
    p.add_argument("--config", type=_path, metavar="FILE",
                   help="TOML file overlaid on the defaults ([city] sets the size, texel, ...)")

    def run(args) -> int:
        import numpy as np

        from landsite.config import load_config
        from landsite.files import output_dir, staged_set
        from landsite.labels import LABELS
        from landsite.prior import write_geotiff
        from landsite.report.plots import plot_label_map, save_figure
        from landsite.world.city import load_city
        from landsite.world.prior_map import operator_prior_map, stale_statistics

        cfg = load_config(args.config)
        with output_dir(args.out, command="city", owns=CITY_FILES, overwrite=args.overwrite) as out:
            city = load_city(args.seed, cfg)
            prior = operator_prior_map(city, cfg)
            with staged_set(out, CITY_FILES) as stage:
                written = [write_geotiff(stage / "dsm.tif", city.height, city.grid),
                           write_geotiff(stage / "labels.tif", city.label, city.grid),
                           write_geotiff(stage / "prior_labels.tif", prior.label, prior.grid),
                           write_geotiff(stage / "prior_heights.tif", prior.height, prior.grid)]
                fig = plot_label_map(city.label, city.grid)
                fig.axes[0].set_title(f"City {args.seed}: true labels ({city.texel:g} m texels)")
                written.append(save_figure(fig, stage / "preview.png", dpi=150))

        g = city.grid
        counts = np.bincount(city.label.ravel(), minlength=len(LABELS))
        print(f"city {args.seed}: {g.width:g} m x {g.height:g} m, {g.rows} x {g.cols} texels of "
              f"{g.cell_size:g} m; tallest surface {float(city.height.max()):.1f} m; "
              f"{len(city.transients) if city.transients is not None else 0} moving transients")
        for lab in LABELS:
            if counts[lab.id]:
                print(f"  {lab.name:<18}{counts[lab.id] / g.size:>7.1%}")
        stale = stale_statistics(city, prior)
        print(f"prior map: {prior.grid.rows} x {prior.grid.cols} cells of {prior.grid.cell_size:g} m; "
              f"{stale.n_stale} of {stale.n_pavement} pavement cells stale ({stale.share:.1%})")
        print(f"wrote {len(written)} files to {out}: {', '.join(w.name for w in written)}")
        return 0

    p.set_defaults(func=run)


#: The files of one ``landsite capture`` set.
CAPTURE_FILES = ("rgb.png", "depth.npy", "labels.png", "labels.npy", "frame.json")


def _add_capture(sub) -> None:
    p = sub.add_parser(
        "capture",
        help="capture one RGB-D frame with its true labels in a procedural city",
        description="Place the downward camera of the embedded simulator at (x, y, altitude) over "
                    "the city of a seed and capture one frame. Writes rgb.png, depth.npy (planar "
                    "depth, m, float32, NaN where rays miss), labels.png (colour-coded), labels.npy "
                    "(majority true label per pixel, uint8) and frame.json (pose, camera-to-world "
                    "transform, intrinsics as fx, fy, cx, cy, width, height). The camera is placed "
                    "exactly; with --navigation-noise the frame's pose is the navigation's belief.",
    )
    p.add_argument("--seed", type=_seed, required=True, help="city seed")
    p.add_argument("--x", type=float, required=True, help="camera x, east (m, world frame)")
    p.add_argument("--y", type=float, required=True, help="camera y, north (m, world frame)")
    p.add_argument("--altitude", type=float, required=True,
                   help="camera height above the ground z = 0 (m, > 0)")
    p.add_argument("--yaw", type=float, default=0.0,
                   help="heading (deg): 0 puts the top of the image east, counter-clockwise")
    _out_arguments(p, "output directory")
    p.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    p.add_argument("--navigation-noise", action="store_true",
                   help="apply the [flight] navigation error to the frame's pose (default: exact)")

    def run(args) -> int:
        import json
        import math

        import numpy as np
        from PIL import Image

        from landsite.config import load_config, replace
        from landsite.errors import InputError
        from landsite.files import atomic_path, output_dir, staged_set, write_text_atomic
        from landsite.labels import BY_ID, colourise
        from landsite.sim.embedded import EmbeddedSimulator
        from landsite.world.city import city_grid
        from landsite.world.flight import check_envelope
        from landsite.world.render import majority_label

        if not math.isfinite(args.yaw):
            raise InputError(f"--yaw must be finite, got {args.yaw!r}")
        cfg = load_config(args.config)
        if not args.navigation_noise:
            cfg = replace(cfg, flight={"navigation_noise": False})
        # the city's area is known before the city is built: a position outside it is refused at once
        check_envelope([args.x, args.y, args.altitude], city_grid(cfg).bounds, cfg.flight,
                       "camera position (--x, --y, --altitude)")
        with output_dir(args.out, command="capture", owns=CAPTURE_FILES, overwrite=args.overwrite) as out:
            sim = EmbeddedSimulator(cfg, args.seed)
            sim.place([args.x, args.y, args.altitude], math.radians(args.yaw))
            frame = sim.capture()
            labels = majority_label(sim.truth(frame))
            meta = {"seed": args.seed,
                    "requested": {"x": args.x, "y": args.y, "altitude": args.altitude,
                                  "yaw_deg": args.yaw},
                    "navigation_noise": bool(args.navigation_noise),
                    **frame.metadata()}
            with staged_set(out, CAPTURE_FILES) as stage:
                with atomic_path(stage / "rgb.png") as tmp:
                    Image.fromarray(frame.rgb).save(tmp)
                with atomic_path(stage / "depth.npy") as tmp:
                    np.save(tmp, frame.depth)
                with atomic_path(stage / "labels.png") as tmp:
                    Image.fromarray(colourise(labels)).save(tmp)
                with atomic_path(stage / "labels.npy") as tmp:
                    np.save(tmp, labels)
                write_text_atomic(stage / "frame.json", json.dumps(meta, indent=2) + "\n")

        k = frame.intrinsics
        valid = np.isfinite(frame.depth)
        counts = np.bincount(labels.ravel(), minlength=len(BY_ID))
        top = ", ".join(f"{BY_ID[int(i)].name} {counts[i] / labels.size:.0%}"
                        for i in np.argsort(counts)[::-1][:4] if counts[i])
        print(f"frame of city {args.seed} at ({args.x:g}, {args.y:g}, {args.altitude:g}) m, yaw "
              f"{args.yaw:g} deg: {k.width} x {k.height} px, GSD {k.gsd(args.altitude) * 100:.1f} cm/px "
              f"at nadir; depth {np.nanmin(frame.depth) if valid.any() else float('nan'):.1f}.."
              f"{np.nanmax(frame.depth) if valid.any() else float('nan'):.1f} m ({valid.mean():.0%} hit)")
        print(f"labels: {top}")
        print(f"wrote {len(CAPTURE_FILES)} files to {out}: {', '.join(CAPTURE_FILES)}")
        return 0

    p.set_defaults(func=run)


def _add_cache(sub) -> None:
    p = sub.add_parser(
        "cache",
        help="show or prune the cache of generated cities and their lighting layers",
        description="The cache ($LANDSITE_CACHE, default ~/.cache/landsite) keeps generated cities "
                    "and their renderers' lighting layers, about 240 MB per 1 km city, each file "
                    "named with the code version that wrote it and checked against a digest of its "
                    "content when read. It trims itself to $LANDSITE_CACHE_MAX_GB (4 GiB) after each "
                    "write, files of old code versions first, then the least recently used. --show "
                    "lists it; --prune removes every file of an old code version and the temporary "
                    "files of killed writers, then trims it to its limit.",
    )
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--show", action="store_true", help="list the cache's files and their sizes")
    what.add_argument("--prune", action="store_true",
                      help="remove files of old code versions and stale temporaries, then trim")

    def run(args) -> int:
        from landsite.world.cache import describe, prune

        if args.prune:
            removed = prune()
            print(f"removed {len(removed)} files" + "".join(f"\n  {p.name}" for p in removed))
        sys.stdout.write(describe())
        return 0

    p.set_defaults(func=run)
