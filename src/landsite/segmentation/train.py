"""Training, calibration and evaluation of the BiSeNet segmenter (``landsite train-segmenter``).

:func:`train` runs AdamW with a linear warm-up and a polynomial or cosine decay on a class-balanced
cross-entropy (median-frequency or effective-number weights, optional online hard example mining)
plus the auxiliary heads' losses. Batches are a pure function of (seed, step) (see
:meth:`~landsite.segmentation.dataset.ShardDataset.batch`) and weights start from a seeded generator,
so a run is reproducible and a ``resume`` from a checkpoint continues bit-identically on the same
machine and thread count. It uses the GPU when present, the CPU otherwise.

After the last step the softmax temperature is fitted on the validation split (minimum NLL) and the
model is scored on the test split (:class:`~landsite.segmentation.metrics.SegmentationScores`); the
weights and their sidecar (architecture, SHA-256, temperature, the scores = the model card's figures,
the training record) are written with :func:`~landsite.segmentation.segmenter.save_weights`.

The fixed check set a weights file is scored on is rendered on the simulator side
(:mod:`landsite.sim.training`: :func:`~landsite.sim.training.check_weights`), which hands its
scoring in as ``check``: nothing here imports the world.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from landsite.config import Config, load_config, replace
from landsite.errors import ConfigError, FileFormatError, InputError, require
from landsite.files import atomic_path, write_text_atomic
from landsite.labels import NUM_CLASSES
from landsite.segmentation.bisenet import (
    INPUT_CONVOLUTIONS,
    BiSeNet,
    BiSeNetSpec,
    count_parameters,
    network_input,
)
from landsite.segmentation.dataset import ImageSet, ShardDataset, flown_split, load_split, read_manifest
from landsite.segmentation.metrics import (
    IGNORE,
    SegmentationScores,
)
from landsite.segmentation.model_card import (
    COMPARED,
    DEPTH_GROUND,
    EXACT_ROW,
    HEADLINE,
    ROBUSTNESS,
    model_card,
)
from landsite.segmentation.segmenter import (
    BiSeNetSegmenter,
    choose_device,
    load_weights,
    save_weights,
    torch_threads,
)

torch = require("torch", "segmentation")
F = torch.nn.functional

CHECKPOINT_FORMAT = 1
#: The ``segmentation`` keys a checkpoint must agree on to be resumed (what shapes the training).
TRAINING_KEYS = ("width", "detail", "height", "height_noise", "navigation_error_scale",
                 "ground_fallback_share", "batch_size", "learning_rate", "weight_decay", "schedule",
                 "warmup_steps", "aux_weight", "class_weighting", "class_weight_power", "class_weight_max",
                 "ohem", "ohem_threshold", "scale_min", "scale_max", "jitter")
#: The ``flight`` keys that shape the training's heights (the navigation errors they are flown with).
NAVIGATION_KEYS = ("navigation_noise", "gnss_sigma_vertical", "attitude_sigma_deg")


# --------------------------------------------------------------------------------------------
# Loss
# --------------------------------------------------------------------------------------------


def class_weights(counts, method: str = "median_frequency", power: float = 0.5,
                  max_ratio: float = 10.0) -> np.ndarray:
    """Class-balancing loss weights (C,) from the training pixels' class counts (C,).

    ``median_frequency``: w_c = median_k(f_k) / f_c (Eigen & Fergus 2015); ``effective_number``:
    w_c = 1 / E_c with E_c = (1 - beta^n_c) / (1 - beta), beta = 1 - 1 / median(n) (Cui et al. 2019);
    ``none``: all ones. The weights are raised to ``power``, clipped to ``max_ratio`` x the smallest
    and scaled to a pixel-weighted mean of 1. Classes without pixels get the largest weight.
    """
    n = np.asarray(counts, dtype=np.float64)
    if n.ndim != 1 or np.any(n < 0) or not np.all(np.isfinite(n)) or n.sum() <= 0:
        raise InputError(f"class counts must be a non-empty vector of non-negative counts, got {counts!r}")
    if method not in ("median_frequency", "effective_number", "none"):
        raise InputError(f"unknown class weighting {method!r}")
    present = n > 0
    if method == "none":
        return np.ones_like(n)
    if method == "median_frequency":
        f = n / n.sum()
        w = np.where(present, np.median(f[present]) / np.where(present, f, 1.0), np.inf)
    else:
        beta = 1.0 - 1.0 / max(np.median(n[present]), 2.0)
        eff = -np.expm1(n * np.log(beta)) / (1.0 - beta)
        w = np.where(present, 1.0 / np.where(present, eff, 1.0), np.inf)
    w = np.where(present, w ** power, np.inf)
    lo = w[present].min()
    w = np.minimum(w, lo * max_ratio)
    return w / (np.sum(w * n) / n.sum())


class SegmentationLoss(torch.nn.Module):
    """Class-weighted cross-entropy over pixels, ignoring label 255, with optional OHEM.

    With OHEM only the pixels whose true-class probability is below ``ohem_threshold`` count (and at
    least 1/16 of the valid pixels, the hardest), as in BiSeNet's reference implementation.
    """

    def __init__(self, weights: np.ndarray | None = None, ohem: bool = False,
                 ohem_threshold: float = 0.7) -> None:
        super().__init__()
        w = torch.ones(NUM_CLASSES) if weights is None else torch.as_tensor(weights, dtype=torch.float32)
        self.register_buffer("weights", w)
        self.ohem = bool(ohem)
        self.loss_threshold = -math.log(ohem_threshold)

    def forward(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """logits (N, C, H, W), target (N, H, W) int64 -> scalar loss."""
        loss = F.cross_entropy(logits, target, reduction="none", ignore_index=IGNORE)
        valid = target != IGNORE
        w = self.weights[target.clamp(max=NUM_CLASSES - 1)] * valid
        if self.ohem:
            flat, wf = loss[valid], w[valid]
            if flat.numel() == 0:
                return logits.sum() * 0.0
            n_min = max(1, flat.numel() // 16)
            hard = flat > self.loss_threshold
            if int(hard.sum()) < n_min:
                keep = torch.topk(flat, n_min).indices
                return (flat[keep] * wf[keep]).sum() / wf[keep].sum().clamp(min=1e-12)
            return (flat[hard] * wf[hard]).sum() / wf[hard].sum().clamp(min=1e-12)
        return (loss * w).sum() / w.sum().clamp(min=1e-12)


def learning_rate(step: int, total: int, base: float, warmup: int, schedule: str) -> float:
    """Learning rate at ``step`` (0-based) of ``total``: linear warm-up, then 'poly' (0.9) or 'cosine'."""
    if step < warmup:
        return base * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    t = min(max(t, 0.0), 1.0)
    if schedule == "poly":
        return base * (1.0 - t) ** 0.9
    if schedule == "cosine":
        return base * 0.5 * (1.0 + math.cos(math.pi * t))
    raise InputError(f"unknown learning-rate schedule {schedule!r} (poly or cosine)")


def param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """AdamW parameter groups: weight decay on conv / linear weights, none on biases and norms."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        (no_decay if p.ndim <= 1 or name.endswith(".bias") else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


