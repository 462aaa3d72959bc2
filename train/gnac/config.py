"""The model configuration (`GnacConfig`), serialised exactly as docs/model.md specifies.

The JSON produced by `GnacConfig.to_json()` is stored in the safetensors metadata under
`trigrasp.config`; the Rust struct `model::ModelConfig` reads the same JSON. Parsing is strict:
unknown or missing keys are errors, so a drift between the two sides fails loudly.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

BACKBONE_KINDS = ("mobilenet_v2", "resnet", "plain")


@dataclass(frozen=True)
class BackboneConfig:
    """`{"kind": "mobilenet_v2"}`, `{"kind": "resnet", "layers": [..4]}` or
    `{"kind": "plain", "channels": [..4]}`."""

    kind: str = "mobilenet_v2"
    layers: tuple[int, ...] | None = None
    channels: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        if self.kind not in BACKBONE_KINDS:
            raise ValueError(f"backbone.kind must be one of {BACKBONE_KINDS}, got {self.kind!r}")
        if self.kind == "resnet":
            if self.layers is None or len(self.layers) != 4 or min(self.layers) < 1:
                raise ValueError(f"resnet backbone needs 4 positive layer counts, got {self.layers}")
            object.__setattr__(self, "layers", tuple(int(n) for n in self.layers))
        elif self.layers is not None:
            raise ValueError(f"backbone {self.kind} takes no 'layers'")
        if self.kind == "plain":
            if self.channels is None or len(self.channels) != 4 or min(self.channels) < 1:
                raise ValueError(f"plain backbone needs 4 positive channel counts, got {self.channels}")
            object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))
        elif self.channels is not None:
            raise ValueError(f"backbone {self.kind} takes no 'channels'")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind}
        if self.layers is not None:
            d["layers"] = list(self.layers)
        if self.channels is not None:
            d["channels"] = list(self.channels)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "BackboneConfig":
        allowed = {"kind", "layers", "channels"}
        extra = set(d) - allowed
        if extra:
            raise ValueError(f"unknown backbone keys {sorted(extra)}")
        return cls(kind=d["kind"], layers=d.get("layers"), channels=d.get("channels"))


def _floats(values, n: int, name: str) -> tuple[float, ...]:
    values = tuple(float(v) for v in values)
    if len(values) != n:
        raise ValueError(f"{name} needs {n} values, got {len(values)}")
    return values


@dataclass(frozen=True)
class GnacConfig:
    """Every knob of the network that the Rust graph builder needs (docs/model.md)."""

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    output_stride: int = 16
    aspp_rates: tuple[int, ...] = (1, 2, 4, 6)
    aspp_channels: int = 256
    low_level_channels: int = 48
    head_channels: tuple[int, ...] = (64, 32)
    angle_bins: int = 36
    input_size: int = 224
    mean: tuple[float, ...] = (0.485, 0.456, 0.406)
    std: tuple[float, ...] = (0.229, 0.224, 0.225)
    width_scale: float = 150.0
    base: float = 40.0
    align_corners: bool = False

    # JSON key order of docs/model.md.
    KEYS = (
        "backbone", "output_stride", "aspp_rates", "aspp_channels", "low_level_channels",
        "head_channels", "angle_bins", "input_size", "mean", "std", "width_scale", "base",
        "align_corners",
    )

    def __post_init__(self) -> None:
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass)
        if isinstance(self.backbone, dict):
            set_("backbone", BackboneConfig.from_dict(self.backbone))
        set_("aspp_rates", tuple(int(r) for r in self.aspp_rates))
        set_("head_channels", tuple(int(c) for c in self.head_channels))
        set_("mean", _floats(self.mean, 3, "mean"))
        set_("std", _floats(self.std, 3, "std"))
        set_("width_scale", float(self.width_scale))
        set_("base", float(self.base))
        if self.output_stride not in (8, 16):
            raise ValueError(f"output_stride must be 8 or 16, got {self.output_stride}")
        if self.aspp_rates and (self.aspp_rates[0] != 1 or min(self.aspp_rates) < 1):
            raise ValueError(f"aspp_rates must be [] or start with 1 (all >= 1): {self.aspp_rates}")
        if not self.head_channels or min(self.head_channels) < 1:
            raise ValueError("head_channels needs at least one positive width")
        for name in ("aspp_channels", "low_level_channels", "angle_bins"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be positive")
        if self.input_size < 16 or self.input_size % 16:
            raise ValueError(f"input_size must be a positive multiple of 16, got {self.input_size}")
        if min(self.std) <= 0 or self.width_scale <= 0 or self.base <= 0:
            raise ValueError("std, width_scale and base must be positive")
        if not isinstance(self.align_corners, bool):
            raise ValueError("align_corners must be a bool")

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.KEYS}
        d["backbone"] = self.backbone.to_dict()
        for k in ("aspp_rates", "head_channels", "mean", "std"):
            d[k] = list(d[k])
        return d

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "GnacConfig":
        missing = set(cls.KEYS) - set(d)
        extra = set(d) - set(cls.KEYS)
        if missing or extra:
            raise ValueError(f"config keys: missing {sorted(missing)}, unknown {sorted(extra)}")
        return cls(**{k: d[k] for k in cls.KEYS})

    @classmethod
    def from_json(cls, text: str) -> "GnacConfig":
        return cls.from_dict(json.loads(text))

    def replace(self, **changes: Any) -> "GnacConfig":
        """A copy with some fields changed (validated again)."""
        d = self.to_dict()
        d.update(changes)
        if isinstance(d["backbone"], BackboneConfig):
            d["backbone"] = d["backbone"].to_dict()
        return GnacConfig.from_dict(d)
