"""GNAC, the PyTorch twin of the Rust graph: exactly the network of docs/model.md.

Every convolution is a `ConvUnit` (conv without bias + batch norm + activation) whose module path
is the tensor path of docs/model.md (`backbone.blocks.3.depthwise`, `aspp.branches.0`,
`heads.angle.1`, ...); the heads' last layers (`heads.{h}.out`) are plain convs with bias. The
exporter (`gnac.export`) folds each unit's batch norm into `{path}.weight` / `{path}.bias`.

`Gnac.forward(x)` takes the normalised input [N, 3, H, W] (H, W multiples of 16) and returns
`(confidence_logits [N,2,H,W], angle_logits [N,k,H,W], width [N,1,H,W])`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import BackboneConfig, GnacConfig

__all__ = ["GnacConfig", "BackboneConfig", "ConvUnit", "Gnac", "build_backbone"]

ACTIVATIONS = ("relu", "relu6", "linear")


class ConvUnit(nn.Module):
    """conv (no bias) + batch norm + activation; `y = act(bn(conv(x)) + residual)`.

    Padding is `dilation * (kernel // 2)`, i.e. "padding = dilation" for 3x3 convs."""

    def __init__(self, cin: int, cout: int, kernel: int = 1, stride: int = 1,
                 dilation: int = 1, groups: int = 1, act: str = "relu") -> None:
        super().__init__()
        if act not in ACTIVATIONS:
            raise ValueError(f"unknown activation {act!r}")
        self.conv = nn.Conv2d(cin, cout, kernel, stride=stride, padding=dilation * (kernel // 2),
                              dilation=dilation, groups=groups, bias=False)
        self.bn = nn.BatchNorm2d(cout)
        self.act = act

    def forward(self, x: torch.Tensor, residual: torch.Tensor | None = None) -> torch.Tensor:
        y = self.bn(self.conv(x))
        if residual is not None:
            y = y + residual
        if self.act == "relu":
            return F.relu(y)
        if self.act == "relu6":
            return F.relu6(y)
        return y

    def extra_repr(self) -> str:
        return f"act={self.act}"


class DilationSchedule:
    """The output-stride rule of docs/model.md (torchvision's `replace_stride_with_dilation`).

    `step(s)` is called once per strided layer in network order and returns the layer's
    (stride, dilation): a stride 2 that would take the features past `output_stride` becomes
    stride 1 and keeps the current dilation; every later layer gets the dilation doubled."""

    def __init__(self, output_stride: int) -> None:
        self.output_stride = output_stride
        self.stride = 1
        self.dilation = 1

    def step(self, stride: int) -> tuple[int, int]:
        dilation = self.dilation
        if stride > 1 and self.stride * stride > self.output_stride:
            self.dilation *= stride
            return 1, dilation
        self.stride *= stride
        return stride, dilation


# --------------------------------------------------------------------------- backbones
class InvertedResidual(nn.Module):
    """MobileNetV2 block: `expand` (1x1, absent for t = 1), `depthwise` (3x3), `project` (1x1, linear)."""

    def __init__(self, cin: int, cout: int, stride: int, dilation: int, t: int) -> None:
        super().__init__()
        hidden = cin * t
        self.expand = ConvUnit(cin, hidden, 1, act="relu6") if t != 1 else None
        self.depthwise = ConvUnit(hidden, hidden, 3, stride=stride, dilation=dilation,
                                  groups=hidden, act="relu6")
        self.project = ConvUnit(hidden, cout, 1, act="linear")
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.expand(x) if self.expand is not None else x
        y = self.depthwise(y)
        return self.project(y, residual=x if self.residual else None)


class MobileNetV2Backbone(nn.Module):
    """torchvision MobileNetV2 (width 1.0) `features[0..=17]`: `stem` + `blocks.0..16`."""

    SETTINGS = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2),
                (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1))
    LOW_LEVEL_BLOCK = 2

    def __init__(self, output_stride: int) -> None:
        super().__init__()
        sched = DilationSchedule(output_stride)
        stride, _ = sched.step(2)
        self.stem = ConvUnit(3, 32, 3, stride=stride, act="relu6")
        blocks, cin = [], 32
        for t, c, n, s in self.SETTINGS:
            for i in range(n):
                stride, dilation = sched.step(s if i == 0 else 1)
                blocks.append(InvertedResidual(cin, c, stride, dilation, t))
                cin = c
        self.blocks = nn.ModuleList(blocks)
        self.low_channels, self.high_channels = 24, 320

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.stem(x)
        low = None
        for i, block in enumerate(self.blocks):
            x = block(x)
            if i == self.LOW_LEVEL_BLOCK:
                low = x
        return low, x


class Bottleneck(nn.Module):
    """ResNet v1.5 bottleneck: `conv1` 1x1, `conv2` 3x3 (strided), `conv3` 1x1 + residual, `downsample`."""

    EXPANSION = 4

    def __init__(self, cin: int, planes: int, stride: int, dilation: int, downsample: bool) -> None:
        super().__init__()
        cout = planes * self.EXPANSION
        self.conv1 = ConvUnit(cin, planes, 1)
        self.conv2 = ConvUnit(planes, planes, 3, stride=stride, dilation=dilation)
        self.conv3 = ConvUnit(planes, cout, 1)
        self.downsample = ConvUnit(cin, cout, 1, stride=stride, act="linear") if downsample else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = self.downsample(x) if self.downsample is not None else x
        return self.conv3(self.conv2(self.conv1(x)), residual=identity)


class ResNetBackbone(nn.Module):
    """Bottleneck ResNet: `stem` 7x7 + max pool, `layer1..4` (`layers` blocks each)."""

    def __init__(self, layers: tuple[int, ...], output_stride: int) -> None:
        super().__init__()
        sched = DilationSchedule(output_stride)
        stride, _ = sched.step(2)
        self.stem = ConvUnit(3, 64, 7, stride=stride)
        sched.step(2)  # the max pool (never dilated for output_stride >= 8)
        self.pool = nn.MaxPool2d(3, stride=2, padding=1)
        cin = 64
        for li, n in enumerate(layers):
            planes = 64 * 2 ** li
            blocks = []
            for b in range(n):
                stride, dilation = sched.step((1 if li == 0 else 2) if b == 0 else 1)
                blocks.append(Bottleneck(cin, planes, stride, dilation, downsample=b == 0))
                cin = planes * Bottleneck.EXPANSION
            self.add_module(f"layer{li + 1}", nn.Sequential(*blocks))
        self.low_channels, self.high_channels = 256, cin

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.pool(self.stem(x))
        low = self.layer1(x)
        return low, self.layer4(self.layer3(self.layer2(low)))


class PlainBackbone(nn.Module):
    """A small plain CNN: `group{g}.0` (3x3, stride 2) and `group{g}.1` (3x3), g = 1..4."""

    def __init__(self, channels: tuple[int, ...], output_stride: int) -> None:
        super().__init__()
        sched = DilationSchedule(output_stride)
        cin = 3
        for g, c in enumerate(channels, start=1):
            s0, d0 = sched.step(2)
            s1, d1 = sched.step(1)
            self.add_module(f"group{g}", nn.Sequential(
                ConvUnit(cin, c, 3, stride=s0, dilation=d0), ConvUnit(c, c, 3, stride=s1, dilation=d1)))
            cin = c
        self.low_channels, self.high_channels = channels[1], channels[3]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        low = self.group2(self.group1(x))
        return low, self.group4(self.group3(low))


def build_backbone(cfg: BackboneConfig, output_stride: int) -> nn.Module:
    """The backbone of `cfg`; it has `low_channels`, `high_channels` and returns (low, high)."""
    if cfg.kind == "mobilenet_v2":
        return MobileNetV2Backbone(output_stride)
    if cfg.kind == "resnet":
        return ResNetBackbone(cfg.layers, output_stride)
    return PlainBackbone(cfg.channels, output_stride)


# --------------------------------------------------------------------------- ASPP, decoder, heads
def upsample(x: torch.Tensor, size: tuple[int, int], align_corners: bool) -> torch.Tensor:
    """Bilinear resize to `size`, as every upsampling of the network."""
    return F.interpolate(x, size=size, mode="bilinear", align_corners=align_corners)


class Aspp(nn.Module):
    """`branches.0` (1x1), `branches.i` (3x3, dilation rates[i]), `pool` (GAP + 1x1), `project`.

    With `rates = []` only `project` (1x1) remains. Dropout after `project` in training only."""

    def __init__(self, cin: int, channels: int, rates: tuple[int, ...], dropout: float = 0.1) -> None:
        super().__init__()
        if rates:
            self.branches = nn.ModuleList(
                [ConvUnit(cin, channels, 1)] + [ConvUnit(cin, channels, 3, dilation=r) for r in rates[1:]])
            self.pool = ConvUnit(cin, channels, 1)
            self.project = ConvUnit((len(rates) + 1) * channels, channels, 1)
        else:
            self.branches = None
            self.pool = None
            self.project = ConvUnit(cin, channels, 1)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.branches is not None:
            pooled = self.pool(x.mean(dim=(2, 3), keepdim=True)).expand(-1, -1, x.shape[2], x.shape[3])
            x = torch.cat([b(x) for b in self.branches] + [pooled], dim=1)
        return self.dropout(self.project(x))


class Decoder(nn.Module):
    """`low_level` (1x1); returns `[upsample(aspp), low_level(low)]` at the low-level size."""

    def __init__(self, c_low: int, channels: int, align_corners: bool) -> None:
        super().__init__()
        self.low_level = ConvUnit(c_low, channels, 1)
        self.align_corners = align_corners

    def forward(self, high: torch.Tensor, low: torch.Tensor) -> torch.Tensor:
        low = self.low_level(low)
        high = upsample(high, low.shape[-2:], self.align_corners)
        return torch.cat([high, low], dim=1)


class Head(nn.Module):
    """`{j}` (3x3 ConvUnits over `widths`), then `out` (1x1 conv with bias, linear)."""

    def __init__(self, cin: int, widths: tuple[int, ...], cout: int) -> None:
        super().__init__()
        for j, w in enumerate(widths):
            self.add_module(str(j), ConvUnit(cin, w, 3))
            cin = w
        self.n_units = len(widths)
        self.out = nn.Conv2d(cin, cout, 1, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for j in range(self.n_units):
            x = getattr(self, str(j))(x)
        return self.out(x)


class Gnac(nn.Module):
    """GNAC: backbone -> ASPP -> decoder -> heads `confidence`, `angle`, `width`."""

    HEADS = ("confidence", "angle", "width")

    def __init__(self, cfg: GnacConfig, aspp_dropout: float = 0.1) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = build_backbone(cfg.backbone, cfg.output_stride)
        self.aspp = Aspp(self.backbone.high_channels, cfg.aspp_channels, cfg.aspp_rates, aspp_dropout)
        self.decoder = Decoder(self.backbone.low_channels, cfg.low_level_channels, cfg.align_corners)
        cin = cfg.aspp_channels + cfg.low_level_channels
        outs = {"confidence": 2, "angle": cfg.angle_bins, "width": 1}
        self.heads = nn.ModuleDict({h: Head(cin, cfg.head_channels, outs[h]) for h in self.HEADS})

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        size = (x.shape[2], x.shape[3])
        low, high = self.backbone(x)
        feats = self.decoder(self.aspp(high), low)
        return tuple(upsample(self.heads[h](feats), size, self.cfg.align_corners) for h in self.HEADS)

    def units(self) -> dict[str, nn.Module]:
        """Every exported layer by tensor path: the `ConvUnit`s and the heads' `out` convs."""
        found: dict[str, nn.Module] = {}
        for name, mod in self.named_modules():
            if isinstance(mod, ConvUnit):
                found[name] = mod
            elif isinstance(mod, nn.Conv2d) and not name.endswith(".conv"):
                if not name.endswith(".out"):
                    raise AssertionError(f"conv {name} is neither a unit nor a head output")
                found[name] = mod
        return found
