"""Training data for the segmenter: the data-set format, reading it, augmenting it, and a user's folder
converted into it. Rendering a data set from the embedded simulator is the simulator side's job
(:mod:`landsite.sim.training`), so nothing here imports the world (nor torch).

A data set is a directory of compressed ``.npz`` shards and a ``manifest.json``:

* ``city-<seed>.npz`` (rendered) or ``user-<k>.npz`` (a user's folder): ``rgb`` (N, S, S, 3) uint8,
  ``label`` (N, S, S) uint8 (label ids, :data:`~landsite.segmentation.metrics.IGNORE` = 255 counts
  nowhere), ``altitude`` (N,) float32 m (NaN when unknown), for rendered data ``height`` (N, S, S)
  float16, each pixel's exact height above the world's ground in metres (from the depth image and
  the true pose) and, with ``soft``, ``coverage`` (N, C, S, S) uint8 class coverage fractions x 255;
* ``manifest.json``: the split of every city (train / val / test, BY CITY SEED, so test cities are
  unseen), the per-split class pixel counts, the configuration that made the data, and per image its
  shard, city seed, body pose, camera-to-world transform, intrinsics and altitude.

:class:`ShardDataset` serves a split as a map-style data set (``len``, ``[i]``, usable by a torch
``DataLoader``) with seeded augmentation (zoom, flips, 90-degree rotations, colour jitter), and as
deterministic batches indexed by step (:meth:`ShardDataset.batch`), which makes a resumed training run
see exactly the batches it would have seen.

**Heights as flown.** The stored heights are exact; the network reads the heights the mission
computer makes (:func:`flown_heights`): each image's depth (recovered from its exact heights and true
pose) with a depth sensor's noise (``segmentation.height_noise``), back-projected with a navigation
pose that is off by a vertical error and an attitude error (:class:`NavigationError`, drawn from
``flight.gnss_sigma_vertical`` and ``flight.attitude_sigma_deg``), and measured from the ground that
depth shows (:func:`landsite.sensing.ground.estimate_ground`) -- or, for a share of the training
images (``segmentation.ground_fallback_share``), from the navigation's ground, as when a frame sees
none. In training the errors are drawn with the configured standard deviations scaled by a factor
uniform in [0, ``segmentation.navigation_error_scale``]; the figures of the model card are measured
at the configured errors (:func:`flown_split`).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from landsite.config import Config, load_config
from landsite.errors import FileFormatError, InputError
from landsite.files import atomic_path, file_sha256, write_text_atomic
from landsite.labels import LABELS, NUM_CLASSES, label_id
from landsite.segmentation.metrics import IGNORE

SPLITS = ("train", "val", "test")
MANIFEST = "manifest.json"
FORMAT_VERSION = 1
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def split_seeds(seeds: list[int], val_fraction: float, test_fraction: float, seed: int) -> dict[int, str]:
    """Assign each city seed to 'train', 'val' or 'test' (seeded; at least one city in each)."""
    seeds = [int(s) for s in seeds]
    if len(set(seeds)) != len(seeds):
        raise InputError("city seeds must be distinct")
    if len(seeds) < 3:
        raise InputError(f"a data set needs at least 3 cities (train, val, test), got {len(seeds)}")
    n_val = max(1, round(val_fraction * len(seeds)))
    n_test = max(1, round(test_fraction * len(seeds)))
    if n_val + n_test >= len(seeds):
        raise InputError(f"{len(seeds)} cities leave none for training after {n_val} val + {n_test} test")
    order = np.random.default_rng([int(seed), 0x5E15]).permutation(len(seeds))
    out = {}
    for rank, k in enumerate(order):
        out[seeds[k]] = "test" if rank < n_test else "val" if rank < n_test + n_val else "train"
    return out


def save_shard(path: Path, arrays: dict) -> str:
    """Write one shard (compressed .npz) atomically; return its SHA-256."""
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, **arrays)
    return file_sha256(path)


def class_counts(label: np.ndarray) -> np.ndarray:
    """(C,) int64 pixel count of each class in ``label`` (IGNORE pixels left out)."""
    lab = label[label != IGNORE]
    return np.bincount(lab.ravel().astype(np.int64), minlength=NUM_CLASSES)[:NUM_CLASSES]


def read_json(path: Path):
    """The JSON content of ``path``; :class:`FileFormatError` if missing or not JSON."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileFormatError(f"{str(path)!r} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{str(path)!r} is not valid JSON: {exc}") from None


