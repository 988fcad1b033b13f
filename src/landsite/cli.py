"""The ``landsite`` command line: one subcommand per job.

Each subcommand is an ``_add_<name>(subparsers)`` function below that declares its arguments and
sets ``func``; heavy modules are imported inside the handlers so that ``--help`` stays instant.

A command that fails prints one line, ``landsite <command>: error: ...``, and exits with 2 when the
input was bad (:class:`~landsite.errors.ConfigError`, ``InputError``, ``FileFormatError``,
``GeometryError``) or 1 when the environment failed it (``SimulatorError``,
``MissingDependencyError``, ``SchedulerError``, ``BusyError``, an ``OSError`` such as a full disk or a
denied permission, named with its path); ``landsite --debug <command>`` adds the traceback.
"""

from __future__ import annotations

import argparse
import errno
import sys
import time
import traceback
import warnings
from pathlib import Path

from landsite.app.parts import SENSORS, SIMULATORS
from landsite.errors import EXIT_BAD_INPUT, EXIT_ENVIRONMENT, LandsiteError
from landsite.validate import MAX_SEED, clipped, whole_number

#: A failing command's one line (prefix included) is shorter than this many characters.
MESSAGE_LIMIT = 300


class _Parser(argparse.ArgumentParser):
    """The argument parser of every (sub)command: a bad argument is one line, ``landsite fly: error:
    argument --seed: ... (landsite fly --help lists the arguments)``, and exit status 2."""

    def error(self, message: str):
        tail = f" ({self.prog} --help lists the arguments)"
        room = MESSAGE_LIMIT - 1 - len(self.prog) - len(tail) - len(": error: ")
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {clipped(message, room)}{tail}\n")


def _path(text: str) -> Path:
    """An argument that names a file or folder: not empty, no NUL character."""
    if not text.strip():
        raise argparse.ArgumentTypeError("the path is empty: name a file or folder")
    if "\x00" in text:
        raise argparse.ArgumentTypeError("the path holds a NUL character")
    return Path(text)


def _int_in(lo: int, hi: int):
    """An integer argument in [lo, hi] (seeds, counts, sizes: the fixed-width types and the resources
    they reach are bounded before anything runs)."""
    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{clipped(repr(text), 40)} is not an integer") from None
        try:
            return whole_number("the value", value, lo, hi)
        except LandsiteError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return integer


def _config_int(section: str, key: str):
    """An integer argument that sets (or stands for) the parameter ``section.key``: the range is the
    configuration's (:func:`landsite.config.param_range`), read when the argument is parsed."""
    def integer(text: str) -> int:
        from landsite.config import param_range

        return _int_in(*param_range(section, key))(text)

    return integer


#: A seed argument: an unsigned 32-bit integer (:data:`landsite.validate.MAX_SEED`).
_seed = _int_in(0, MAX_SEED)


def _out_arguments(p, help: str, *, default: Path | None = None) -> None:
    """``--out DIR`` and ``--overwrite``, the output folder of a command (landsite.files.output_dir)."""
    if default is None:
        p.add_argument("--out", type=_path, required=True, metavar="DIR", help=help)
    else:
        p.add_argument("--out", type=_path, default=default, metavar="DIR", help=help)
    p.add_argument("--overwrite", action="store_true",
                   help="write into an --out that another landsite command wrote, or that holds other "
                        "files (the files this command writes are replaced; the rest stay); without it "
                        "such a folder is refused")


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
            print(f"configuration OK{f' ({args.config})' if args.config else ' (defaults)'}: a site is "
                  f"declared only when its touchdown is truly safe with probability >= "
                  f"{1 - cfg.mission.risk:g} (mission.risk {cfg.mission.risk:g}: at most "
                  f"{cfg.mission.risk * 100:g} in 100 declared touchdowns unsafe); the best reachable "
                  f"site, {reach.best.label}, reaches {reach.best.best_site_probability:.4f}")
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


#: What a data set folder holds (landsite.segmentation.dataset): its manifest and shards.
DATASET_FILES = ("manifest.json", "*.npz")


def _add_dataset(sub) -> None:
    p = sub.add_parser(
        "dataset",
        help="render segmentation training data from the simulator (or convert a user's folder)",
        description="Render --frames views of each of --cities seeded cities (altitudes, positions, "
                    "yaw and attitude noise drawn as the [segmentation] section says) into compressed "
                    "shards with a manifest; train / val / test are split by city seed. With "
                    "--from-folder, convert a folder of images/ and labels/ with a --mapping file "
                    "instead.",
    )
    _out_arguments(p, "output directory")
    p.add_argument("--cities", type=_int_in(3, 100_000), help="number of cities (>= 3)")
    p.add_argument("--frames", type=_int_in(1, 1_000_000), help="views per city")
    p.add_argument("--size", type=_config_int("segmentation", "image_size_px"),
                   help="image edge in pixels (default segmentation.image_size_px)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the views, noise and split")
    p.add_argument("--first-seed", type=_seed, help="seed of the first city (default "
                   "segmentation.first_city_seed)")
    p.add_argument("--soft", action="store_true", help="also store the class coverage fractions")
    p.add_argument("--from-folder", type=_path, help="a folder with images/ and labels/ to convert")
    p.add_argument("--mapping", type=_path, help="label-mapping file (JSON or TOML) for --from-folder")
    p.add_argument("--config", type=_path, help="TOML file overlaid on the defaults")

    def run(args) -> int:
        from landsite.config import load_config
        from landsite.errors import InputError
        from landsite.files import output_dir
        from landsite.segmentation import dataset
        from landsite.sim.training import write_dataset

        cfg = load_config(args.config)
        if args.from_folder is not None:
            if args.mapping is None:
                raise InputError("--from-folder needs --mapping")
            with output_dir(args.out, command="dataset", owns=DATASET_FILES, overwrite=args.overwrite,
                            inputs=[args.from_folder, args.mapping]) as out:
                m = dataset.write_user_dataset(args.from_folder, args.mapping, out, cfg, size=args.size,
                                               seed=args.seed)
        else:
            if args.cities is None or args.frames is None:
                raise InputError("give --cities and --frames (or --from-folder and --mapping)")
            from rich.progress import Progress

            with output_dir(args.out, command="dataset", owns=DATASET_FILES, overwrite=args.overwrite) \
                    as out, Progress(disable=not sys.stderr.isatty()) as bar:
                task = bar.add_task("rendering", total=args.cities)

                def tick(done: int, total: int, what: str) -> None:
                    bar.update(task, completed=done, description=what)
                    if not sys.stderr.isatty():
                        print(f"{done}/{total} {what}", flush=True)

                m = write_dataset(out, args.cities, args.frames, cfg, size=args.size,
                                  seed=args.seed, first_city_seed=args.first_seed, soft=args.soft,
                                  progress=tick)
        n = {s: sum(1 for i in m["images"] if i["split"] == s) for s in dataset.SPLITS}
        print(f"wrote {len(m['images'])} images ({', '.join(f'{k} {v}' for k, v in n.items())}) "
              f"to {args.out}")
        return 0

    p.set_defaults(func=run)


