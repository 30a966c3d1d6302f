"""ResNet-18 (He et al. 2016) written in plain torch: no torchvision, no downloaded weights.

The 18-layer topology exactly — a 7×7/2 stem, 3×3/2 max-pool, four stages of two BasicBlocks each
(stride 2 at stages 2–4 with 1×1 projection shortcuts), global average pool — with the channel widths as
a parameter. `widths=(64, 128, 256, 512)` is the original; the shipped puncture model uses a reduced
width (see MODEL_CARD.md) so that a window fits the 15 ms CPU budget.
"""

from __future__ import annotations

import torch
from torch import nn

from rvc_bt.errors import UsageError

ORIGINAL_WIDTHS = (64, 128, 256, 512)


class BasicBlock(nn.Module):
    """Two 3×3 conv-BN layers with an identity (or 1×1 projection) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                                          nn.BatchNorm2d(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return torch.relu(out + self.shortcut(x))


class ResNet18(nn.Module):
    """ResNet-18 feature extractor: `forward` returns the last stage's map; `pool` gives the feature vector."""

    def __init__(self, in_channels: int = 1, widths: tuple[int, int, int, int] = ORIGINAL_WIDTHS) -> None:
        super().__init__()
        if len(widths) != 4 or min(widths) < 1:
            raise UsageError(f"ResNet18: widths must be four positive channel counts, got {widths}")
        self.widths = tuple(int(w) for w in widths)
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, widths[0], 7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(widths[0]), nn.ReLU(inplace=True), nn.MaxPool2d(3, stride=2, padding=1))
        stages = []
        previous = widths[0]
        for i, width in enumerate(widths):
            stride = 1 if i == 0 else 2
            stages.append(nn.Sequential(BasicBlock(previous, width, stride), BasicBlock(width, width, 1)))
            previous = width
        self.stages = nn.Sequential(*stages)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    @property
    def out_channels(self) -> int:
        """Channels of the last stage (= length of the pooled feature vector)."""
        return self.widths[-1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) → (N, widths[-1], H/32, W/32) feature map."""
        return self.stages(self.stem(x))

    @staticmethod
    def pool(feature_map: torch.Tensor) -> torch.Tensor:
        """Global average pool: (N, C, h, w) → (N, C)."""
        return feature_map.mean(dim=(2, 3))

    def conv_layer_count(self) -> int:
        """Weighted layers on the main path (convs excluding shortcuts), 17 + the classifier = 18."""
        main = [m for name, m in self.named_modules() if isinstance(m, nn.Conv2d) and "shortcut" not in name]
        return len(main)
