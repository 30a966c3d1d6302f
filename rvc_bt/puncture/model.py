"""The puncture network: ResNet-18 features per frame → GRU over the window → p(puncture) (paper, venipuncture).

`PunctureNet.forward(window)` takes (B, T, H, W) uint8-range crops (oldest first) and returns the
puncture logit of the newest frame; with `decode=True` it also returns the auxiliary decoder's
reconstruction of every input crop (training only: loss = BCE + λ·MSE, paper eq. 3). Inference skips the
decoder and reuses per-frame features (`frame_features` then `head`): each crop is normalized on its
own (zero mean, unit std) and nothing mixes frames before the GRU, so a frame's features are computed
once and serve every window it appears in — in training (overlapping windows of one chunk) and at
inference (one backbone pass per camera frame).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from rvc_bt.errors import UsageError, short_repr
from rvc_bt.puncture.resnet import ResNet18


@dataclass(frozen=True)
class ModelConfig:
    """Shape of the network and of its input (crop size, window)."""

    crop_px: int = 64
    widths: tuple[int, int, int, int] = (16, 32, 64, 128)
    hidden: int = 64
    window_length: int = 5
    window_stride: int = 4

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in the weights file)."""
        return asdict(self)

    @staticmethod
    def from_dict(data: Any) -> ModelConfig:
        """Inverse of `as_dict`, checking every field (the dict comes from a file).

        Raises:
            UsageError: `data` is not a mapping, lacks or adds a field, or a field has the wrong type or
                range; the message reads `config.FIELD: expected ..., got ...`.
        """
        if not isinstance(data, dict):
            raise UsageError(f"config: expected a mapping of {', '.join(_FIELDS)}, got {short_repr(data)}")
        unknown = sorted(str(k) for k in data if k not in _FIELDS)
        if unknown:
            raise UsageError(f"config: unknown field(s) {', '.join(map(repr, unknown))} "
                             f"(expected {', '.join(_FIELDS)})")
        for name in _FIELDS:
            if name not in data:
                raise UsageError(f"config.{name}: missing (expected {_EXPECTED[name]})")
        for name in ("crop_px", "hidden", "window_length", "window_stride"):
            if not _positive_int(data[name]):
                raise UsageError(f"config.{name}: expected {_EXPECTED[name]}, got {short_repr(data[name])}")
        if data["crop_px"] % 32:
            raise UsageError(f"config.crop_px: expected {_EXPECTED['crop_px']}, got {data['crop_px']}")
        widths = data["widths"]
        if not (isinstance(widths, list | tuple) and len(widths) == 4 and all(map(_positive_int, widths))):
            raise UsageError(f"config.widths: expected {_EXPECTED['widths']}, got {short_repr(widths)}")
        return ModelConfig(crop_px=data["crop_px"], widths=tuple(widths), hidden=data["hidden"],
                           window_length=data["window_length"], window_stride=data["window_stride"])


_FIELDS = tuple(ModelConfig.__dataclass_fields__)
_EXPECTED = {
    "crop_px": "a positive integer multiple of 32 (pixels)",
    "widths": "4 positive integers (channels per ResNet stage)",
    "hidden": "a positive integer (GRU units)",
    "window_length": "a positive integer (frames per window)",
    "window_stride": "a positive integer (camera frames between window frames)",
}


def _positive_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def normalize_crops(crops: torch.Tensor) -> torch.Tensor:
    """(..., H, W) grey levels → zero mean, unit std per crop (std floored at 2 grey levels)."""
    x = crops.float()
    mean = x.mean(dim=(-2, -1), keepdim=True)
    std = x.std(dim=(-2, -1), keepdim=True).clamp_min(2.0)
    return (x - mean) / std


class Decoder(nn.Module):
    """Auxiliary decoder: last-stage feature map → reconstruction of the (normalized) input crop."""

    def __init__(self, in_channels: int, crop_px: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels, size = in_channels, max(crop_px // 32, 1)
        while size < crop_px:
            out = max(channels // 2, 8)
            layers += [nn.ConvTranspose2d(channels, out, 4, stride=2, padding=1), nn.BatchNorm2d(out),
                       nn.ReLU(inplace=True)]
            channels, size = out, size * 2
        layers.append(nn.Conv2d(channels, 1, 3, padding=1))
        self.net = nn.Sequential(*layers)
        self.crop_px = crop_px

    def forward(self, feature_map: torch.Tensor) -> torch.Tensor:
        return self.net(feature_map)


class PunctureNet(nn.Module):
    """Recurrent CNN: ResNet-18 per frame, a GRU over the window, a linear head; decoder for training."""

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or ModelConfig()
        if config.crop_px % 32:
            raise UsageError(f"PunctureNet: crop_px must be a multiple of 32, got {config.crop_px}")
        self.backbone = ResNet18(in_channels=1, widths=config.widths)
        self.gru = nn.GRU(self.backbone.out_channels, config.hidden, batch_first=True)
        self.classifier = nn.Linear(config.hidden, 1)
        self.decoder = Decoder(self.backbone.out_channels, config.crop_px)

    def _check(self, window: torch.Tensor) -> None:
        c = self.config
        if window.dim() != 4 or window.shape[2] != c.crop_px or window.shape[3] != c.crop_px:
            raise UsageError(f"PunctureNet: expected a (B, T, {c.crop_px}, {c.crop_px}) window, "
                             f"got {tuple(window.shape)}")

    def encode(self, normalized: torch.Tensor) -> torch.Tensor:
        """(N, H, W) normalized crops → (N, C, h, w) backbone feature maps."""
        return self.backbone(normalized.unsqueeze(1))

    def frame_features(self, crops: torch.Tensor) -> torch.Tensor:
        """(N, H, W) raw crops → (N, C) pooled features (the per-frame part, cacheable)."""
        return ResNet18.pool(self.encode(normalize_crops(crops)))

    def head(self, features: torch.Tensor) -> torch.Tensor:
        """(B, T, C) pooled per-frame features, oldest first → (B,) logit of the newest frame."""
        out, _ = self.gru(features)
        return self.classifier(out[:, -1]).squeeze(-1)

    def forward(self, window: torch.Tensor, decode: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, T, H, W) crops → (logits (B,), reconstruction (B, T, H, W) or None)."""
        self._check(window)
        b, t, h, w = window.shape
        x = normalize_crops(window)
        maps = self.encode(x.reshape(b * t, h, w))
        logits = self.head(ResNet18.pool(maps).reshape(b, t, -1))
        recon = self.decoder(maps).reshape(b, t, h, w) if decode else None
        return logits, recon
