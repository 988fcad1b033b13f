"""The oracle segmenter: truth degraded as a real net degrades it at altitude (NumPy, numba; no torch).

A fast stand-in for BiSeNet behind the same ``segment(frame) -> P`` interface: (C, H, W) float32 class
probabilities summing to 1 per pixel. It reads the true class coverage of the frame's pixels from its
truth source (``simulator.truth(frame)``) -- never from the Frame, which carries no truth -- and
degrades it in five documented steps whose parameters live in the ``oracle`` configuration section,
each given per altitude and interpolated linearly in altitude in between (held beyond the ends):

1. **Blur** (``blur_px``): a Gaussian of sigma ``blur_px`` pixels over the coverage, the net's limited
   resolution. Fixed in pixels, its scale on the ground grows with the GSD (altitude / fx).
2. **Small objects fade** (``detect_coverage``): an object of the small-object group (vehicle, street
   furniture, person, construction) is seen where its blurred coverage reaches ``detect_coverage``
   (a soft step 0.1 wide); where it does not, its mass moves to the surrounding surface (the pixel's
   other classes, in proportion; the frame's mean surface where the pixel has none). Since the
   blurred peak coverage of an object depends on its size relative to the GSD and the blur, a 1 m
   phone booth is seen at 20 m (16 px across) and lost at 150 m (2 px across), as in the paper's
   figure 14.
3. **Overlooked, grown and missed hazards** (``spread_m``, ``patch_m``, ``miss_*``, ``false_*``, given
   at ``rate_altitudes``). Two smooth random fields, standard normal at every pixel, are drawn on
   nodes ``patch_m`` metres apart on the ground (interpolated bilinearly and rescaled to unit
   variance), so that the net's errors come in patches as a net's do. Where the *false-surface* field
   lies below the standard normal quantile of ``false_<surface>`` for a landable surface (sidewalk,
   plaza, grass) with at least 1 % of a pixel, the pixel's hazard mass (every class that is not a
   landable surface) goes to those surfaces: near them, the hazards are overlooked. Elsewhere the
   seen hazards grow by ``spread_m`` on the ground: a pixel's hazard share is raised to the largest
   within a square of round(spread_m fx / altitude) px around it, the surface it displaces read as
   the class a missed surface is read as (:data:`MISSED_AS`: road for pavement, tree for grass), as
   a net's class boundaries bleed into the surface beside an object. Where the *miss* field lies below
   the quantile of ``miss_<surface>``, all of that surface's mass is read as that class: a share
   ``miss_<surface>`` of the surface is missed, in patches. The field is a Gaussian copula, so the
   rates are exactly the shares of the pixels they act on. A share ``persistence`` of each field's
   variance stays where it is on the ground: the field is sqrt(1 - persistence) times one drawn for
   the frame plus sqrt(persistence) times one drawn once per seed on world nodes ``patch_m`` apart
   (a hash of the seed and the node, so unbounded), read at the world point each pixel sees (the
   frame's depth and pose). It stays standard normal, so the rates hold, while a patch the net gets
   wrong in one frame tends to be wrong in the next, as a net's errors follow what it looks at. (The
   frame's pose is the navigation estimate, so the patches stay where the mission puts the pixels;
   a net's errors stay with the true scene, which is off by the navigation error, about a quarter
   of a patch. The fitted persistence absorbs the difference.)
4. **Confusion** (``confusion_within``, ``confusion_between``): each class gives that share of its
   mass to the other classes of its group (:data:`GROUPS`: paved, vegetation, small objects) and to
   the classes of the other groups, uniformly.
5. **Calibration and noise** (``temperature``, ``noise``, ``noise_scale_px``): P is the softmax of
   log(q) / temperature plus Gaussian logit noise of standard deviation ``noise``, drawn per class
   on nodes ``noise_scale_px`` pixels apart (errors come in patches, as a net's do); between the
   nodes the noise's softmax factors exp(noise) are interpolated bilinearly. The noise and the fields
   of step 3 come from ``numpy.random.default_rng([seed, frame_id])``: the same seed and frame always
   give the same P.

**Fitted to BiSeNet.** The rates of step 3 are fitted (:mod:`landsite.experiments.oracle_fit`, by
``python -m landsite.experiments.oracle_fit``) so that the oracle's trial rates -- per prior-label
group (sidewalk, plaza, grass) and level, the hit rate on truly safe cells and the false-alarm rate on
the others (:func:`landsite.experiments.calibration_data.trial_rates`) -- are BiSeNet's, as measured on the
24 calibration cities (``landsite/data/calibration/bisenet_rates.json``). The sidewalk's and
plaza's hits match; what no miss or overlooked hazard can reach stays off (the grass hits at
120-80 m, the false alarms at 120 m); docs/segmentation.md gives the figures, on the fitting cities
and on calibration cities the fit never saw. It matches rates pooled over cities: between single
cities BiSeNet's rates spread by more than 0.1, the oracle's too. The other
steps' parameters are set by hand so that every target can be reached (the fit only takes hits away
and adds false alarms): BiSeNet reads heights above the ground it sees and its edges are sharp, so
at 100 m and below the blur is small, the logit noise and the confusion within groups low, and
``spread_m`` is 0 (a pixel of growth cost the grass a tenth of its hits).
How the trials of one cell at several levels depend on each other (the sensor model's theta) is
set by ``persistence``, fitted apart from the rates by calibration flights of the oracle
(``landsite calibrate --sensor oracle``; docs/segmentation.md compares its theta with BiSeNet's).
The rates were fitted without persistence and held with it.

Step 1 is scipy's ``gaussian_filter`` (mode 'nearest', truncate 3) compiled as one separable pass
over the rows that each class plane's coverage reaches, equal to scipy's to the float32 rounding;
the growth of step 3 is one compiled pass (a separable maximum filter), and steps 2-5 run in one
compiled pass over the pixels, a row at a time. All run rows in parallel and sum nothing across rows,
so P does not depend on the thread count. :func:`confusion_matrix` states step 4 as a matrix.
"""

