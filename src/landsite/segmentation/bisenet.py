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

from dataclasses import asdict, dataclass

import numpy as np

from landsite.errors import InputError, require
from landsite.labels import NUM_CLASSES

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
