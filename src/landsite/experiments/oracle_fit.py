"""Fitting the oracle's degradation to BiSeNet's trial rates.

The oracle (:mod:`landsite.segmentation.oracle`) stands in for BiSeNet only as far as its trials
succeed as often: per prior-label group (:data:`~landsite.experiments.calibration_data.GROUPS`) and level,
its hit rate on truly safe cells and its false-alarm rate on the others
(:func:`~landsite.experiments.calibration_data.trial_rates`) should be BiSeNet's. BiSeNet's rates, measured
on the calibration cities, are shipped in :data:`TARGETS_FILE` (one source of truth, written by
:func:`write_targets`); :func:`fit` adjusts the oracle's per-altitude miss and false-surface rates
(``oracle.miss``, ``oracle.false_surface``) until its rates on a few calibration cities match them.

Flying a city costs far more than segmenting it, and the flight does not depend on the sensor, so a
city is flown once (:func:`record_city`: every frame with its truth coverage, every counted cell's
truth at the capture) and then sensed again for every candidate configuration (:func:`replay`), by the
mission's own sensing path. The recorded coverage is kept in float16 (half the memory; P moves by
about 1e-3), so a replay's trials may differ from :func:`~landsite.experiments.calibration_data.collect_city`
's in a few cells; the fitted values are checked with ``collect_city`` itself on other cities.

Reproduce the shipped rates (about 10 minutes to record the 12 fitting cities and half a minute
per iteration on two cores, then the check cities)::

    python -m landsite.experiments.oracle_fit --fit 50000-50011 --from-zero --check 50016-50019 --config FILE

with FILE setting ``oracle.persistence`` to 0 at every level (the fields drawn anew for every frame)
and the hand-set blur, noise, confusion and growth as shipped (docs/segmentation.md lists it).
Without ``--from-zero`` the fit starts from the configured rates. The persistence is fitted apart,
to BiSeNet's theta, by calibration flights of the oracle (docs/segmentation.md), and the rates hold
with it.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from landsite.errors import InputError
from landsite.experiments.calibration_data import (
    GROUPS,
    TrialRates,
    ViewTable,
    _add_views,
    _pipeline,
    counted_views,
    fly_levels,
    join_levels,
    level_table,
    trial_rates,
)

GROUPS_NAMES = tuple(GROUPS)
#: BiSeNet's measured trial rates per group and level, with their counts and provenance.
TARGETS_FILE = Path(__file__).resolve().parent.parent / "data" / "calibration" / "bisenet_rates.json"


@dataclass
class RecordedFrame:
    """One capture: the frame, its truth coverage (float16) and its counted cells with their truth."""

    frame: object
    coverage: np.ndarray
    cells: np.ndarray
    surface: np.ndarray
    clear: np.ndarray


@dataclass
class RecordedCity:
    """One calibration city's flight (:func:`record_city`), to be sensed again (:func:`replay`)."""

    seed: int
    cfg: object
    grid: object
    labels: np.ndarray
    altitudes: tuple[float, ...]
    levels: list[list[RecordedFrame]] = field(default_factory=list)

    def truth(self, frame) -> np.ndarray:
        """The recorded coverage of ``frame`` (a :class:`~landsite.segmentation.oracle.TruthSource`)."""
        for frames in self.levels:
            for r in frames:
                if r.frame.frame_id == frame.frame_id:
                    return r.coverage.astype(np.float32)
        raise InputError(f"frame {frame.frame_id} was not recorded in city {self.seed}")


def record_city(cfg, seed: int, *, region_m: float = 120.0) -> RecordedCity:
    """Fly one calibration city as :func:`~landsite.experiments.calibration_data.collect_city` does and keep
    every frame, its truth coverage and the truth of its counted cells."""
    from landsite.segmentation.oracle import OracleSegmenter
    from landsite.sim.embedded import EmbeddedSimulator

    sim = EmbeddedSimulator(cfg, seed, truth_at_capture=True)
    pipeline, ledger = _pipeline(OracleSegmenter(sim, cfg, seed=seed), sim.grid, cfg)
    labels = np.asarray(sim.prior_map().label, dtype=np.uint8).reshape(-1)
    rec = RecordedCity(int(seed), cfg, sim.grid, labels, tuple(ledger.altitudes))
    for event, n, item in fly_levels(sim, cfg, seed, ledger, region_m, lambda e, i: None):
        if event == "level":
            rec.levels.append([])
        elif event == "frame":
            cov = sim.truth(item).astype(np.float16)
            cells = counted_views(pipeline.process(item, n).counts, ledger, item)[0]
            truth = sim.view_truth(item, cells)
            rec.levels[-1].append(RecordedFrame(item, cov, cells, truth.surface, truth.clear))
        elif event == "end":
            pipeline.close_level()
    return rec