from __future__ import annotations

import math
from statistics import NormalDist
from typing import Protocol, runtime_checkable

import numba
import numpy as np

from landsite.config import Config, OracleConfig
from landsite.errors import InputError, SimulatorError
from landsite.labels import NUM_CLASSES, label_id
from landsite.sensing.camera import Frame, back_project_image

#: Groups of similar classes, confused with each other more than with the rest (by label name).
GROUPS: tuple[tuple[str, ...], ...] = (
    ("road", "sidewalk", "plaza"),
    ("grass", "tree"),
    ("vehicle", "street_furniture", "person", "construction"),
    ("building",),
    ("water",),
    ("void",),
)

#: The landable surfaces (by label name), each with its own miss and false-surface rates.
SURFACES: tuple[str, ...] = ("sidewalk", "plaza", "grass")
#: What a missed surface is read as: pavement as road, grass as tree.
MISSED_AS: dict[str, str] = {"sidewalk": "road", "plaza": "road", "grass": "tree"}

#: Label ids of the small-object group: these fade below the detection threshold.
SMALL_OBJECTS = np.array([label_id(n) for n in GROUPS[2]], dtype=np.int64)

_RAMP = 0.1  # width of the soft detection step (coverage fraction)
_EPS = 1e-6  # probability floor before the log
_CLAIM = 0.01  # least share of a surface class in a pixel for a false-surface patch to claim it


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
        rates = self.surface_rates(frame.altitude)
        cov = _blur(self._coverage(frame), par["blur_px"])
        h, w = frame.shape
        scale = float(self.cfg.noise_scale_px)
        gh, gw = math.ceil((h - 1) / scale) + 2, math.ceil((w - 1) / scale) + 2
        rng = np.random.default_rng([self.seed, int(fid)])
        nodes = rng.standard_normal((NUM_CLASSES, gh, gw))
        factors = np.exp(par["noise"] * nodes)  # logit noise on the nodes, as softmax factors
        px_per_m = float(frame.intrinsics.fx) / float(frame.altitude)  # on the ground below the camera
        pscale = max(float(self.cfg.patch_m) * px_per_m, 0.5)
        ph, pw = math.ceil((h - 1) / pscale) + 2, math.ceil((w - 1) / pscale) + 2
        fields = rng.standard_normal((2, ph, pw))  # the miss and the false-surface field
        share = rates["persistence"]
        anchored = np.full((2, 1, 1), np.nan)
        if share > 0.0:  # the part of the fields that stays where it is on the ground
            anchored = _ground_fields(frame, float(self.cfg.patch_m), _field_key(self.seed))
        miss_t, false_t = np.full(NUM_CLASSES, -np.inf), np.full(NUM_CLASSES, -np.inf)
        for name, c in zip(SURFACES, _SURFACE_IDS, strict=True):
            miss_t[c] = _quantile(rates["miss_" + name])
            false_t[c] = _quantile(rates["false_" + name])
        surface = cov.sum(axis=(1, 2), dtype=np.float64)
        surface[SMALL_OBJECTS] = 0.0
        fallback = surface / surface.sum() if surface.sum() > 0 else np.eye(NUM_CLASSES)[0]
        threshold = float(self.cfg.detect_coverage)
        radius = round(rates["spread_m"] * px_per_m)
        grown = np.empty((h, w) if radius > 0 else (1, 1), dtype=np.float32)
        if radius > 0:
            _grown_hazards(cov, _IS_SMALL, _IS_SURFACE, threshold, radius, grown)
        out = np.empty_like(cov)
        _degrade_kernel(cov, _GROUP_OF, _GROUP_SIZE, _IS_SMALL, fallback, threshold,
                        par["confusion_within"], par["confusion_between"], factors, scale,
                        1.0 / float(self.cfg.temperature), grown, radius > 0, fields, pscale,
                        anchored, share > 0.0, math.sqrt(1.0 - share), math.sqrt(share),
                        miss_t, false_t, _MISSED_AS, out)
        return out

    def surface_rates(self, altitude: float) -> dict[str, float]:
        """The interpolated per-altitude ``spread_m``, ``persistence``, ``miss_*`` and ``false_*`` at
        ``altitude`` (m)."""
        a = float(altitude)
        if not (math.isfinite(a) and a > 0):
            raise InputError(f"altitude must be finite and > 0 m, got {altitude!r}")
        c = self.cfg
        names = ["spread_m", "persistence"] + [f"{k}_{n}" for k in ("miss", "false") for n in SURFACES]
        return {name: float(np.interp(a, c.rate_altitudes, getattr(c, name))) for name in names}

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


