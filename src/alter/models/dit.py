"""The base denoiser network F: a DiT-style transformer (Peebles & Xie 2023) over observation tokens
and the noised action chunk.

    observation -> tokens (ResNet image tokens / state tokens / proprio token) -> Linear to d_model
                -> + learned position embeddings -> `depth` self-attention encoder blocks
    pooled_i    =  mean over tokens of the output of encoder block i
    c_noise     -> Fourier features -> MLP = noise embedding e
    action chunk (H x x_dim) -> Linear to d_model + learned position embeddings
                -> `depth` adaLN-Zero decoder blocks, block i conditioned on pooled_i + e
                -> final adaLN layer (conditioned on pooled_depth + e) -> Linear to x_dim

Gates of every adaLN modulation and the output layer start at zero, so F == 0 at initialisation.
The observation half does not depend on the noised chunk or sigma: `encode` runs it once per
observation and the sampler reuses the `ObservationContext` for every denoiser call.

At the paper configuration (one 128 x 128 camera + a 13-D proprio token, d_model 256, depth 3,
8 heads, ff 1024, H 20, x_dim 7, no cross-attention) the network has 17,446,215 parameters:
ResNet-18-GN 11,176,512 + tokenisers/embeddings/trunk 6,269,703 (tests/test_dit.py).
"""

import copy
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from alter.models.config import ModelConfig
from alter.models.encoders import (
    GroupedStateTokenizer,
    ProprioTokenizer,
    ResNet18GroupNorm,
    StateTokenizer,
    image_tokens,
    images_to_float,
)


@dataclass
class ObservationContext:
    """What the decoder needs from one batch of observations.

    tokens[i]: (B, N, d) output of encoder block i; pooled[i]: (B, d) its mean over tokens.
    kv (optional, DiT.cache_keys_values): decoder block i's cross-attention keys and values of
    tokens[i], computed once per observation instead of once per denoiser call.
    """

    tokens: list[Tensor]
    pooled: list[Tensor]
    kv: list[tuple[Tensor, Tensor]] | None = None

    def repeat(self, n: int) -> "ObservationContext":
        """The same context for n stacked copies of the batch (n B rows), e.g. for guidance."""
        kv = None if self.kv is None else [(k.repeat(n, 1, 1, 1), v.repeat(n, 1, 1, 1)) for k, v in self.kv]
        return ObservationContext(
            [t.repeat(n, 1, 1) for t in self.tokens], [p.repeat(n, 1) for p in self.pooled], kv
        )

    @staticmethod
    def cat(contexts: list["ObservationContext"]) -> "ObservationContext":
        kv = None
        if all(c.kv is not None for c in contexts):
            kv = [
                (torch.cat([k for k, _ in pairs]), torch.cat([v for _, v in pairs]))
                for pairs in zip(*(c.kv for c in contexts), strict=True)
            ]
        return ObservationContext(
            [torch.cat(ts) for ts in zip(*(c.tokens for c in contexts), strict=True)],
            [torch.cat(ps) for ps in zip(*(c.pooled for c in contexts), strict=True)],
            kv,
        )


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """adaLN: x * (1 + scale) + shift, with per-sample (B, d) shift and scale."""
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


