"""BiSeNet (Yu et al. 2018, "BiSeNet: Bilateral Segmentation Network") built from named blocks.

Two paths meet in a feature fusion module:

* the **spatial path** keeps detail: three stride-2 :class:`ConvBNReLU` blocks (1/8 resolution) and a
  1 x 1 projection;
* the **context path** sees far: a light MobileNetV2-like :class:`Backbone` (written here, no
  torchvision) down to 1/32, an :class:`AttentionRefinementModule` on its 1/16 and 1/32 features, and
  a global-context vector (average pool of the 1/32 features) added to the deepest stage.

:class:`FeatureFusionModule` joins them at 1/8 and a :class:`SegmentHead` gives class logits, upsampled
bilinearly to the input resolution. Two auxiliary heads on the context path supervise training only.

An optional :class:`DetailHead` (``BiSeNetSpec.detail`` > 0; not in the paper) refines those logits at
1/4 resolution from the spatial path's 1/4 features: people, street furniture and narrow sidewalks
are a few pixels wide from altitude, under one 1/8 cell. Its last layer starts at zero, so a detail
head grafted onto trained weights starts with their exact output.

With ``BiSeNetSpec.height`` (not in the paper) the network reads a fourth input channel: each pixel's
height above the ground in metres (``frame_heights``: from the RGB-D frame's depth and pose, above
the ground that depth shows, :mod:`landsite.sensing.ground`). Roofs and plazas, trees and lawns,
parked cars and the road under them look alike from 100 m; their heights do not. The first
convolution of each path takes the extra channel; grafted onto RGB-only weights its kernels start at
zero (the RGB output, exactly).

The output is chosen explicitly by ``aux_mode`` (the model's attribute, or the ``mode`` argument of
:meth:`BiSeNet.forward`):

* ``"train"``: ``(logits, aux16, aux32)``, each (N, C, H, W);
* ``"eval"``: logits (N, C, H, W);
* ``"prob"``: ``softmax(logits / T)`` (N, C, H, W), T the ``temperature`` buffer fitted on validation
  data after training.

Input: (N, 3, H, W) RGB with values in [0, 255] (uint8 or float), with ``height`` (N, 4, H, W): RGB
and the height in metres (NaN: unknown); the normalisation lives inside the model (buffers ``mean``
and ``std``, and :data:`HEIGHT_RANGE_M` / :data:`HEIGHT_SCALE_M`); :func:`network_input` builds it.
Any H, W >= 1 works; :class:`BiSeNetSegmenter` pads to :data:`STRIDE` for exact alignment. Weights
are initialised from an explicit :class:`torch.Generator` seeded by ``seed``; constructing a model
never touches the global RNG.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import pickle
import zipfile
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from landsite.config import SegmentationConfig
from landsite.errors import FileFormatError, InputError, require
from landsite.files import write_bytes_atomic, write_text_atomic
from landsite.inputs import parse_json, read_bytes, read_text
from landsite.labels import NUM_CLASSES
from landsite.sensing.camera import Frame
from landsite.sensing.ground import frame_heights
from landsite.validate import clipped

torch = require("torch", "segmentation")
nn = torch.nn
F = torch.nn.functional

#: Total down-sampling of the context path: pad inputs to a multiple of this.
STRIDE = 32

#: Output modes of :meth:`BiSeNet.forward`.
MODES = ("train", "eval", "prob")

#: Heights (m) outside this range are clipped before they enter the network; NaN counts as 0.
HEIGHT_RANGE_M = (-10.0, 100.0)
#: The height channel is divided by this (m), to the scale of the normalised RGB.
HEIGHT_SCALE_M = 10.0
#: State-dict keys of the convolutions that read the input (axis 1: the input channels).
INPUT_CONVOLUTIONS = ("spatial_path.blocks.0.0.weight", "context_path.backbone.stem.0.weight")


def _ch(base: int, width: float) -> int:
    """``base`` channels scaled by ``width``, rounded to a multiple of 8 (at least 8)."""
    return max(8, round(base * width / 8.0) * 8)


@dataclass(frozen=True)
class BiSeNetSpec:
    """Architecture of a :class:`BiSeNet` (everything needed to rebuild it from a state dict).

    Parameters
    ----------
    num_classes : int
        Number of output classes C.
    width : float
        Channel multiplier applied to every block (channels rounded to multiples of 8).
    spatial : tuple of int
        Channels of the three stride-2 spatial-path blocks, at width 1.
    spatial_out : int
        Channels of the spatial path's 1 x 1 projection, at width 1.
    stem : int
        Channels of the backbone's stride-2 stem, at width 1.
    stages : tuple of (channels, repeats, stride)
        Backbone stages of inverted residual blocks (MobileNetV2 style), at width 1.
    expansion : int
        Expansion ratio of the inverted residual blocks.
    context : int
        Channels of the attention refinement modules and the global-context vector, at width 1.
    fusion : int
        Channels of the feature fusion module's output, at width 1.
    head : int
        Hidden channels of the segment heads, at width 1.
    detail : int
        Channels of the 1/4-resolution :class:`DetailHead`, at width 1; 0: none (the paper's network,
        logits at 1/8).
    height : bool
        Read a fourth input channel, the height above the ground (m); False: RGB only (the paper's).
    """

    num_classes: int = NUM_CLASSES
    width: float = 1.0
    spatial: tuple[int, int, int] = (32, 48, 64)
    spatial_out: int = 96
    stem: int = 16
    stages: tuple[tuple[int, int, int], ...] = ((24, 2, 2), (32, 3, 2), (64, 3, 2), (96, 2, 1),
                                                (128, 3, 2))
    expansion: int = 4
    context: int = 96
    fusion: int = 128
    head: int = 64
    detail: int = 0
    height: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.num_classes, int) or self.num_classes < 2:
            raise InputError(f"BiSeNetSpec.num_classes must be an integer >= 2, got {self.num_classes!r}")
        if not 0.05 <= float(self.width) <= 8.0:
            raise InputError(f"BiSeNetSpec.width must be in [0.05, 8], got {self.width!r}")
        object.__setattr__(self, "spatial", tuple(int(c) for c in self.spatial))
        object.__setattr__(self, "stages", tuple(tuple(int(v) for v in s) for s in self.stages))
        if len(self.spatial) != 3:
            raise InputError(f"the spatial path has three blocks, got channels {self.spatial!r}")
        strides = [s[2] for s in self.stages]
        if any(len(s) != 3 or s[0] < 1 or s[1] < 1 or s[2] not in (1, 2) for s in self.stages):
            raise InputError(f"each backbone stage is (channels >= 1, repeats >= 1, stride 1|2), "
                             f"got {self.stages!r}")
        if 2 * 2 ** sum(s == 2 for s in strides) != STRIDE or strides[-1] != 2:
            raise InputError(f"backbone stages must reach stride {STRIDE} with the last one at stride "
                             f"2, got strides {strides!r}")
        if self.expansion < 1:
            raise InputError(f"BiSeNetSpec.expansion must be >= 1, got {self.expansion!r}")
        if not isinstance(self.detail, int) or isinstance(self.detail, bool) or self.detail < 0:
            raise InputError(f"BiSeNetSpec.detail must be an integer >= 0 (0: no detail head), "
                             f"got {self.detail!r}")
        if not isinstance(self.height, bool):
            raise InputError(f"BiSeNetSpec.height must be true or false, got {self.height!r}")

    @property
    def in_channels(self) -> int:
        """Input channels: 3 (RGB), or 4 with the height channel."""
        return 3 + int(self.height)

    def as_dict(self) -> dict:
        """The spec as plain JSON-able data."""
        d = asdict(self)
        d["spatial"] = list(self.spatial)
        d["stages"] = [list(s) for s in self.stages]
        return d

    @classmethod
    def from_dict(cls, data: dict) -> BiSeNetSpec:
        """Inverse of :meth:`as_dict`; unknown keys raise :class:`InputError`."""
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise InputError(f"unknown BiSeNet architecture keys {sorted(unknown)}; known: {sorted(known)}")
        d = dict(data)
        if "spatial" in d:
            d["spatial"] = tuple(d["spatial"])
        if "stages" in d:
            d["stages"] = tuple(tuple(s) for s in d["stages"])
        return cls(**d)


# --------------------------------------------------------------------------------------------
# Blocks
# --------------------------------------------------------------------------------------------


class ConvBNReLU(nn.Sequential):
    """Conv2d (no bias) -> BatchNorm2d -> ReLU (the ReLU optional), 'same' padding."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, stride: int = 1, groups: int = 1,
                 relu: bool = True) -> None:
        layers: list[nn.Module] = [
            nn.Conv2d(cin, cout, kernel, stride, padding=kernel // 2, groups=groups, bias=False),
            nn.BatchNorm2d(cout),
        ]
        if relu:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class InvertedResidual(nn.Module):
    """MobileNetV2 block: 1 x 1 expansion, 3 x 3 depthwise (stride 1 or 2), linear 1 x 1 projection."""

    def __init__(self, cin: int, cout: int, stride: int, expansion: int) -> None:
        super().__init__()
        hidden = cin * expansion
        layers: list[nn.Module] = []
        if expansion != 1:
            layers.append(ConvBNReLU(cin, hidden, 1))
        layers += [ConvBNReLU(hidden, hidden, 3, stride, groups=hidden),
                   ConvBNReLU(hidden, cout, 1, relu=False)]
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        return x + y if self.residual else y


class Backbone(nn.Module):
    """Light MobileNetV2-like feature extractor; returns the 1/8, 1/16 and 1/32 feature maps."""

    def __init__(self, spec: BiSeNetSpec) -> None:
        super().__init__()
        w = spec.width
        c = _ch(spec.stem, w)
        self.stem = ConvBNReLU(spec.in_channels, c, 3, 2)
        self.stages = nn.ModuleList()
        self.stage_stride: list[int] = []
        stride = 2
        for ch, repeats, s in spec.stages:
            cout = _ch(ch, w)
            blocks = []
            for r in range(repeats):
                blocks.append(InvertedResidual(c, cout, s if r == 0 else 1, spec.expansion))
                c = cout
            stride *= s
            self.stages.append(nn.Sequential(*blocks))
            self.stage_stride.append(stride)
        if 8 not in self.stage_stride or 16 not in self.stage_stride:
            raise InputError(f"backbone stages must pass through strides 8 and 16, got {self.stage_stride}")
        # the last stage at each stride gives that stride's features
        self.out_index = {s: max(i for i, t in enumerate(self.stage_stride) if t == s) for s in (8, 16, 32)}
        self.channels = {s: _ch(spec.stages[i][0], w) for s, i in self.out_index.items()}

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.stem(x)
        feats = {}
        for i, stage in enumerate(self.stages):
            x = stage(x)
            feats[i] = x
        return feats[self.out_index[8]], feats[self.out_index[16]], feats[self.out_index[32]]


class SpatialPath(nn.Module):
    """Three stride-2 ConvBNReLU blocks (to 1/8) and a 1 x 1 projection.

    :meth:`forward` returns the projected 1/8 features and the 1/4 features of the second block.
    """

    def __init__(self, spec: BiSeNetSpec) -> None:
        super().__init__()
        c1, c2, c3 = (_ch(c, spec.width) for c in spec.spatial)
        self.out_channels = _ch(spec.spatial_out, spec.width)
        self.quarter_channels = c2
        self.blocks = nn.Sequential(ConvBNReLU(spec.in_channels, c1, 3, 2), ConvBNReLU(c1, c2, 3, 2),
                                    ConvBNReLU(c2, c3, 3, 2), ConvBNReLU(c3, self.out_channels, 1))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        quarter = self.blocks[1](self.blocks[0](x))
        return self.blocks[3](self.blocks[2](quarter)), quarter


class AttentionRefinementModule(nn.Module):
    """3 x 3 ConvBNReLU, then channel attention from the globally pooled features (sigmoid gate)."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.conv = ConvBNReLU(cin, cout, 3)
        self.attention = nn.Conv2d(cout, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feat = self.conv(x)
        gate = torch.sigmoid(self.attention(F.adaptive_avg_pool2d(feat, 1)))
        return feat * gate


def _resize(x: torch.Tensor, size) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


class ContextPath(nn.Module):
    """Backbone + ARMs on its 1/16 and 1/32 features + global context; returns 1/8 and 1/16 features."""

    def __init__(self, spec: BiSeNetSpec) -> None:
        super().__init__()
        self.backbone = Backbone(spec)
        cc = _ch(spec.context, spec.width)
        self.out_channels = cc
        self.arm16 = AttentionRefinementModule(self.backbone.channels[16], cc)
        self.arm32 = AttentionRefinementModule(self.backbone.channels[32], cc)
        self.global_context = nn.Conv2d(self.backbone.channels[32], cc, 1)
        self.refine32 = ConvBNReLU(cc, cc, 3)
        self.refine16 = ConvBNReLU(cc, cc, 3)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f8, f16, f32 = self.backbone(x)
        gc = F.relu(self.global_context(F.adaptive_avg_pool2d(f32, 1)))
        up32 = self.refine32(_resize(self.arm32(f32) + gc, f16.shape[-2:]))   # 1/16
        up16 = self.refine16(_resize(self.arm16(f16) + up32, f8.shape[-2:]))  # 1/8
        return up16, up32


class FeatureFusionModule(nn.Module):
    """Concatenate spatial and context features, 1 x 1 ConvBNReLU, then a squeeze-excite re-weighting."""

    def __init__(self, cin: int, cout: int, reduction: int = 4) -> None:
        super().__init__()
        self.fuse = ConvBNReLU(cin, cout, 1)
        mid = max(8, cout // reduction)
        self.squeeze = nn.Conv2d(cout, mid, 1)
        self.excite = nn.Conv2d(mid, cout, 1)

    def forward(self, spatial: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        feat = self.fuse(torch.cat([spatial, context], dim=1))
        gate = torch.sigmoid(self.excite(F.relu(self.squeeze(F.adaptive_avg_pool2d(feat, 1)))))
        return feat + feat * gate


class SegmentHead(nn.Module):
    """3 x 3 ConvBNReLU -> 1 x 1 classifier: features -> class logits at the features' resolution."""

    def __init__(self, cin: int, mid: int, num_classes: int) -> None:
        super().__init__()
        self.conv = ConvBNReLU(cin, mid, 3)
        self.classifier = nn.Conv2d(mid, num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.classifier(self.conv(x))


class DetailHead(nn.Module):
    """A 1/4-resolution correction of the 1/8 logits, from low-level features.

    It sees the spatial path's 1/4 features and the main head's hidden 1/8 features
    (each projected by a 1 x 1 ConvBNReLU, the latter up-sampled), through two 3 x 3 ConvBNReLU. Its
    classifier is zero at initialisation (see :meth:`BiSeNet.reset_parameters`).
    """

    def __init__(self, c_quarter: int, c_hidden: int, channels: int, num_classes: int) -> None:
        super().__init__()
        self.low = ConvBNReLU(c_quarter, channels, 1)
        self.high = ConvBNReLU(c_hidden, channels, 1)
        self.refine = nn.Sequential(ConvBNReLU(2 * channels, channels, 3), ConvBNReLU(channels, channels, 3))
        self.classifier = nn.Conv2d(channels, num_classes, 1)

    def forward(self, quarter: torch.Tensor, hidden: torch.Tensor) -> torch.Tensor:
        """(N, Cq, H/4, W/4), (N, Ch, H/8, W/8) -> logit correction (N, C, H/4, W/4)."""
        size = quarter.shape[-2:]
        feat = torch.cat([self.low(quarter), _resize(self.high(hidden), size)], dim=1)
        return self.classifier(self.refine(feat))


# --------------------------------------------------------------------------------------------
# The network
# --------------------------------------------------------------------------------------------


class BiSeNet(nn.Module):
    """BiSeNet with an explicit output mode (see the module docstring).

    Parameters
    ----------
    spec : BiSeNetSpec, optional
        Architecture (default: :class:`BiSeNetSpec` defaults).
    aux_mode : {"train", "eval", "prob"}
        Default output mode of :meth:`forward`.
    seed : int
        Seed of the weight initialisation (an explicit generator; the global RNG is left alone).
    """

    def __init__(self, spec: BiSeNetSpec | None = None, aux_mode: str = "eval", seed: int = 0) -> None:
        super().__init__()
        self.spec = spec if spec is not None else BiSeNetSpec()
        self.aux_mode = _check_mode(aux_mode)
        with torch.random.fork_rng(devices=[]):  # layer constructors draw from the global RNG
            self.spatial_path = SpatialPath(self.spec)
            self.context_path = ContextPath(self.spec)
            fusion = _ch(self.spec.fusion, self.spec.width)
            head = _ch(self.spec.head, self.spec.width)
            cc = self.context_path.out_channels
            self.ffm = FeatureFusionModule(self.spatial_path.out_channels + cc, fusion)
            self.head = SegmentHead(fusion, head, self.spec.num_classes)
            self.aux16 = SegmentHead(cc, head, self.spec.num_classes)
            self.aux32 = SegmentHead(cc, head, self.spec.num_classes)
            self.detail = (DetailHead(self.spatial_path.quarter_channels, head,
                                      _ch(self.spec.detail, self.spec.width), self.spec.num_classes)
                           if self.spec.detail else None)
        self.register_buffer("mean", torch.tensor([0.45, 0.45, 0.45]).view(1, 3, 1, 1) * 255.0)
        self.register_buffer("std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1) * 255.0)
        self.register_buffer("temperature", torch.ones(()))
        self.reset_parameters(seed)

    @property
    def num_classes(self) -> int:
        """Number of output classes C."""
        return self.spec.num_classes

    def reset_parameters(self, seed: int) -> None:
        """Initialise every weight from ``torch.Generator().manual_seed(seed)`` (He normal convs)."""
        gen = torch.Generator().manual_seed(int(seed))
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu", generator=gen)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        for head in (self.head, self.aux16, self.aux32):  # small logits at start: a calm first loss
            nn.init.normal_(head.classifier.weight, 0.0, 0.01, generator=gen)
        if self.detail is not None:  # no correction at start: a grafted head keeps the trained output
            nn.init.zeros_(self.detail.classifier.weight)

    def set_mode(self, aux_mode: str) -> BiSeNet:
        """Set the default output mode; returns ``self``."""
        self.aux_mode = _check_mode(aux_mode)
        return self

    def forward(self, x: torch.Tensor, mode: str | None = None):
        """(N, 3 | 4, H, W) RGB in [0, 255] (and height, m) -> logits / probabilities (N, C, H, W)."""
        mode = self.aux_mode if mode is None else _check_mode(mode)
        c = self.spec.in_channels
        if x.ndim != 4 or x.shape[1] != c:
            what = "RGB and height" if self.spec.height else "RGB"
            raise InputError(f"BiSeNet input must be (N, {c}, H, W) ({what}), got shape {tuple(x.shape)}")
        size = x.shape[-2:]
        x = x.to(self.mean.dtype)
        rgb = (x[:, :3] - self.mean) / self.std
        if self.spec.height:
            h = torch.nan_to_num(x[:, 3:], nan=0.0).clamp(*HEIGHT_RANGE_M) / HEIGHT_SCALE_M
        x = torch.cat([rgb, h], dim=1) if self.spec.height else rgb
        spatial, quarter = self.spatial_path(x)
        cp8, cp16 = self.context_path(x)
        if cp8.shape[-2:] != spatial.shape[-2:]:  # odd sizes round differently in the two paths
            cp8 = _resize(cp8, spatial.shape[-2:])
        hidden = self.head.conv(self.ffm(spatial, cp8))
        logits = _resize(self.head.classifier(hidden), size)
        if self.detail is not None:  # each up-sampled on its own: a zero correction changes nothing
            logits = logits + _resize(self.detail(quarter, hidden), size)
        if mode == "train":
            return logits, _resize(self.aux16(cp8), size), _resize(self.aux32(cp16), size)
        if mode == "prob":
            return torch.softmax(logits / self.temperature, dim=1)
        return logits


def network_input(rgb: np.ndarray, height: np.ndarray | None = None, device=None) -> torch.Tensor:
    """(N, H, W, 3) uint8 images [and (N, H, W) heights, m] -> the (N, 3 | 4, H, W) float input tensor.

    Channels-last memory order (faster convolutions on CPU), on ``device``.
    """
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2).float()
    if height is not None:
        h = torch.from_numpy(np.ascontiguousarray(height, dtype=np.float32))[:, None]
        x = torch.cat([x, h], dim=1)
    return x.to(device).contiguous(memory_format=torch.channels_last)


def _check_mode(mode: str) -> str:
    if mode not in MODES:
        raise InputError(f"aux_mode must be one of {MODES}, got {mode!r}")
    return mode


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def fuse_batchnorm(model: BiSeNet) -> BiSeNet:
    """Fold every BatchNorm into its convolution (in place; inference only): same outputs, less work.

    The model must be in eval mode (the running statistics are what is folded).
    """
    if model.training:
        raise InputError("fold BatchNorm only into a model in eval mode")
    for m in model.modules():
        if isinstance(m, ConvBNReLU) and isinstance(m[1], nn.BatchNorm2d):
            conv, bn = m[0], m[1]
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                              conv.padding, groups=conv.groups, bias=True)
            with torch.no_grad():
                fused.weight.copy_(conv.weight * scale.view(-1, 1, 1, 1))
                fused.bias.copy_(bn.bias - bn.running_mean * scale)
            m[0] = fused
            m[1] = nn.Identity()
    return model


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
