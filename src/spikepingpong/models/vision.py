"""The image encoder of the "with vision" baselines, written here (torchvision is not a dependency) and
trained from scratch with its policy: no pretrained backbone exists for us to use, which the tables say.

Four strided 3x3 convolutions (GroupNorm, ReLU) take the 160 x 120 colour image at the decision frame to
a 64-channel map at 1/16 of its size (10 x 8 for the default): ACT reads the map's cells as tokens, as it
reads its ResNet's; Diffusion Policy reduces it with a spatial softmax to expected keypoint coordinates,
as Chi et al. (2023) do after their ResNet.
"""

from __future__ import annotations

import torch
from torch import nn

CHANNELS = (16, 32, 64, 64)


class ImageEncoder(nn.Module):
    """(B, 3, H, W) normalised image -> (B, C, H/16, W/16) feature map."""

    def __init__(self) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c in CHANNELS:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(8, c), nn.ReLU()]
            c_in = c
        self.net = nn.Sequential(*layers)
        self.channels = c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class SpatialSoftmax(nn.Module):
    """(B, C, h, w) -> (B, 2 C): each channel's softmax-weighted mean x and y in [-1, 1] (Levine et al. 2016)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        att = torch.softmax(x.reshape(b, c, h * w), dim=-1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1).to(x)  # (h w, 2)
        return (att @ grid).reshape(b, 2 * c)


def image_size_after(size: tuple[int, int]) -> tuple[int, int]:
    """(w, h) of the feature map for an image of size (w, h) px."""
    w, h = size
    for _ in CHANNELS:
        w, h = (w + 1) // 2, (h + 1) // 2
    return w, h