class Attention(nn.Module):
    """Multi-head attention: q from x, k and v from `context` (self-attention: context is x).

    Self-attention uses one fused Linear(d, 3d) for q, k, v; cross-attention Linear(d, d) for q and
    Linear(d, 2d) for k, v. Either way 4 d^2 + 4 d parameters (with the output projection).
    """

    def __init__(self, d_model: int, heads: int, dropout: float, cross: bool = False):
        super().__init__()
        self.heads = heads
        if cross:
            self.q = nn.Linear(d_model, d_model)
            self.kv = nn.Linear(d_model, 2 * d_model)
        else:
            self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.dropout = dropout

    def _heads(self, x: Tensor, n: int) -> Tensor:
        """(B, N, n d) -> n tensors of shape (B, heads, N, d / heads)."""
        batch, tokens, _ = x.shape
        return x.reshape(batch, tokens, n, self.heads, -1).permute(2, 0, 3, 1, 4)

    def keys_values(self, context: Tensor) -> tuple[Tensor, Tensor]:
        """Cross-attention keys and values of `context` (B, N, d), each (B, heads, N, d / heads)."""
        k, v = self._heads(self.kv(context), 2)
        return k, v

    def forward(
        self, x: Tensor, context: Tensor | None = None, kv: tuple[Tensor, Tensor] | None = None
    ) -> Tensor:
        """Self-attention (no context), or cross-attention to `context` or to its precomputed `kv`."""
        batch, n_query, d = x.shape
        if context is None and kv is None:
            q, k, v = self._heads(self.qkv(x), 3)
        else:
            (q,) = self._heads(self.q(x), 1)
            k, v = kv if kv is not None else self.keys_values(context)
        y = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0)
        return self.out(y.transpose(1, 2).reshape(batch, n_query, d))


class FeedForward(nn.Sequential):
    """Linear(d, ff) -> GELU -> Linear(ff, d)."""

    def __init__(self, d_model: int, ff_dim: int, dropout: float):
        super().__init__(
            nn.Linear(d_model, ff_dim),
            nn.GELU(approximate="tanh"),
            nn.Dropout(dropout),
            nn.Linear(ff_dim, d_model),
        )


class EncoderBlock(nn.Module):
    """Pre-norm transformer block over the observation tokens: x += Attn(LN(x)); x += FF(LN(x))."""

    def __init__(self, d_model: int, heads: int, ff_dim: int, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(d_model)
        self.attn = Attention(d_model, heads, dropout)
        self.norm2 = nn.LayerNorm(d_model)
        self.ff = FeedForward(d_model, ff_dim, dropout)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.drop(self.attn(self.norm1(x)))
        return x + self.drop(self.ff(self.norm2(x)))


class DecoderBlock(nn.Module):
    """adaLN-Zero block over the action tokens, conditioned on a vector c (B, d):

    shift, scale, gate = Linear(SiLU(c))  (one triple per sub-layer, gates start at 0)
    x += gate_a * Attn(modulate(LN(x), shift_a, scale_a))
    [x += gate_c * CrossAttn(modulate(LN(x), shift_c, scale_c), encoder tokens)]
    x += gate_f * FF(modulate(LN(x), shift_f, scale_f))
    """

    def __init__(self, d_model: int, heads: int, ff_dim: int, dropout: float, cross_attention: bool):
        super().__init__()
        self.norm = nn.LayerNorm(d_model, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(d_model, heads, dropout)
        self.cross_attn = Attention(d_model, heads, dropout, cross=True) if cross_attention else None
        self.ff = FeedForward(d_model, ff_dim, dropout)
        n_sublayers = 3 if cross_attention else 2
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 3 * n_sublayers * d_model))
        self.drop = nn.Dropout(dropout)

    def forward(
        self, x: Tensor, c: Tensor, tokens: Tensor, kv: tuple[Tensor, Tensor] | None = None
    ) -> Tensor:
        chunks = self.modulation(c).chunk(9 if self.cross_attn is not None else 6, dim=-1)
        shift, scale, gate = chunks[0:3]
        x = x + gate.unsqueeze(1) * self.drop(self.attn(modulate(self.norm(x), shift, scale)))
        if self.cross_attn is not None:
            shift, scale, gate = chunks[3:6]
            x = x + gate.unsqueeze(1) * self.drop(
                self.cross_attn(modulate(self.norm(x), shift, scale), tokens, kv)
            )
        shift, scale, gate = chunks[-3:]
        return x + gate.unsqueeze(1) * self.drop(self.ff(modulate(self.norm(x), shift, scale)))


class FinalLayer(nn.Module):
    """LN -> adaLN (shift, scale from c) -> Linear(d, x_dim); modulation and output start at 0."""

    def __init__(self, d_model: int, out_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(d_model, elementwise_affine=False, eps=1e-6)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 2 * d_model))
        self.linear = nn.Linear(d_model, out_dim)

    def forward(self, x: Tensor, c: Tensor) -> Tensor:
        shift, scale = self.modulation(c).chunk(2, dim=-1)
        return self.linear(modulate(self.norm(x), shift, scale))


