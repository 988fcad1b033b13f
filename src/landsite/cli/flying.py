"""The subcommands that fly or replay one mission: ``fly`` (and its arguments), ``replay``, ``airsim``."""

from __future__ import annotations

import sys
from pathlib import Path

from landsite.app.parts import SENSORS, SIMULATORS
from landsite.cli.arguments import _config_int, _out_arguments, _path, _seed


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
        try:
            record = fly_mission(cfg, args.seed, sensor=args.sensor, belief=args.belief,
                                 strategy=args.strategy, out=args.out, progress=_fly_progress(console, args),
                                 resume=args.resume, overwrite=args.overwrite, simulator=args.sim,
                                 recording=args.record,
                                 mavlink=args.mavlink, mcap=args.mcap)
        except (KeyboardInterrupt, ConnectionLostError) as exc:
            why = "interrupted" if isinstance(exc, KeyboardInterrupt) else "the simulator went away"
            console.print(f"[red]{why}[/]: the mission state is saved in {args.out / 'state'}; "
                          f"continue with: {_resume_command(args)}"
                          + ("; --record and --mcap write a whole mission and cannot continue one, so the "
                             "resumed mission goes without them" if args.record or args.mcap else ""))
            raise
        _print_outcome(console, record)
        console.print("wrote " + ", ".join(record["outputs"].values()))
        return 0

    for p in (fly, record):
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


def _fly_progress(console, args):
    """The progress printer of ``landsite fly``: one line per event of the mission."""
    from landsite.mission import events

    def progress(event) -> None:
        if isinstance(event, events.Started):
            d = event.description
            what = (f"belief {d['belief']}, levels {', '.join(f'{h:g}' for h in d['levels'])} m, "
                    f"declares when {d['declared']} >= {1 - d['risk']:g} (best reachable site "
                    f"{d['best_site_probability']:.4f})"
                    if "levels" in d else f"strategy {event.strategy}")
            console.print(f"[bold]landsite fly[/]: seed {event.seed}, sensor [bold]{event.sensor}[/]"
                          f"{'' if args.sensor or not event.uses_network else ' (default)'}, {what}")
        elif isinstance(event, events.Building):
            console.print("building the city ...")
        elif isinstance(event, events.Resuming):
            console.print("replaying the saved mission ...")
        elif isinstance(event, events.BatchPlanned):
            b = event.record
            console.print(f"[cyan]batch {b.get('batch')}: level {b.get('level')}[/] at "
                          f"{b.get('altitude_m'):g} m ({b.get('kind')}): "
                          + (f"{b.get('required')} cells of {b.get('candidates')} candidate sites, "
                             if b.get("kind") != "confirm" else "")
                          + f"{b.get('captures')} captures"
                          + (f", planned {b['estimated_time_s']:.0f} s"
                             + (f" of {b['budget_s']:.0f} s" if "budget_s" in b else "")
                             if "estimated_time_s" in b else "")
                          + (f", {b['budget_cut']} cut by the budget" if b.get("budget_cut") else ""))
        elif isinstance(event, events.FrameDone):
            console.print(f"  frame {event.frame_id:>3} {event.purpose:<11} "
                          f"({event.x:7.1f}, {event.y:7.1f}, {event.altitude:5.1f}) m, t = "
                          f"{event.t:6.1f} s", highlight=False)
        elif isinstance(event, events.Decision):
            console.print(f"  [yellow]{event.source} -> {event.target}[/] ({event.event}): {event.why}",
                          highlight=False)

    return progress


def _resume_command(args) -> str:
    """The command that continues an interrupted ``landsite fly`` with the same arguments."""
    return (f"landsite fly --seed {args.seed} --out {args.out} --resume"
            + (f" --config {args.config}" if args.config else "")
            + (f" --sensor {args.sensor}" if args.sensor else "")
            + (f" --belief {args.belief}" if args.belief else "")
            + (f" --strategy {args.strategy}" if args.strategy != "ours" else "")
            + (f" --sim {args.sim}" if args.sim != "embedded" else "")
            + (f" --airsim-host {args.airsim_host}" if args.airsim_host else "")
            + (f" --airsim-port {args.airsim_port}" if args.airsim_port else "")
            + (f" --mavlink {args.mavlink}" if args.mavlink else ""))


def _print_outcome(console, record: dict) -> None:
    """The outcome of a flown mission: site, truth at touchdown, flight and compute."""
    site, td, fl = record["site"], record["touchdown"], record["flight"]
    clear = site and site.get("p_clear")
    score = ("" if site is None or site.get("p_footprint") is None else
             f", declared: P(touchdown footprint safe) {site['p_footprint']:.4f}, P(site clear) "
             + ("not measured" if clear is None else f"{clear:.4f}"))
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