def replay(rec: RecordedCity, oracle_cfg=None, seed: int | None = None) -> ViewTable:
    """The view table of the recorded city sensed by the oracle with ``oracle_cfg`` (an OracleConfig;
    default: the recording's), through the mission's sensing path, as ``collect_city`` builds it."""
    from landsite.segmentation.oracle import OracleSegmenter

    segmenter = OracleSegmenter(rec, rec.cfg.oracle if oracle_cfg is None else oracle_cfg,
                                seed=rec.seed if seed is None else seed)
    pipeline, ledger = _pipeline(segmenter, rec.grid, rec.cfg)
    levels = []
    for n, frames in enumerate(rec.levels):
        views: dict[str, list[np.ndarray]] = {k: [] for k in ("frame", "time_s", "cell", "surface", "clear",
                                                               "n_pc", "n_p", "outcome")}
        for r in frames:
            cells, n_pc, n_p = counted_views(pipeline.process(r.frame, n).counts, ledger, r.frame)
            if not np.array_equal(cells, r.cells):
                raise InputError(f"city {rec.seed}, frame {r.frame.frame_id}: the counted cells differ "
                                 "from the recording's")
            _add_views(views, r.frame, cells, n_pc, n_p, r.surface, r.clear, ledger.rho)
        if not frames:
            continue
        table = level_table(views, pipeline.close_level().trials, rec.seed, n, rec.labels, rec.grid.size)
        if table is not None:
            levels.append(table)
    return join_levels(levels, rec.altitudes)


# ------------------------------------------------------------------------------------ targets


def rates_to_dict(r: TrialRates) -> dict:
    """A :class:`TrialRates` as plain JSON data (counts and the rates they give)."""
    return {"altitudes_m": list(r.altitudes),
            "groups": {g: {"hit": [round(float(x), 4) for x in r.hit[n]],
                           "false_alarm": [round(float(x), 4) for x in r.false_alarm[n]],
                           "safe": r.safe[n].tolist(), "safe_successes": r.safe_successes[n].tolist(),
                           "unsafe": r.unsafe[n].tolist(),
                           "unsafe_successes": r.unsafe_successes[n].tolist()}
                       for n, g in enumerate(r.groups)}}


def rates_from_dict(d: dict) -> TrialRates:
    """The :class:`TrialRates` of :func:`rates_to_dict`'s data."""
    groups = tuple(d["groups"])
    arrays = [np.array([d["groups"][g][k] for g in groups], dtype=np.int64)
              for k in ("safe", "safe_successes", "unsafe", "unsafe_successes")]
    return TrialRates(groups, tuple(float(a) for a in d["altitudes_m"]), *arrays)


def load_targets(path: Path | str = TARGETS_FILE) -> TrialRates:
    """BiSeNet's trial rates, the oracle's targets (:data:`TARGETS_FILE`)."""
    from landsite.errors import FileFormatError

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return rates_from_dict(data)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FileFormatError(f"oracle targets {str(path)!r} are unreadable ({exc})") from None


def write_targets(city_files: list[Path], out: Path | str = TARGETS_FILE, *, source: str = "") -> TrialRates:
    """Measure BiSeNet's trial rates on saved calibration cities (``calibrate --sensor bisenet``'s
    ``cities/*.npz``) and write them as the oracle's targets."""
    from landsite.experiments.calibration_data import load_city
    from landsite.files import atomic_path

    files = sorted(Path(p) for p in city_files)
    if not files:
        raise InputError("no calibration cities to measure the targets on")
    views = ViewTable.concat([load_city(p)[0] for p in files])
    r = trial_rates(views)
    data = {"what": "BiSeNet's trial rates per prior-label group and level (trial_rates): the "
                    "oracle's degradation is fitted to them (landsite.experiments.oracle_fit)",
            "source": source, "cities": sorted({int(s) for s in np.unique(views["seed"])}),
            **rates_to_dict(r)}
    with atomic_path(out) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    return r


# ------------------------------------------------------------------------------------ the fit


def measure(cities, oracle_cfg) -> TrialRates:
    """The oracle's trial rates with ``oracle_cfg`` over recorded ``cities`` (each a
    :class:`RecordedCity` or a zero-argument callable giving one, loaded when needed)."""
    views = [replay(c() if callable(c) else c, oracle_cfg) for c in cities]
    return trial_rates(ViewTable.concat(views))


