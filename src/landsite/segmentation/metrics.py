"""Segmentation quality from class probabilities and true labels (NumPy only, no torch).

:class:`SegmentationScores` accumulates, image by image, everything the model card reports:

* a confusion matrix pooled over all images in the headline altitude range, its per-class IoU and
  mIoU; classes with fewer than ``min_pixels`` true pixels are *marked* (IoU ``None``), not averaged;
* the same per altitude band (the band table);
* landable-vs-unlandable pixel accuracy below ``landable_below`` m, where a pixel is called landable
  when P(landable) = sum of P over the labels flagged :data:`landsite.labels.LANDABLE` exceeds 0.5;
* street-furniture and person recall below ``furniture_below`` m (argmax): the small hazards the
  descent exists for;
* expected calibration error (equal-width bins) of the top-label confidence, of P(landable), and
  class-wise (mean over classes present), plus the mean negative log-likelihood.

Any segmenter (BiSeNet, the oracle) can be scored the same way. Label value :data:`IGNORE` (255)
marks pixels that count nowhere.

>>> import numpy as np
>>> s = SegmentationScores()
>>> lab = np.full((4, 4), 3, np.uint8)              # all sidewalk
>>> p = np.zeros((NUM_CLASSES, 4, 4), np.float32); p[3] = 1.0
>>> s.update(p, lab, altitude=20.0)
>>> r = s.result(); r["pixel_accuracy"], r["landable_accuracy"], r["ece"]
(1.0, 1.0, 0.0)
>>> s.update(p[:, :2], lab, altitude=20.0)
Traceback (most recent call last):
...
landsite.errors.InputError: probabilities have spatial shape (2, 4) but labels have (4, 4)
"""

from __future__ import annotations

import math

import numpy as np

from landsite.errors import InputError
from landsite.labels import LABELS, LANDABLE, NUM_CLASSES, label_id

#: Label value of pixels that count nowhere (training loss, metrics).
IGNORE = 255

#: Default altitude band edges (m) of the band table.
DEFAULT_BANDS = (10.0, 40.0, 80.0, 120.0, 160.0, 200.0, 250.0)

#: The issue's quality targets: metric -> (direction, value). ">=" metrics are floors, "<=" ceilings.
QUALITY_TARGETS: dict[str, tuple[str, float]] = {
    "miou": (">=", 0.70),
    "landable_accuracy": (">=", 0.95),
    "furniture_recall": (">=", 0.70),
    "ece": ("<=", 0.05),
    "ece_landable": ("<=", 0.05),
}

_FURNITURE = label_id("street_furniture")
_PERSON = label_id("person")
_NAMES = [lab.name for lab in LABELS]


def _iou_table(cm: np.ndarray, min_pixels: int) -> tuple[dict, float | None, list[str]]:
    """Confusion matrix (true, pred) -> ({name: IoU or None}, mIoU or None, names with too few pixels)."""
    tp = np.diag(cm).astype(np.float64)
    gt = cm.sum(axis=1).astype(np.float64)
    pred = cm.sum(axis=0).astype(np.float64)
    iou: dict[str, float | None] = {}
    few = []
    for c, name in enumerate(_NAMES):
        if gt[c] < min_pixels:
            iou[name] = None
            if gt[c] > 0 or pred[c] > 0:
                few.append(name)
        else:
            iou[name] = float(tp[c] / (gt[c] + pred[c] - tp[c]))
    vals = [v for v in iou.values() if v is not None]
    return iou, (float(np.mean(vals)) if vals else None), few


def _ece(count: np.ndarray, conf: np.ndarray, hit: np.ndarray) -> float | None:
    """ECE from per-bin (count, sum of confidence, sum of outcome)."""
    n = count.sum()
    if n == 0:
        return None
    nz = count > 0
    return float(np.sum(np.abs(conf[nz] - hit[nz])) / n)