# --------------------------------------------------------------------------------------------
# Reading a data set
# --------------------------------------------------------------------------------------------


def read_manifest(root: str | Path) -> dict:
    """The manifest of the data set in ``root``; raises :class:`FileFormatError` if absent or wrong."""
    root = Path(root)
    if not root.is_dir():
        raise FileFormatError(f"data set directory {str(root)!r} does not exist")
    m = read_json(root / MANIFEST)
    if not isinstance(m, dict) or m.get("format") != FORMAT_VERSION:
        raise FileFormatError(f"{str(root / MANIFEST)!r} is not a landsite data set manifest "
                              f"(format {FORMAT_VERSION})")
    if m.get("classes") != [lab.name for lab in LABELS]:
        raise FileFormatError(f"{str(root / MANIFEST)!r} was made with another label table: "
                              f"{m.get('classes')!r}")
    return m


@dataclass
class ImageSet:
    """The images of one split, in memory.

    Attributes
    ----------
    rgb : (N, S, S, 3) uint8
    label : (N, S, S) uint8, label ids (255 = ignore)
    altitude : (N,) float64, m (NaN when unknown)
    city_seed : (N,) int64 (-1 for user data)
    class_pixels : (C,) int64, true pixel count per class
    height : (N, S, S) float16 or float32, m above the ground (NaN: unknown), or None (no depth);
        rendered data: exact, from the true pose
    pose : (N, 6) float64 true body pose (x, y, z m, yaw, pitch, roll rad) of each view, or None
        (then the heights are taken as they are: a user's data, or heights already as flown)
    intrinsics : (N, 4) float64 (fx, fy, cx, cy) px of each view's crop, or None
    """

    rgb: np.ndarray
    label: np.ndarray
    altitude: np.ndarray
    city_seed: np.ndarray
    class_pixels: np.ndarray
    height: np.ndarray | None = None
    pose: np.ndarray | None = None
    intrinsics: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.rgb)


def load_split(root: str | Path, split: str, verify: bool = True) -> ImageSet:
    """Load every image of ``split`` ('train', 'val' or 'test') of the data set in ``root``."""
    if split not in SPLITS:
        raise InputError(f"split must be one of {SPLITS}, got {split!r}")
    root = Path(root)
    m = read_manifest(root)
    rgb, label, alt, city, height, pose, intr = [], [], [], [], [], [], []
    views = {}
    for im in m.get("images", []):
        views.setdefault(im.get("shard"), {})[im.get("index")] = im
    for sh in m["shards"]:
        if sh["split"] != split:
            continue
        path = root / sh["file"]
        if not path.exists():
            raise FileFormatError(f"shard {str(path)!r} listed in the manifest is missing")
        if verify and file_sha256(path) != sh["sha256"]:
            raise FileFormatError(f"shard {str(path)!r} does not match its SHA-256 in the manifest")
        try:
            with np.load(path) as z:
                r, lab, a = z["rgb"], z["label"], z["altitude"]
                hgt = z["height"] if "height" in z.files else None
        except (OSError, ValueError, KeyError) as exc:
            raise FileFormatError(f"shard {str(path)!r} is not a readable data-set shard: {exc}") from None
        s = m["image_size"]
        if r.dtype != np.uint8 or r.shape[1:] != (s, s, 3) or lab.shape != r.shape[:3] or len(a) != len(r) \
                or (hgt is not None and (hgt.shape != lab.shape or hgt.dtype.kind != "f")):
            raise FileFormatError(f"shard {str(path)!r} holds arrays of the wrong shape or dtype")
        if height and (height[0] is None) != (hgt is None):
            raise FileFormatError(f"shard {str(path)!r} {'lacks' if hgt is None else 'has'} the height "
                                  f"channel, unlike the split's first shard")
        height.append(hgt)
        rgb.append(r)
        label.append(lab.astype(np.uint8))
        alt.append(a.astype(np.float64))
        city.append(np.full(len(r), sh.get("city_seed", -1), np.int64))
        if hgt is not None:
            shard_views = views.get(sh["file"], {})
            pose.append(_view_array(shard_views, len(r), path, "pose",
                                    ("x", "y", "z", "yaw", "pitch", "roll")))
            intr.append(_view_array(shard_views, len(r), path, "intrinsics", ("fx", "fy", "cx", "cy")))
    if not rgb:
        raise FileFormatError(f"data set {str(root)!r} has no {split!r} images")
    lab = np.concatenate(label)
    has_height = height[0] is not None
    views_of = (np.concatenate(height), np.concatenate(pose), np.concatenate(intr)) if has_height else ()
    return ImageSet(np.concatenate(rgb), lab, np.concatenate(alt), np.concatenate(city), class_counts(lab),
                    *views_of)