def _gaussian_weights(sigma: float, truncate: float = 3.0) -> np.ndarray:
    """Normalised 1-D Gaussian weights of sigma ``sigma`` px and radius int(truncate * sigma + 0.5) px.

    The kernel of ``scipy.ndimage.gaussian_filter``: (2 r + 1,) float64 summing to 1.
    """
    sigma, truncate = float(sigma), float(truncate)
    if not (math.isfinite(sigma) and sigma > 0):
        raise InputError(f"blur sigma must be finite and > 0 px, got {sigma!r}")
    if not (math.isfinite(truncate) and truncate >= 0):
        raise InputError(f"blur truncate must be finite and >= 0, got {truncate!r}")
    radius = int(truncate * sigma + 0.5)
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 / (sigma * sigma) * x ** 2)
    return phi / phi.sum()


def _blur(cov: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of each class plane of (C, H, W) non-negative float32 ``cov`` by ``sigma`` px.

    The filter of ``scipy.ndimage.gaussian_filter(plane, sigma, mode="nearest", truncate=3.0)``
    (columns, then rows; edge pixels replicated; float64 sums rounded to float32 after each pass),
    compiled and run over the rows of all planes in parallel. Only the span of each row that the
    plane's coverage can reach is computed: the rest is exactly 0, as scipy gives it.
    """
    if sigma <= 0:
        return cov
    cov = np.ascontiguousarray(cov, dtype=np.float32)
    spans = np.empty((*cov.shape[:2], 2), dtype=np.int64)
    _row_spans(cov, spans)
    out = np.zeros_like(cov)
    _blur_kernel(cov, spans, _gaussian_weights(sigma), out)
    return out


@numba.njit(cache=True, nogil=True)
def _row_spans(cov, spans):  # pragma: no cover - compiled
    """First and last non-zero column of every (plane, row) of ``cov`` into (C, H, 2) ``spans``.

    A row with no coverage gets (W, -1). Serial: it is quick, and a parallel region costs a thread
    wake-up, which on a busy machine is more.
    """
    n_classes, height, width = cov.shape
    for c in range(n_classes):
        for v in range(height):
            first, last = width, -1
            for u in range(width):
                if cov[c, v, u] != 0:
                    first = u
                    break
            for u in range(width - 1, first - 1, -1):
                if cov[c, v, u] != 0:
                    last = u
                    break
            spans[c, v, 0] = first
            spans[c, v, 1] = last


@numba.njit(cache=True, nogil=True, parallel=True)
def _blur_kernel(cov, spans, weights, out):  # pragma: no cover - compiled
    """Separable Gaussian of ``cov`` into zeroed ``out``; one (plane, row) per task.

    Each output row needs only input rows, so tasks are independent. Sums run in scipy's order
    (centre, then the symmetric pairs from the outside in) in float64; the column pass is rounded to
    float32 before the row pass, as scipy stores it in its float32 output between the passes.
    """
    n_classes, height, width = cov.shape
    r = (weights.size - 1) // 2
    for n in numba.prange(n_classes * height):
        c, v = n // height, n % height
        first, last = width, -1  # the columns the plane has coverage in, over rows v - r .. v + r
        for k in range(max(v - r, 0), min(v + r, height - 1) + 1):
            first = min(first, spans[c, k, 0])
            last = max(last, spans[c, k, 1])
        if last < 0:
            continue
        # slices indexed from 0, so the compiler knows the indices are not negative and vectorises
        m = last + 1 - first
        acc = np.empty(width + 2 * r)
        col = acc[:m]
        mid = cov[c, v, first:last + 1]
        for u in range(m):
            col[u] = np.float64(mid[u]) * weights[r]
        for j in range(r, 0, -1):
            lo = cov[c, max(v - j, 0), first:last + 1]
            hi = cov[c, min(v + j, height - 1), first:last + 1]
            w = weights[r - j]
            for u in range(m):
                col[u] += (np.float64(lo[u]) + np.float64(hi[u])) * w
        line = np.zeros(width + 2 * r)  # the column-blurred row, edge-replicated by r px each side
        covered = line[r + first:r + last + 1]
        for u in range(m):
            covered[u] = np.float64(np.float32(col[u]))
        for k in range(r):
            line[k] = line[r]
            line[r + width + k] = line[r + width - 1]
        u0, u1 = max(first - r, 0), min(last + r, width - 1)
        m = u1 + 1 - u0
        row = acc[:m]
        mid = line[r + u0:r + u1 + 1]
        for u in range(m):
            row[u] = mid[u] * weights[r]
        for j in range(r, 0, -1):
            left = line[r + u0 - j:r + u1 + 1 - j]
            right = line[r + u0 + j:r + u1 + 1 + j]
            w = weights[r - j]
            for u in range(m):
                row[u] += (left[u] + right[u]) * w
        dst = out[c, v, u0:u1 + 1]
        for u in range(m):
            dst[u] = row[u]


@numba.njit(cache=True, nogil=True, parallel=True)
def _grown_hazards(cov, is_small, is_surface, threshold, radius, out):  # pragma: no cover - compiled
    """The seen hazard share of each pixel, grown by ``radius`` px: into (H, W) float32 ``out``.

    A pixel's seen hazard share is its coverage of the classes that are not landable surface, small
    objects counted by the part of them that stays seen (step 2); grown, it is the largest of these
    over the (2 radius + 1)^2 square around the pixel (clipped at the frame), as two separable passes
    of rows in parallel.
    """
    n_classes, height, width = cov.shape
    rows = np.empty((height, width), dtype=np.float32)
    for v in numba.prange(height):
        share = np.zeros(width)
        for c in range(n_classes):
            if is_surface[c]:
                continue
            cv = cov[c, v]
            if is_small[c]:
                for u in range(width):
                    a = np.float64(cv[u])
                    share[u] += a * min(max((a - threshold) / _RAMP + 0.5, 0.0), 1.0)
            else:
                for u in range(width):
                    share[u] += cv[u]
        for u in range(width):
            m = 0.0
            for k in range(max(u - radius, 0), min(u + radius, width - 1) + 1):
                m = max(m, share[k])
            rows[v, u] = m
    for v in numba.prange(height):
        line = out[v]
        line[:] = rows[v]
        for k in range(max(v - radius, 0), min(v + radius, height - 1) + 1):
            other = rows[k]
            for u in range(width):
                line[u] = max(line[u], other[u])


@numba.njit(cache=True, nogil=True, parallel=True)
def _degrade_kernel(cov, group_of, group_size, is_small, fallback, threshold, within, between,
                    factors, scale, inv_t, grown, grow, fields, pscale, anchored, anchor, w_frame,
                    w_ground, miss_t, false_t, missed_as, out):  # pragma: no cover - compiled
    """Steps 2-5 per pixel: fade small objects; overlook, grow and miss (``grown``: the grown seen
    hazard share when ``grow``; ``fields``: the miss and false-surface fields on nodes ``pscale`` px
    apart, when ``anchor`` mixed as ``w_frame`` z + ``w_ground`` g with the ground-anchored fields
    ``anchored`` (2, H, W) where those are not NaN, compared with the per-class quantiles ``miss_t``
    and ``false_t``; a missed surface class goes to ``missed_as``); confuse (as ``confusion_matrix``);
    noise; normalise.

    Each step runs along a whole row at a time (class by class, so the compiler vectorises it) with
    every pixel's arithmetic in the same order; blocks of rows run in parallel, each with its own
    scratch. No sum crosses pixels, so P does not depend on the number of threads.
    """
    n_classes, height, width = cov.shape
    n_groups = group_size.size
    n_nodes = factors.shape[2]
    j0s = np.empty(width, dtype=np.int64)  # the noise nodes left of each column, and the weight
    fxs = np.empty(width)
    for u in range(width):
        x = u / scale
        j0s[u] = int(x)
        fxs[u] = x - j0s[u]
    n_pnodes = fields.shape[2]
    pj0s = np.empty(width, dtype=np.int64)  # the same for the miss and false-surface fields
    pfxs = np.empty(width)
    for u in range(width):
        x = u / pscale
        pj0s[u] = int(x)
        pfxs[u] = x - pj0s[u]
    keep_share = 1.0 - within - between
    n_blocks = min(height, 32)
    for b in numba.prange(n_blocks):
        q = np.empty((n_classes, width))
        gsum = np.empty((n_groups, width))
        gout = np.empty((n_groups, width))
        lost = np.empty(width)
        surf = np.empty(width)
        ratio = np.empty(width)
        spread = np.empty(width)
        norm = np.empty(width)
        frow = np.empty(n_nodes)
        zrow = np.empty((2, n_pnodes))
        zpx = np.empty((2, width))
        for v in range(b * height // n_blocks, (b + 1) * height // n_blocks):
            lost[:] = 0.0
            surf[:] = 0.0
            for c in range(n_classes):  # 2: small objects below the threshold fade ...
                cv, qc = cov[c, v], q[c]
                if is_small[c]:
                    for u in range(width):
                        a = np.float64(cv[u])
                        keep = min(max((a - threshold) / _RAMP + 0.5, 0.0), 1.0)
                        lost[u] += a * (1.0 - keep)
                        qc[u] = a * keep
                else:
                    for u in range(width):
                        a = np.float64(cv[u])
                        surf[u] += a
                        qc[u] = a
            for u in range(width):
                ratio[u] = lost[u] / surf[u] if surf[u] >= 1e-3 else 0.0
            for c in range(n_classes):  # ... into the pixel's surface, or the frame's
                if not is_small[c]:
                    qc, fb = q[c], fallback[c]
                    for u in range(width):
                        if lost[u] > 0.0:
                            if surf[u] >= 1e-3:
                                qc[u] += qc[u] * ratio[u]
                            else:
                                qc[u] += lost[u] * fb
            y = v / pscale  # 3: overlooked, grown and missed hazards
            i0 = int(y)
            fy = y - i0
            vy = (1.0 - fy) ** 2 + fy ** 2
            for k in range(2):  # the fields at this row's pixels, scaled back to unit variance
                for j in range(n_pnodes):
                    zrow[k, j] = (1.0 - fy) * fields[k, i0, j] + fy * fields[k, i0 + 1, j]
                for u in range(width):
                    fx = pfxs[u]
                    z = (1.0 - fx) * zrow[k, pj0s[u]] + fx * zrow[k, pj0s[u] + 1]
                    zpx[k, u] = z / math.sqrt(vy * ((1.0 - fx) ** 2 + fx ** 2))
                if anchor:
                    for u in range(width):
                        g = anchored[k, v, u]
                        if not math.isnan(g):
                            zpx[k, u] = w_frame * zpx[k, u] + w_ground * g
            for u in range(width):
                hazard = 0.0
                claim = 0.0
                for c in range(n_classes):
                    if missed_as[c] < 0:
                        hazard += q[c, u]
                    elif q[c, u] >= _CLAIM and zpx[1, u] < false_t[c]:
                        claim += q[c, u]
                if claim > 0.0:  # a false-surface patch: the hazards go to the claiming surfaces
                    for c in range(n_classes):
                        if missed_as[c] < 0:
                            q[c, u] = 0.0
                    for c in range(n_classes):
                        if missed_as[c] >= 0 and q[c, u] >= _CLAIM and zpx[1, u] < false_t[c]:
                            q[c, u] += hazard * q[c, u] / claim
                elif grow and grown[v, u] > hazard and hazard < 1.0:
                    keep = max(1.0 - grown[v, u], 0.0) / (1.0 - hazard)
                    for c in range(n_classes):
                        if missed_as[c] >= 0:
                            moved = q[c, u] * (1.0 - keep)
                            q[c, u] -= moved
                            q[missed_as[c], u] += moved
                for c in range(n_classes):
                    if missed_as[c] >= 0 and zpx[0, u] < miss_t[c]:
                        q[missed_as[c], u] += q[c, u]
                        q[c, u] = 0.0
            gsum[:, :] = 0.0  # 4: confusion within and between the groups
            for c in range(n_classes):
                gs, qc = gsum[group_of[c]], q[c]
                for u in range(width):
                    gs[u] += qc[u]
            spread[:] = 0.0
            for g in range(n_groups):
                gs, go, others = gsum[g], gout[g], n_classes - group_size[g]
                for u in range(width):
                    go[u] = between * gs[u] / others
                    spread[u] += go[u]
            y = v / scale  # 5: calibration and noise
            i0 = int(y)
            fy = y - i0
            norm[:] = 0.0
            for c in range(n_classes):
                g = group_of[c]
                n = group_size[g]
                qc, gs, go = q[c], gsum[g], gout[g]
                for j in range(n_nodes):  # the noise factors interpolated to this row
                    frow[j] = (1.0 - fy) * factors[c, i0, j] + fy * factors[c, i0 + 1, j]
                if n > 1:
                    for u in range(width):
                        qc[u] = keep_share * qc[u] + within * (gs[u] - qc[u]) / (n - 1)
                else:
                    for u in range(width):
                        qc[u] = (1.0 - between) * qc[u]
                for u in range(width):
                    qc[u] = max(qc[u] + (spread[u] - go[u]), _EPS)
                if inv_t != 1.0:
                    for u in range(width):
                        qc[u] = qc[u] ** inv_t
                for u in range(width):
                    qu = qc[u] * ((1.0 - fxs[u]) * frow[j0s[u]] + fxs[u] * frow[j0s[u] + 1])
                    qc[u] = qu
                    norm[u] += qu
            for c in range(n_classes):
                qc, oc = q[c], out[c, v]
                for u in range(width):
                    oc[u] = qc[u] / norm[u]


_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_OFFSET = 1 << 31  # node indices are offset by this before hashing, so that they are >= 0


@numba.njit(cache=True, inline="always")
def _mix(z):  # pragma: no cover - compiled
    """The splitmix64 finaliser: a uint64 -> a uint64, every output bit depending on every input bit."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@numba.njit(cache=True)
def _node_normal(key, field, i, j):  # pragma: no cover - compiled
    """The standard normal value of ground node (i, j) of field ``field`` (0 miss, 1 false surface)
    under ``key``: a hash of the four, so that it needs no stored array and no bounds (Box-Muller)."""
    h = _mix(key ^ (np.uint64(field) + _GOLDEN))
    h = _mix(h ^ np.uint64(i + _OFFSET))
    h = _mix(h ^ (np.uint64(j + _OFFSET) * _GOLDEN))
    g = _mix(h ^ _GOLDEN)
    u1 = (np.float64(h >> np.uint64(11)) + 1.0) * 2.0 ** -53  # (0, 1]
    u2 = np.float64(g >> np.uint64(11)) * 2.0 ** -53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def _ground_fields(frame: Frame, node_m: float, key: np.uint64) -> np.ndarray:
    """The ground-anchored miss and false-surface fields at every pixel of ``frame``: (2, H, W)
    float64, standard normal values on world nodes ``node_m`` metres apart in x and y (drawn by
    :func:`_node_normal`, the same for every frame under ``key``), interpolated bilinearly at the
    world point each pixel sees (its depth back-projected with the frame's pose) and rescaled to
    unit variance. NaN where the depth is NaN.
    """
    points = back_project_image(frame.depth, frame.t_world_camera, frame.intrinsics)
    out = np.stack([points[..., 1], points[..., 0]]) / node_m  # node coordinates (y, x)
    seen = np.isfinite(out[0])
    if not seen.any():
        return out
    i0, j0 = math.floor(out[0][seen].min()), math.floor(out[1][seen].min())
    i1, j1 = math.floor(out[0][seen].max()), math.floor(out[1][seen].max())
    nodes = np.empty((2, i1 - i0 + 2, j1 - j0 + 2))
    _node_table(key, i0, j0, nodes)
    _interpolate_nodes(nodes, i0, j0, out)
    return out


@numba.njit(cache=True, nogil=True)
def _node_table(key, i0, j0, nodes):  # pragma: no cover - compiled
    """The node values of both fields on rows i0.. and columns j0.. into (2, n, m) ``nodes``."""
    for k in range(2):
        for i in range(nodes.shape[1]):
            for j in range(nodes.shape[2]):
                nodes[k, i, j] = _node_normal(key, k, i0 + i, j0 + j)


@numba.njit(cache=True, nogil=True, parallel=True)
def _interpolate_nodes(nodes, i0, j0, out):  # pragma: no cover - compiled
    """Replace the node coordinates (y, x) in (2, H, W) ``out`` by both fields interpolated there
    bilinearly, rescaled to unit variance; NaN stays NaN."""
    height, width = out.shape[1:]
    for v in numba.prange(height):
        for u in range(width):
            gy, gx = out[0, v, u], out[1, v, u]
            if math.isnan(gy):
                out[1, v, u] = np.nan
                continue
            fi, fj = math.floor(gy), math.floor(gx)
            ty, tx = gy - fi, gx - fj
            i, j = int(fi) - i0, int(fj) - j0
            scale = 1.0 / math.sqrt(((1.0 - ty) ** 2 + ty ** 2) * ((1.0 - tx) ** 2 + tx ** 2))
            for k in range(2):
                z = ((1.0 - ty) * ((1.0 - tx) * nodes[k, i, j] + tx * nodes[k, i, j + 1])
                     + ty * ((1.0 - tx) * nodes[k, i + 1, j] + tx * nodes[k, i + 1, j + 1]))
                out[k, v, u] = z * scale


def _field_key(seed: int) -> np.uint64:
    """The key of the ground-anchored fields of the oracle seeded ``seed``: its own stream, apart
    from the per-frame draws of ``default_rng([seed, frame_id])``."""
    return np.random.SeedSequence([seed, 0x6A0]).generate_state(1, np.uint64)[0]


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
#: Label ids of the landable surfaces, in the order of :data:`SURFACES`.
_SURFACE_IDS = np.array([label_id(n) for n in SURFACES], dtype=np.int64)
_IS_SURFACE = np.zeros(NUM_CLASSES, dtype=np.bool_)
_IS_SURFACE[_SURFACE_IDS] = True
#: The class a missed (or overgrown) landable surface is read as; -1 for the other classes.
_MISSED_AS = np.full(NUM_CLASSES, -1, dtype=np.int64)
for _name, _as in MISSED_AS.items():
    _MISSED_AS[label_id(_name)] = label_id(_as)


def _quantile(p: float) -> float:
    """The standard normal quantile of ``p`` (-inf at 0, inf at 1): a pixel's field is below it
    with probability ``p``."""
    if p <= 0.0:
        return -math.inf
    if p >= 1.0:
        return math.inf
    return NormalDist().inv_cdf(p)