def _add_train_segmenter(sub) -> None:
    p = sub.add_parser(
        "train-segmenter",
        help="train, calibrate and score the BiSeNet segmenter",
        description="Train BiSeNet on a data set made by `landsite dataset` (AdamW, class-balanced "
                    "loss, auxiliary heads, checkpoints), fit its softmax temperature on the "
                    "validation cities, score it on the test cities, and write the weights with a "
                    "JSON sidecar (architecture, SHA-256, the model card's figures).",
    )
    p.add_argument("--data", type=_path, required=True, help="data set directory")
    p.add_argument("--out", type=_path, required=True, help="weights file to write (.pt; sidecar .json)")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--steps", type=_int_in(1, 10**9), help="training steps (default segmentation.steps)")
    length.add_argument("--epochs", type=float, help="passes over the training split instead of steps")
    p.add_argument("--width", type=float, help="channel multiplier (default segmentation.width)")
    p.add_argument("--detail", type=_config_int("segmentation", "detail"),
                   help="channels of the 1/4-resolution detail head, 0 for none "
                   "(default segmentation.detail)")
    p.add_argument("--height", action=argparse.BooleanOptionalAction, default=None,
                   help="read each pixel's height above the ground (from depth and pose) as a fourth "
                   "input channel; --no-height for RGB only, e.g. a user's folder without depth "
                   "(default segmentation.height)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the weights, batches and augmentation")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint if there is one")
    p.add_argument("--init", type=_path, help="fine-tune: start from this weights file (same width; "
                   "a detail head or the height channel may be added) instead of seeded weights")
    p.add_argument("--lr", type=float, help="peak learning rate (default segmentation.learning_rate)")
    p.add_argument("--checkpoint", type=_path, help="checkpoint file (default "
                   "DATA/checkpoints/<out stem>.ckpt)")
    p.add_argument("--device", help="torch device, e.g. cpu or cuda (default: the GPU if present)")
    p.add_argument("--threads", type=_config_int("segmentation", "threads"),
                   help="torch CPU threads (default segmentation.threads)")
    p.add_argument("--card", type=_path, help="also write the model card (Markdown) here")
    p.add_argument("--stop-at", type=_int_in(0, 10**9),
                   help="stop after this step with a checkpoint (continue "
                   "later with --resume)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or progress lines")
    p.add_argument("--config", type=_path, help="TOML file overlaid on the defaults")

    def run(args) -> int:
        from landsite.config import load_config, replace
        from landsite.segmentation.train import describe_weights, train
        from landsite.sim.training import measure_check_set

        cfg = load_config(args.config)
        given = {"learning_rate": args.lr, "detail": args.detail, "height": args.height}
        if any(v is not None for v in given.values()):
            cfg = replace(cfg, segmentation={k: v for k, v in given.items() if v is not None})
        result = train(args.data, args.out, cfg, steps=args.steps, epochs=args.epochs,
                       width=args.width, seed=args.seed, resume=args.resume,
                       checkpoint=args.checkpoint, device=args.device, threads=args.threads,
                       progress=not args.no_progress, card=args.card, stop_at=args.stop_at,
                       init=args.init, check=lambda seg, sidecar: measure_check_set(seg, sidecar, cfg))
        if result.weights is not None:
            print(describe_weights(result.weights))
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


def _fly_arguments(p, strategies) -> None:
    """The arguments of `landsite fly` (and `landsite record`)."""
    p.add_argument("--seed", type=_seed, default=0, help="city and mission seed (default 0)")
    p.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    p.add_argument("--sensor", choices=SENSORS, default=None,
                   help="segmenter: bisenet (the shipped weights) or oracle (truth degraded like a "
                        "net); default: bisenet when its shipped weights exist, else oracle")
    p.add_argument("--belief", choices=("gbd", "binomial"), default=None,
                   help="belief model (default: mission.belief of the configuration, gbd; binomial is "
                        "the paper's conjugate update)")
    p.add_argument("--strategy", choices=tuple(strategies), default="ours",
                   help="flight computer: " + "; ".join(f"{s.name}: {s.summary}"
                                                        for s in strategies.values()))
    p.add_argument("--out", type=_path, default=Path("out/fly"), metavar="DIR",
                   help="output directory (default out/fly)")
    p.add_argument("--resume", action="store_true",
                   help="continue the mission saved in --out/state (same seed, sensor, belief, config)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh even where --out holds an unfinished mission (which is lost), or "
                        "write into an --out that another landsite command wrote; without it such a "
                        "folder is refused")
    p.add_argument("--sim", choices=SIMULATORS, default="embedded",
                   help="where to fly: the embedded procedural city (default) or a running AirSim")
    p.add_argument("--airsim-host", metavar="HOST", help="AirSim RPC server address (airsim.host)")
    p.add_argument("--airsim-port", type=_config_int("airsim", "port"), metavar="PORT",
                   help="AirSim RPC port (airsim.port)")
    p.add_argument("--mavlink", metavar="CONNECTION",
                   help="fly through the autopilot (PX4, ArduPilot) at this MAVLink connection, e.g. "
                        "udpout:127.0.0.1:14540 (mavlink.connection); --sim plays the camera")
    p.add_argument("--mcap", type=Path, metavar="FILE",
                   help="also write the mission as MCAP with Foxglove's schemas (images, belief and "
                        "exceedance grids per level, the path and the site, the decisions; "
                        "landsite[foxglove])")


