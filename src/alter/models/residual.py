"""The residual coordination head Delta_phi of ALTER (paper Sec. V-A, V-D).

The adapted denoiser is the frozen base plus a residual,

    D_phi(x, sigma, o) = D_base(x, sigma, o) + Delta_phi(x, sigma, o),
    Delta_phi(x, sigma, o) = c_out(sigma) F_phi(c_in(sigma) x, c_noise(sigma), D_base(x, sigma, o), features(o)),

so with lambda(sigma) c_out(sigma)^2 = 1 the weighted replay penalty lambda ||Delta||^2 is the plain
||F||^2 (alter.methods.replay_loss). F_phi is a small DiT-style decoder over the action chunk:

    c_in x            -> Linear(7, d) ┐
    D_base            -> Linear(7, d) ├ + learned positions -> `depth` adaLN-Zero blocks with cross-attention
                                      ┘                        -> final adaLN layer -> Linear(d, 7) = F
    conditioning c    =  noise embedding(c_noise) + Linear(pooled outputs of every base encoder block)
                         + mean of the side tokens
    context tokens    =  [Linear(tokens of the last `base_token_layers` base encoder blocks),
                          side tokens] + learned positions
    side tokens       =  side network on the raw observation: a light CNN on the image
                         (4 x [conv 3x3 stride 2, GroupNorm, GELU], pooled to grid x grid tokens),
                         an MLP on `state` (state_tokens tokens), an MLP on `proprio` (one token)

The output layer starts at zero (the paper's "output pathway"), as do the adaLN modulations
(adaLN-Zero), so F == 0 and Delta == 0 exactly at initialisation: the adapted policy is the base
policy bit for bit. The input pathways (the chunk and D_base projections, the projections of the base
features, the last layer of each side branch) start random, so the first steps already see the
observation. `HeadConfig.zero_inputs` (adapt.zero_head_inputs) starts them at zero too: F is still
0, but then an input reaches the output only once every zero layer on its way has moved, and the
head fits the two-arm demos more slowly (docs/method.md, "The head's initialisation").

The observation-dependent half (`CoordinationHead.encode`) does not depend on x or sigma: the sampler
computes it once per observation, like the base's ObservationContext.
"""

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from alter.errors import AlterError
from alter.models import edm
from alter.models.config import ModelConfig, _Config
from alter.models.dit import DecoderBlock, FinalLayer, NoiseEmbedding, ObservationContext
from alter.models.encoders import images_to_float


@dataclass(frozen=True)
class HeadConfig(_Config):
    """Size of the coordination head; the presets per scale live in alter.models.sizing."""

    d_model: int = 64
    depth: int = 2
    heads: int = 4
    ff_dim: int = 256
    cnn_channels: tuple[int, ...] = (32, 64, 96, 128)  # side CNN on the image: 4 convolutions
    cnn_grid: int = 4  # side CNN map average-pooled to grid x grid tokens
    state_hidden: int = 64  # hidden width of the side MLP on `state`
    state_tokens: int = 2  # tokens made by the side MLP on `state`
    base_token_layers: int = 1  # tokens of the last k base encoder blocks are projected (k <= base depth)
    noise_embed_dim: int = 16
    dropout: float = 0.0
    zero_inputs: bool = False  # the input pathways start at zero too (adapt.zero_head_inputs)

    def __post_init__(self) -> None:
        if self.d_model % self.heads:
            raise AlterError(f"head.d_model = {self.d_model} is not divisible by head.heads = {self.heads}")
        if len(self.cnn_channels) != 4:
            raise AlterError(
                f"head.cnn_channels = {list(self.cnn_channels)}: the side CNN has 4 convolutions"
            )
        if self.base_token_layers < 1:
            raise AlterError(f"head.base_token_layers = {self.base_token_layers}: must be at least 1")