class SegmentationScores:
    """Streaming accumulator of segmentation quality (see the module docstring).

    Parameters
    ----------
    num_classes : int
        Classes C (the label table's by default).
    bands : sequence of float
        Increasing altitude band edges (m); a band is [lo, hi) except the last, [lo, hi].
    headline_altitude : (float, float)
        Altitude range (m) of the pooled figures (mIoU, accuracy, ECE); NaN altitudes are included.
    landable_below, furniture_below : float
        Altitude (m) below which landable accuracy and street-furniture recall are measured.
    min_pixels : int
        Classes with fewer true pixels in a table are marked, not averaged.
    ece_bins : int
        Equal-width confidence bins of the ECE.
    """

    def __init__(self, num_classes: int = NUM_CLASSES, bands=DEFAULT_BANDS,
                 headline_altitude: tuple[float, float] = (10.0, 200.0), landable_below: float = 60.0,
                 furniture_below: float = 40.0, min_pixels: int = 2000, ece_bins: int = 15) -> None:
        if num_classes != NUM_CLASSES:
            raise InputError(f"scores use the label table's {NUM_CLASSES} classes, got {num_classes}")
        self.bands = tuple(float(b) for b in bands)
        if len(self.bands) < 2 or any(b >= c for b, c in zip(self.bands, self.bands[1:], strict=False)):
            raise InputError(f"altitude bands must be >= 2 increasing edges, got {bands!r}")
        lo, hi = (float(v) for v in headline_altitude)
        if not lo < hi:
            raise InputError(f"headline altitude range must be increasing, got {headline_altitude!r}")
        if ece_bins < 1 or min_pixels < 1:
            raise InputError(f"ece_bins and min_pixels must be >= 1, got {ece_bins}, {min_pixels}")
        self.headline = (lo, hi)
        self.landable_below = float(landable_below)
        self.furniture_below = float(furniture_below)
        self.min_pixels = int(min_pixels)
        self.ece_bins = int(ece_bins)
        c, b = NUM_CLASSES, self.ece_bins
        self.cm = np.zeros((c, c), np.int64)
        self.band_cm = np.zeros((len(self.bands) - 1, c, c), np.int64)
        self.band_images = np.zeros(len(self.bands) - 1, np.int64)
        self.images = 0
        self.headline_images = 0
        self.land_hit = self.land_n = 0
        self.furn_hit = self.furn_n = 0
        self.person_hit = self.person_n = 0
        self.top = np.zeros((3, b))            # count, sum confidence, sum correct
        self.land = np.zeros((3, b))           # count, sum P(landable), sum truly landable
        self.cls = np.zeros((3, c, b))         # per class: count, sum P[c], sum [label == c]
        self.nll_sum = 0.0
        self.nll_n = 0

    def _band(self, altitude: float) -> int | None:
        if not math.isfinite(altitude):
            return None
        edges = self.bands
        if altitude < edges[0] or altitude > edges[-1]:
            return None
        return min(int(np.searchsorted(edges, altitude, side="right")) - 1, len(edges) - 2)

    def update(self, prob: np.ndarray, labels: np.ndarray, altitude: float = float("nan")) -> None:
        """Add one image: ``prob`` (C, H, W) class probabilities, ``labels`` (H, W) ids, altitude (m)."""
        p = np.asarray(prob)
        lab = np.asarray(labels)
        if p.ndim != 3 or p.shape[0] != NUM_CLASSES:
            raise InputError(f"probabilities must be ({NUM_CLASSES}, H, W), got shape {p.shape}")
        if lab.shape != p.shape[1:]:
            raise InputError(f"probabilities have spatial shape {p.shape[1:]} but labels have {lab.shape}")
        if lab.dtype.kind not in "iu":
            raise InputError(f"labels must be integer ids, got dtype {lab.dtype}")
        altitude = float(altitude)
        valid = lab != IGNORE
        if np.any(lab[valid] >= NUM_CLASSES) or np.any(lab[valid] < 0):
            bad = lab[valid][(lab[valid] >= NUM_CLASSES) | (lab[valid] < 0)][0]
            raise InputError(f"labels hold unknown id {int(bad)} (valid 0..{NUM_CLASSES - 1}, "
                             f"{IGNORE} ignored)")
        y = lab[valid].astype(np.int64)
        pv = p[:, valid].astype(np.float64)            # (C, n)
        if y.size == 0:
            return
        pred = np.argmax(pv, axis=0)
        cm = np.bincount(y * NUM_CLASSES + pred, minlength=NUM_CLASSES ** 2).reshape(NUM_CLASSES, NUM_CLASSES)
        self.images += 1
        band = self._band(altitude)
        if band is not None:
            self.band_cm[band] += cm
            self.band_images[band] += 1
        finite = math.isfinite(altitude)
        in_headline = not finite or self.headline[0] <= altitude <= self.headline[1]
        truly_landable = LANDABLE[y]
        p_land = pv[LANDABLE].sum(axis=0)
        if finite and altitude < self.landable_below:
            self.land_hit += int(np.count_nonzero((p_land > 0.5) == truly_landable))
            self.land_n += y.size
        if finite and altitude < self.furniture_below:
            is_f = y == _FURNITURE
            self.furn_hit += int(np.count_nonzero(pred[is_f] == _FURNITURE))
            self.furn_n += int(np.count_nonzero(is_f))
            is_p = y == _PERSON
            self.person_hit += int(np.count_nonzero(pred[is_p] == _PERSON))
            self.person_n += int(np.count_nonzero(is_p))
        if not in_headline:
            return
        self.headline_images += 1
        self.cm += cm
        b = self.ece_bins
        conf = pv[pred, np.arange(y.size)]
        k = np.minimum((conf * b).astype(np.int64), b - 1)
        self.top[0] += np.bincount(k, minlength=b)
        self.top[1] += np.bincount(k, conf, minlength=b)
        self.top[2] += np.bincount(k, (pred == y).astype(np.float64), minlength=b)
        k = np.clip((p_land * b).astype(np.int64), 0, b - 1)
        self.land[0] += np.bincount(k, minlength=b)
        self.land[1] += np.bincount(k, p_land, minlength=b)
        self.land[2] += np.bincount(k, truly_landable.astype(np.float64), minlength=b)
        kc = np.clip((pv * b).astype(np.int64), 0, b - 1)       # (C, n)
        onehot = np.zeros_like(pv)
        onehot[y, np.arange(y.size)] = 1.0
        flat = (kc + (np.arange(NUM_CLASSES) * b)[:, None]).ravel()
        for row, w in enumerate((None, pv.ravel(), onehot.ravel())):
            self.cls[row] += np.bincount(flat, w, minlength=NUM_CLASSES * b).reshape(NUM_CLASSES, b)
        self.nll_sum += float(-np.sum(np.log(np.maximum(pv[y, np.arange(y.size)], 1e-12))))
        self.nll_n += y.size

    def update_batch(self, prob: np.ndarray, labels: np.ndarray, altitudes) -> None:
        """Add N images: ``prob`` (N, C, H, W), ``labels`` (N, H, W), ``altitudes`` (N,) m."""
        alts = np.broadcast_to(np.asarray(altitudes, dtype=np.float64), (len(prob),))
        for p, lab, a in zip(prob, labels, alts, strict=True):
            self.update(p, lab, float(a))

    def result(self) -> dict:
        """Every figure as plain JSON-able data (see the module docstring for the keys' meaning)."""
        iou, miou, few = _iou_table(self.cm, self.min_pixels)
        n = int(self.cm.sum())
        bands = []
        for k in range(len(self.bands) - 1):
            b_iou, b_miou, b_few = _iou_table(self.band_cm[k], self.min_pixels)
            bands.append({"range_m": [self.bands[k], self.bands[k + 1]], "images": int(self.band_images[k]),
                          "pixels": int(self.band_cm[k].sum()), "miou": b_miou, "iou": b_iou,
                          "too_few_pixels": b_few})
        present = [c for c in range(NUM_CLASSES) if self.cls[2, c].sum() > 0]
        cls_ece = [_ece(*self.cls[:, c]) for c in present]
        return {
            "images": self.images,
            "headline_images": self.headline_images,
            "pixels": n,
            "headline_altitude_m": list(self.headline),
            "miou": miou,
            "pixel_accuracy": float(np.trace(self.cm) / n) if n else None,
            "iou": iou,
            "too_few_pixels": few,
            "class_pixels": {name: int(v) for name, v in zip(_NAMES, self.cm.sum(axis=1), strict=True)},
            "min_pixels": self.min_pixels,
            "bands": bands,
            "landable_below_m": self.landable_below,
            "landable_accuracy": self.land_hit / self.land_n if self.land_n else None,
            "landable_pixels": self.land_n,
            "furniture_below_m": self.furniture_below,
            "furniture_recall": self.furn_hit / self.furn_n if self.furn_n else None,
            "furniture_pixels": self.furn_n,
            "person_recall": self.person_hit / self.person_n if self.person_n else None,
            "person_pixels": self.person_n,
            "ece_bins": self.ece_bins,
            "ece": _ece(*self.top),
            "ece_landable": _ece(*self.land),
            "ece_classwise": float(np.mean(cls_ece)) if cls_ece else None,
            "nll": self.nll_sum / self.nll_n if self.nll_n else None,
            "confusion": self.cm.tolist(),
        }