def _add_fly(sub) -> None:
    from landsite.app.strategies import STRATEGIES

    fly = sub.add_parser(
        "fly",
        help="fly a landing mission over the embedded city or in AirSim (the main job)",
        description="Fly the multi-resolution descent over the procedural city of a seed: survey "
                    "the region around the destination from the highest level the start altitude "
                    "reaches (never above mission.ceiling_m), descend over the best candidate sites "
                    "level by level (best first by expected time to touchdown plus a distance cost, "
                    "going back to candidates a budget cut, widening the region ring by ring when "
                    "none is left), confirm the best site with one capture right above it at the "
                    "lowest level, and land when its touchdown is truly safe with probability >= "
                    "1 - mission.risk. Writes mission.json (outcome, site, truth at the true "
                    "touchdown and on the declared site, every batch, planned and flown time per "
                    "phase, costs, compute time per stage, the decision log), report.html "
                    "(self-contained) and descent.gif into "
                    "--out; the mission state is saved after every frame under --out/state, so an "
                    "interrupted mission continues with --resume. One run writes into an --out at a "
                    "time; a fresh run replaces a finished mission there, an unfinished one only "
                    "with --overwrite. --strategy flies one of the evaluation's other strategies "
                    "instead. --sim airsim flies in a running AirSim "
                    "(the [airsim] section: prior rasters, origin, camera); --record DIR writes what "
                    "the sensing pipeline saw for `landsite replay`; --mavlink flies the mission through "
                    "an autopilot, the simulator playing its camera (docs/airsim.md).",
    )
    fly.add_argument("--record", type=_path, metavar="DIR",
                     help="write a recording of the flight (frames, level closes) into this new directory")
    record = sub.add_parser(
        "record",
        help="fly a mission and record what its sensing pipeline saw (for landsite replay)",
        description="`landsite fly --record DIR`: fly the mission (every option of `landsite fly`, in "
                    "any simulator) and write its frames (rgb, depth, camera-to-world transform, "
                    "intrinsics, timestamp, altitude, level) and level closes into DIR, the folder "
                    "format of docs/airsim.md that `landsite replay` reads.",
    )
    record.add_argument("record", type=_path, metavar="DIR", help="the new recording's directory")
    for p in (fly, record):
        _fly_arguments(p, STRATEGIES)

    def run(args) -> int:
        from rich.console import Console

        from landsite.app.fly import fly_mission
        from landsite.config import load_config, replace
        from landsite.errors import ConnectionLostError

        cfg = load_config(args.config)
        given = {"host": args.airsim_host, "port": args.airsim_port}
        if any(v is not None for v in given.values()):
            cfg = replace(cfg, airsim={k: v for k, v in given.items() if v is not None})
        console = Console(stderr=True, soft_wrap=True)

        def progress(event: str, info: dict) -> None:
            if event == "start":
                what = (f"belief {info['belief']}, levels {', '.join(f'{h:g}' for h in info['levels'])} m, "
                        f"declares at probability >= {1 - info['risk']:g} (best reachable site "
                        f"{info['best_site_probability']:.4f})"
                        if "levels" in info else f"strategy {info['strategy']}")
                console.print(f"[bold]landsite fly[/]: seed {info['seed']}, sensor [bold]{info['sensor']}[/]"
                              f"{'' if args.sensor or not info['uses_network'] else ' (default)'}, {what}")
            elif event == "build":
                console.print("building the city ...")
            elif event == "resume":
                console.print("replaying the saved mission ...")
            elif event == "batch":
                console.print(f"[cyan]batch {info.get('batch')}: level {info.get('level')}[/] at "
                              f"{info.get('altitude_m'):g} m ({info.get('kind')}): "
                              + (f"{info.get('required')} cells of {info.get('candidates')} candidate sites, "
                                 if info.get("kind") != "confirm" else "")
                              + f"{info.get('captures')} captures"
                              + (f", planned {info['estimated_time_s']:.0f} s"
                                 + (f" of {info['budget_s']:.0f} s" if "budget_s" in info else "")
                                 if "estimated_time_s" in info else "")
                              + (f", {info['budget_cut']} cut by the budget" if info.get("budget_cut")
                                 else ""))
            elif event == "frame":
                console.print(f"  frame {info['frame_id']:>3} {info['purpose']:<11} "
                              f"({info['x']:7.1f}, {info['y']:7.1f}, {info['altitude']:5.1f}) m, t = "
                              f"{info['t']:6.1f} s", highlight=False)
            elif event == "decision":
                console.print(f"  [yellow]{info['from']} -> {info['to']}[/] ({info['event']}): {info['why']}",
                              highlight=False)

        try:
            record = fly_mission(cfg, args.seed, sensor=args.sensor, belief=args.belief,
                                 strategy=args.strategy, out=args.out, progress=progress,
                                 resume=args.resume, overwrite=args.overwrite, simulator=args.sim,
                                 recording=args.record,
                                 mavlink=args.mavlink, mcap=args.mcap)
        except (KeyboardInterrupt, ConnectionLostError) as exc:
            why = "interrupted" if isinstance(exc, KeyboardInterrupt) else "the simulator went away"
            console.print(f"[red]{why}[/]: the mission state is saved in {args.out / 'state'}; "
                          f"continue with: landsite fly --seed {args.seed} --out {args.out} --resume"
                          + (f" --config {args.config}" if args.config else "")
                          + (f" --sensor {args.sensor}" if args.sensor else "")
                          + (f" --belief {args.belief}" if args.belief else "")
                          + (f" --strategy {args.strategy}" if args.strategy != "ours" else "")
                          + (f" --sim {args.sim}" if args.sim != "embedded" else "")
                          + (f" --airsim-host {args.airsim_host}" if args.airsim_host else "")
                          + (f" --airsim-port {args.airsim_port}" if args.airsim_port else "")
                          + (f" --mavlink {args.mavlink}" if args.mavlink else "")
                          + ("; --record and --mcap write a whole mission and cannot continue one, so the "
                             "resumed mission goes without them" if args.record or args.mcap else ""))
            raise
        site, td, fl = record["site"], record["touchdown"], record["flight"]
        score = ("" if site is None or site.get("score") is None else
                 f", declared safe with probability {site['score']:.4f}")
        verdict = {True: "SAFE", False: "UNSAFE", None: "not judged (no truth)"}
        console.print(f"[bold]outcome: {record['outcome']}[/]"
                      + (f", site ({site['x']:.1f}, {site['y']:.1f}) m{score}" if site else "")
                      + (f", truth at touchdown: {verdict[td['site_safe']]}"
                         f" (error {td['error_m']:.2f} m)" if td else "")
                      + (f"; declared site {record['site_cells_safe']}/{len(site['cells'])} cells truly safe"
                         if record.get("site_cells_safe") is not None else ""))
        stages = ", ".join(f"{k} {v:.1f}" for k, v in record["compute_s"].items() if k != "total")
        console.print(f"flight {fl['time_s']:.0f} s, {fl['path_length_m']:.0f} m, "
                      f"{fl['energy_j'] / 1e3:.1f} kJ, {fl['frames']} frames; compute "
                      f"{record['compute_s']['total']:.1f} s ({stages}); sensor {record['sensor']}")
        console.print("wrote " + ", ".join(record["outputs"].values()))
        return 0

    for p in (fly, record):
        p.set_defaults(func=run)