def _view_array(views: dict, n: int, path: Path, key: str, names: tuple[str, ...]) -> np.ndarray:
    """(n, len(names)) float64 of the manifest's per-image ``key`` record of one shard."""
    try:
        out = np.array([[float(views[i][key][name]) for name in names] for i in range(n)], np.float64)
    except (KeyError, TypeError, ValueError):
        raise FileFormatError(f"the manifest lacks the {key} of an image of shard {str(path)!r}; "
                              "re-render the data set with `landsite dataset`") from None
    if not np.all(np.isfinite(out)):
        raise FileFormatError(f"the manifest holds a non-finite {key} for shard {str(path)!r}")
    return out


# --------------------------------------------------------------------------------------------
# Augmentation and batches
# --------------------------------------------------------------------------------------------


def _resize(img: np.ndarray, size: tuple[int, int], box: tuple[float, float, float, float], nearest: bool):
    from PIL import Image

    mode = Image.NEAREST if nearest else Image.BILINEAR
    return np.asarray(Image.fromarray(img).resize(size, resample=mode, box=box))


def depth_noise(height: np.ndarray, altitude, fraction: float, normal: np.ndarray) -> np.ndarray:
    """Heights (m) seen by a depth sensor whose error has sd ``fraction`` x the distance from a camera
    at ``altitude`` m (at least 1 m): ``height + fraction * distance * normal``, float32 (images
    without a pose, whose depth cannot be recovered).

    ``normal``: standard normal draws of ``height``'s shape (the caller's random stream); ``altitude``
    a scalar or an array broadcast against ``height``.
    """
    distance = np.maximum(altitude - height, 1.0)
    return height + (fraction * distance * normal).astype(np.float32)


@dataclass(frozen=True)
class NavigationError:
    """What the navigation gets wrong at one capture: its height (m, positive: it believes itself
    higher) and its pitch and roll (rad). The horizontal position and yaw move no height."""

    vertical: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0

    @classmethod
    def draw(cls, rng: np.random.Generator, cfg: Config, scale: float = 1.0) -> NavigationError:
        """Normal errors with the configured standard deviations (``flight.gnss_sigma_vertical``,
        ``flight.attitude_sigma_deg``) times ``scale``; none when ``flight.navigation_noise`` is off."""
        fl = cfg.flight
        v, p, r = rng.standard_normal(3)
        if not fl.navigation_noise:
            return cls()
        att = scale * math.radians(fl.attitude_sigma_deg)
        return cls(float(scale * fl.gnss_sigma_vertical * v), float(att * p), float(att * r))


def _view_camera(pose_row, intr_row, size: tuple[int, int]):
    from landsite.sensing.camera import BodyPose, Intrinsics

    fx, fy, cx, cy = (float(v) for v in intr_row)
    return BodyPose(*(float(v) for v in pose_row)), Intrinsics(fx, fy, cx, cy, size[1], size[0])


