"""The oracle segmenter: truth degraded as a real net degrades it at altitude (NumPy, numba; no torch).

A fast stand-in for BiSeNet in large Monte Carlo studies, behind the same ``segment(frame) -> P``
interface: (C, H, W) float32 class probabilities summing to 1 per pixel. It reads the true class
coverage of the frame's pixels from its truth source (``simulator.truth(frame)``) -- never from the
Frame, which carries no truth -- and degrades it in four documented steps whose few parameters live
in the ``oracle`` configuration section, each given per altitude (``OracleConfig.altitudes``) and
interpolated linearly in altitude in between:

1. **Blur** (``blur_px``): a Gaussian of sigma ``blur_px`` pixels over the coverage, the net's limited
   resolution. Fixed in pixels, its scale on the ground grows with the GSD (altitude / fx).
2. **Small objects fade** (``detect_coverage``): an object of the small-object group (vehicle, street
   furniture, person, construction) is seen where its blurred coverage reaches ``detect_coverage``
   (a soft step 0.1 wide); where it does not, its mass moves to the surrounding surface (the pixel's
   other classes, in proportion; the frame's mean surface where the pixel has none). Since the
   blurred peak coverage of an object depends on its size relative to the GSD and the blur, a 1 m
   phone booth is seen at 20 m (16 px across) and lost at 150 m (2 px across), as in the paper's
   figure 14.
3. **Confusion** (``confusion_within``, ``confusion_between``): each class gives that share of its
   mass to the other classes of its group (:data:`GROUPS`: paved, vegetation, small objects) and to
   the classes of the other groups, uniformly.
4. **Calibration and noise** (``temperature``, ``noise``, ``noise_scale_px``): P is the softmax of
   log(q) / temperature plus Gaussian logit noise of standard deviation ``noise``, drawn per class
   on nodes ``noise_scale_px`` pixels apart (errors come in patches, as a net's do); between the
   nodes the noise's softmax factors exp(noise) are interpolated bilinearly. The noise comes from
   ``numpy.random.default_rng([seed, frame_id])``: the same seed and frame always give the same P.

Steps 2-4 run in one compiled pass over the pixels; :func:`confusion_matrix` states step 3 as a
matrix.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numba
import numpy as np
from scipy import ndimage

from landsite.config import Config, OracleConfig
from landsite.errors import InputError, SimulatorError
from landsite.labels import NUM_CLASSES, label_id
from landsite.sensing.camera import Frame

#: Groups of similar classes, confused with each other more than with the rest (by label name).
GROUPS: tuple[tuple[str, ...], ...] = (
    ("road", "sidewalk", "plaza"),
    ("grass", "tree"),
    ("vehicle", "street_furniture", "person", "construction"),
    ("building",),
    ("water",),
    ("void",),
)

#: Label ids of the small-object group: these fade below the detection threshold.
SMALL_OBJECTS = np.array([label_id(n) for n in GROUPS[2]], dtype=np.int64)

_RAMP = 0.1  # width of the soft detection step (coverage fraction)
_EPS = 1e-6  # probability floor before the log


@runtime_checkable
class TruthSource(Protocol):
    """Where the oracle gets truth: ``truth(frame) -> (C, H, W)`` float32 class coverage fractions."""

    def truth(self, frame: Frame) -> np.ndarray:
        """True class coverage of the frame's pixels."""


def confusion_matrix(within: float, between: float) -> np.ndarray:
    """(C, C) row-stochastic matrix M: row c is where class c's mass goes (q = M^T coverage).

    Class c keeps 1 - within - between, gives ``within`` evenly to the other classes of its group and
    ``between`` evenly to the classes of the other groups; a class alone in its group keeps its
    ``within`` share.
    """
    within, between = float(within), float(between)
    if not (0.0 <= within <= 0.5 and 0.0 <= between <= 0.5):
        raise InputError(f"confusion shares must be in [0, 0.5], got within={within!r}, "
                         f"between={between!r}")
    m = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.float64)
    for group in GROUPS:
        ids = [label_id(n) for n in group]
        others = [c for c in range(NUM_CLASSES) if c not in ids]
        for c in ids:
            m[c, c] = 1.0 - within - between
            mates = [d for d in ids if d != c]
            if mates:
                m[c, mates] += within / len(mates)
            else:
                m[c, c] += within
            m[c, others] += between / len(others)
    return m


