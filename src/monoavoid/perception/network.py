"""The depth CNN of the paper's Table 1 and the normalisation it is trained on.

Input: RGB (B, 3b, 144, 256) scaled to [-1, 1] (b = frames stacked on the channel axis, paper: b = 1).
Output: (B, 1, 9, 16) depth normalised to [-1, 1] over [0, MAX_DEPTH_M] metres (linear: d / 15 - 1).
Table 1's "H/2 x W/2 x 1" output is a typo: every stride-1 layer after H3 keeps H/16 x W/16.
"""

from __future__ import annotations

import torch
from torch import nn

MAX_DEPTH_M = 30.0  # the env clips depth to its camera's max_depth_m, 30 m by default
LEAKY_SLOPE = 0.01


def normalise_depth(depth_m: torch.Tensor, max_depth_m: float = MAX_DEPTH_M) -> torch.Tensor:
    """Metres in [0, max] -> [-1, 1]."""
    return depth_m.clamp(0, max_depth_m) * (2.0 / max_depth_m) - 1.0


def denormalise_depth(value: torch.Tensor, max_depth_m: float = MAX_DEPTH_M) -> torch.Tensor:
    """[-1, 1] -> metres in [0, max] (clamped)."""
    return (value.clamp(-1.0, 1.0) + 1.0) * (max_depth_m / 2.0)


def normalise_images(images_uint8: torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3b) uint8 -> (B, 3b, H, W) float32 in [-1, 1]."""
    return images_uint8.permute(0, 3, 1, 2).float().mul_(2.0 / 255.0).sub_(1.0)


class DepthNet(nn.Module):
    """Table 1: 5x5/5x5/3x3/3x3 stride-2 convs (32/64/128/256), 3x3 stride-1 convs (128, 32), LeakyReLU,
    a linear 3x3 conv to 1 channel at H/16 x W/16."""

    def __init__(self, frames_in: int = 1) -> None:
        super().__init__()
        if frames_in < 1:
            raise ValueError(f"frames_in must be >= 1, got {frames_in}")
        self.frames_in = frames_in
        layers: list[nn.Module] = []
        spec = [(3 * frames_in, 32, 5, 2), (32, 64, 5, 2), (64, 128, 3, 2), (128, 256, 3, 2), (256, 128, 3, 1),
                (128, 32, 3, 1)]
        for c_in, c_out, kernel, stride in spec:
            layers += [nn.Conv2d(c_in, c_out, kernel, stride, padding=kernel // 2), nn.LeakyReLU(LEAKY_SLOPE)]
        layers.append(nn.Conv2d(32, 1, 3, 1, padding=1))
        self.layers = nn.Sequential(*layers)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3b, H, W) in [-1, 1] -> (B, 1, H/16, W/16) normalised depth."""
        return self.layers(images)