def flown_heights(height: np.ndarray, pose_row, intr_row, error: NavigationError, *, ground: str = "estimate",
                  noise: float = 0.0, normal: np.ndarray | None = None) -> np.ndarray:
    """The (S, S) float32 heights (m) the mission computer makes of one view with exact ``height``.

    The view's planar depth is recovered from its exact heights and true body pose ``pose_row``
    (x, y, z, yaw, pitch, roll) with crop intrinsics ``intr_row`` (fx, fy, cx, cy); ``noise`` x depth
    x ``normal`` is added (a depth sensor's error); the pixels are back-projected with the
    navigation's pose (the true one plus ``error``) and measured from the ground: the one the depth
    shows (``ground="estimate"``, :func:`landsite.sensing.ground.estimate_ground`) or the
    navigation's (``"navigation"``: the camera's believed altitude above z = 0). NaN stays NaN.
    """
    from landsite.sensing.camera import BodyPose, camera_to_world, pixel_rays
    from landsite.sensing.ground import GroundPlane, estimate_ground

    if ground not in ("estimate", "navigation"):
        raise InputError(f"ground must be 'estimate' or 'navigation', got {ground!r}")
    h = np.asarray(height, dtype=np.float64)
    pose, k = _view_camera(pose_row, intr_row, h.shape)
    t_true = camera_to_world(pose)
    dz = pixel_rays(k) @ t_true[2, :3]  # world z per unit of planar depth (negative: looking down)
    depth = (h - t_true[2, 3]) / dz
    if noise > 0:
        if normal is None or np.shape(normal) != h.shape:
            raise InputError(f"depth noise needs standard normal draws of shape {h.shape}")
        depth = depth + noise * depth * normal
    depth = np.where(depth > 0, depth, np.nan).astype(np.float32)
    nav = BodyPose(pose.x, pose.y, pose.z + error.vertical, pose.yaw, pose.pitch + error.pitch,
                   pose.roll + error.roll)
    t_nav = camera_to_world(nav)
    altitude = float(t_nav[2, 3])  # the navigation's height above the world's ground, z = 0
    plane = (estimate_ground(depth, t_nav, k, altitude) if ground == "estimate"
             else GroundPlane.navigation(t_nav, altitude))
    return plane.heights(depth, t_nav, k)


def flown_split(images: ImageSet, cfg: Config, *, seed: int = 0, scale: float = 1.0,
                attitude_scale: float = 1.0, vertical: float | None = None, ground: str = "estimate",
                noise: float = 0.0) -> ImageSet:
    """``images`` with their exact heights replaced by heights as flown (:func:`flown_heights`), each
    view with its own seeded :class:`NavigationError` (the configured errors times ``scale``, its
    attitude part also times ``attitude_scale``; a vertical error of exactly ``vertical`` m when
    given), ``noise`` as in :func:`flown_heights`.

    Images without a pose (a user's data; a split already flown) are returned as they are. The
    result has no pose (its heights are no longer exact). Other arrays are shared, not copied.
    """
    import dataclasses

    if images.height is None or images.pose is None:
        return images
    out = np.empty(images.height.shape, np.float32)
    for i in range(len(images)):
        rng = np.random.default_rng([seed, i, 0xF10])
        err = NavigationError.draw(rng, cfg, scale)
        err = dataclasses.replace(err, pitch=attitude_scale * err.pitch, roll=attitude_scale * err.roll,
                                  vertical=err.vertical if vertical is None else float(vertical))
        normal = rng.standard_normal(images.height.shape[1:]) if noise > 0 else None
        out[i] = flown_heights(images.height[i], images.pose[i], images.intrinsics[i], err, ground=ground,
                               noise=noise, normal=normal)
    return dataclasses.replace(images, height=out, pose=None, intrinsics=None)