class OracleSegmenter:
    """A seeded, truth-based stand-in for the segmentation net.

    Parameters
    ----------
    truth_source : TruthSource
        Usually the simulator: ``truth(frame)`` gives the (C, H, W) true class coverage.
    cfg : OracleConfig or Config, optional
        The degradation parameters (default: the configuration defaults).
    seed : int
        Seed of the noise, >= 0; with the frame id it fixes every output.
    """

    def __init__(self, truth_source: TruthSource, cfg: OracleConfig | Config | None = None,
                 seed: int = 0) -> None:
        if not isinstance(truth_source, TruthSource):
            raise InputError(f"truth_source must have truth(frame), got {type(truth_source).__name__}")
        if cfg is None:
            cfg = OracleConfig()
        elif isinstance(cfg, Config):
            cfg = cfg.oracle
        if not isinstance(cfg, OracleConfig):
            raise InputError(f"cfg must be an OracleConfig or Config, got {type(cfg).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise InputError(f"oracle seed must be an integer >= 0, got {seed!r}")
        self.truth_source = truth_source
        self.cfg = cfg
        self.seed = int(seed)

    def degradation(self, altitude: float) -> dict[str, float]:
        """The interpolated per-altitude parameters at ``altitude`` (m)."""
        a = float(altitude)
        if not (math.isfinite(a) and a > 0):
            raise InputError(f"altitude must be finite and > 0 m, got {altitude!r}")
        c = self.cfg
        return {name: float(np.interp(a, c.altitudes, getattr(c, name)))
                for name in ("blur_px", "confusion_within", "confusion_between", "noise")}

    def segment(self, frame: Frame) -> np.ndarray:
        """Class probabilities of ``frame``: (C, H, W) float32, summing to 1 at every pixel."""
        if not isinstance(frame, Frame):
            raise InputError(f"expected a landsite Frame, got {type(frame).__name__}")
        fid = frame.frame_id
        if isinstance(fid, bool) or not isinstance(fid, int | np.integer) or fid < 0:
            raise InputError(f"frame ids must be integers >= 0, got {fid!r}")
        par = self.degradation(frame.altitude)
        cov = _blur(self._coverage(frame), par["blur_px"])
        h, w = frame.shape
        scale = float(self.cfg.noise_scale_px)
        gh, gw = math.ceil((h - 1) / scale) + 2, math.ceil((w - 1) / scale) + 2
        rng = np.random.default_rng([self.seed, int(fid)])
        nodes = rng.standard_normal((NUM_CLASSES, gh, gw))
        factors = np.exp(par["noise"] * nodes)  # logit noise on the nodes, as softmax factors
        surface = cov.sum(axis=(1, 2), dtype=np.float64)
        surface[SMALL_OBJECTS] = 0.0
        fallback = surface / surface.sum() if surface.sum() > 0 else np.eye(NUM_CLASSES)[0]
        out = np.empty_like(cov)
        _degrade_kernel(cov, _GROUP_OF, _GROUP_SIZE, _IS_SMALL, fallback, float(self.cfg.detect_coverage),
                        par["confusion_within"], par["confusion_between"], factors, scale,
                        1.0 / float(self.cfg.temperature), out)
        return out

    def _coverage(self, frame: Frame) -> np.ndarray:
        """The truth source's coverage, checked and normalised; void where nothing was hit."""
        cov = self.truth_source.truth(frame)
        expected = (NUM_CLASSES, *frame.shape)
        if not isinstance(cov, np.ndarray) or cov.shape != expected:
            got = cov.shape if isinstance(cov, np.ndarray) else type(cov).__name__
            raise SimulatorError(f"truth(frame {frame.frame_id}) gave {got}, expected an array "
                                 f"of shape {expected}")
        cov = np.array(cov, dtype=np.float32)  # a private copy: the source's array is not touched
        if not np.all(np.isfinite(cov)) or cov.min() < 0:
            raise SimulatorError(f"truth(frame {frame.frame_id}) holds NaN, inf or negative coverage")
        total = cov.sum(axis=0)
        empty = total < 0.5
        cov[:, empty] = 0.0
        cov[label_id("void"), empty] = 1.0
        total[empty] = 1.0
        cov /= total
        return cov


def _blur(cov: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of each class plane by ``sigma`` px (planes with no coverage stay 0)."""
    if sigma <= 0:
        return cov
    out = np.zeros_like(cov)
    for c in np.flatnonzero(cov.reshape(cov.shape[0], -1).max(axis=1) > 0):
        ndimage.gaussian_filter(cov[c], sigma, output=out[c], mode="nearest", truncate=3.0)
    return out


@numba.njit(cache=True, nogil=True)
def _degrade_kernel(cov, group_of, group_size, is_small, fallback, threshold, within, between,
                    factors, scale, inv_t, out):  # pragma: no cover - compiled
    """Steps 2-4 per pixel: fade small objects, confuse (as ``confusion_matrix``), noise, normalise."""
    n_classes, height, width = cov.shape
    n_groups = group_size.size
    c_ = np.empty(n_classes)
    gsum = np.empty(n_groups)
    gout = np.empty(n_groups)
    frow = np.empty((n_classes, factors.shape[2]))
    for v in range(height):
        y = v / scale
        i0 = int(y)
        fy = y - i0
        for c in range(n_classes):  # the noise factors interpolated to this row
            for j in range(factors.shape[2]):
                frow[c, j] = (1.0 - fy) * factors[c, i0, j] + fy * factors[c, i0 + 1, j]
        for u in range(width):
            x = u / scale
            j0 = int(x)
            fx = x - j0
            lost = 0.0
            surf = 0.0
            for c in range(n_classes):
                a = np.float64(cov[c, v, u])
                if is_small[c]:
                    keep = min(max((a - threshold) / _RAMP + 0.5, 0.0), 1.0)
                    lost += a * (1.0 - keep)
                    a *= keep
                else:
                    surf += a
                c_[c] = a
            if lost > 0.0:
                for c in range(n_classes):
                    if not is_small[c]:
                        if surf >= 1e-3:
                            c_[c] += c_[c] * (lost / surf)
                        else:
                            c_[c] += lost * fallback[c]
            gsum[:] = 0.0
            for c in range(n_classes):
                gsum[group_of[c]] += c_[c]
            spread = 0.0
            for g in range(n_groups):
                gout[g] = between * gsum[g] / (n_classes - group_size[g])
                spread += gout[g]
            norm = 0.0
            for c in range(n_classes):
                g = group_of[c]
                n = group_size[g]
                if n > 1:
                    q = (1.0 - within - between) * c_[c] + within * (gsum[g] - c_[c]) / (n - 1)
                else:
                    q = (1.0 - between) * c_[c]
                q += spread - gout[g]
                q = max(q, _EPS)
                if inv_t != 1.0:
                    q = q ** inv_t
                q *= (1.0 - fx) * frow[c, j0] + fx * frow[c, j0 + 1]
                c_[c] = q
                norm += q
            for c in range(n_classes):
                out[c, v, u] = c_[c] / norm


def _group_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    group_of = np.full(NUM_CLASSES, -1, dtype=np.int64)
    for g, group in enumerate(GROUPS):
        for name in group:
            group_of[label_id(name)] = g
    if np.any(group_of < 0):
        raise RuntimeError("every label must belong to one oracle group")
    sizes = np.array([len(g) for g in GROUPS], dtype=np.int64)
    small = np.zeros(NUM_CLASSES, dtype=np.bool_)
    small[SMALL_OBJECTS] = True
    return group_of, sizes, small


_GROUP_OF, _GROUP_SIZE, _IS_SMALL = _group_tables()