def quality_failures(measured: dict, reference: dict | None = None, factor: float = 0.9,
                     ece_slack: float = 0.0) -> list[str]:
    """Figures of ``measured`` that miss their floor; ``[]`` when all pass.

    With ``reference`` (the model card's figures) the floor of a ">=" metric is ``factor`` x the card's
    figure, and the ceiling of a "<=" metric (ECE) is the card's figure / ``factor`` or the issue's
    target, whichever is looser, plus ``ece_slack`` (the ECE of a few images scatters: their errors
    are correlated within each image); without ``reference``, the issue's targets
    (:data:`QUALITY_TARGETS`) themselves (plus ``ece_slack`` for the ceilings).
    A figure that could not be measured (``None``) is a failure.
    """
    if not 0.0 < factor <= 1.0:
        raise InputError(f"factor must be in (0, 1], got {factor!r}")
    if not 0.0 <= ece_slack < 1.0:
        raise InputError(f"ece_slack must be in [0, 1), got {ece_slack!r}")
    out = []
    for key, (op, target) in QUALITY_TARGETS.items():
        value = measured.get(key)
        if reference is not None and reference.get(key) is not None:
            bound = factor * reference[key] if op == ">=" else max(reference[key] / factor, target)
        else:
            bound = target
        if op == "<=":
            bound += ece_slack
        if value is None:
            out.append(f"{key}: not measured (no pixels)")
        elif (op == ">=" and value < bound) or (op == "<=" and value > bound):
            out.append(f"{key} = {value:.4f}, required {op} {bound:.4f}")
    return out