def augment(rgb: np.ndarray, label: np.ndarray, rng: np.random.Generator, cfg: Config,
            height: np.ndarray | None = None, altitude: float = float("nan")) -> tuple:
    """Seeded augmentation of one (S, S, 3) uint8 image, its (S, S) labels and optional (S, S) heights.

    Zoom by a log-uniform factor in [scale_min, scale_max] (zooming out pads with ignored pixels),
    horizontal / vertical flips, a rotation by a multiple of 90 degrees, and brightness, contrast and
    saturation jitter. Heights (m) move with the pixels; with a finite ``altitude`` (m) they also get
    Gaussian noise of ``height_noise`` x the distance from the camera (:func:`depth_noise`: heights
    whose view has no pose; :meth:`ShardDataset.sample` flies the others, noise included, and passes
    no altitude). Returns ``(rgb, label, height)``: new arrays of the same shapes (height float32, or
    None).
    """
    sc = cfg.segmentation
    h, w = label.shape
    if height is not None:
        height = np.asarray(height, dtype=np.float32)
    z = float(np.exp(rng.uniform(np.log(sc.scale_min), np.log(sc.scale_max))))
    if z > 1.0:                      # zoom in: a smaller window, stretched to the full size
        cw, ch = w / z, h / z
        x0, y0 = rng.uniform(0, w - cw), rng.uniform(0, h - ch)
        box = (x0, y0, x0 + cw, y0 + ch)
        rgb = _resize(rgb, (w, h), box, False)
        label = _resize(label, (w, h), box, True)
        if height is not None:
            height = _resize(height, (w, h), box, True)
    elif z < 1.0:                    # zoom out: shrink and paste, the border ignored
        sw, sh = max(1, round(w * z)), max(1, round(h * z))
        small = _resize(rgb, (sw, sh), (0, 0, w, h), False)
        small_l = _resize(label, (sw, sh), (0, 0, w, h), True)
        ox, oy = int(rng.integers(0, w - sw + 1)), int(rng.integers(0, h - sh + 1))
        fill = rgb.reshape(-1, 3).mean(axis=0).astype(np.uint8)
        rgb = np.broadcast_to(fill, (h, w, 3)).copy()
        label = np.full((h, w), IGNORE, np.uint8)
        rgb[oy:oy + sh, ox:ox + sw] = small
        label[oy:oy + sh, ox:ox + sw] = small_l
        if height is not None:
            small_h = _resize(height, (sw, sh), (0, 0, w, h), True)
            height = np.zeros((h, w), np.float32)
            height[oy:oy + sh, ox:ox + sw] = small_h
    if rng.random() < 0.5:
        rgb, label = rgb[:, ::-1], label[:, ::-1]
        height = None if height is None else height[:, ::-1]
    if rng.random() < 0.5:
        rgb, label = rgb[::-1], label[::-1]
        height = None if height is None else height[::-1]
    k = int(rng.integers(0, 4))
    if k and h == w:
        rgb, label = np.rot90(rgb, k), np.rot90(label, k)
        height = None if height is None else np.rot90(height, k)
    if height is not None and sc.height_noise > 0 and math.isfinite(altitude):
        height = depth_noise(height, float(altitude), sc.height_noise, rng.standard_normal((h, w)))
    j = sc.jitter
    if j > 0:
        b, c, s = rng.uniform(1.0 - j, 1.0 + j, 3)
        x = rgb.astype(np.float32) * b
        grey = x.mean(axis=2, keepdims=True)
        x = grey + (x - grey) * s
        x = x.mean() + (x - x.mean()) * c
        rgb = np.clip(x + 0.5, 0, 255).astype(np.uint8)
    return (np.ascontiguousarray(rgb), np.ascontiguousarray(label),
            None if height is None else np.ascontiguousarray(height, dtype=np.float32))