def _zero(layer: nn.Linear) -> nn.Linear:
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def side_group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with 16 channels per group (one group below 32 channels), as in the base ResNet."""
    return nn.GroupNorm(max(1, channels // 16) if channels % 16 == 0 else 1, channels)


class SideCNN(nn.Module):
    """image (B, 3, H, W) in [-1, 1] -> (B, grid^2, C): 4 x [Conv 3x3 stride 2, GroupNorm, GELU], avg-pool.

    At 128 x 128 with channels (32, 64, 96, 128) the map is 8 x 8, pooled to 4 x 4 (185,824 parameters).
    """

    def __init__(self, channels: tuple[int, ...], grid: int):
        super().__init__()
        layers: list[nn.Module] = []
        in_channels = 3
        for out_channels in channels:
            layers += [
                nn.Conv2d(in_channels, out_channels, 3, 2, 1, bias=False),
                side_group_norm(out_channels),
                nn.GELU(),
            ]
            in_channels = out_channels
        self.convs = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(grid)
        self.out_channels = in_channels
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: Tensor) -> Tensor:
        return self.pool(self.convs(images)).flatten(2).transpose(1, 2)


class SideNetwork(nn.Module):
    """The raw observation -> side tokens (B, N_side, d); the last layer of every branch starts at zero."""

    def __init__(self, model: ModelConfig, head: HeadConfig):
        super().__init__()
        d = head.d_model
        self.obs_keys = tuple(model.obs_keys)
        self.state_tokens, self.d_model = head.state_tokens, d
        n_tokens = 0
        if "rgb" in self.obs_keys:
            self.cnn = SideCNN(head.cnn_channels, head.cnn_grid)
            self.cnn_proj = nn.Linear(self.cnn.out_channels, d)
            n_tokens += head.cnn_grid**2
        if "state" in self.obs_keys:
            # like the base's state tokeniser, it reads proprio too when the base does
            self.state_with_proprio = model.state_with_proprio and "proprio" in self.obs_keys
            state_in = model.state_dim + (model.proprio_dim if self.state_with_proprio else 0)
            self.state_mlp = nn.Sequential(
                nn.Linear(state_in, head.state_hidden),
                nn.GELU(),
                nn.Linear(head.state_hidden, head.state_tokens * d),
            )
            n_tokens += head.state_tokens
        if "proprio" in self.obs_keys:
            self.proprio_mlp = nn.Sequential(nn.Linear(model.proprio_dim, d), nn.GELU(), nn.Linear(d, d))
            n_tokens += 1
        self.n_tokens = n_tokens

    def output_layers(self) -> list[nn.Linear]:
        """The zero-initialised last layer of each branch."""
        out = []
        if "rgb" in self.obs_keys:
            out.append(self.cnn_proj)
        if "state" in self.obs_keys:
            out.append(self.state_mlp[-1])
        if "proprio" in self.obs_keys:
            out.append(self.proprio_mlp[-1])
        return out

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        parts = []
        if "rgb" in self.obs_keys:
            rgb = obs["rgb"]
            images = images_to_float(rgb) if rgb.dtype == torch.uint8 else rgb
            parts.append(self.cnn_proj(self.cnn(images)))
        if "state" in self.obs_keys:
            state = obs["state"]
            if self.state_with_proprio:
                state = torch.cat([state, obs["proprio"]], dim=-1)
            parts.append(self.state_mlp(state).reshape(state.shape[0], self.state_tokens, self.d_model))
        if "proprio" in self.obs_keys:
            parts.append(self.proprio_mlp(obs["proprio"]).unsqueeze(1))
        return torch.cat(parts, dim=1)


@dataclass
class HeadContext:
    """The observation half of the head: context tokens (B, N, d) and the conditioning vector (B, d)
    without the noise embedding."""

    tokens: Tensor
    cond: Tensor
    kv: list[tuple[Tensor, Tensor]] | None = None  # per block cross-attention keys/values of tokens


class CoordinationHead(nn.Module):
    """F_phi(x_in, c_noise, D_base, HeadContext) -> (B, H, 7); see the module docstring."""

    def __init__(self, model: ModelConfig, head: HeadConfig):
        super().__init__()
        if head.base_token_layers > model.depth:
            raise AlterError(
                f"head.base_token_layers = {head.base_token_layers} > the base's {model.depth} encoder blocks"
            )
        self.model_config, self.config = model, head
        d, d_base = head.d_model, model.d_model
        self.base_token_proj = nn.Linear(head.base_token_layers * d_base, d)
        self.base_pooled_proj = nn.Linear(model.depth * d_base, d)
        self.side = SideNetwork(model, head)
        n_base_tokens = self._base_tokens(model)
        self.context_pos = nn.Parameter(torch.randn(n_base_tokens + self.side.n_tokens, d) * 0.02)
        self.noise_embedding = NoiseEmbedding(head.noise_embed_dim, d)
        self.chunk_proj = nn.Linear(model.action_dim, d)
        self.base_prediction_proj = nn.Linear(model.action_dim, d)
        self.action_pos = nn.Parameter(torch.randn(model.horizon, d) * 0.02)
        self.blocks = nn.ModuleList(
            DecoderBlock(d, head.heads, head.ff_dim, head.dropout, cross_attention=True)
            for _ in range(head.depth)
        )
        self.final = FinalLayer(d, model.action_dim)
        self._init_weights()

    @staticmethod
    def _base_tokens(model: ModelConfig) -> int:
        from alter.models.encoders import image_tokens

        n = image_tokens(model.image_size) if "rgb" in model.obs_keys else 0
        n += model.state_tokens if "state" in model.obs_keys else 0
        return n + (1 if "proprio" in model.obs_keys else 0)

    def input_pathways(self) -> list[nn.Linear]:
        """Every layer through which an input enters the head (zero at initialisation with zero_inputs)."""
        return [
            self.chunk_proj,
            self.base_prediction_proj,
            self.base_token_proj,
            self.base_pooled_proj,
            *self.side.output_layers(),
        ]

    def _init_weights(self) -> None:
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
        for block in self.blocks:  # adaLN-Zero
            _zero(block.modulation[-1])
        _zero(self.final.modulation[-1])
        _zero(self.final.linear)
        if self.config.zero_inputs:
            for layer in self.input_pathways():
                _zero(layer)

    def encode(self, base: ObservationContext, obs: dict[str, Tensor]) -> HeadContext:
        """Base encoder features + side network on the raw (normalised) observation; no sigma dependence."""
        k = self.config.base_token_layers
        base_tokens = self.base_token_proj(torch.cat(base.tokens[-k:], dim=-1))
        side_tokens = self.side(obs)
        tokens = torch.cat([base_tokens, side_tokens], dim=1) + self.context_pos
        cond = self.base_pooled_proj(torch.cat(base.pooled, dim=-1)) + side_tokens.mean(dim=1)
        return HeadContext(tokens, cond)

    def cache_keys_values(self, context: HeadContext) -> HeadContext:
        """`context` with each block's cross-attention keys and values computed once per observation."""
        if context.kv is not None:
            return context
        kv = [block.cross_attn.keys_values(context.tokens) for block in self.blocks]
        return HeadContext(context.tokens, context.cond, kv)

    def forward(self, x_in: Tensor, c_noise: Tensor, base_prediction: Tensor, context: HeadContext) -> Tensor:
        """x_in = c_in x (B, H, 7), c_noise (B,), base_prediction = D_base (B, H, 7) -> F (B, H, 7)."""
        c = self.noise_embedding(c_noise) + context.cond
        x = self.chunk_proj(x_in) + self.base_prediction_proj(base_prediction) + self.action_pos
        kvs = context.kv if context.kv is not None else [None] * len(self.blocks)
        for block, kv in zip(self.blocks, kvs, strict=True):
            x = block(x, c, context.tokens, kv)
        return self.final(x, c)

    def raw(self, x: Tensor, sigma: Tensor, base_prediction: Tensor, context: HeadContext) -> Tensor:
        """F_phi(c_in(sigma) x, c_noise(sigma), D_base, features(o)) for a noised chunk x and sigma (B,)."""
        s = edm._per_sample(sigma, x)
        sigma_data = self.model_config.sigma_data
        return self(edm.c_in(s, sigma_data) * x, edm.c_noise(sigma), base_prediction, context)

    def residual(self, x: Tensor, sigma: Tensor, base_prediction: Tensor, context: HeadContext) -> Tensor:
        """Delta_phi = c_out(sigma) F_phi(...)."""
        s = edm._per_sample(sigma, x)
        return edm.c_out(s, self.model_config.sigma_data) * self.raw(x, sigma, base_prediction, context)
