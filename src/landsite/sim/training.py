"""Training data from the simulator: camera views over generated cities rendered into the segmenter's
data sets (``landsite dataset``), and the fixed check set a weights file is scored on.

This is the simulator side of :mod:`landsite.segmentation`: it builds cities
(:mod:`landsite.world.city`) and renders them (:class:`landsite.world.render.Renderer`) into the shard
format :mod:`landsite.segmentation.dataset` reads, so that the segmentation package imports only torch
and the core.

Rendered images are square crops of the configured camera: the focal length of the full camera and a
principal point placed anywhere in the full image, so that a pixel covers the same ground at a given
altitude in training as in flight, and the view angles of the whole image are seen.

:func:`check_weights` re-renders the fixed check set of a weights file's test cities
(:data:`CHECK_SET`, scored when the weights were made and listed in the model card) and compares: the
suite's quality check of the shipped weights is one call of it.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from landsite.config import Config, load_config, replace, validate_config
from landsite.errors import FileFormatError, InputError, SimulatorError
from landsite.files import file_sha256, write_text_atomic
from landsite.labels import LABELS, NUM_CLASSES
from landsite.segmentation.dataset import (
    FORMAT_VERSION,
    MANIFEST,
    SPLITS,
    ImageSet,
    class_counts,
    read_json,
    save_shard,
    split_seeds,
)
from landsite.segmentation.metrics import quality_failures
from landsite.sensing.camera import BodyPose, Intrinsics, Mount, camera_to_world
from landsite.sensing.ground import GroundPlane
from landsite.world.city import generate_city, load_city
from landsite.world.flight import surface_under
from landsite.world.render import Renderer, majority_label

# --------------------------------------------------------------------------------------------
# Views: where the camera is
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class View:
    """One camera placement of the data set.

    Attributes
    ----------
    pose : BodyPose
        Body position (m, ENU) and attitude (rad).
    intrinsics : Intrinsics
        Crop intrinsics (S x S pixels, the full camera's focal length, shifted principal point).
    t_world_camera : (4, 4) float64
        Camera-to-world transform (nadir mount).
    """

    pose: BodyPose
    intrinsics: Intrinsics
    t_world_camera: np.ndarray

    @property
    def altitude(self) -> float:
        """Camera height above the flat ground (m)."""
        return float(self.t_world_camera[2, 3])

    def as_dict(self) -> dict:
        """JSON-able pose, transform, intrinsics and altitude."""
        return {"altitude": self.altitude, "pose": self.pose.as_dict(),
                "t_world_camera": self.t_world_camera.tolist(), "intrinsics": self.intrinsics.as_dict()}


def crop_intrinsics(cfg: Config, size: int, du: float = 0.0, dv: float = 0.0) -> Intrinsics:
    """Intrinsics of a ``size`` x ``size`` crop of the configured camera, offset (du, dv) px from its centre.

    The crop keeps the full camera's focal length (hence its ground sample distance); its principal
    point moves by (du, dv), so the crop sees what the full image sees around pixel
    (cx_full - du, cy_full - dv).
    """
    full = Intrinsics.from_hfov(cfg.camera.width, cfg.camera.height, math.radians(cfg.camera.hfov_deg))
    if not isinstance(size, int) or size < 1:
        raise InputError(f"crop size must be a positive integer number of pixels, got {size!r}")
    c = (size - 1) / 2.0
    return Intrinsics(full.fx, full.fy, c + du, c + dv, size, size)


def _max_offsets(cfg: Config, size: int) -> tuple[float, float]:
    return (max(0.0, (cfg.camera.width - size) / 2.0), max(0.0, (cfg.camera.height - size) / 2.0))


def draw_altitude(rng: np.random.Generator, lo: float, hi: float, sampling: str) -> float:
    """One altitude (m) in [lo, hi], uniform in h, sqrt(h) or log(h) (``sampling``)."""
    if sampling == "uniform":
        return float(rng.uniform(lo, hi))
    if sampling == "sqrt":
        return float(rng.uniform(math.sqrt(lo), math.sqrt(hi)) ** 2)
    if sampling == "log":
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
    raise InputError(f"altitude sampling must be uniform, sqrt or log, got {sampling!r}")


def sample_view(city, rng: np.random.Generator, cfg: Config, size: int, tries: int = 200,
                sampling: str = "uniform") -> View:
    """A random view over ``city``: altitude drawn over the configured range (``sampling``, see
    :func:`draw_altitude`), yaw uniform, pitch and roll small.

    The crop's footprint centre is drawn inside the city (kept away from the edges when the footprint
    fits), and the camera keeps ``segmentation.clearance_m`` above the surface around it. Raises
    :class:`SimulatorError` when no such view is found in ``tries`` draws.
    """
    sc = cfg.segmentation
    grid = city.grid
    x_lo, y_lo, x_hi, y_hi = grid.bounds
    mu, mv = _max_offsets(cfg, size)
    sigma = math.radians(sc.attitude_noise_deg)
    for _ in range(tries):
        alt = draw_altitude(rng, sc.altitude_min_m, sc.altitude_max_m, sampling)
        yaw = float(rng.uniform(0.0, 2.0 * math.pi))
        pitch, roll = (float(v) for v in np.clip(rng.normal(0.0, sigma, 2), -3 * sigma, 3 * sigma))
        du, dv = float(rng.uniform(-mu, mu)), float(rng.uniform(-mv, mv))
        k = crop_intrinsics(cfg, size, du, dv)
        half = alt * (size / 2.0) / k.fx * math.sqrt(2.0)   # footprint half-diagonal (m), any yaw
        mx, my = min(half, (x_hi - x_lo) / 2.0), min(half, (y_hi - y_lo) / 2.0)
        xf, yf = float(rng.uniform(x_lo + mx, x_hi - mx)), float(rng.uniform(y_lo + my, y_hi - my))
        t0 = camera_to_world(BodyPose(0.0, 0.0, alt, yaw, pitch, roll), Mount())
        ray = t0[:3, :3] @ np.array([-du / k.fx, -dv / k.fy, 1.0])    # crop-centre ray, world frame
        s = alt / -ray[2]
        pose = BodyPose(xf - s * ray[0], yf - s * ray[1], alt, yaw, pitch, roll)
        t = camera_to_world(pose, Mount())
        if surface_under(city, t[0, 3], t[1, 3], sc.clearance_m)[0] + sc.clearance_m < t[2, 3]:
            return View(pose, k, t)
    raise SimulatorError(f"no view with {sc.clearance_m:g} m clearance found in {tries} draws over "
                         f"city seed {city.seed} (altitudes {sc.altitude_min_m:g}-{sc.altitude_max_m:g} m)")


# --------------------------------------------------------------------------------------------
# Rendering a data set
# --------------------------------------------------------------------------------------------


def render_views(renderer, views: list[View], rng: np.random.Generator, soft: bool = False) -> dict:
    """Render ``views``: {'rgb' (N, S, S, 3) uint8, 'label' (N, S, S) uint8, 'altitude' (N,) float32,
    'height' (N, S, S) float16 m above the world's ground (exact: the views' poses are true), and with
    ``soft`` 'coverage' (N, C, S, S) uint8 (fraction x 255)}."""
    rgbs, labels, heights, covs = [], [], [], []
    for v in views:
        rgb, depth, cov = renderer.render_with_coverage(v.t_world_camera, v.intrinsics, rng)
        rgbs.append(np.asarray(rgb, dtype=np.uint8))
        labels.append(majority_label(cov))
        heights.append(GroundPlane.exact().heights(depth, v.t_world_camera, v.intrinsics))
        if soft:
            covs.append(np.round(np.clip(cov, 0.0, 1.0) * 255.0).astype(np.uint8))
    out = {"rgb": np.stack(rgbs), "label": np.stack(labels),
           "altitude": np.array([v.altitude for v in views], dtype=np.float32),
           "height": np.stack(heights).astype(np.float16)}
    if soft:
        out["coverage"] = np.stack(covs)
    return out


# --------------------------------------------------------------------------------------------
# Data sets
# --------------------------------------------------------------------------------------------


def _default_city_factory(seed: int, cfg: Config):
    return generate_city(seed, cfg)


def _default_renderer_factory(city, cfg: Config):
    return Renderer(city, cfg.render)


def _dataset_config(cfg: Config) -> Config:
    """The configuration the data set's cities are generated with (city.size_m from segmentation)."""
    return replace(cfg, city={"size_m": cfg.segmentation.city_size_m})