def _add_evaluate(sub) -> None:
    from landsite.app.strategies import STRATEGIES

    p = sub.add_parser(
        "evaluate",
        help="fly every strategy on the same seeded missions (Monte Carlo, on Dask)",
        description="Fly --runs missions (seeds --seed-start ...) of each strategy with the same "
                    "simulator, sensor and evaluator, on a Dask LocalCluster of --workers processes "
                    "(or a running scheduler), and write results.parquet (one row per strategy and "
                    "seed), summary.md (rates with 95% Clopper-Pearson bounds, costs against the "
                    "omniscient floor, the reliability of the declared score) and plots into --out. "
                    "The omniscient floor is always flown beside the strategies asked for. An "
                    "interrupted evaluation continues with --resume, which may also add seeds or "
                    "strategies. Strategies: " + "; ".join(f"{s.name}: {s.summary}"
                                                            for s in STRATEGIES.values()),
    )
    _add_plan_arguments(p, "missions per strategy (seeds)")
    _out_arguments(p, "evaluation directory")
    p.add_argument("--resume", action="store_true", help="continue the evaluation in --out")

    def run(args) -> int:
        from landsite.config import load_config, replace
        from landsite.experiments.montecarlo import Plan, evaluate, placement, threads_per_worker
        from landsite.experiments.summary import outcome_class, summarise

        cfg = load_config(args.config)
        if args.city_size is not None:
            cfg = replace(cfg, city={"size_m": args.city_size})
        plan = Plan.make(args.strategies, args.runs, args.seed_start, args.sensor, cfg)
        threads = threads_per_worker(args.workers, args.threads, args.scheduler is not None)
        started = time.perf_counter()
        first = {}

        def progress(done: int, total: int, row) -> None:
            if row is None:
                first["done"] = done
                print(f"landsite evaluate: {total} missions ({', '.join(plan.strategies)} x "
                      f"{len(plan.seeds)} seeds, sensor {plan.sensor}), {done} already flown; "
                      + placement(args.workers, threads, args.scheduler),
                      file=sys.stderr, flush=True)
                return
            now = done - first["done"]
            rate = (time.perf_counter() - started) / max(now, 1)
            eta = rate * (total - done)
            what = outcome_class(row).replace("_", " ")
            print(f"  {done}/{total} {row['strategy']} seed {row['seed']}: {what}"
                  + (f", {row['flight_time_s']:.0f} s flown" if row["flight_time_s"] is not None else "")
                  + f" (ETA {_hms(eta)})",
                  file=sys.stderr, flush=True)

        result = evaluate(plan, args.out, workers=args.workers, scheduler=args.scheduler, threads=threads,
                          resume=args.resume, progress=progress, overwrite=args.overwrite)
        for s in summarise(result.rows):
            print(f"{s.strategy:<12} {s.missions:>5} missions: landed safe {s.rate('landed_safe'):.1%}, "
                  f"unsafe {s.rate('landed_unsafe'):.1%} (95% upper {s.unsafe_upper95:.2%}), no site "
                  f"{s.rate('no_site'):.1%}; median time {s.time_median_s:.0f} s "
                  f"({s.ratio_median:.1f}x omniscient)")
        print(f"wrote {', '.join(str(p) for p in result.files.values())}")
        if result.errors:
            print(f"landsite evaluate: {len(result.errors)} missions raised an error (see "
                  f"{args.out / 'summary.md'}); --resume flies them again", file=sys.stderr)
            return 1
        return 0

    p.set_defaults(func=run)


def _add_plan_arguments(p, runs_help: str) -> None:
    """The arguments of an evaluation plan and where it runs (``evaluate``, ``experiment robustness``)."""
    from landsite.app.strategies import STRATEGIES

    p.add_argument("--strategies", required=True, metavar="LIST",
                   help=f"comma-separated strategies ({', '.join(STRATEGIES)})")
    p.add_argument("--runs", type=_int_in(1, 1_000_000), required=True, metavar="N", help=runs_help)
    p.add_argument("--seed-start", type=_seed, required=True, metavar="S", help="first seed")
    p.add_argument("--sensor", choices=("oracle", "bisenet"), required=True,
                   help="segmenter of the strategies that use one")
    p.add_argument("--city-size", type=float, metavar="M", help="city edge (m): city.size_m")
    p.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=_int_in(0, 1 << 20), default=2, metavar="K",
                       help="processes of the local Dask cluster (default 2; 0: no Dask, in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (its workers need landsite)")
    p.add_argument("--threads", type=_int_in(1, 256), metavar="T",
                   help="threads of each worker's missions in torch, numba and BLAS (default: the cores "
                        "shared out among the workers, workers x threads = cores; 1 on a --scheduler)")


