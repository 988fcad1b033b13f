"""BiSeNet behind landsite's segmenter interface, and its weights on disk.

:class:`BiSeNetSegmenter` turns a frame into class probabilities with a trained
:class:`~landsite.segmentation.bisenet.BiSeNet` (``segment(frame) -> P``, (C, H, W) float32), on the
device and the thread count it was given. Weights are a state dict (tensors only, never unpickled
as objects) with a JSON sidecar holding the architecture, the SHA-256 of the file and the model card
(:func:`save_weights`, :func:`load_weights`, :func:`read_sidecar`); the shipped ones are
:data:`SHIPPED_WEIGHTS`.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import pickle
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from landsite.config import SegmentationConfig
from landsite.errors import FileFormatError, InputError, require
from landsite.files import write_bytes_atomic, write_text_atomic
from landsite.inputs import parse_json, read_bytes, read_text
from landsite.segmentation.bisenet import (
    STRIDE,
    BiSeNet,
    BiSeNetSpec,
    count_parameters,
    fuse_batchnorm,
    network_input,
)
from landsite.sensing.camera import Frame
from landsite.sensing.ground import frame_heights
from landsite.validate import clipped

torch = require("torch", "segmentation")
F = torch.nn.functional

# --------------------------------------------------------------------------------------------
# Weights on disk: a state dict and a JSON sidecar with the architecture, SHA-256 and model card
# --------------------------------------------------------------------------------------------

#: Directory of the shipped weights inside the package.
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
#: The shipped weights (state dict) and their sidecar.
SHIPPED_WEIGHTS = WEIGHTS_DIR / "bisenet.pt"
#: Largest weights file allowed (bytes).
MAX_WEIGHTS_BYTES = 10 * 2**20
SIDECAR_FORMAT = 1


def sidecar_path(weights: str | Path) -> Path:
    """The JSON sidecar of a weights file: same name, suffix ``.json``."""
    return Path(weights).with_suffix(".json")


def save_weights(model: BiSeNet, path: str | Path, info: dict | None = None) -> dict:
    """Write ``model``'s state dict to ``path`` and its sidecar (architecture, SHA-256, ``info``).

    Both files are written atomically, the weights first. Returns the sidecar's content. Raises
    :class:`InputError` when the file would exceed :data:`MAX_WEIGHTS_BYTES`.
    """
    path = Path(path)
    state = {k: v.detach().to("cpu").contiguous() for k, v in model.state_dict().items()}
    buf = io.BytesIO()
    torch.save(state, buf)
    data = buf.getvalue()
    if len(data) > MAX_WEIGHTS_BYTES:
        raise InputError(f"weights of {len(data) / 2**20:.1f} MiB exceed the {MAX_WEIGHTS_BYTES / 2**20:g} "
                         f"MiB allowed; use a smaller width (now {model.spec.width:g})")
    sidecar = {"format": SIDECAR_FORMAT, "file": path.name, "sha256": hashlib.sha256(data).hexdigest(),
               "bytes": len(data), "arch": model.spec.as_dict(), "parameters": count_parameters(model),
               "temperature": float(model.temperature), **(info or {})}
    write_bytes_atomic(path, data)
    write_text_atomic(sidecar_path(path), json.dumps(sidecar, indent=1) + "\n")
    return sidecar


def read_sidecar(weights: str | Path) -> dict:
    """The sidecar of ``weights``; raises :class:`FileFormatError` if missing or malformed."""
    side = sidecar_path(weights)
    if not side.exists():
        raise FileFormatError(f"weights sidecar {str(side)!r} does not exist (it holds the checksum "
                              "and architecture; train-segmenter writes it next to the weights)")
    if side.is_dir():
        raise FileFormatError(f"weights sidecar {str(side)!r} is a directory, not the JSON file of the "
                              "weights' checksum and architecture: remove it and give the weights' own "
                              "sidecar")
    info = parse_json(read_text(side, "weights sidecar", 1 << 20), f"weights sidecar {str(side)!r}")
    if not isinstance(info, dict) or info.get("format") != SIDECAR_FORMAT or \
            not isinstance(info.get("sha256"), str) or not isinstance(info.get("arch"), dict):
        raise FileFormatError(f"weights sidecar {str(side)!r} lacks format {SIDECAR_FORMAT}, sha256 or arch")
    return info


def load_weights(path: str | Path) -> tuple[BiSeNet, dict]:
    """Load a :class:`BiSeNet` from ``path`` after checking its SHA-256 against the sidecar.

    Returns the model (eval mode, ``aux_mode="prob"``) and the sidecar's content. A missing, corrupt,
    tampered or mismatched file raises :class:`FileFormatError` saying which.
    """
    path = Path(path)
    if not path.exists():
        hint = (" (no weights are shipped yet: produce them with `landsite train-segmenter`, see "
                "docs/segmentation.md)") if path == SHIPPED_WEIGHTS else ""
        raise FileFormatError(f"weights file {str(path)!r} does not exist{hint}")
    info = read_sidecar(path)
    data = read_bytes(path, "weights file", MAX_WEIGHTS_BYTES)
    digest = hashlib.sha256(data).hexdigest()
    if digest != info["sha256"]:
        raise FileFormatError(f"weights file {str(path)!r} has SHA-256 {digest[:16]}..., but its sidecar "
                              f"expects {info['sha256'][:16]}...: the file is corrupt or was tampered with")
    try:
        spec = BiSeNetSpec.from_dict(info["arch"])
    except (InputError, TypeError) as exc:
        raise FileFormatError(f"weights sidecar of {str(path)!r} has a bad architecture: {exc}") from None
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # torch's advice (weights_only=False) would run the file's code
        if not zipfile.is_zipfile(io.BytesIO(data)):  # not torch's archive at all
            raise FileFormatError(f"weights file {str(path)!r} is not a readable state dict (not a torch "
                                  "archive)") from None
        raise FileFormatError(f"weights file {str(path)!r} holds pickled Python objects, not only tensors: "
                              "landsite never loads such a file (it could run code); save a plain state "
                              "dict") from None
    except Exception as exc:  # torch raises many kinds on a bad archive
        raise FileFormatError(f"weights file {str(path)!r} is not a readable state dict "
                              f"({type(exc).__name__}: {clipped(str(exc), 80)})") from None
    if not isinstance(state, dict):
        raise FileFormatError(f"weights file {str(path)!r} holds a {type(state).__name__}, not a state dict")
    model = BiSeNet(spec, aux_mode="prob")
    misfit = _misfit(state, model.state_dict())
    if misfit:
        raise FileFormatError(f"weights file {str(path)!r} does not fit its architecture: {misfit}")
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise FileFormatError(f"weights file {str(path)!r} does not fit its architecture: "
                              f"{clipped(str(exc), 80)}") from None
    return model.eval(), info


def _misfit(state: dict, mine: dict) -> str:
    """How a loaded state dict differs from the net's (tensors missing, unexpected, or of another
    shape: how many of each and the first), or '' when it fits."""
    missing = [k for k in mine if k not in state]
    unexpected = [k for k in state if k not in mine]
    wrong = [k for k in mine if k in state and (not isinstance(state[k], torch.Tensor)
                                                or tuple(state[k].shape) != tuple(mine[k].shape))]
    parts = []
    if missing:
        parts.append(f"{len(missing)} tensors missing (the first {clipped(missing[0], 50)!r})")
    if unexpected:
        parts.append(f"{len(unexpected)} unexpected (the first {clipped(str(unexpected[0]), 50)!r})")
    if wrong:
        k = wrong[0]
        got = tuple(state[k].shape) if isinstance(state[k], torch.Tensor) else type(state[k]).__name__
        parts.append(f"{len(wrong)} of another shape (the first {clipped(k, 50)!r}: {got} in the file, "
                     f"{tuple(mine[k].shape)} in the net)")
    return "; ".join(parts)


# --------------------------------------------------------------------------------------------
# The segmenter: frames in, class probabilities out
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[int]:
    """Run the block with torch on ``threads`` CPU threads (0: as it is), restoring the process-wide
    count on leaving; yields the number in use."""
    if not isinstance(threads, int) or isinstance(threads, bool) or threads < 0:
        raise InputError(f"threads must be an integer >= 0 (0: torch's default), got {threads!r}")
    before = torch.get_num_threads()
    if threads == 0 or threads == before:
        yield before
        return
    torch.set_num_threads(threads)
    try:
        yield threads
    finally:
        torch.set_num_threads(before)


def choose_device(device: str | torch.device | None = None) -> torch.device:
    """``device``, or the GPU when one is present, else the CPU."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise InputError(f"unknown torch device {device!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device {device!r} asked for, but no CUDA GPU is available")
    return dev


def _as_rgb(frame, what: str = "frame") -> np.ndarray:
    rgb = frame.rgb if hasattr(frame, "rgb") else frame
    if not isinstance(rgb, np.ndarray):
        raise InputError(f"{what} must be a Frame or an (H, W, 3) uint8 array, got {type(frame).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"{what} must be an (H, W, 3) RGB image, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise InputError(f"{what} must be uint8 RGB in [0, 255], got dtype {rgb.dtype}")
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise InputError(f"{what} is empty: shape {rgb.shape}")
    return rgb


def _as_height(frame, what: str = "frame") -> np.ndarray:
    if not isinstance(frame, Frame):
        raise InputError(f"{what} is a bare image, but these weights also read the height above the "
                         "ground: pass a Frame (RGB-D with pose), or use weights trained with "
                         "segmentation.height = false")
    return frame_heights(frame)


class BiSeNetSegmenter:
    """BiSeNet behind landsite's segmenter interface: ``segment(frame) -> P`` (C, H, W) float32.

    Parameters
    ----------
    cfg : SegmentationConfig, optional
        The segmentation section (default: its defaults): ``weights``, the weights file with its
        ``.json`` sidecar (unset: the shipped ones, :data:`SHIPPED_WEIGHTS`; its SHA-256 is checked
        before it is read), ``threads``, torch's CPU threads during a forward pass (0: torch's own
        choice; the process-wide count is restored after each pass), and ``batch_frames``, frames per
        forward pass in :meth:`segment_batch`.
    device : str or torch.device, optional
        Default: the GPU when present, else the CPU.

    Any image size works: the image is padded (edge replication) to a multiple of :data:`STRIDE` and
    the probabilities cropped back. P sums to 1 over classes at every pixel (softmax with the fitted
    temperature, float32 rounding aside). The network runs with BatchNorm folded into the
    convolutions and in channels-last memory order (about 1.3x faster on CPU).
    """

    def __init__(self, cfg: SegmentationConfig | None = None, device=None) -> None:
        cfg = SegmentationConfig() if cfg is None else cfg
        if not isinstance(cfg, SegmentationConfig):
            raise InputError(f"cfg must be a SegmentationConfig, got {type(cfg).__name__}")
        path = SHIPPED_WEIGHTS if cfg.weights is None else Path(cfg.weights)
        model, self.info = load_weights(path)
        self._setup(model, device, cfg.threads, cfg.batch_frames)
        self.weights = path

    @classmethod
    def from_model(cls, model: BiSeNet, device=None, threads: int = 0,
                   batch_frames: int = 4) -> BiSeNetSegmenter:
        """A segmenter around an in-memory model (a copy in eval mode; the model itself is untouched)."""
        seg = cls.__new__(cls)
        clone = BiSeNet(model.spec, aux_mode="prob")
        clone.load_state_dict(model.state_dict())
        seg.info = {"arch": model.spec.as_dict(), "temperature": float(model.temperature)}
        seg.weights = None
        seg._setup(clone.eval(), device, threads, batch_frames)
        return seg

    def _setup(self, model: BiSeNet, device, threads: int, batch_frames: int) -> None:
        if not isinstance(batch_frames, int) or batch_frames < 1:
            raise InputError(f"batch_frames must be a positive integer, got {batch_frames!r}")
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 0:
            raise InputError(f"threads must be an integer >= 0 (0: torch's default), got {threads!r}")
        self.threads = threads
        self.device = choose_device(device)
        self.batch_frames = batch_frames
        self.model = fuse_batchnorm(model.eval().set_mode("prob")).to(self.device,
                                                                      memory_format=torch.channels_last)

    @property
    def num_classes(self) -> int:
        """Number of classes C of the output."""
        return self.model.num_classes

    @property
    def sha256(self) -> str | None:
        """SHA-256 of the weights file (checked on load); None for an in-memory model."""
        return self.info.get("sha256")  # from_model's info has none

    @property
    def temperature(self) -> float:
        """Softmax temperature fitted on validation data."""
        return float(self.model.temperature)

    @property
    def reads_height(self) -> bool:
        """Whether the network also reads the height channel (then frames must be RGB-D Frames)."""
        return self.model.spec.height

    def segment(self, frame) -> np.ndarray:
        """A Frame (or, for RGB-only weights, an (H, W, 3) uint8 image) -> probabilities (C, H, W) float32."""
        return self.segment_batch([frame])[0]

    def segment_batch(self, frames) -> list[np.ndarray]:
        """Several Frames or images -> a list of (C, H, W) float32; same-size frames share passes."""
        rgbs = [_as_rgb(f, f"frame {i}") for i, f in enumerate(frames)]
        heights = [_as_height(f, f"frame {i}") for i, f in enumerate(frames)] if self.reads_height else None
        out: list[np.ndarray | None] = [None] * len(rgbs)
        by_size: dict[tuple[int, int], list[int]] = {}
        for i, r in enumerate(rgbs):
            by_size.setdefault(r.shape[:2], []).append(i)
        for idx in by_size.values():
            for k in range(0, len(idx), self.batch_frames):
                chunk = idx[k:k + self.batch_frames]
                probs = self.predict(np.stack([rgbs[i] for i in chunk]),
                                     None if heights is None else np.stack([heights[i] for i in chunk]))
                for i, p in zip(chunk, probs, strict=True):
                    out[i] = p
        return out

    def predict(self, rgb: np.ndarray, height: np.ndarray | None = None) -> np.ndarray:
        """(N, H, W, 3) uint8 images [and (N, H, W) heights above the ground, m, for weights that read
        them] -> (N, C, H, W) float32 probabilities, in one forward pass."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 4 or rgb.dtype != np.uint8 or rgb.shape[-1] != 3 or 0 in rgb.shape:
            raise InputError(f"predict takes (N, H, W, 3) uint8 images, got {rgb.dtype} {rgb.shape}")
        if self.reads_height:
            if height is None:
                raise InputError("these weights read the height above the ground: give predict the "
                                 "(N, H, W) heights too")
            height = np.asarray(height)
            if height.shape != rgb.shape[:3] or height.dtype.kind != "f":
                raise InputError(f"heights must be float (N, H, W) = {rgb.shape[:3]}, got {height.dtype} "
                                 f"{height.shape}")
        elif height is not None:
            raise InputError("these weights read RGB only (segmentation.height = false), but heights "
                             "were given")
        _, h, w, _ = rgb.shape
        ph, pw = -h % STRIDE, -w % STRIDE
        with torch.inference_mode(), torch_threads(self.threads):
            x = network_input(rgb, height, self.device)
            if ph or pw:
                x = F.pad(x, (0, pw, 0, ph), mode="replicate")
            p = self.model(x.contiguous(memory_format=torch.channels_last), mode="prob")[:, :, :h, :w]
            return p.float().cpu().numpy()