def _with_rates(cfg, miss: np.ndarray, false: np.ndarray, order: np.ndarray):
    """``cfg`` with the (G, L) miss and false-surface rates (levels in the targets' order, put in
    increasing altitude by ``order``) set."""
    update = {}
    for g, name in enumerate(GROUPS):
        update[f"miss_{name}"] = [round(float(x), 4) for x in miss[g, order]]
        update[f"false_{name}"] = [round(float(x), 4) for x in false[g, order]]
    return cfg.model_copy(update=update)


def at_target_levels(cfg, targets: TrialRates):
    """``cfg`` flying the levels BiSeNet's rates were measured at (``targets.altitudes``, 120 m
    included, above the mission's default levels), with one sensor model for them all (the
    oracle's trials do not read it), so that the oracle's rates are measured where the targets are."""
    from landsite.config import validate_config

    alts = [float(a) for a in targets.altitudes]
    data = cfg.model_dump()
    data["mission"].update(levels=alts, ceiling_m=max(cfg.mission.ceiling_m, alts[0]),
                           level_budget_s=cfg.mission.level_budget_s[:1])
    data["sensing"].update(theta=0.3, hit=0.9, false_alarm=0.05, groups={})  # replaced, not merged
    return validate_config(data)


def fit(cities, targets: TrialRates | None = None, base=None, *, iterations: int = 12, tol: float = 0.004,
        start: tuple[np.ndarray, np.ndarray] | None = None, log=print):
    """Fit the oracle's per-group, per-level miss and false-surface rates to ``targets``.

    Each iteration senses every city once (:func:`measure`) and moves, for every group and level
    apart (each level's rates are set at its own altitude, so levels do not interact; a group's rates
    act on its own surface), the miss rate towards the target hit rate and the false-surface rate
    towards the target ratio of false alarm to hit (the miss lowers both alike): hit falls with the
    miss rate, the ratio rises with the false-surface rate. Each step is a secant step on the last two
    measurements (a default slope before that), kept inside the bracket of the values measured on
    either side of the target. Stops when every rate is within ``tol`` of its target, leaving out the
    rates whose variable sits at its bound with the target beyond it (a hit the oracle falls short of
    with no miss at all: no step can reach it, and it must not decide which iterate is best). The two
    rates of a cell act on both its trial rates, so the steps need not always improve: the result is
    the best iterate (the smallest largest difference of those), not the last.

    Returns (the fitted OracleConfig, its measured TrialRates, the largest difference per iteration).
    """
    from landsite.config import OracleConfig

    targets = load_targets() if targets is None else targets
    cfg = OracleConfig() if base is None else base
    if tuple(targets.groups) != tuple(GROUPS):
        raise InputError(f"targets are for groups {targets.groups!r}, the fit for {tuple(GROUPS)!r}")
    if sorted(targets.altitudes) != list(cfg.rate_altitudes):
        raise InputError(f"oracle.rate_altitudes = {cfg.rate_altitudes!r} must be the targets' levels "
                         f"{sorted(targets.altitudes)!r}")
    order = np.argsort(targets.altitudes)  # targets' level order -> increasing altitude
    back = np.argsort(order)
    shape = targets.safe.shape
    x = np.zeros((2, *shape))  # miss, false surface
    for g, name in enumerate(GROUPS):
        x[0, g] = np.asarray(getattr(cfg, f"miss_{name}"))[back]
        x[1, g] = np.asarray(getattr(cfg, f"false_{name}"))[back]
    if start is not None:  # (G, L) miss and false-surface rates, levels in the targets' order
        x = np.stack([np.asarray(start[0], dtype=np.float64), np.asarray(start[1], dtype=np.float64)])
    want = np.stack([targets.hit, targets.false_alarm / targets.hit])
    lo, hi = np.zeros_like(x), np.full_like(x, 0.9)  # the brackets of each variable
    prev = None
    history = []
    best = None
    for it in range(iterations + 1):
        cfg = _with_rates(cfg, x[0], x[1], order)
        t0 = time.perf_counter()
        r = measure(cities, cfg)
        y = np.nan_to_num(np.stack([r.hit, r.false_alarm / np.maximum(r.hit, 1e-3)]))
        diff = np.nan_to_num(np.stack([r.hit - targets.hit, r.false_alarm - targets.false_alarm]))
        sign = np.array([-1.0, 1.0])[:, None, None]  # hit falls with the miss, the ratio rises
        grow = sign * (y - want) < 0  # where the variable must grow to reach its target
        stuck = (grow & (x >= 0.9)) | (~grow & (x <= 0.0))  # at its bound, the target out of reach
        reach = np.where(stuck, 0.0, np.abs(diff))
        k, g, lv = np.unravel_index(np.argmax(reach), diff.shape)
        worst = float(reach[k, g, lv])
        history.append(worst)
        if best is None or worst < best[0]:
            best = (worst, cfg, r)
        log(f"iteration {it}: largest difference {worst:.4f} where a rate can still move "
            f"({('hit', 'false alarm')[k]}, {GROUPS_NAMES[g]}, {targets.altitudes[lv]:g} m; miss "
            f"{x[0, g, lv]:.3f}, false {x[1, g, lv]:.3f}), {float(np.abs(diff).max()):.4f} over all; "
            f"{time.perf_counter() - t0:.0f} s)")
        log(f"  miss {np.round(x[0], 3).tolist()} false {np.round(x[1], 3).tolist()}")
        log(f"  diff hit {np.round(diff[0], 3).tolist()} false alarm {np.round(diff[1], 3).tolist()}")
        if worst <= tol or it == iterations:
            break
        lo = np.where(grow, np.maximum(lo, x), lo)
        hi = np.where(~grow, np.minimum(hi, x), hi)
        slope = sign * np.stack([2.0 * np.maximum(y[0], 0.05), np.full(shape, 0.4)])
        if prev is not None:
            dx, dy = x - prev[0], y - prev[1]
            with np.errstate(divide="ignore", invalid="ignore"):
                sec = dy / dx
            ok = (np.abs(dx) > 0.002) & (sign * sec > 0.2 * np.abs(slope)) & (sign * sec < 5 * np.abs(slope))
            slope = np.where(ok, sec, slope)
        prev = (x.copy(), y.copy())
        new = x + np.clip((want - y) / slope, -0.08, 0.08)
        inside = (new > lo) & (new < hi)
        new = np.where(inside | (lo >= hi), new, (lo + hi) / 2)
        x = np.clip(new, 0.0, 0.9)
    return best[1], best[2], history