def _add_calibrate(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="measure the sensor model, the priors and the site model on calibration cities",
        description="Fly every configured level over a region of each calibration city (seeds "
                    "--seed-start ... from 50000 up, apart from mission, evaluation and training "
                    "seeds), take each cell's trial as a mission does, pair it with the cell's truth, "
                    "and fit by maximum likelihood the hit and false-alarm rates and the GBD dependence "
                    "per level and per label group (with a likelihood-ratio test against one pooled "
                    "sensor), each label's prior Pr(safe), and the site model (the probability of a "
                    "safe touchdown against the union bound over a site's cells). Writes into --out "
                    "calibration.toml (a fragment `landsite fly --config` accepts), calibration.json "
                    "(provenance: weights SHA-256, cities, counts, 95%% intervals, parameter "
                    "recovery), report.md and figures. Each city is kept in --out/cities, so an "
                    "interrupted run goes on where it stopped when started again.",
    )
    p.add_argument("--sensor", choices=SENSORS, required=True, help="the segmenter measured")
    p.add_argument("--cities", type=_int_in(2, 50_000), required=True, metavar="N",
                   help="calibration cities (>= 2)")
    p.add_argument("--seed-start", type=_seed, default=50000, metavar="S",
                   help="first calibration seed (default 50000)")
    p.add_argument("--region", type=float, default=240.0, metavar="M",
                   help="edge of the square region flown in each city (m, default 240)")
    p.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    _out_arguments(p, "calibration directory")

    def run(args) -> int:
        from landsite.config import load_config
        from landsite.experiments.calibrate import run_calibration

        cfg = load_config(args.config)
        started = time.perf_counter()

        def progress(event: str, info: dict) -> None:
            if event == "city":
                done = info["index"]
                eta = ("" if not done else
                       f" (ETA {_hms((time.perf_counter() - started) / done * (info['cities'] - done))})")
                print(f"  city {done + 1}/{info['cities']} seed {info['seed']}"
                      + (": collected before" if info["cached"] else eta), file=sys.stderr, flush=True)
            elif event == "level":
                print(f"    level {info['level']} ({info['altitude_m']:g} m): {info['captures']} captures",
                      file=sys.stderr, flush=True)
            elif event == "fit":
                print(f"  fitting {info['cities']} cities", file=sys.stderr, flush=True)

        command = (f"landsite calibrate --sensor {args.sensor} --cities {args.cities} --seed-start "
                   f"{args.seed_start} --region {args.region:g}"
                   + (f" --config {args.config}" if args.config else "") + " --out DIR")
        files = run_calibration(cfg, args.sensor, range(args.seed_start, args.seed_start + args.cities),
                                args.out, region_m=args.region, command=command, progress=progress,
                                overwrite=args.overwrite)
        print(f"wrote {', '.join(str(f) for f in files.values())}")
        return 0

    p.set_defaults(func=run)


def _add_replay(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="rebuild a recorded flight's belief maps, with no simulator",
        description="Feed the frames and level closes of a recording (`landsite fly --record`, or one "
                    "written by hand from a real flight: docs/airsim.md), or of a ROS 2 bag (--bag), "
                    "through the sensing pipeline "
                    "with BiSeNet, and write the belief grid (belief.npz), Pr(K > kappa) after each "
                    "level close (level_maps.npz), replay.json and report.html into --out. With the "
                    "live flight's segmenter the maps are the live mission's, bit for bit.",
    )
    p.add_argument("recording", type=_path, metavar="RECORDING", nargs="?",
                   help="the recording's directory (or --bag)")
    p.add_argument("--bag", type=_path, metavar="FILE",
                   help="replay a ROS 2 bag instead (its folder or storage file; the [bag] section names "
                        "its topics; needs --prior; landsite[ros])")
    p.add_argument("--mcap", type=_path, metavar="FILE",
                   help="also write the replay as MCAP with Foxglove's schemas (landsite[foxglove])")
    _out_arguments(p, "output directory (taken before the replay starts; not inside the recording)")
    p.add_argument("--config", type=_path, metavar="FILE",
                   help="TOML file overlaid on the defaults, instead of the recording's configuration")
    p.add_argument("--prior", type=_path, metavar="LABELS",
                   help="the operator's label raster (GeoTIFF, or .npy in grid order) instead of the "
                        "recording's prior map")
    p.add_argument("--dsm", type=_path, metavar="DSM", help="surface heights (m) on the --prior grid")

    def run(args) -> int:
        from landsite.app import fly, parts
        from landsite.config import load_config
        from landsite.errors import InputError
        from landsite.files import output_dir
        from landsite.report.replay import REPLAY_FILES, write_replay
        from landsite.sim.recording import Recording, replay

        if args.dsm is not None and args.prior is None:
            raise InputError("--dsm needs --prior (the label raster it belongs to)")
        if (args.recording is None) == (args.bag is None):
            raise InputError("give a RECORDING directory or --bag FILE (one of them)")
        if args.bag is not None and args.prior is None:
            raise InputError("--bag needs --prior LABELS (a bag holds no prior map)")
        if args.mcap is not None:
            fly.check_mcap_path(args.mcap)
        cfg = None if args.config is None else load_config(args.config)
        prior = None if args.prior is None else (args.prior, args.dsm)
        with output_dir(args.out, command="replay", owns=tuple(REPLAY_FILES.values()),
                        overwrite=args.overwrite,
                        inputs=[args.recording, args.bag, args.prior, args.dsm]) as out:
            if args.bag is not None:
                from landsite.sim.rosbag import load_bag

                rec = load_bag(args.bag, load_config(args.config) if cfg is None else cfg, prior)
            else:
                rec = Recording.load(args.recording, cfg, prior)
            log = None
            if args.mcap is not None:
                from landsite.report.mcap_log import McapLog

                log = McapLog(args.mcap, rec.cfg.mission.kappa)
            segmenter = parts.make_segmenter("bisenet", None, rec.cfg, rec.seed or 0)

            def tick(done: int, total: int) -> None:
                if done == total or done % 25 == 0:
                    print(f"  {done}/{total} events", file=sys.stderr, flush=True)

            try:
                if log is not None:
                    log.start(rec.prior.grid, rec.prior, rec.intrinsics)
                result = replay(rec, segmenter, progress=tick, events=log)
            finally:
                if log is not None:
                    log.close()
            paths = write_replay(result, rec, out)
        print(f"replayed {result.frames} frames ({result.sensed} sensed) and {len(result.closes)} level "
              f"closes of {args.bag or args.recording}")
        for c in result.closes:
            print(f"  level {c['level']} ({c['altitude_m']:g} m): {c['frames']} frames, {c['trials']} "
                  f"trials, {c['successes']} successes")
        print("wrote " + ", ".join(str(v) for v in [*paths.values(), *([args.mcap] if log else [])]))
        return 0

    p.set_defaults(func=run)