def to_tensors(rgb: np.ndarray, label: np.ndarray, height: np.ndarray | None,
               device) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, H, W, 3) uint8 images, (N, H, W) label ids and optional (N, H, W) heights (m) -> the
    channels-last float input (:func:`~landsite.segmentation.bisenet.network_input`) and long labels."""
    y = torch.from_numpy(np.ascontiguousarray(label)).long()
    return network_input(rgb, height, device), y.to(device)


# --------------------------------------------------------------------------------------------
# Evaluation and calibration
# --------------------------------------------------------------------------------------------


def scores_for(cfg: Config) -> SegmentationScores:
    """An empty :class:`SegmentationScores` set up from ``cfg.segmentation``."""
    sc = cfg.segmentation
    return SegmentationScores(bands=sc.bands_m, headline_altitude=(sc.bands_m[0], sc.headline_max_altitude_m),
                              min_pixels=sc.min_band_pixels, ece_bins=sc.ece_bins)


def evaluate(segmenter: BiSeNetSegmenter, images: ImageSet, cfg: Config | None = None,
             scores: SegmentationScores | None = None) -> dict:
    """Score ``segmenter`` on ``images`` (the model card figures, see :mod:`.metrics`)."""
    cfg = load_config() if cfg is None else cfg
    scores = scores_for(cfg) if scores is None else scores
    b = segmenter.batch_frames
    height = _heights_for(segmenter.model.spec, images)
    for k in range(0, len(images), b):
        p = segmenter.predict(images.rgb[k:k + b], None if height is None else height[k:k + b])
        scores.update_batch(p, images.label[k:k + b], images.altitude[k:k + b])
    return scores.result()


def _heights_for(spec: BiSeNetSpec, images: ImageSet, what: str = "these images") -> np.ndarray | None:
    """The images' heights if a model of ``spec`` reads them (an error naming the problem if they have
    none)."""
    if not spec.height:
        return None
    if images.height is None:
        raise InputError(f"the model reads the height above the ground, but {what} have no height "
                         "channel (a user's folder or an old data set: re-render it with `landsite "
                         "dataset`, or train with segmentation.height = false)")
    return images.height


#: Seed of the navigation errors the test and validation images are flown with.
FLOWN_SEED = 0x5EE


def flown(images: ImageSet, cfg: Config) -> ImageSet:
    """``images`` with heights as flown at the configured navigation error (the model card's figures)."""
    return flown_split(images, cfg, seed=FLOWN_SEED)


def height_variants(cfg: Config) -> dict:
    """The rows of the model card's robustness table: name -> function(images) -> images.

    The exact heights (true pose, true ground); a vertical navigation bias of +-0.5, +-1 and +-2 m
    and a doubled attitude error, each with the ground from the frame's depth (as flown) and with
    the navigation's ground (as when a frame sees none); depth noise of 2% of the range; no depth.
    """
    import dataclasses as dc

    rows = {EXACT_ROW: lambda ims: ims}
    for ground, where in (("estimate", DEPTH_GROUND), ("navigation", "navigation's ground")):
        for b in (0.5, -0.5, 1.0, -1.0, 2.0, -2.0):
            rows[f"altitude bias {b:+g} m, {where}"] = (
                lambda ims, b=b, g=ground: flown_split(ims, cfg, seed=FLOWN_SEED, vertical=b, ground=g))
        rows[f"attitude error doubled, {where}"] = (
            lambda ims, g=ground: flown_split(ims, cfg, seed=FLOWN_SEED, attitude_scale=2.0, ground=g))
    rows[f"depth noise 2% of range, {DEPTH_GROUND}"] = (
        lambda ims: flown_split(ims, cfg, seed=FLOWN_SEED, noise=0.02))
    rows["no depth (heights unknown)"] = (
        lambda ims: dc.replace(ims, height=np.full(ims.height.shape, np.nan, np.float32), pose=None,
                               intrinsics=None))
    return rows


def depth_robustness(segmenter: BiSeNetSegmenter, images: ImageSet, cfg: Config | None = None) -> dict:
    """Headline and small-hazard figures of a height-reading segmenter on ``images`` (exact heights,
    with their poses) under each of :func:`height_variants`: {name: {figure: value}}."""
    cfg = load_config() if cfg is None else cfg
    if images.height is None or images.pose is None:
        raise InputError("the robustness table needs images with exact heights and their poses")
    out = {}
    for name, make in height_variants(cfg).items():
        r = evaluate(segmenter, make(images), cfg)
        out[name] = {k: r[k] for k in ROBUSTNESS}
    return out


def _logits(model: BiSeNet, images: ImageSet, idx: np.ndarray, device, batch: int = 8):
    model.eval()
    height = _heights_for(model.spec, images)
    with torch.inference_mode():
        for k in range(0, len(idx), batch):
            sel = idx[k:k + batch]
            x = network_input(images.rgb[sel], None if height is None else height[sel], device)
            yield k, model(x, mode="eval").float().cpu()


def fast_miou(model: BiSeNet, images: ImageSet, device, limit: int | None = None) -> float:
    """mIoU (pooled confusion matrix, classes present only) of ``model`` on the first ``limit`` images."""
    n = len(images) if limit is None else min(limit, len(images))
    idx = np.linspace(0, len(images) - 1, n).round().astype(int)
    cm = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    for k, logit in _logits(model, images, idx, device):
        pred = logit.argmax(1).numpy()
        lab = images.label[idx[k:k + len(pred)]]
        v = lab != IGNORE
        cm += np.bincount(lab[v].astype(np.int64) * NUM_CLASSES + pred[v],
                          minlength=NUM_CLASSES ** 2).reshape(NUM_CLASSES, NUM_CLASSES)
    tp, gt, pr = np.diag(cm), cm.sum(1), cm.sum(0)
    present = gt > 0
    return float(np.mean(tp[present] / (gt + pr - tp)[present])) if present.any() else 0.0


def fit_temperature(model: BiSeNet, images: ImageSet, device=None, max_pixels: int = 2_000_000,
                    seed: int = 0) -> float:
    """Fit the softmax temperature T on ``images`` (minimum mean NLL), store it in the model, return it.

    At most ``max_pixels`` valid pixels (a seeded sample spread over the images) enter the fit.
    """
    from scipy.optimize import minimize_scalar

    device = choose_device(device)
    per_image = max(1, max_pixels // max(1, len(images)))
    rng = np.random.default_rng([seed, 0x7E])
    zs, ys = [], []
    for k, logit in _logits(model, images, np.arange(len(images)), device):
        for j in range(len(logit)):
            lab = images.label[k + j].ravel()
            valid = np.flatnonzero(lab != IGNORE)
            if valid.size == 0:
                continue
            pick = rng.choice(valid, size=min(per_image, valid.size), replace=False)
            zs.append(logit[j].reshape(NUM_CLASSES, -1)[:, torch.from_numpy(pick)].T)
            ys.append(torch.from_numpy(lab[pick].astype(np.int64)))
    if not zs:
        raise InputError("no valid pixels to fit the temperature on")
    z = torch.cat(zs).double()
    y = torch.cat(ys)

    def nll(log_t: float) -> float:
        return float(F.cross_entropy(z / math.exp(log_t), y))

    res = minimize_scalar(nll, bounds=(math.log(0.05), math.log(20.0)), method="bounded",
                          options={"xatol": 1e-4})
    t = float(math.exp(res.x))
    model.temperature.fill_(t)
    return t


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What :func:`train` produced."""

    weights: Path | None
    sidecar: dict
    model: BiSeNet
    steps: int
    seconds: float
    history: list[dict] = field(default_factory=list)


def _manifest_digest(root: Path) -> str:
    return hashlib.sha256((root / "manifest.json").read_bytes()).hexdigest()


class _Progress:
    """A rich progress bar with loss, learning rate, validation mIoU and images/s (plain lines off a TTY)."""

    def __init__(self, total: int, start: int, enabled: bool, log) -> None:
        self.log = log
        self.bar = None
        self.total = total
        if enabled and sys.stderr.isatty():
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
                                TimeRemainingColumn(), TextColumn("{task.fields[info]}"), transient=False)
            self.task = self.bar.add_task("train", total=total, completed=start, info="")
            self.bar.start()

    def update(self, step: int, info: str, line: bool = False) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=step, info=info)
        elif line and self.log is not None:
            self.log(f"step {step}/{self.total}  {info}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def train(data: str | Path, out: str | Path | None, cfg: Config | None = None, *, steps: int | None = None,
          epochs: float | None = None, width: float | None = None, seed: int = 0, resume: bool = False,
          checkpoint: str | Path | None = None, device=None, threads: int | None = None,
          progress: bool = True, card: str | Path | None = None, log=print,
          stop_at: int | None = None, images: dict[str, ImageSet] | None = None,
          init: str | Path | None = None,
          check: Callable[[BiSeNetSegmenter, dict], dict] | None = None) -> TrainResult:
    """Train a BiSeNet on the data set in ``data``; calibrate, score and save it to ``out``.

    Parameters
    ----------
    data : path
        Data set directory (``landsite dataset``); ignored when ``images`` is given.
    out : path or None
        Weights file to write (its sidecar goes beside it, suffix ``.json``); None: write nothing.
    cfg : Config
        ``segmentation`` gives the optimiser, schedule, loss, augmentation and scoring parameters.
    steps, epochs : optional
        Training length in steps, or in passes over the training split (default
        ``segmentation.steps``); give at most one.
    width : float, optional
        Channel multiplier (default ``segmentation.width``).
    seed : int
        Seed of the initial weights, batch order and augmentation.
    resume : bool
        Continue from ``checkpoint`` if it exists (it must come from the same data, seed and settings).
    checkpoint : path, optional
        Checkpoint file, written every ``segmentation.checkpoint_every`` steps (default:
        ``<data>/checkpoints/<out stem>.ckpt``; none when both ``out`` and ``data`` are absent).
    device, threads :
        torch device (default: GPU if present) and CPU threads (default ``segmentation.threads``;
        0: torch's own choice).
    progress : bool
        Show a progress bar (on a terminal) or log a line at each validation.
    card : path, optional
        Also write the model card (Markdown) there.
    log : callable or None
        Where progress lines go.
    stop_at : int, optional
        Stop after this step with a checkpoint, without calibrating or saving (continue later with
        ``resume``): splits a long run into sessions.
    images : dict, optional
        {'train', 'val', 'test'} -> :class:`ImageSet`, instead of reading ``data`` (tests).
    init : path, optional
        Fine-tune: start from this weights file (checksum-verified, same width) instead of seeded
        weights; its training record is kept in the new sidecar (``training.init``). A file without
        a detail head or a height channel may start a run with them: they are added
        (``training.init.grafted``) and the model starts with the file's exact output.
    check : callable(segmenter, sidecar) -> dict, optional
        Scores the finished network on the fixed check set of its test cities, stored in the sidecar
        as ``check`` (``landsite train-segmenter`` passes
        :func:`landsite.sim.training.measure_check_set`, which renders it); None: no check set.

    torch's CPU thread count is set for the run (``threads``) and restored when it ends.
    """
    cfg = load_config() if cfg is None else cfg
    with torch_threads(cfg.segmentation.threads if threads is None else threads):
        return _train(data, out, cfg, steps=steps, epochs=epochs, width=width, seed=seed, resume=resume,
                      checkpoint=checkpoint, device=device, progress=progress, card=card, log=log,
                      stop_at=stop_at, images=images, init=init, check=check)


def _train(data, out, cfg: Config, *, steps, epochs, width, seed, resume, checkpoint, device, progress,
           card, log, stop_at, images, init, check) -> TrainResult:
    """The body of :func:`train`, under its thread count."""
    if width is not None:
        cfg = replace(cfg, segmentation={"width": width})
    sc = cfg.segmentation
    if steps is not None and epochs is not None:
        raise InputError("give steps or epochs, not both")
    root = Path(data) if data is not None else None
    spec = BiSeNetSpec(width=sc.width, detail=sc.detail, height=sc.height)
    images, data_id = _training_images(root, images, spec)
    train_set = ShardDataset(images=images["train"], cfg=cfg, augmentation=True, seed=seed)
    val = flown(images["val"], cfg)
    total = _total_steps(sc, steps, epochs, len(train_set), stop_at)
    dev = choose_device(device)
    n_threads = torch.get_num_threads()
    if dev.type == "cuda":
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.deterministic = True

    model = BiSeNet(spec, aux_mode="train", seed=seed)
    start_from = None if init is None else _start_from(init, model)
    model = model.to(dev, memory_format=torch.channels_last)
    weights = class_weights(images["train"].class_pixels, sc.class_weighting, sc.class_weight_power,
                            sc.class_weight_max)
    criterion = SegmentationLoss(weights, sc.ohem, sc.ohem_threshold).to(dev)
    opt = torch.optim.AdamW(param_groups(model, sc.weight_decay), lr=sc.learning_rate)
    settings = {"seed": seed, "steps": total, "data": data_id,
                "segmentation": {k: getattr(sc, k) for k in TRAINING_KEYS},
                "navigation": {k: getattr(cfg.flight, k) for k in NAVIGATION_KEYS},
                "init": None if start_from is None else start_from["sha256"]}
    if checkpoint is None and out is not None and root is not None:
        checkpoint = root / "checkpoints" / f"{Path(out).stem}.ckpt"
    ckpt = Path(checkpoint) if checkpoint is not None else None
    start, history, elapsed = _resumed(ckpt, model, opt, settings, log) if resume else (0, [], 0.0)
    if log:
        origin = "" if start_from is None else f", fine-tuned from {start_from['file']}"
        log(f"BiSeNet width {sc.width:g}: {count_parameters(model)} parameters{origin}; "
            f"{len(images['train'])} training images, {total} steps of {sc.batch_size} on {dev} "
            f"({n_threads} threads)")

    done, seconds = _run_steps(model, opt, criterion, train_set, val, dev, sc, total, start, history,
                               elapsed, settings, ckpt, stop_at, bar=_Progress(total, start, progress, log))
    if done < total:
        if log:
            log(f"stopped at step {done} of {total}; continue with resume")
        return TrainResult(None, {}, model, done, seconds, history)

    model.eval()
    temperature = fit_temperature(model, val, dev, seed=seed)
    segmenter = BiSeNetSegmenter.from_model(model, device=dev, batch_frames=8)
    test_scores = evaluate(segmenter, flown(images["test"], cfg), cfg)
    if log:
        log(f"temperature {temperature:.3f}; test: " + ", ".join(
            f"{k} {test_scores[k]:.4f}" for k in HEADLINE if test_scores[k] is not None))
    info = {
        "metrics": test_scores,
        "training": {"steps": total, "seed": seed, "batch_size": sc.batch_size, "seconds": seconds,
                     "images_per_second": total * sc.batch_size / max(seconds, 1e-9), "device": str(dev),
                     "threads": n_threads, "data": str(root) if root else None, "data_sha256": data_id,
                     "segmentation": settings["segmentation"], "navigation": settings["navigation"],
                     "class_weights": weights.tolist(),
                     "final_val_miou": next((h["val_miou"] for h in reversed(history) if "val_miou" in h),
                                            None),
                     "init": start_from},
        "test_city_seeds": _split_seeds(root, "test") if root else [],
        "val_city_seeds": _split_seeds(root, "val") if root else [],
        "dataset_config": read_manifest(root).get("config") if root else None,
    }
    if spec.height and images["test"].pose is not None:
        info["robustness"] = depth_robustness(segmenter, images["test"], cfg)
        if start_from is not None:  # the same figures of the weights the run started from
            info["init_scores"] = _init_scores(init, images["test"], cfg, dev)
    if info["test_city_seeds"] and check is not None:
        info["check"] = check(segmenter, info)
    model.set_mode("prob")
    sidecar = save_weights(model, out, info) if out is not None else {"metrics": test_scores, **info}
    if card is not None:
        write_text_atomic(card, model_card(sidecar))
    return TrainResult(Path(out) if out is not None else None, sidecar, model, total, seconds, history)


def _init_scores(init: str | Path, test: ImageSet, cfg: Config, dev) -> dict:
    """The compared figures of the weights file ``init`` on the test images, as flown and under each
    of :func:`height_variants` (the model card's before / after table)."""
    base = BiSeNetSegmenter.from_model(load_weights(init)[0].eval(), device=dev, batch_frames=8)
    return {"as flown": {k: v for k, v in evaluate(base, flown(test, cfg), cfg).items() if k in COMPARED},
            **{name: {k: fig[k] for k in COMPARED}
               for name, fig in depth_robustness(base, test, cfg).items()}}


def _training_images(root: Path | None, images: dict[str, ImageSet] | None, spec: BiSeNetSpec
                     ) -> tuple[dict[str, ImageSet], str]:
    """The train, val and test images (read from the data set at ``root`` unless given) with their
    heights checked against ``spec`` (dropped for an RGB-only network), and the data's identity."""
    if images is None:
        if root is None:
            raise InputError("train needs a data set directory or images")
        read_manifest(root)
        images = {s: load_split(root, s) for s in ("train", "val", "test")}
        data_id = _manifest_digest(root)
    else:
        data_id = hashlib.sha256(b"".join(images[s].rgb[:4].tobytes() for s in images)).hexdigest()
    for part in ("train", "val", "test"):
        _heights_for(spec, images[part], f"the {part} images")
    if not spec.height:  # an RGB-only network: do not augment heights it never reads
        images = {part: dataclasses.replace(ims, height=None) for part, ims in images.items()}
    return images, data_id


def _total_steps(sc, steps: int | None, epochs: float | None, n_train: int, stop_at: int | None) -> int:
    """The run's length in steps: ``steps``, or ``epochs`` passes over ``n_train`` images, or
    ``segmentation.steps``; ``stop_at`` must lie within it."""
    if epochs is not None:
        if not epochs > 0:
            raise InputError(f"epochs must be > 0, got {epochs!r}")
        steps = max(1, math.ceil(epochs * n_train / sc.batch_size))
    total = sc.steps if steps is None else int(steps)
    if total < 1:
        raise InputError(f"steps must be >= 1, got {total}")
    if stop_at is not None and not 1 <= stop_at <= total:
        raise InputError(f"stop_at must be in [1, {total}], got {stop_at!r}")
    return total


def _resumed(ckpt: Path | None, model: BiSeNet, opt, settings: dict, log) -> tuple[int, list, float]:
    """(step, history, seconds) of the checkpoint at ``ckpt``, loaded into ``model`` and ``opt``;
    (0, [], 0.0) when there is none yet."""
    if ckpt is None:
        raise InputError("resume needs a checkpoint path")
    if not ckpt.exists():
        if log:
            log(f"no checkpoint at {ckpt}; starting afresh")
        return 0, [], 0.0
    start, history, elapsed = _load_checkpoint(ckpt, model, opt, settings)
    if log:
        log(f"resumed from {ckpt} at step {start}")
    return start, history, elapsed


def _run_steps(model: BiSeNet, opt, criterion, train_set: ShardDataset, val: ImageSet, dev, sc,
               total: int, start: int, history: list, elapsed: float, settings: dict, ckpt: Path | None,
               stop_at: int | None, bar: _Progress) -> tuple[int, float]:
    """Steps ``start`` .. ``total`` (or ``stop_at``) of the optimisation, appending to ``history``
    and checkpointing to ``ckpt``; returns the steps done and the run's seconds so far."""
    t0 = time.perf_counter()
    seen = 0
    loss_avg = None
    done = start
    model.train()
    try:
        for step in range(start, total):
            lr = learning_rate(step, total, sc.learning_rate, sc.warmup_steps, sc.schedule)
            for g in opt.param_groups:
                g["lr"] = lr
            x, y = to_tensors(*train_set.batch(step, sc.batch_size), dev)
            main, aux16, aux32 = model(x, mode="train")
            loss = criterion(main, y) + sc.aux_weight * (criterion(aux16, y) + criterion(aux32, y))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            value = float(loss.detach())
            if not math.isfinite(value):
                raise InputError(f"training diverged at step {step}: loss {value}; lower the learning rate")
            loss_avg = value if loss_avg is None else 0.95 * loss_avg + 0.05 * value
            seen += len(x)
            done = step + 1
            rate = seen / max(time.perf_counter() - t0, 1e-9)
            record = {"step": done, "loss": value, "lr": lr}
            evaluate_now = done % sc.eval_every == 0 or done == total
            if evaluate_now:
                record["val_miou"] = fast_miou(model, val, dev, sc.eval_images)
                model.train()
            history.append(record)
            last = next((h["val_miou"] for h in reversed(history) if "val_miou" in h), None)
            bar.update(done, f"loss {loss_avg:.3f}  lr {lr:.2e}  val mIoU "
                       f"{'-' if last is None else f'{last:.3f}'}  {rate:.1f} img/s", line=evaluate_now)
            stop = stop_at is not None and done >= stop_at
            if ckpt is not None and (done % sc.checkpoint_every == 0 or done == total or stop):
                _save_checkpoint(ckpt, model, opt, done, settings, history,
                                 elapsed + time.perf_counter() - t0)
            if stop:
                break
    finally:
        bar.close()
    return done, elapsed + time.perf_counter() - t0


def _start_from(init: str | Path, model: BiSeNet) -> dict:
    """Load the weights file ``init`` into ``model``; returns its provenance record.

    The architectures must be equal, except that ``init`` may lack the detail head or the height
    channel ``model`` has: a grafted head keeps its initialisation (a zero correction), a grafted
    height channel gets zero kernels in the input convolutions, so the model starts with the file's
    exact output; the record says what was ``grafted``.
    """
    source, info = load_weights(init)
    add_detail = source.spec.detail == 0 and model.spec.detail > 0
    add_height = not source.spec.height and model.spec.height
    base = dataclasses.replace(model.spec, detail=0 if add_detail else model.spec.detail,
                               height=source.spec.height if add_height else model.spec.height)
    if source.spec != base:
        raise ConfigError(f"--init {str(init)!r} is a BiSeNet {source.spec.as_dict()}, but this run trains "
                          f"{model.spec.as_dict()}; give the same segmentation.width, detail and height")
    state = source.state_dict()
    if add_height:
        for key in INPUT_CONVOLUTIONS:
            w = state[key]
            state[key] = torch.cat([w, torch.zeros_like(w[:, :1])], dim=1)
    model.load_state_dict(state, strict=not add_detail)  # equal specs: only detail.* missing
    t = info.get("training", {})
    record = {"file": Path(init).name, "sha256": info["sha256"], "steps": t.get("steps"),
              "seconds": t.get("seconds"), "init": t.get("init")}
    grafted = ([f"detail head of {model.spec.detail} channels added"] if add_detail else []) + \
        (["height channel added"] if add_height else [])
    if grafted:
        record["grafted"] = "; ".join(grafted)
    return record


def _split_seeds(root: Path, split: str) -> list[int]:
    return [c["seed"] for c in read_manifest(root).get("cities", []) if c["split"] == split]


def _save_checkpoint(path: Path, model: BiSeNet, opt, step: int, settings: dict, history: list,
                     elapsed: float) -> None:
    state = {"format": CHECKPOINT_FORMAT, "step": step, "model": model.state_dict(),
             "optimizer": opt.state_dict(), "settings": json.dumps(settings, sort_keys=True),
             "history": json.dumps(history), "elapsed": float(elapsed)}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _load_checkpoint(path: Path, model: BiSeNet, opt, settings: dict) -> tuple[int, list, float]:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds on a bad archive
        raise FileFormatError(f"checkpoint {str(path)!r} is not readable: {exc}") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise FileFormatError(f"{str(path)!r} is not a train-segmenter checkpoint")
    theirs = json.loads(state["settings"])
    if theirs != json.loads(json.dumps(settings, sort_keys=True)):
        diff = sorted(k for k in set(theirs) | set(settings) if theirs.get(k) != settings.get(k))
        if "segmentation" in diff:
            a, b = theirs.get("segmentation", {}), settings["segmentation"]
            diff += [f"segmentation.{k}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        raise ConfigError(f"checkpoint {str(path)!r} was made with other settings ({', '.join(diff)}); "
                          "resume only the same run, or delete the checkpoint")
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["optimizer"])
    return int(state["step"]), json.loads(state["history"]), float(state.get("elapsed", 0.0))
