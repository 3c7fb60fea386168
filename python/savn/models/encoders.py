"""Perception of the SoundSpaces AV-Nav agent (`ss_baselines/av_nav/models`), re-written.

- `AudioCNN`: three convolutions (32, 64, 64 channels, padding 0; kernels 5,3,3 and strides
  2,2,1 when the spectrogram's smaller side is < 30, else 8,4,3 / 4,2,1), ReLU after the first
  two only, then Linear -> `out` + ReLU. On the [2, 65, 26] savn spectrogram: 13 x 3 x 64 = 2496
  features before the Linear.
- `VisualCNN`: kernels 8,4,3, strides 4,2,2 on [C, H, W] in [0, 1], same pattern.
Both use Kaiming-normal (ReLU gain) conv weights and zero biases.
"""

from __future__ import annotations

import torch
from torch import nn


def _conv_init(m: nn.Module) -> None:
    for layer in m.modules():
        if isinstance(layer, nn.Conv2d | nn.Linear):
            nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)


def _conv_out(size: int, kernel: int, stride: int) -> int:
    return (size - kernel) // stride + 1


class _CNN(nn.Module):
    def __init__(self, in_ch: int, hw: tuple[int, int], kernels, strides, out: int):
        super().__init__()
        h, w = hw
        for k, s in zip(kernels, strides, strict=True):
            h, w = _conv_out(h, k, s), _conv_out(w, k, s)
        if h < 1 or w < 1:
            raise ValueError(
                f"{type(self).__name__}: input {hw} too small for kernels {kernels} / "
                f"strides {strides}"
            )
        self.flat = 64 * h * w
        self.net = nn.Sequential(
            nn.Conv2d(in_ch, 32, kernels[0], strides[0]),
            nn.ReLU(inplace=True),
            nn.Conv2d(32, 64, kernels[1], strides[1]),
            nn.ReLU(inplace=True),
            nn.Conv2d(64, 64, kernels[2], strides[2]),
            nn.Flatten(),
            nn.Linear(self.flat, out),
            nn.ReLU(inplace=True),
        )
        _conv_init(self)
        self.out_dim = out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class AudioCNN(_CNN):
    """Spectrogram encoder: [B, C, F, T] -> [B, out]."""

    def __init__(self, in_ch: int, hw: tuple[int, int], out: int = 512):
        if min(hw) < 30:
            kernels, strides = (5, 3, 3), (2, 2, 1)
        else:
            kernels, strides = (8, 4, 3), (4, 2, 1)
        super().__init__(in_ch, hw, kernels, strides, out)


class VisualCNN(_CNN):
    """Image encoder: [B, C, H, W] in [0, 1] -> [B, out]."""

    def __init__(self, in_ch: int, hw: tuple[int, int], out: int = 512):
        super().__init__(in_ch, hw, (8, 4, 3), (4, 2, 2), out)