def _add_airsim(sub) -> None:
    p = sub.add_parser(
        "airsim",
        help="AirSim helpers: write a settings.json for landsite's nadir camera",
        description="`landsite airsim settings --out FILE` writes an AirSim settings.json: a "
                    "SimpleFlight multirotor whose downward camera (airsim.camera, pitch -90 deg) has "
                    "the [camera] section's image size and field of view for the Scene, DepthPlanar "
                    "and Segmentation images that `landsite fly --sim airsim` asks for.",
    )
    what = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    s = what.add_parser("settings", help="write settings.json for the nadir camera")
    s.add_argument("--out", type=_path, required=True, metavar="FILE", help="settings.json to write")
    s.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")

    def run(args) -> int:
        from landsite.config import load_config
        from landsite.files import write_json_atomic
        from landsite.sim.airsim import settings

        cfg = load_config(args.config)
        path = write_json_atomic(args.out, settings(cfg))
        cam = cfg.camera
        print(f"wrote {path}: camera {cfg.airsim.camera!r} looking down, {cam.width} x {cam.height} px, "
              f"FOV {cam.hfov_deg:g} deg (Scene, DepthPlanar, Segmentation); copy it to "
              "~/Documents/AirSim/settings.json")
        return 0

    s.set_defaults(func=run)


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




def _hms(seconds: float) -> str:
    """Seconds as h:mm:ss (progress lines)."""
    s = int(max(seconds, 0.0))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _add_experiment(sub) -> None:
    from landsite.experiments.paper import DEFAULT_ALTITUDES, DEFAULT_BOOTHS, DEFAULT_SEED_START
    from landsite.experiments.robustness import VARIANTS

    p = sub.add_parser(
        "experiment",
        help="run one of the paper's experiments, or the robustness tables",
        description="Run an experiment of the paper's section 4 (figure 14: altitude-trials; figures "
                    "10-11: single-altitude) or the evaluation under degraded prior maps, navigation "
                    "and crowds (robustness). Each writes JSON and PNG (or Markdown) into --out.",
    )
    names = p.add_subparsers(dest="experiment", metavar="NAME", required=True)
    alts = ",".join(f"{h:g}" for h in DEFAULT_ALTITUDES)

    a = names.add_parser(
        "altitude-trials",
        help="figure 14: trials of phone-booth cells observed from 10 to 200 m",
        description="Find phone booths on the sidewalks of the cities --seed-start, --seed-start + 1, "
                    "..., choose for each the cell it occupies (partly) whose other texels are all "
                    "landable, put the camera straight above it at every altitude, and take the "
                    "cell's trial as a mission does (pipeline counts, the view rule N_pc >= "
                    "n_min_fraction x expected pixels, H = 1 iff N_p / N_pc > rho), and that of a "
                    "control cell of the same ground two or three cells away, from the same frame. "
                    "Writes altitude_trials.json (altitudes, success_frequency per sensor, the "
                    "control cells' too, every raw trial: sensor, kind, seed, cell, altitude, "
                    "outcome, N_pc, N_p) and altitude_trials.png.",
    )
    _out_arguments(a, "output directory")
    a.add_argument("--sensor", choices=(*SENSORS, "both"), default="both",
                   help="segmenter(s) of the same frames (default both)")
    a.add_argument("--booths", type=_int_in(1, 10_000), default=DEFAULT_BOOTHS, metavar="N",
                   help=f"booth cells to observe (default {DEFAULT_BOOTHS}, as in the paper)")
    a.add_argument("--seed-start", type=_seed, default=DEFAULT_SEED_START, metavar="S",
                   help=f"first city seed (default {DEFAULT_SEED_START}: apart from the small seeds of "
                        "missions and the training cities of the segmenter)")
    a.add_argument("--altitudes", default=alts, metavar="LIST",
                   help="comma-separated camera altitudes in m, increasing (default 10 to 200 by 10)")
    a.add_argument("--city-size", type=float, metavar="M", help="city edge (m): city.size_m")
    a.add_argument("--navigation-noise", action="store_true",
                   help="apply the [flight] navigation error to the frames' poses (default: exact, so "
                        "that the trial is of the chosen cell)")
    a.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    a.set_defaults(func=_run_altitude_trials)

    s = names.add_parser(
        "single-altitude",
        help="figures 10-11: prior against posterior after one level, each cell updated once",
        description="Capture nadir frames at one altitude in a lawnmower over a square around the "
                    "city centre, push them through the mission's sensing path with a one-level "
                    "ledger, close the level (each cell seen gets exactly one trial) and write "
                    "single_altitude.png (prior and posterior Pr(K > kappa), the trials) and "
                    "single_altitude.json (cells updated, successes, mean exceedance before and "
                    "after per prior label, truly safe cells among the successes and failures).",
    )
    _out_arguments(s, "output directory")
    s.add_argument("--altitude", type=float, default=100.0, metavar="H",
                   help="altitude of the level (m, in (0, 1000]; default 100)")
    s.add_argument("--seed", type=_seed, default=DEFAULT_SEED_START,
                   help=f"city and sensor-noise seed (default {DEFAULT_SEED_START})")
    s.add_argument("--sensor", choices=SENSORS, default=None,
                   help="segmenter (default: bisenet when its shipped weights exist, else oracle)")
    s.add_argument("--area", type=float, default=300.0, metavar="M",
                   help="edge of the square flown over, centred on the area (m, default 300)")
    s.add_argument("--belief", choices=("binomial", "gbd"), default="binomial",
                   help="the level's update: binomial (the paper's: the outcome added to alpha or "
                        "beta) or gbd (the sensor model of the mission level nearest the altitude)")
    s.add_argument("--city-size", type=float, metavar="M", help="city edge (m): city.size_m")
    s.add_argument("--navigation-noise", action="store_true",
                   help="apply the [flight] navigation error to the frames' poses (default: exact)")
    s.add_argument("--config", type=_path, metavar="FILE", help="TOML file overlaid on the defaults")
    s.set_defaults(func=_run_single_altitude)

    r = names.add_parser(
        "robustness",
        help="the evaluation under staler, misregistered and generalised prior maps, doubled "
             "navigation noise and three times the pedestrians",
        description="Run the Monte Carlo evaluation (as landsite evaluate) once per variant, each into "
                    "OUT/<variant>/, and write OUT/robustness.md and OUT/robustness.json: one row per "
                    "variant and strategy with landed safe, landed unsafe (95% upper bound), no site, "
                    "false-accept rate, median time and the prior map's agreement with the true "
                    "labels. Variants: " + "; ".join(f"{k}: {v}" for k, v in VARIANTS.items()),
    )
    r.add_argument("--variants", metavar="LIST", help="comma-separated variants (default: all)")
    _add_plan_arguments(r, "missions per strategy and variant")
    _out_arguments(r, "robustness directory")
    r.add_argument("--resume", action="store_true", help="continue the robustness run in --out")
    r.set_defaults(func=_run_robustness)


