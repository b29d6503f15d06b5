"""Head sizes of the ablation (paper Sec. VI-D, Table 3) and the parameter-matched from-scratch DiT.

Head sizes. At the paper configuration every size is one side CNN (channels 32-64-96-128, 185,824
parameters), projections of the last base encoder block's tokens, 4 attention heads and a
feed-forward width of about 4 d; the sizes differ in the decoder's width d and depth:

    size  d    depth  ff    trainable (ours / paper)     total = base 17,446,215 + trainable (ours / paper)
    XS    36   6      146     436,655 / 0.435M  +0.38 %   17,882,870 / 17.881M  +0.01 %
    S     64   13     255   1,631,130 / 1.630M  +0.07 %   19,077,345 / 19.077M  +0.00 %
    M     96   13     384   3,366,983 / 3.369M  -0.06 %   20,813,198 / 20.815M  -0.01 %
    L     128  17     512   7,424,615 / 7.400M  +0.33 %   24,870,830 / 24.846M  +0.10 %

L is the head of the main experiments (d_model 128, 4 heads, feed-forward 512, as the authors'
release). ff is 4 d except XS (4 d + 2) and S (4 d - 1): the FS counts move in steps of ~3,100
parameters (one feed-forward unit in each of 6 blocks), so a total can only be matched within
0.0013 % when it falls near one of them; these two nudges (a few hundred parameters) make all four
totals matchable.

Smaller scales keep the family and the paper's trainable fractions (trainable / total: XS 2.4 %,
S 8.5 %, M 16.2 %, L 29.8 %): d is multiplied by base d_model / 256 (rounded to a multiple of the head
count), the CNN channels by base resnet_width / 64, ff = 4 d, and the depth is the one (from 1 up to
the paper's depth scaled by base depth / 3) whose trainable fraction of base + head comes closest to
the paper's. So at `default` (base d 128, depth 2, no image, 1.36M parameters) the sizes are
d 16/32/48/64 with depth 3/4/4/5, 31k / 130k / 276k / 581k trainable (2.2 / 8.7 / 16.9 / 29.9 %;
`alter params --scale default`): a head of the paper's share of the model, not one that outweighs its
base (scaling the paper's depth by the base's, as before, gave depth 4/9/9/11 and an L head of 1.20M,
larger than the base, whose adaptation step cost 2.4x a full fine-tuning step).

From-scratch (FS) matching: a fresh DiT whose d_model and ff_dim only are widened so that its
parameter count equals base + head (paper: within 0.0013 %). For each width d >= the base's
(a multiple of the head count, up to twice the base's) the count is affine in ff_dim, so the best
ff_dim >= the base's follows from two counts. Shapes whose ff/d is more than a factor 2 from the
base's are left out; of the rest, those within the tolerance compete on ff/d closest to the base's
(then the smaller error, then the smaller d), and if none is within it the smallest error wins
(at the small scales, where one feed-forward unit is already ~0.05 % of the model). Counts are
exact: modules are built on the meta device (no memory, a few ms each).
"""

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from alter.errors import AlterError
from alter.models.config import ModelConfig
from alter.models.residual import CoordinationHead, HeadConfig
from alter.study import SIZES

FS_TOLERANCE = 1.3e-5  # 0.0013 %
HEAD_TOLERANCE = 5e-3  # 0.5 %

# trainable and total parameters of the published heads (paper Table 3 and its released counts)
PAPER_HEAD_PARAMETERS = dict(zip(SIZES, (  # XS, S, M, L
    {"trainable": 435_000, "total": 17_881_000},
    {"trainable": 1_630_000, "total": 19_077_000},
    {"trainable": 3_369_000, "total": 20_815_000},
    {"trainable": 7_400_000, "total": 24_846_000},
), strict=True))  # fmt: skip

PAPER_SIDE_CNN = (32, 64, 96, 128)
# (d_model, depth, ff_dim) per size at the paper configuration (base d_model 256, depth 3, ResNet width 64)
PAPER_HEAD_SHAPES = dict(
    zip(SIZES, ((36, 6, 146), (64, 13, 255), (96, 13, 384), (128, 17, 512)), strict=True)
)
PAPER_BASE = {"d_model": 256, "depth": 3, "resnet_width": 64}
HEAD_HEADS = 4