def table(oracle: TrialRates, bisenet: TrialRates) -> str:
    """A markdown table of the oracle's rates against BiSeNet's, with the counts."""
    lines = ["| group | altitude (m) | hit oracle | hit BiSeNet | diff | false alarm oracle | "
             "false alarm BiSeNet | diff | oracle trials safe / unsafe |", "|---" * 9 + "|"]
    for g, name in enumerate(oracle.groups):
        for n, a in enumerate(oracle.altitudes):
            h, hb = oracle.hit[g, n], bisenet.hit[g, n]
            f, fb = oracle.false_alarm[g, n], bisenet.false_alarm[g, n]
            lines.append(f"| {name} | {a:g} | {h:.3f} | {hb:.3f} | {h - hb:+.3f} | {f:.3f} | {fb:.3f} | "
                         f"{f - fb:+.3f} | {oracle.safe[g, n]} / {oracle.unsafe[g, n]} |")
    return "\n".join(lines)


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    """Fit the oracle on some calibration cities and check it on others (see the module docstring)."""
    from landsite.config import load_config
    from landsite.experiments.calibration_data import collect_city

    ap = argparse.ArgumentParser(prog="python -m landsite.experiments.oracle_fit",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--fit", default="50000-50011", help="calibration cities to fit on (e.g. 50000-50011)")
    ap.add_argument("--fit-region", type=float, default=120.0, help="region edge of the fitting cities (m)")
    ap.add_argument("--check", default="50016-50019", help="calibration cities to check on ('' for none)")
    ap.add_argument("--check-region", type=float, default=240.0, help="region edge of the check cities (m)")
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--from-zero", action="store_true",
                    help="start from no misses and no false surface (default: from the configured rates)")
    ap.add_argument("--config", default=None,
                    help="TOML file over the defaults (e.g. another oracle.persistence)")
    args = ap.parse_args(argv)
    targets = load_targets()
    cfg = at_target_levels(load_config(args.config), targets)
    print("recording the fitting cities ...", flush=True)
    cities = [record_city(cfg, s, region_m=args.fit_region) for s in _seeds(args.fit)]
    shape = targets.safe.shape
    start = (np.zeros(shape), np.zeros(shape)) if args.from_zero else None
    fitted, rates, _ = fit(cities, targets, cfg.oracle, iterations=args.iterations, start=start)
    print(table(rates, targets))
    print("[oracle]")
    for name in type(fitted).model_fields:
        if name.startswith(("miss_", "false_")):
            print(f"{name} = {getattr(fitted, name)!r}")
    if args.check:
        cfg = cfg.model_copy(update={"oracle": fitted})
        views = [collect_city(cfg, s, "oracle", region_m=args.check_region)[0] for s in _seeds(args.check)]
        print("check cities:")
        print(table(trial_rates(ViewTable.concat(views)), targets))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