def _experiment_config(args, navigation_noise: bool | None = None):
    """The configuration of an experiment: --config, --city-size, exact navigation unless asked."""
    from landsite.config import load_config, replace

    cfg = load_config(args.config)
    if args.city_size is not None:
        cfg = replace(cfg, city={"size_m": args.city_size})
    if navigation_noise is False:
        cfg = replace(cfg, flight={"navigation_noise": False})
    return cfg


def _run_altitude_trials(args) -> int:
    from landsite.app.parts import check_sensor_available
    from landsite.errors import InputError
    from landsite.experiments import paper
    from landsite.files import output_dir

    try:
        altitudes = [float(v) for v in str(args.altitudes).split(",")]
    except ValueError:
        raise InputError(f"--altitudes must be comma-separated numbers (m), got {args.altitudes!r}") from None
    altitudes = paper.check_altitudes(altitudes)
    if isinstance(args.booths, bool) or args.booths < 1:
        raise InputError(f"--booths must be an integer >= 1, got {args.booths!r}")
    if args.seed_start < 0:
        raise InputError(f"--seed-start must be an integer >= 0, got {args.seed_start!r}")
    cfg = _experiment_config(args, args.navigation_noise)
    sensors = list(SENSORS) if args.sensor == "both" else [args.sensor]
    for s in sensors:
        check_sensor_available(s, cfg)
    with output_dir(args.out, command="experiment altitude-trials", owns=paper.ALTITUDE_TRIALS_FILES,
                    overwrite=args.overwrite) as out:
        started = time.perf_counter()
        print(f"landsite experiment altitude-trials: {args.booths} booth cells from seed "
              f"{args.seed_start}, {len(altitudes)} altitudes {altitudes[0]:g}..{altitudes[-1]:g} m, "
              f"sensors {', '.join(sensors)}",
              file=sys.stderr, flush=True)

        def progress(event: str, info: dict) -> None:
            if event == "booth":
                eta = (time.perf_counter() - started) / info["done"] * (info["total"] - info["done"])
                marks = "  ".join(f"{k} {v}" for k, v in info["outcomes"].items())
                print(f"  {info['done']}/{info['total']} seed {info['seed']} cell {tuple(info['cell'])}: "
                      f"{marks} "
                      f"(+ success, - failure, low to high; ETA {_hms(eta)})", file=sys.stderr, flush=True)
            elif event == "city":
                print(f"  city {info['seed']}: {info['booths']} phone booths, {info['observed']} observed; "
                      f"left out: {info['no_clean_cell']} with no cell of landable ground around them, "
                      f"{info['camera_blocked']} with the camera inside an object at the lowest altitude",
                      file=sys.stderr, flush=True)

        sims = paper.seeded_simulators(cfg, args.seed_start, truth_at_capture="oracle" in sensors)
        doc = paper.altitude_trials(cfg, sims, sensors, booths=args.booths, altitudes=altitudes,
                                    progress=progress)
        files = paper.write_altitude_trials(doc, out)
        print("altitude (m) " + " ".join(f"{h:>5g}" for h in doc["altitudes"]))
        for s in sensors:
            freq = doc["success_frequency"][s]
            print(f"{s:<12} " + " ".join("    -" if f is None else f"{f:5.2f}" for f in freq))
        print(f"wrote {', '.join(str(f) for f in files.values())}")
        return 0