def _render_shard(path: Path, renderer, city, cfg: Config, city_seed: int, seed: int, frames: int,
                  size: int, soft: bool, sampling: str, request_id: str) -> dict:
    """Render ``frames`` views of one city into the shard at ``path`` and its sidecar JSON beside it
    (request, class pixels, views and the shard's SHA-256), which it returns; ``sampling`` is how the
    views' altitudes are drawn (:func:`sample_view`)."""
    view_rng, noise_rng = (np.random.default_rng(s) for s in
                           np.random.SeedSequence([int(seed), int(city_seed)]).spawn(2))
    views = [sample_view(city, view_rng, cfg, size, sampling=sampling) for _ in range(frames)]
    arrays = render_views(renderer, views, noise_rng, soft)
    meta = {"request_id": request_id, "city_seed": city_seed, "frames": frames,
            "class_pixels": class_counts(arrays["label"]).tolist(),
            "views": [v.as_dict() for v in views]}
    meta["sha256"] = save_shard(path, arrays)
    write_text_atomic(path.with_suffix(".json"), json.dumps(meta) + "\n")
    return meta


def write_dataset(out: str | Path, cities: int, frames: int, cfg: Config | None = None, *,
                  size: int | None = None, seed: int = 0, first_city_seed: int | None = None,
                  soft: bool = False, progress: Callable[[int, int, str], None] | None = None,
                  city_factory=None, renderer_factory=None) -> dict:
    """Render ``cities`` seeded cities x ``frames`` views into shards under ``out``; return the manifest.

    Parameters
    ----------
    out : path
        Output directory (created). Shards already there with the same request are kept, so an
        interrupted run resumes.
    cities, frames : int
        Number of cities (>= 3: each split gets at least one) and views per city.
    cfg : Config
        Configuration (default: the defaults); ``segmentation`` gives the altitudes, city size, splits.
    size : int
        Image edge S in pixels (default ``segmentation.image_size_px``).
    seed : int
        Seed of the views, the sensor noise and the split.
    first_city_seed : int
        City seeds are ``first_city_seed + k`` (default ``segmentation.first_city_seed``).
    soft : bool
        Also store the class coverage fractions.
    progress : callable(done, total, what), optional
        Called after each city.
    city_factory, renderer_factory : callable, optional
        ``(seed, cfg) -> City`` and ``(city, cfg) -> Renderer`` (default: the embedded simulator's).
    """
    cfg = load_config() if cfg is None else cfg
    sc = cfg.segmentation
    size = sc.image_size_px if size is None else int(size)
    if not isinstance(cities, int) or not isinstance(frames, int) or frames < 1:
        raise InputError(f"cities and frames must be positive integers, got {cities!r}, {frames!r}")
    first = sc.first_city_seed if first_city_seed is None else int(first_city_seed)
    seeds = [first + k for k in range(cities)]
    split = split_seeds(seeds, sc.val_fraction, sc.test_fraction, seed)
    city_cfg = _dataset_config(cfg)
    make_city = city_factory or _default_city_factory
    make_renderer = renderer_factory or _default_renderer_factory
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dump = city_cfg.model_dump(mode="json")
    views_cfg = {k: dump["segmentation"][k] for k in ("altitude_min_m", "altitude_max_m", "altitude_sampling",
                                                      "attitude_noise_deg", "clearance_m")}
    request = {"frames": frames, "size": size, "seed": seed, "soft": soft, "views": views_cfg, "height": True,
               **{k: dump[k] for k in ("city", "render", "camera", "grid")}}
    request_text = json.dumps(request, sort_keys=True)
    shards, images = [], []
    counts = {s: np.zeros(NUM_CLASSES, np.int64) for s in SPLITS}
    for k, city_seed in enumerate(seeds):
        path = out / f"city-{city_seed}.npz"
        meta_path = out / f"city-{city_seed}.json"
        meta = read_json(meta_path) if meta_path.exists() and path.exists() else None
        request_id = hashlib.sha256(f"{request_text}/{split[city_seed]}".encode()).hexdigest()[:16]
        if meta is None or meta.get("request_id") != request_id or meta.get("sha256") != file_sha256(path):
            city = make_city(city_seed, city_cfg)
            sampling = sc.altitude_sampling if split[city_seed] == "train" else "uniform"
            meta = _render_shard(path, make_renderer(city, city_cfg), city, city_cfg, city_seed, seed,
                                 frames, size, soft, sampling, request_id)
        part = split[city_seed]
        counts[part] += np.asarray(meta["class_pixels"], dtype=np.int64)
        shards.append({"file": path.name, "split": part, "city_seed": city_seed, "count": frames,
                       "sha256": meta["sha256"]})
        for i, v in enumerate(meta["views"]):
            images.append({"shard": path.name, "index": i, "city_seed": city_seed, "split": part, **v})
        if progress is not None:
            progress(k + 1, len(seeds), f"city {city_seed} ({part})")
    manifest = {
        "format": FORMAT_VERSION, "kind": "simulator", "image_size": size,
        "classes": [lab.name for lab in LABELS], "seed": seed, "soft": soft, "height": True,
        "cities": [{"seed": s, "split": split[s]} for s in seeds],
        "class_pixels": {s: counts[s].tolist() for s in SPLITS},
        "config": city_cfg.model_dump(mode="json"),
        "shards": shards, "images": images,
    }
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    return manifest