class ShardDataset:
    """A split of a data set with seeded augmentation (map-style: ``len`` and ``[i]``).

    Parameters
    ----------
    root : path
        Data set directory (see the module docstring).
    split : {'train', 'val', 'test'}
    cfg : Config, optional
        Augmentation parameters (``segmentation``); default: the defaults.
    augmentation : bool
        Augment (training) or serve the images as stored (evaluation).
    seed : int
        Seed of the shuffling and augmentation.
    images : ImageSet, optional
        Use these images instead of reading ``root`` (tests, user pipelines).
    """

    def __init__(self, root: str | Path | None = None, split: str = "train", cfg: Config | None = None,
                 augmentation: bool = True, seed: int = 0, images: ImageSet | None = None) -> None:
        if images is None:
            if root is None:
                raise InputError("ShardDataset needs a data set directory or an ImageSet")
            images = load_split(root, split)
        self.images = images
        self.cfg = load_config() if cfg is None else cfg
        self.augmentation = bool(augmentation)
        self.seed = int(seed)
        self.epoch = 0
        self._perm: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.images)

    def set_epoch(self, epoch: int) -> None:
        """Change the augmentation stream used by ``[i]`` (as a torch sampler's ``set_epoch``)."""
        self.epoch = int(epoch)

    def sample(self, index: int, stream: int) -> tuple:
        """Image ``index`` augmented with the random stream ``stream``: ((S, S, 3) uint8, (S, S) uint8
        labels, (S, S) float32 heights or None)."""
        ims = self.images
        rgb, label = ims.rgb[index], ims.label[index]
        height = None if ims.height is None else ims.height[index]
        if not self.augmentation:
            return rgb, label, None if height is None else height.astype(np.float32)
        rng = np.random.default_rng([self.seed, int(stream), int(index), 0xA06])
        if height is None or ims.pose is None:
            return augment(rgb, label, rng, self.cfg, height, float(ims.altitude[index]))
        sc = self.cfg.segmentation  # fly the view: depth noise, a navigation error, a ground
        err = NavigationError.draw(rng, self.cfg, float(rng.uniform(0.0, sc.navigation_error_scale)))
        ground = "navigation" if rng.random() < sc.ground_fallback_share else "estimate"
        normal = rng.standard_normal(height.shape) if sc.height_noise > 0 else None
        flown = flown_heights(height, ims.pose[index], ims.intrinsics[index], err, ground=ground,
                              noise=sc.height_noise, normal=normal)
        return augment(rgb, label, rng, self.cfg, flown)

    def __getitem__(self, index: int) -> tuple:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} images")
        return self.sample(int(index) % len(self), self.epoch)

    def _epoch_perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._perm:
            if len(self._perm) > 4:
                self._perm.clear()
            self._perm[epoch] = np.random.default_rng([self.seed, epoch, 0x5A4]).permutation(len(self))
        return self._perm[epoch]

    def batch_indices(self, step: int, batch_size: int) -> np.ndarray:
        """Image indices of training step ``step``: consecutive slices of seeded per-epoch permutations."""
        n = len(self)
        pos = np.arange(step * batch_size, (step + 1) * batch_size)
        return np.array([self._epoch_perm(int(p // n))[p % n] for p in pos], dtype=np.int64)

    def batch(self, step: int, batch_size: int) -> tuple:
        """The batch of training step ``step``: ((B, S, S, 3) uint8, (B, S, S) uint8 labels, (B, S, S)
        float32 heights or None), the same for any resume."""
        idx = self.batch_indices(step, batch_size)
        items = [self.sample(int(i), step * batch_size + j) for j, i in enumerate(idx)]
        heights = None if items[0][2] is None else np.stack([t[2] for t in items])
        return np.stack([t[0] for t in items]), np.stack([t[1] for t in items]), heights


# --------------------------------------------------------------------------------------------
# A user's own data: a folder of images and label masks, and a label mapping
# --------------------------------------------------------------------------------------------


def read_label_mapping(path: str | Path) -> tuple[dict, dict]:
    """Read a label-mapping file (JSON or TOML) -> ({their value: our id or IGNORE}, {stem: altitude m}).

    The file has a ``labels`` table whose keys are the user's mask values — integer ids (``"7"``) or
    colours (``"#ff8800"``) — and whose values are landsite label names or ``"ignore"``; and an optional
    ``altitude_m`` table of image stem -> camera altitude (m). Integer keys and colour keys cannot be
    mixed. Example (TOML)::

        [labels]
        0 = "road"
        1 = "building"
        255 = "ignore"
        [altitude_m]
        img_0001 = 35.0
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(f"label mapping {str(path)!r} does not exist") from None
    try:
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"label mapping {str(path)!r} is not valid "
                              f"{'TOML' if path.suffix.lower() == '.toml' else 'JSON'}: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("labels"), dict) or not data["labels"]:
        raise FileFormatError(f"label mapping {str(path)!r} needs a non-empty 'labels' table")
    unknown = set(data) - {"labels", "altitude_m"}
    if unknown:
        raise FileFormatError(f"label mapping {str(path)!r} has unknown tables {sorted(unknown)}")
    mapping: dict = {}
    kinds = set()
    for key, name in data["labels"].items():
        k = str(key).strip()
        if k.startswith("#"):
            if len(k) != 7:
                raise FileFormatError(f"colour key {k!r} in {str(path)!r} must look like '#rrggbb'")
            try:
                value: int | tuple = tuple(int(k[i:i + 2], 16) for i in (1, 3, 5))
            except ValueError:
                raise FileFormatError(f"colour key {k!r} in {str(path)!r} is not hexadecimal") from None
            kinds.add("colour")
        else:
            try:
                value = int(k)
            except ValueError:
                raise FileFormatError(f"mask value {k!r} in {str(path)!r} is neither an integer nor "
                                      "a '#rrggbb' colour") from None
            kinds.add("id")
        if not isinstance(name, str):
            raise FileFormatError(f"mask value {k!r} in {str(path)!r} maps to {name!r}, not a label name")
        mapping[value] = IGNORE if name == "ignore" else label_id(name)
    if len(kinds) > 1:
        raise FileFormatError(f"label mapping {str(path)!r} mixes integer and colour keys")
    alts = data.get("altitude_m", {})
    if not isinstance(alts, dict) or not all(isinstance(v, int | float) and v > 0 for v in alts.values()):
        raise FileFormatError(f"'altitude_m' in {str(path)!r} must map image stems to altitudes > 0 m")
    return mapping, {str(k): float(v) for k, v in alts.items()}


def _read_image(path: Path) -> np.ndarray:
    import imageio.v3 as iio

    try:
        return np.asarray(iio.imread(path))
    except Exception as exc:  # imageio raises many kinds
        raise FileFormatError(f"cannot read image {str(path)!r}: {exc}") from None


def convert_mask(mask: np.ndarray, mapping: dict, what: str = "mask") -> np.ndarray:
    """A user's mask (H, W) ids or (H, W, 3) colours -> (H, W) uint8 landsite ids (255 ignored)."""
    m = np.asarray(mask)
    colour = isinstance(next(iter(mapping)), tuple)
    if colour:
        if m.ndim != 3 or m.shape[2] < 3:
            raise InputError(f"{what}: the mapping has colour keys but the mask has shape {m.shape}")
        code = (m[..., 0].astype(np.int64) << 16) | (m[..., 1].astype(np.int64) << 8) | m[..., 2]
        table = {(r << 16) | (g << 8) | b: v for (r, g, b), v in mapping.items()}
    else:
        if m.ndim == 3 and m.shape[2] in (3, 4) and np.all(m[..., :3] == m[..., :1]):
            m = m[..., 0]
        if m.ndim != 2 or m.dtype.kind not in "iu":
            raise InputError(f"{what}: integer masks must be (H, W) integers, got {m.dtype} {m.shape}")
        code = m.astype(np.int64)
        table = dict(mapping)
    values, inverse = np.unique(code, return_inverse=True)
    missing = [int(v) for v in values if int(v) not in table]
    if missing:
        shown = [f"#{v:06x}" for v in missing[:8]] if colour else missing[:8]
        raise InputError(f"{what} holds values not in the label mapping: {shown}")
    lut = np.array([table[int(v)] for v in values], dtype=np.uint8)
    return lut[inverse.reshape(code.shape)]


def _tiles(rgb: np.ndarray, label: np.ndarray, size: int, min_valid: float = 0.1) -> Iterable[tuple]:
    h, w = label.shape
    for y in range(0, h, size):
        for x in range(0, w, size):
            r = np.zeros((size, size, 3), np.uint8)
            lab = np.full((size, size), IGNORE, np.uint8)
            ch, cw = min(size, h - y), min(size, w - x)
            r[:ch, :cw] = rgb[y:y + ch, x:x + cw]
            lab[:ch, :cw] = label[y:y + ch, x:x + cw]
            if np.count_nonzero(lab != IGNORE) >= min_valid * size * size:
                yield r, lab


def write_user_dataset(folder: str | Path, mapping_file: str | Path, out: str | Path,
                       cfg: Config | None = None, *, size: int | None = None, seed: int = 0,
                       shard_images: int = 256) -> dict:
    """A user's folder of images and masks -> a data set (shards + manifest) for train-segmenter.

    ``folder`` holds ``images/`` and ``labels/`` with files of the same stem (``images/a.jpg`` and
    ``labels/a.png``); ``mapping_file`` is read by :func:`read_label_mapping`. Images are cut into
    ``size`` x ``size`` tiles (the edges padded with ignored pixels) and split into train / val / test
    BY IMAGE (seeded, fractions from ``segmentation``), so the tiles of one image stay together.
    """
    cfg = load_config() if cfg is None else cfg
    sc = cfg.segmentation
    size = sc.image_size_px if size is None else int(size)
    folder, out = Path(folder), Path(out)
    mapping, alts = read_label_mapping(mapping_file)
    img_dir, lab_dir = folder / "images", folder / "labels"
    if not img_dir.is_dir() or not lab_dir.is_dir():
        raise FileFormatError(f"{str(folder)!r} must hold 'images/' and 'labels/' folders")
    images = sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if len(images) < 3:
        raise InputError(f"{str(img_dir)!r} holds {len(images)} images; at least 3 are needed "
                         "(train, val, test)")
    masks = {p.stem: p for p in lab_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
    missing = [p.name for p in images if p.stem not in masks]
    if missing:
        raise FileFormatError(f"no label mask in {str(lab_dir)!r} for {missing[:5]}")
    split = split_seeds(list(range(len(images))), sc.val_fraction, sc.test_fraction, seed)
    out.mkdir(parents=True, exist_ok=True)
    buf: dict[str, list] = {s: [] for s in SPLITS}
    shards, entries = [], []
    counts = {s: np.zeros(NUM_CLASSES, np.int64) for s in SPLITS}

    def flush(part: str) -> None:
        items = buf[part]
        if not items:
            return
        name = f"user-{part}-{sum(s['split'] == part for s in shards):04d}.npz"
        arrays = {"rgb": np.stack([t[0] for t in items]), "label": np.stack([t[1] for t in items]),
                  "altitude": np.array([t[2] for t in items], np.float32)}
        digest = save_shard(out / name, arrays)
        shards.append({"file": name, "split": part, "city_seed": -1, "count": len(items), "sha256": digest})
        for i, t in enumerate(items):
            entries.append({"shard": name, "index": i, "city_seed": -1, "split": part, "source": t[3],
                            "altitude": None if math.isnan(t[2]) else t[2]})
        counts[part] += sum(class_counts(t[1]) for t in items)
        buf[part] = []

    for k, p in enumerate(images):
        rgb = _read_image(p)
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        if rgb.ndim != 3 or rgb.shape[2] not in (3, 4) or rgb.dtype != np.uint8:
            raise FileFormatError(f"image {str(p)!r} must be 8-bit RGB, got {rgb.dtype} {rgb.shape}")
        rgb = rgb[..., :3]
        lab = convert_mask(_read_image(masks[p.stem]), mapping, f"mask {str(masks[p.stem])!r}")
        if lab.shape != rgb.shape[:2]:
            raise FileFormatError(f"mask {str(masks[p.stem])!r} is {lab.shape}, image {p.name} is "
                                  f"{rgb.shape[:2]}")
        part = split[k]
        for r, t in _tiles(rgb, lab, size):
            buf[part].append((r, t, alts.get(p.stem, float("nan")), p.name))
            if len(buf[part]) >= shard_images:
                flush(part)
    for part in SPLITS:
        flush(part)
    for part in SPLITS:
        if not any(s["split"] == part for s in shards):
            raise InputError(f"no usable {part!r} tiles: the images are too small or mostly ignored")
    manifest = {"format": FORMAT_VERSION, "kind": "user", "image_size": size,
                "classes": [lab.name for lab in LABELS], "seed": seed, "soft": False,
                "source": str(folder), "class_pixels": {s: counts[s].tolist() for s in SPLITS},
                "shards": shards, "images": entries}
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    return manifest
