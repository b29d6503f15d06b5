"""Observation encoders: each agent's own camera image, its low-dimensional `state` view, its proprioception.

- `ResNet18GroupNorm`: ResNet-18 (He et al. 2016) with GroupNorm(C/16 groups) in place of BatchNorm,
  no pretrained weights, no pooling or fc head. A 128 x 128 image gives a 4 x 4 map of 512 channels,
  i.e. 16 tokens (11,176,512 parameters).
- `StateTokenizer`: a small MLP that turns the `state` vector into a configurable number of tokens.
- `ProprioTokenizer`: one linear token for the proprioception vector.
- `random_resized_crop`: the training-time image augmentation (area 0.8-1.0, resized back).
"""

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

RESNET18_CHANNELS = (64, 128, 256, 512)
RESNET_STRIDE = 32  # a H x W image becomes an (H/32) x (W/32) feature map


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with C/16 groups (16 channels per group), the BatchNorm replacement."""
    return nn.GroupNorm(channels // 16, channels)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (1x1 projection when the shape changes)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.norm1 = group_norm(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.norm2 = group_norm(out_channels)
        self.shortcut = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False), group_norm(out_channels)
            )

    def forward(self, x: Tensor) -> Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return F.relu(y + self.shortcut(x))


class ResNet18GroupNorm(nn.Module):
    """ResNet-18 trunk (stem, 4 stages of 2 basic blocks) -> tokens of shape (B, (H/32)(W/32), 8 width).

    width 64 is the standard ResNet-18 (stage channels 64-128-256-512); the smoke scale uses a
    narrower copy (width 16) so that CI exercises the image path in seconds.
    """

    def __init__(self, width: int = 64) -> None:
        super().__init__()
        widths = [width * c // RESNET18_CHANNELS[0] for c in RESNET18_CHANNELS]
        self.out_channels = widths[-1]
        self.stem = nn.Sequential(
            nn.Conv2d(3, width, 7, 2, 3, bias=False), group_norm(width), nn.ReLU(), nn.MaxPool2d(3, 2, 1)
        )
        stages = []
        in_channels = width
        for index, channels in enumerate(widths):
            stride = 1 if index == 0 else 2
            stages.append(
                nn.Sequential(BasicBlock(in_channels, channels, stride), BasicBlock(channels, channels, 1))
            )
            in_channels = channels
        self.stages = nn.Sequential(*stages)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: Tensor) -> Tensor:
        """images: (B, 3, H, W) float in [-1, 1] -> (B, H/32 * W/32, 512)."""
        features = self.stages(self.stem(images))
        return features.flatten(2).transpose(1, 2)


def image_tokens(image_size: int) -> int:
    """Number of tokens the ResNet makes from a square image: (size / 32)^2."""
    return math.ceil(image_size / RESNET_STRIDE) ** 2


def images_to_float(rgb: Tensor) -> Tensor:
    """uint8 (B, H, W, 3) -> float (B, 3, H, W) in [-1, 1]."""
    return rgb.permute(0, 3, 1, 2).float().div(127.5).sub(1.0)


def random_resized_crop(
    images: Tensor,
    generator: torch.Generator | None = None,
    scale: tuple[float, float] = (0.8, 1.0),
    ratio: tuple[float, float] = (3 / 4, 4 / 3),
) -> Tensor:
    """Crop a random box of area fraction ~U(scale) and aspect ~logU(ratio) per image; resize back.

    images: (B, C, H, W) float. The crop is one affine resampling (bilinear) per image.
    """
    batch = images.shape[0]
    area = torch.empty(batch).uniform_(*scale, generator=generator)
    log_ratio = torch.empty(batch).uniform_(math.log(ratio[0]), math.log(ratio[1]), generator=generator)
    aspect = log_ratio.exp()
    width = (area * aspect).sqrt().clamp(max=1.0)  # fractions of the full width / height
    height = (area / aspect).sqrt().clamp(max=1.0)
    centre_x = (torch.rand(batch, generator=generator) * 2 - 1) * (1 - width)
    centre_y = (torch.rand(batch, generator=generator) * 2 - 1) * (1 - height)
    theta = torch.zeros(batch, 2, 3)
    theta[:, 0, 0], theta[:, 0, 2] = width, centre_x
    theta[:, 1, 1], theta[:, 1, 2] = height, centre_y
    theta = theta.to(device=images.device, dtype=images.dtype)
    grid = F.affine_grid(theta, list(images.shape), align_corners=False)
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="border", align_corners=False)


class StateTokenizer(nn.Module):
    """state (B, S) -> (B, n_tokens, d): Linear(S, d) -> GELU -> Linear(d, n_tokens * d)."""

    def __init__(self, state_dim: int, d_model: int, n_tokens: int):
        super().__init__()
        self.n_tokens, self.d_model = n_tokens, d_model
        self.mlp = nn.Sequential(
            nn.Linear(state_dim, d_model), nn.GELU(), nn.Linear(d_model, n_tokens * d_model)
        )

    def forward(self, state: Tensor) -> Tensor:
        return self.mlp(state).reshape(state.shape[0], self.n_tokens, self.d_model)


class GroupedStateTokenizer(nn.Module):
    """state (B, S) -> (B, n_tokens, d): one StateTokenizer per object group, on that group's entries of
    `state` (`groups`: index tuples) followed by the last `shared` entries (proprio, when the state
    tokeniser reads it), n_tokens / len(groups) tokens each, in group order. An object group that is
    all zeros (absent) gives a token that depends on `shared` only."""

    def __init__(
        self, state_dim: int, groups: tuple[tuple[int, ...], ...], shared: int, d_model: int, n_tokens: int
    ):
        super().__init__()
        if not groups:  # ModelConfig checks that n_tokens divides over them
            raise ValueError(
                "model.state_tokenizer = objects needs model.state_groups (filled at pretraining)"
            )
        shared_index = list(range(state_dim, state_dim + shared))
        for i, group in enumerate(groups):
            self.register_buffer(f"index{i}", torch.tensor([*group, *shared_index]), persistent=False)
        self.groups = nn.ModuleList(
            StateTokenizer(len(group) + shared, d_model, n_tokens // len(groups)) for group in groups
        )

    def forward(self, state: Tensor) -> Tensor:
        parts = [mlp(state[:, getattr(self, f"index{i}")]) for i, mlp in enumerate(self.groups)]
        return torch.cat(parts, dim=1)


class ProprioTokenizer(nn.Module):
    """proprio (B, P) -> one token (B, 1, d): Linear(P, d)."""

    def __init__(self, proprio_dim: int, d_model: int):
        super().__init__()
        self.proj = nn.Linear(proprio_dim, d_model)

    def forward(self, proprio: Tensor) -> Tensor:
        return self.proj(proprio).unsqueeze(1)