# --------------------------------------------------------------------------------------------
# The check set of a weights file
# --------------------------------------------------------------------------------------------


@dataclass
class QualityReport:
    """Result of :func:`check_weights`: the scores measured, the card's, and what missed its floor."""

    measured: dict
    card: dict
    failures: list[str]


#: Configuration sections that decide what a rendered training or check frame looks like.
RENDER_SECTIONS = ("camera", "grid", "truth", "city", "render", "prior_map")


def render_check_frames(city_seeds: list[int], frames_per_city: int, cfg: Config, seed: int = 0,
                        dataset_config: dict | None = None) -> ImageSet:
    """Render ``frames_per_city`` views of each test city, altitudes spread evenly over the headline range."""
    sc = cfg.segmentation
    # the sections that make the frames (a sidecar written by an older landsite may hold others)
    drawn = {k: v for k, v in (dataset_config or {}).items() if k in RENDER_SECTIONS}
    base = validate_config(drawn) if dataset_config else replace(cfg, city={"size_m": sc.city_size_m})
    rgb, lab, alt, city_ids, height, poses, intr = [], [], [], [], [], [], []
    for city_seed in city_seeds:
        city = load_city(int(city_seed), base)
        renderer = Renderer(city, base.render)
        rng = np.random.default_rng([seed, int(city_seed), 0xC4EC])
        lo, hi = sc.bands_m[0], sc.headline_max_altitude_m
        views = []
        for k in range(frames_per_city):  # stratified altitudes: one view per equal slice
            a = lo + (hi - lo) * (k + 0.5) / frames_per_city
            one = replace(base, segmentation={"altitude_min_m": max(1e-3, a - 1e-3), "altitude_max_m": a})
            views.append(sample_view(city, rng, one, sc.image_size_px))
        arrays = render_views(renderer, views, rng)
        rgb.append(arrays["rgb"])
        lab.append(arrays["label"])
        height.append(arrays["height"])
        alt.append(arrays["altitude"].astype(np.float64))
        city_ids.append(np.full(frames_per_city, city_seed, np.int64))
        poses.append([[getattr(v.pose, n) for n in ("x", "y", "z", "yaw", "pitch", "roll")] for v in views])
        intr.append([[v.intrinsics.fx, v.intrinsics.fy, v.intrinsics.cx, v.intrinsics.cy] for v in views])
    label = np.concatenate(lab)
    counts = np.bincount(label.ravel().astype(np.int64), minlength=NUM_CLASSES)[:NUM_CLASSES]
    return ImageSet(np.concatenate(rgb), label, np.concatenate(alt), np.concatenate(city_ids), counts,
                    np.concatenate(height), np.concatenate(poses, dtype=np.float64),
                    np.concatenate(intr, dtype=np.float64))