def head_config(model: ModelConfig, size: str) -> HeadConfig:
    """The coordination head of `size` for a base of config `model` (see the module docstring)."""
    if size not in PAPER_HEAD_SHAPES:
        raise AlterError(f"head size {size!r}: choose from {', '.join(SIZES)}")
    d_paper, depth_paper, ff_paper = PAPER_HEAD_SHAPES[size]
    at_paper = all(getattr(model, key) == value for key, value in PAPER_BASE.items())
    width = model.d_model / PAPER_BASE["d_model"]
    d = max(HEAD_HEADS, round(d_paper * width / HEAD_HEADS) * HEAD_HEADS)
    max_depth = max(1, round(depth_paper * model.depth / PAPER_BASE["depth"]))
    cnn_scale = model.resnet_width / PAPER_BASE["resnet_width"]
    channels = tuple(max(4, round(c * cnn_scale)) for c in PAPER_SIDE_CNN)
    grid = min(4, max(1, model.image_size // 32))  # 4 x 4 side tokens at 128 px, like the ResNet

    def at_depth(depth: int) -> HeadConfig:
        return HeadConfig(
            d_model=d,
            depth=depth,
            heads=HEAD_HEADS,
            ff_dim=ff_paper if at_paper else 4 * d,
            cnn_channels=channels,
            cnn_grid=grid,
            state_hidden=d,
            state_tokens=min(2, model.state_tokens),
            base_token_layers=1,
        )

    if at_paper:
        return at_depth(depth_paper)
    paper = PAPER_HEAD_PARAMETERS[size]
    target = paper["trainable"] / paper["total"]
    base = base_parameters(model)

    def fraction_error(depth: int) -> float:
        trainable = head_parameters(model, at_depth(depth))
        return abs(trainable / (base + trainable) - target)

    return at_depth(min(range(1, max_depth + 1), key=fraction_error))


# --- exact counts on the meta device ---------------------------------------------------------


def count_parameters(build) -> int:
    """Parameters of the module `build()` makes, built on the meta device (no memory, no init cost)."""
    with torch.device("meta"):
        module: nn.Module = build()
    return sum(p.numel() for p in module.parameters())


def base_parameters(model: ModelConfig) -> int:
    from alter.models.dit import DiT

    return count_parameters(lambda: DiT(model))


def head_parameters(model: ModelConfig, head: HeadConfig) -> int:
    return count_parameters(lambda: CoordinationHead(model, head))


# --- FS matching -----------------------------------------------------------------------------


@dataclass(frozen=True)
class FSMatch:
    model: ModelConfig  # the base config with d_model and ff_dim widened
    params: int
    target: int

    @property
    def rel_error(self) -> float:
        return abs(self.params - self.target) / self.target

    def to_dict(self) -> dict[str, Any]:
        return {
            "params": self.params,
            "target": self.target,
            "rel_error": self.rel_error,
            "d_model": self.model.d_model,
            "ff_dim": self.model.ff_dim,
        }


def match_from_scratch(model: ModelConfig, target: int, tolerance: float = FS_TOLERANCE) -> FSMatch:
    """The FS DiT: `model` with only d_model and ff_dim widened to `target` parameters (see docstring)."""
    base_ratio = model.ff_dim / model.d_model
    candidates: list[tuple[float, float, int, FSMatch]] = []
    for d in range(model.d_model, 2 * model.d_model + 1, model.heads):
        at = model.replace(d_model=d, ff_dim=model.ff_dim)
        p0 = base_parameters(at)
        slope = base_parameters(at.replace(ff_dim=model.ff_dim + 1)) - p0
        ff = model.ff_dim + round((target - p0) / slope)
        if ff < model.ff_dim:
            break  # a wider d only adds parameters: no later d can reach the target
        if not base_ratio / 2 <= ff / d <= base_ratio * 2:
            continue
        match = FSMatch(at.replace(ff_dim=ff), p0 + (ff - model.ff_dim) * slope, target)
        candidates.append((abs(math.log(ff / d / base_ratio)), match.rel_error, d, match))
    if not candidates:
        raise AlterError(
            f"FS matching: no width reaches {target:,} parameters from the base's "
            f"{base_parameters(model):,} (d_model up to {2 * model.d_model}, ff/d within 2x of the base's)"
        )
    within = [c for c in candidates if c[1] <= tolerance]
    if within:
        return min(within, key=lambda c: c[:3])[-1]
    return min(candidates, key=lambda c: (c[1], c[2]))[-1]


# --- the report of `alter params` -------------------------------------------------------------


def sizes_report(model: ModelConfig, sizes: tuple[str, ...] = SIZES) -> dict[str, Any]:
    """{"heads": {size: {trainable, total, config}}, "fs_matched": {size: {params, target, rel_error, ...}}}."""
    base = base_parameters(model)
    heads, matched = {}, {}
    for size in sizes:
        head = head_config(model, size)
        trainable = head_parameters(model, head)
        heads[size] = {"trainable": trainable, "total": base + trainable, "config": head.to_dict()}
        matched[size] = match_from_scratch(model, base + trainable).to_dict()
    return {"heads": heads, "fs_matched": matched}