def format_scores(scores: dict) -> str:
    """The headline figures and the band table as Markdown."""
    def f(v) -> str:
        return "—" if v is None else f"{v:.3f}"

    lo, hi = scores["headline_altitude_m"]
    lines = [
        f"Pooled over {scores['headline_images']} images ({lo:g}-{hi:g} m), {scores['pixels']} pixels; "
        f"{scores['landable_pixels']} pixels below {scores['landable_below_m']:g} m, "
        f"{scores['furniture_pixels']} street-furniture pixels below {scores['furniture_below_m']:g} m.",
        "",
        "| figure | value | target |",
        "|---|---|---|",
    ]
    names = {"miou": "mIoU (pooled confusion matrix)",
             "landable_accuracy": f"landable-vs-unlandable pixel accuracy < {scores['landable_below_m']:g} m",
             "furniture_recall": f"street-furniture recall < {scores['furniture_below_m']:g} m",
             "ece": "ECE, top-label class posterior", "ece_landable": "ECE, P(landable)"}
    for key, (op, target) in QUALITY_TARGETS.items():
        lines.append(f"| {names[key]} | {f(scores.get(key))} | {op} {target:g} |")
    lines += [f"| pixel accuracy | {f(scores.get('pixel_accuracy'))} | |",
              f"| ECE, class-wise mean | {f(scores.get('ece_classwise'))} | |",
              f"| NLL (nats / pixel) | {f(scores.get('nll'))} | |", ""]
    bands = scores["bands"]
    head = "| class | all | " + " | ".join(f"{b['range_m'][0]:g}-{b['range_m'][1]:g} m" for b in bands)
    lines += [f"Per-class IoU by altitude band (— : fewer than {scores['min_pixels']} true pixels, "
              "not averaged).", "", head + " |", "|---" * (2 + len(bands)) + "|"]
    for name in _NAMES:
        row = [f(scores["iou"][name])] + [f(b["iou"][name]) for b in scores["bands"]]
        lines.append(f"| {name} | " + " | ".join(row) + " |")
    lines.append("| **mIoU** | " + " | ".join([f(scores["miou"])] + [f(b["miou"]) for b in bands]) + " |")
    counts = [str(scores["headline_images"])] + [str(b["images"]) for b in bands]
    lines.append("| images | " + " | ".join(counts) + " |")
    return "\n".join(lines) + "\n"
