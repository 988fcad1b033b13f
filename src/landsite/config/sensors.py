"""The sections of the sensors: the oracle and the segmentation network."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import (
    field_validator,
    model_validator,
)

from landsite.config.base import _ORACLE_FIT, Section, param


def _check_oracle_list(name: str, v: list[float], info, lo: float, hi: float,
                       altitudes: str = "altitudes") -> list[float]:
    """One value per oracle altitude (of the list called ``altitudes``), each in [lo, hi]."""
    alts = info.data.get(altitudes)
    if alts is not None and len(v) != len(alts):
        raise ValueError(f"{name} has {len(v)} values but oracle.{altitudes} has {len(alts)}")
    for x in v:
        if not (math.isfinite(x) and lo <= x <= hi):
            raise ValueError(f"{name} value {x!r} is out of range: allowed [{lo:g}, {hi:g}]")
    return v


class OracleConfig(Section):
    """The oracle segmenter (landsite.segmentation.oracle): how truth is degraded like a real net.

    The per-altitude lists give, at each altitude of ``altitudes``, the net's blur, its confusion
    within and between class groups and its logit noise, and at each of ``rate_altitudes`` the growth
    of seen hazards and, per landable surface, the share of it missed and the share where the hazards
    touching it are overlooked; between them the values are interpolated linearly in altitude, and
    held beyond the ends. The blur and ``detect_coverage`` reproduce the paper's figure 14 (a phone
    booth is seen at 20 m and lost at 150 m). Since BiSeNet reads heights above the ground it sees,
    its edges are sharp up to 100 m: the blur, the logit noise and the confusion within groups there
    are a fraction of what they were (a quarter of the noise and the confusion, 0.6 of the blur; at
    150 and 200 m they are kept), and seen hazards do not grow (``spread_m`` 0: any growth of a pixel
    cost the grass hits BiSeNet has). ``miss_*`` and ``false_*`` are fitted
    (landsite.experiments.oracle_fit) so that the oracle's trial rates per prior-label group and
    level (calibration_data.trial_rates: hit on truly safe cells, false alarm on the others) are BiSeNet's,
    as measured on the 24 calibration cities (data/calibration/bisenet_rates.json; the fitted
    values are data/calibration/oracle.toml; docs/segmentation.md gives how closely they match).
    ``persistence`` is fitted apart, so that the dependence of a cell's trials across levels (the
    sensor model's theta) is BiSeNet's as well.
    """

    altitudes: list[float] = param([20.0, 50.0, 100.0, 150.0, 200.0], "m",
                                   "altitudes at which the per-altitude lists are given, increasing")
    blur_px: list[float] = param([0.48, 0.54, 0.66, 1.4, 1.8], "px",
                                 "sigma of the net's Gaussian blur of class coverage, per altitude")
    confusion_within: list[float] = param([0.01, 0.0075, 0.01, 0.07, 0.1], "",
                                          "share of a class's mass given to the other classes of "
                                          "its group (paved, vegetation, small objects), per altitude")
    confusion_between: list[float] = param([0.005, 0.01, 0.015, 0.02, 0.04], "",
                                           "share of a class's mass spread over the classes of other "
                                           "groups, per altitude")
    noise: list[float] = param([0.0625, 0.075, 0.0875, 0.45, 0.7], "",
                               "standard deviation of the smooth logit noise, per altitude")
    noise_scale_px: float = param(8.0, "px", "correlation length of the logit noise (about the net's "
                                  "output stride)", ge=1, le=256)
    detect_coverage: float = param(0.5, "", "a small object (vehicle, street furniture, person, "
                                   "construction) is seen where its blurred coverage reaches this; "
                                   "below, it fades into the surrounding surface", gt=0, lt=1)
    temperature: float = param(1.0, "", "softmax temperature of the output (> 1: less confident)",
                               gt=0, le=10)
    rate_altitudes: list[float] = param(_ORACLE_FIT["rate_altitudes"], "m", "altitudes at which spread_m "
                                        "and the miss_* and false_* rates are given, increasing "
                                        "(those they were fitted at)")
    spread_m: list[float] = param(_ORACLE_FIT["spread_m"], "m",
                                  "seen hazards (every class but sidewalk, plaza and grass) grow by this "
                                  "much on the ground into the surface around them, per rate altitude")
    persistence: list[float] = param(_ORACLE_FIT["persistence"], "", "share of the variance of the "
                                     "miss and false-surface fields that stays where it is on the "
                                     "ground from frame to frame (0: every frame's patches drawn anew; "
                                     "1: the same patches in every frame), per rate altitude: how much "
                                     "a cell's trials at several levels depend on each other")
    patch_m: float = param(_ORACLE_FIT["patch_m"], "m", "distance on the ground between the nodes of "
                           "the miss and false-surface fields: the net's misses come in patches of "
                           "about this size", ge=0.5, le=100)
    miss_sidewalk: list[float] = param(_ORACLE_FIT["miss_sidewalk"], "", "share of the sidewalk, in "
                                       "patches, read as road, per rate altitude")
    miss_plaza: list[float] = param(_ORACLE_FIT["miss_plaza"], "", "share of the plaza, in patches, "
                                    "read as road, per rate altitude")
    miss_grass: list[float] = param(_ORACLE_FIT["miss_grass"], "", "share of the grass, in patches, "
                                    "read as tree, per rate altitude")
    false_sidewalk: list[float] = param(_ORACLE_FIT["false_sidewalk"], "", "share of the sidewalk, in "
                                        "patches, where the hazards touching it are overlooked (read as "
                                        "sidewalk, not grown), per rate altitude")
    false_plaza: list[float] = param(_ORACLE_FIT["false_plaza"], "", "the same for the plaza, per rate "
                                     "altitude")
    false_grass: list[float] = param(_ORACLE_FIT["false_grass"], "", "the same for the grass, per rate "
                                     "altitude")

    @field_validator("altitudes")
    @classmethod
    def _check_altitudes(cls, v: list[float]) -> list[float]:
        if not v or any(not (math.isfinite(a) and a > 0) for a in v):
            raise ValueError(f"oracle.altitudes must be a non-empty list of altitudes > 0 m, got {v!r}")
        if any(v[n + 1] <= v[n] for n in range(len(v) - 1)):
            raise ValueError(f"oracle.altitudes must be strictly increasing, got {v!r}")
        return v

    @field_validator("blur_px", "noise")
    @classmethod
    def _check_nonneg(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 100.0)

    @field_validator("confusion_within", "confusion_between")
    @classmethod
    def _check_share(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 0.5)

    @field_validator("rate_altitudes")
    @classmethod
    def _check_rate_altitudes(cls, v: list[float]) -> list[float]:
        if not v or any(not (math.isfinite(a) and a > 0) for a in v):
            raise ValueError(f"oracle.rate_altitudes must be a non-empty list of altitudes > 0 m, got {v!r}")
        if any(v[n + 1] <= v[n] for n in range(len(v) - 1)):
            raise ValueError(f"oracle.rate_altitudes must be strictly increasing, got {v!r}")
        return v

    @field_validator("spread_m")
    @classmethod
    def _check_spread(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 5.0, "rate_altitudes")

    @field_validator("persistence")
    @classmethod
    def _check_persistence(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 1.0, "rate_altitudes")

    @field_validator("miss_sidewalk", "miss_plaza", "miss_grass", "false_sidewalk", "false_plaza",
                     "false_grass")
    @classmethod
    def _check_rate(cls, v: list[float], info) -> list[float]:
        return _check_oracle_list(f"oracle.{info.field_name}", v, info, 0.0, 0.95, "rate_altitudes")


class SegmentationConfig(Section):
    """The BiSeNet segmenter (landsite.segmentation): architecture, training data, training, scoring.

    Training images are square crops of the configured camera (same focal length, a principal point
    anywhere in the full image), so a pixel covers the same ground at a given altitude in training as
    in flight.
    """

    width: float = param(1.0, "", "channel multiplier of the BiSeNet (1.0: about 1.3 M parameters)",
                         ge=0.05, le=8)
    detail: int = param(32, "", "channels (at width 1) of the BiSeNet's 1/4-resolution detail head, "
                        "which refines the 1/8 logits for small objects (0: none, the paper's network)",
                        ge=0, le=1024)
    height: bool = param(True, "", "the BiSeNet also reads each pixel's height above the ground, "
                         "from the frame's depth and pose, as a fourth input channel (false: RGB only, "
                         "the paper's network; data without depth, such as a user's folder, needs false)")
    height_noise: float = param(0.005, "", "training augmentation: Gaussian noise on each pixel's depth "
                                "with a standard deviation of this fraction of the depth (a depth "
                                "sensor's error), before the heights are made from it", ge=0, le=1)
    navigation_error_scale: float = param(4.0, "", "training augmentation: each image's heights are made "
                                          "with a navigation error drawn with flight.gnss_sigma_vertical "
                                          "and flight.attitude_sigma_deg times a factor uniform in [0, "
                                          "this] (the heights' ground comes from the depth, as in flight)",
                                          ge=0, le=100)
    ground_fallback_share: float = param(0.1, "", "training augmentation: share of the images whose "
                                         "heights take the navigation's ground, as a frame that sees no "
                                         "ground does", ge=0, le=1)
    threads: int = param(0, "", "torch CPU threads for inference and training (0: torch's default, "
                         "one per physical core)", ge=0, le=1024)
    batch_frames: int = param(4, "", "frames per forward pass in segment_batch", ge=1, le=1024)
    weights: str | None = param(None, "", "weights file of the BiSeNet sensor (.pt beside its .json "
                                "sidecar, e.g. from train-segmenter --init; unset: the shipped weights)")
    image_size_px: int = param(256, "px", "edge of the square training images", ge=32, le=4096)
    city_size_m: float = param(400.0, "m", "edge of each generated training city (city.size_m for "
                               "the data set)", gt=0, le=10000)
    first_city_seed: int = param(100000, "", "seed of the first training city (keeps the data set's "
                                 "cities apart from the small seeds missions use)", ge=0)
    altitude_min_m: float = param(10.0, "m", "lowest camera altitude of the data set", gt=0)
    altitude_max_m: float = param(250.0, "m", "highest camera altitude of the data set", gt=0)
    altitude_sampling: Literal["uniform", "sqrt", "log"] = param(
        "sqrt", "", "how training cities' altitudes are drawn between altitude_min_m and "
        "altitude_max_m: uniform in h, in sqrt(h) (more low views, where small objects are "
        "resolved), or in log(h); validation and test cities are always uniform in h")
    attitude_noise_deg: float = param(2.0, "deg", "standard deviation of the pitch and roll of the "
                                      "data set's views (yaw is uniform)", ge=0, le=30)
    clearance_m: float = param(4.0, "m", "least height of a data-set camera above the surface within "
                               "clearance_m of its position", ge=0, le=100)
    val_fraction: float = param(0.1, "", "share of the cities held out for validation (at least one)",
                                gt=0, lt=0.5)
    test_fraction: float = param(0.1, "", "share of the cities held out for testing (at least one)",
                                 gt=0, lt=0.5)
    steps: int = param(3600, "", "training steps (batches) of train-segmenter", ge=1)
    batch_size: int = param(8, "", "training images per step", ge=1, le=4096)
    learning_rate: float = param(2e-3, "", "peak AdamW learning rate", gt=0, le=1)
    weight_decay: float = param(1e-2, "", "AdamW decoupled weight decay (not on norms and biases)",
                                ge=0, le=1)
    schedule: Literal["poly", "cosine"] = param("poly", "", "learning-rate decay after the warm-up: "
                                                "polynomial (power 0.9) or cosine")
    warmup_steps: int = param(100, "", "linear learning-rate warm-up steps", ge=0)
    aux_weight: float = param(0.4, "", "weight of each auxiliary head's loss", ge=0, le=10)
    class_weighting: Literal["median_frequency", "effective_number", "none"] = param(
        "median_frequency", "", "class-balanced loss weights from the training pixels' class counts")
    class_weight_power: float = param(0.5, "", "exponent applied to the class weights (0: none, "
                                      "1: full balancing)", ge=0, le=2)
    class_weight_max: float = param(10.0, "", "largest class weight relative to the smallest",
                                    ge=1, le=1000)
    ohem: bool = param(False, "", "online hard example mining: average the loss over the hard pixels "
                       "only")
    ohem_threshold: float = param(0.7, "", "OHEM keeps pixels whose true-class probability is below "
                                  "this (and at least 1/16 of the pixels)", gt=0, lt=1)
    scale_min: float = param(0.8, "", "smallest random zoom of the augmentation", gt=0, le=1)
    scale_max: float = param(1.25, "", "largest random zoom of the augmentation", ge=1, le=4)
    jitter: float = param(0.2, "", "colour jitter: brightness, contrast and saturation factors in "
                          "[1 - jitter, 1 + jitter]", ge=0, lt=1)
    checkpoint_every: int = param(250, "", "steps between training checkpoints", ge=1)
    eval_every: int = param(250, "", "steps between validation mIoU estimates", ge=1)
    eval_images: int = param(64, "", "validation images of the in-training mIoU estimate", ge=1)
    bands_m: list[float] = param([10.0, 40.0, 80.0, 120.0, 160.0, 200.0, 250.0], "m",
                                 "altitude band edges of the model card's table, increasing")
    headline_max_altitude_m: float = param(200.0, "m", "highest altitude of the pooled model-card "
                                           "figures", gt=0)
    min_band_pixels: int = param(2000, "", "classes with fewer true pixels in a table are marked, "
                                 "not averaged", ge=1)
    ece_bins: int = param(15, "", "equal-width bins of the expected calibration error", ge=2, le=1000)

    @model_validator(mode="after")
    def _check_segmentation(self) -> SegmentationConfig:
        if self.altitude_min_m >= self.altitude_max_m:
            raise ValueError(f"segmentation.altitude_min_m = {self.altitude_min_m:g} m must be below "
                             f"segmentation.altitude_max_m = {self.altitude_max_m:g} m")
        b = self.bands_m
        if len(b) < 2 or sorted(set(b)) != list(b):
            raise ValueError(f"segmentation.bands_m must be at least two increasing edges, got {b!r}")
        if self.val_fraction + self.test_fraction >= 0.8:
            raise ValueError("segmentation.val_fraction + test_fraction must leave at least 20% of "
                             "the cities for training")
        return self
