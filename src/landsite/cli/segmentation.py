"""The subcommands that make the segmentation network: ``dataset`` and ``train-segmenter``."""

from __future__ import annotations

import argparse
import sys

from landsite.cli.arguments import _config_int, _int_in, _out_arguments, _path, _seed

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
        from landsite.segmentation.model_card import describe_weights
        from landsite.segmentation.train import train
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