#: The fixed check set of the shipped-weights test: views per test city, number of cities, view seed.
CHECK_SET = {"cities": 2, "frames_per_city": 24, "seed": 0}


def measure_check_set(segmenter, sidecar: dict, cfg: Config | None = None) -> dict:
    """Score ``segmenter`` on the fixed check set of a sidecar's test cities (:data:`CHECK_SET`), its
    heights as flown at the configured navigation error.

    Returns the record stored in the sidecar under ``"check"``: the set's definition and its figures.
    About 10 s once the two cities are cached.
    """
    cfg = load_config() if cfg is None else cfg
    seeds = [int(x) for x in (sidecar.get("test_city_seeds") or [])[:CHECK_SET["cities"]]]
    if not seeds:
        raise FileFormatError("the weights' sidecar lists no test cities to check on")
    from landsite.segmentation.train import evaluate, flown  # torch: only where a network is scored

    images = render_check_frames(seeds, CHECK_SET["frames_per_city"], cfg, CHECK_SET["seed"],
                                 sidecar.get("dataset_config"))
    return {"city_seeds": seeds, "frames_per_city": CHECK_SET["frames_per_city"], "seed": CHECK_SET["seed"],
            "heights": "as flown", "metrics": evaluate(segmenter, flown(images, cfg), cfg)}


def check_weights(weights: str | Path | None = None, factor: float = 0.9,
                  cfg: Config | None = None) -> QualityReport:
    """Re-measure a weights file (default: the shipped one) on its sidecar's check set.

    The figures are compared by :func:`~landsite.segmentation.metrics.quality_failures` with those the
    model card lists for the same check set (floors of ``factor`` x the card; ECE ceilings of the card /
    ``factor`` or the target). Catches a changed inference path, renderer, city generator or weights.
    """
    from landsite.segmentation.segmenter import BiSeNetSegmenter

    cfg = load_config() if cfg is None else cfg
    seg = BiSeNetSegmenter(cfg.segmentation.model_copy(
        update={"weights": None if weights is None else str(weights)}))
    side = seg.info
    card = (side.get("check") or {}).get("metrics")
    if not card:
        raise FileFormatError("the weights' sidecar has no check-set figures; re-run train-segmenter")
    measured = measure_check_set(seg, side, cfg)["metrics"]
    return QualityReport(measured, card, quality_failures(measured, card, factor))