def _run_single_altitude(args) -> int:
    from landsite.app.parts import check_sensor_available, default_sensor, make_segmenter
    from landsite.experiments import paper
    from landsite.files import output_dir
    from landsite.sim.embedded import EmbeddedSimulator

    paper.check_single_altitude(args.altitude, args.area, args.belief)
    cfg = _experiment_config(args, args.navigation_noise)
    sensor = args.sensor or default_sensor(cfg)
    check_sensor_available(sensor, cfg)
    with output_dir(args.out, command="experiment single-altitude", owns=paper.SINGLE_ALTITUDE_FILES,
                    overwrite=args.overwrite) as out:
        print(f"landsite experiment single-altitude: seed {args.seed}, {args.altitude:g} m over "
              f"{args.area:g} m x {args.area:g} m, sensor {sensor}, belief {args.belief}; building the "
              "city ...",
              file=sys.stderr, flush=True)
        sim = EmbeddedSimulator(cfg, args.seed, truth_at_capture=sensor == "oracle")

        def progress(event: str, info: dict) -> None:
            print(f"  frame {info['done']}/{info['total']} at ({info['x']:.0f}, {info['y']:.0f}) m",
                  file=sys.stderr, flush=True)

        result = paper.single_altitude(cfg, sim, make_segmenter(sensor, sim, cfg, args.seed),
                                       altitude=args.altitude, area_m=args.area, belief=args.belief,
                                       sensor=sensor, progress=progress)
        files = paper.write_single_altitude(result, out)
        st = result.stats
        print(f"{st['frames']} frames, {st['cells_updated']} cells updated once each: {st['successes']} "
              f"successes ({st['successes_truly_safe']} truly safe), {st['failures']} failures "
              f"({st['failures_truly_safe']} truly safe); mean Pr(K > {st['kappa']:g}) "
              f"{st['prior_exceedance_mean']:.3f} -> {st['posterior_exceedance_mean']:.3f}")
        for name, v in st["by_prior_label"].items():
            print(f"  {name:<14} {v['cells']:>6} cells, {v['successes']:>6} successes: "
                  f"{v['prior_exceedance_mean']:.3f} -> {v['posterior_exceedance_mean']:.3f}")
        print(f"wrote {', '.join(str(f) for f in files.values())}")
        return 0


def _run_robustness(args) -> int:
    from landsite.experiments.robustness import robustness
    from landsite.experiments.summary import outcome_class

    cfg = _experiment_config(args)
    started = time.perf_counter()
    count = {"flown": 0}

    def progress(event: str, info: dict) -> None:
        if event == "variant":
            same = f" (same configuration as {info['same_as']}: not flown again)" if info["same_as"] else ""
            why = f" refused, not flown: {info['refused']}" if info["refused"] else ""
            print(f"landsite experiment robustness: variant {info['index']}/{info['total']} "
                  f"{info['name']}{same}{why}", file=sys.stderr, flush=True)
        elif event == "mission" and info["row"] is None:
            print(f"  {info['total']} missions, {info['done']} already flown", file=sys.stderr, flush=True)
        elif event == "mission":
            count["flown"] += 1
            row = info["row"]
            rate = (time.perf_counter() - started) / count["flown"]
            print(f"  {info['variant']} {info['done']}/{info['total']} {row['strategy']} seed {row['seed']}: "
                  f"{outcome_class(row).replace('_', ' ')} ({rate:.0f} s a mission so far, variant ETA "
                  f"{_hms(rate * (info['total'] - info['done']))})", file=sys.stderr, flush=True)
        elif event == "agreement":
            print(f"  {info['variant']}: prior agreement of city {info['seed']}", file=sys.stderr, flush=True)

    doc = robustness(cfg, args.out, strategies=args.strategies, runs=args.runs,
                     seed_start=args.seed_start, sensor=args.sensor, variants=args.variants,
                     workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                     progress=progress, overwrite=args.overwrite, threads=args.threads)
    for v in doc["variants"]:
        if v["refused"]:
            print(f"{v['name']:<17} refused: {v['refused']}")
        for r in v["strategies"]:
            print(f"{v['name']:<17} {r['strategy']:<11} landed safe {r['landed_safe']:.1%}, unsafe "
                  f"{r['landed_unsafe']:.1%}, no site {r['no_site']:.1%}; prior agreement "
                  f"{r['prior_agreement']:.2%}")
    print(f"wrote {args.out / 'robustness.md'}, {args.out / 'robustness.json'}")
    return 0


#: Every subcommand, in the order ``--help`` lists them.
COMMANDS = [_add_config, _add_prior, _add_dataset, _add_train_segmenter, _add_city, _add_capture,
            _add_fly, _add_replay, _add_airsim, _add_evaluate, _add_calibrate, _add_experiment, _add_cache]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = _Parser(
        prog="landsite",
        description="Find a safe landing site for a drone in a dense city "
                    "(multi-resolution probabilistic descent).",
    )
    from landsite import __version__

    parser.add_argument("--version", action="version", version=f"landsite {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="print the traceback of an error, not only its one-line message")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def os_error_text(exc: OSError) -> str:
    """One line for an ``OSError`` that names its path and what to do (a full disk, no permission)."""
    where = " -> ".join(repr(str(f)) for f in (exc.filename, exc.filename2) if f is not None) or "a file"
    if exc.errno == errno.ENOSPC:
        return f"no space left on the device while writing {where}: free some space there or choose " \
               "another --out"
    if exc.errno == errno.EDQUOT:
        return f"disk quota exceeded while writing {where}: free some space or choose another --out"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"permission denied: {where}"
    if exc.errno == errno.EROFS:
        return f"read-only file system: {where}; choose another --out"
    return f"{exc.strerror or exc}: {where}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``landsite`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    def say(kind: str, message) -> None:
        """One line on stderr, shorter than :data:`MESSAGE_LIMIT` characters."""
        prefix = f"landsite {args.command}: {kind}: "
        print(prefix + clipped(str(message), MESSAGE_LIMIT - 1 - len(prefix)), file=sys.stderr)

    def notice(message, category, filename, lineno, file=None, line=None) -> None:
        say("notice" if issubclass(category, UserWarning) else "warning", message)

    try:
        with warnings.catch_warnings():
            warnings.showwarning = notice  # one line each, restored on leaving
            return int(args.func(args) or 0)
    except LandsiteError as exc:
        if args.debug:
            traceback.print_exc()
        say("error", exc)
        return exc.exit_code
    except OSError as exc:
        if args.debug:
            traceback.print_exc()
        say("error", os_error_text(exc))
        return EXIT_ENVIRONMENT
    except KeyboardInterrupt:
        print(f"landsite {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