class NoiseEmbedding(nn.Module):
    """c_noise (B,) -> [cos(f_k c), sin(f_k c)] (fixed log-spaced f_k in [1, 100]) -> Linear -> SiLU -> Linear."""

    def __init__(self, n_features: int, d_model: int):
        super().__init__()
        self.register_buffer("freqs", torch.logspace(0, 2, n_features // 2), persistent=False)
        self.mlp = nn.Sequential(nn.Linear(n_features, d_model), nn.SiLU(), nn.Linear(d_model, d_model))

    def forward(self, c_noise: Tensor) -> Tensor:
        angles = c_noise.float().unsqueeze(-1) * self.freqs
        return self.mlp(torch.cat([angles.cos(), angles.sin()], dim=-1))


class ObservationTokenizer(nn.Module):
    """One agent's observation dict -> (B, N, d) tokens with learned position embeddings.

    rgb: uint8 (B, H, W, 3) or float (B, 3, H, W) in [-1, 1] -> ResNet-18-GN -> Linear(512, d);
    state: (B, S) z-scored -> StateTokenizer (with `state_with_proprio`, [state, proprio] (B, S + P));
    proprio: (B, P) z-scored -> one token.
    `drop` (B,) bool replaces the observation of those rows by zeros (classifier-free guidance):
    only the position embeddings remain.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        d = config.d_model
        self.obs_keys = tuple(config.obs_keys)
        n_tokens = 0
        if "rgb" in self.obs_keys:
            self.image_encoder = ResNet18GroupNorm(config.resnet_width)
            self.image_proj = nn.Linear(self.image_encoder.out_channels, d)
            n_tokens += image_tokens(config.image_size)
        if "state" in self.obs_keys:
            self.state_with_proprio = config.state_with_proprio and "proprio" in self.obs_keys
            shared = config.proprio_dim if self.state_with_proprio else 0
            if config.state_tokenizer == "objects":
                self.state_tokenizer = GroupedStateTokenizer(
                    config.state_dim, config.state_groups, shared, d, config.state_tokens
                )
            else:
                self.state_tokenizer = StateTokenizer(config.state_dim + shared, d, config.state_tokens)
            n_tokens += config.state_tokens
        if "proprio" in self.obs_keys:
            self.proprio_tokenizer = ProprioTokenizer(config.proprio_dim, d)
            n_tokens += 1
        self.n_tokens = n_tokens
        self.pos = nn.Parameter(torch.randn(n_tokens, d) * 0.02)

    def forward(self, obs: dict[str, Tensor], drop: Tensor | None = None) -> Tensor:
        parts = []
        if "rgb" in self.obs_keys:
            rgb = obs["rgb"]
            images = images_to_float(rgb) if rgb.dtype == torch.uint8 else rgb
            parts.append(self.image_proj(self.image_encoder(images)))
        if "state" in self.obs_keys:
            state = obs["state"]
            if self.state_with_proprio:
                state = torch.cat([state, obs["proprio"]], dim=-1)
            parts.append(self.state_tokenizer(state))
        if "proprio" in self.obs_keys:
            parts.append(self.proprio_tokenizer(obs["proprio"]))
        tokens = torch.cat(parts, dim=1)
        if drop is not None:
            tokens = tokens * (~drop).to(tokens.dtype).reshape(-1, 1, 1)
        return tokens + self.pos


def encode_observation(
    tokenizer: nn.Module, blocks: nn.ModuleList, obs: dict[str, Tensor], drop: Tensor | None = None
) -> ObservationContext:
    """DiT.encode's computation on a tokeniser and encoder blocks (a DiT's own, or a copy of them)."""
    x = tokenizer(obs, drop)
    tokens, pooled = [], []
    for block in blocks:
        x = block(x)
        tokens.append(x)
        pooled.append(x.mean(dim=1))
    return ObservationContext(tokens, pooled)


class FrozenEncoding(nn.Module):
    """A frozen copy of a DiT's observation tokeniser and encoder blocks (not its decoder): the
    encoding as it was when copied, for a loss that compares a tuned encoding against it."""

    def __init__(self, network: "DiT"):
        super().__init__()
        self.observation = copy.deepcopy(network.observation)
        self.encoder = copy.deepcopy(network.encoder)
        self.requires_grad_(False).eval()

    def encode(self, obs: dict[str, Tensor]) -> ObservationContext:
        return encode_observation(self.observation, self.encoder, obs)


class DiT(nn.Module):
    """F(x_in, c_noise, context): the raw network inside the EDM Denoiser."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        d = config.d_model
        self.observation = ObservationTokenizer(config)
        self.encoder = nn.ModuleList(
            EncoderBlock(d, config.heads, config.ff_dim, config.dropout) for _ in range(config.depth)
        )
        self.noise_embedding = NoiseEmbedding(config.noise_embed_dim, d)
        self.action_proj = nn.Linear(config.action_dim, d)
        self.action_pos = nn.Parameter(torch.randn(config.horizon, d) * 0.02)
        self.decoder = nn.ModuleList(
            DecoderBlock(d, config.heads, config.ff_dim, config.dropout, config.cross_attention)
            for _ in range(config.depth)
        )
        self.final = FinalLayer(d, config.action_dim)
        self._init_weights()

    def _init_weights(self) -> None:
        for name, module in self.named_modules():
            if isinstance(module, nn.Linear) and "image_encoder" not in name:
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)
        for block in self.decoder:  # adaLN-Zero: every gate (and shift/scale) starts at 0
            nn.init.zeros_(block.modulation[-1].weight)
            nn.init.zeros_(block.modulation[-1].bias)
        for layer in (self.final.modulation[-1], self.final.linear):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def encode(self, obs: dict[str, Tensor], drop: Tensor | None = None) -> ObservationContext:
        """Observation -> per-block encoder tokens and their mean-pooled vectors (no sigma dependence)."""
        return encode_observation(self.observation, self.encoder, obs, drop)

    def cache_keys_values(self, context: ObservationContext) -> ObservationContext:
        """`context` with every decoder block's cross-attention keys and values computed once: what a
        sampler uses, since the observation is the same for all its denoiser calls (same numbers)."""
        if not self.config.cross_attention or context.kv is not None:
            return context
        kv = [block.cross_attn.keys_values(t) for block, t in zip(self.decoder, context.tokens, strict=True)]
        return ObservationContext(context.tokens, context.pooled, kv)

    def forward(self, x_in: Tensor, c_noise: Tensor, context: ObservationContext) -> Tensor:
        """x_in (B, H, x_dim) preconditioned chunk, c_noise (B,) -> F (B, H, x_dim)."""
        e = self.noise_embedding(c_noise)
        x = self.action_proj(x_in) + self.action_pos
        kvs = context.kv if context.kv is not None else [None] * len(self.decoder)
        for block, pooled, tokens, kv in zip(self.decoder, context.pooled, context.tokens, kvs, strict=True):
            x = block(x, pooled + e, tokens, kv)
        return self.final(x, context.pooled[-1] + e)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def parameter_breakdown(network: DiT) -> dict[str, int]:
    """Parameter counts per part (image encoder, tokenisers, encoder, decoder, ...) and the total."""
    parts = {
        "image_encoder": getattr(network.observation, "image_encoder", None),
        "observation_tokenizers": None,
        "encoder": network.encoder,
        "noise_embedding": network.noise_embedding,
        "decoder": network.decoder,
        "final_layer": network.final,
    }
    counts = {name: count_parameters(m) if m is not None else 0 for name, m in parts.items()}
    counts["observation_tokenizers"] = count_parameters(network.observation) - counts["image_encoder"]
    counts["action_embedding"] = count_parameters(network.action_proj) + network.action_pos.numel()
    counts["total"] = count_parameters(network)
    assert sum(v for k, v in counts.items() if k != "total") == counts["total"]
    return counts
