"""The policies: the base diffusion policy pi_base and ALTER's adapted policy (the models, acting).

    policy = alter.checkpoints.load_policy("results/models/base")
    chunks = policy.act([obs_agent0, obs_agent1], generator=torch.Generator().manual_seed(0))
    # chunks: float32 numpy (B, H, 7) in env units (clipped to [-1, 1]); row i depends only on obs i

`DiffusionPolicy` maps the observation of ONE agent to an action chunk (H x 7). An observation is
a dict with the keys of model.obs_keys: `state` (S,), `proprio` (P,) float arrays, `rgb` uint8
(H, W, 3). The policy owns its normalisers (z-scores of actions, state and proprio as buffers), so
its checkpoint (safetensors + JSON config) is all an evaluation needs. `act` encodes the
observations once and reuses them for every denoiser call of the sampler; all rows of a batch go
through one network call per sampler step.

`AdaptedPolicy` is the same policy with ALTER's coordination head on top of a frozen base
(D = D_base + Delta_phi, alter.models.residual). `checkpoint_config` (and the adapted policy's
`checkpoint_tensors`) say what a checkpoint of each holds; alter.checkpoints writes and loads them
(`load_policy`: any kind, base, ALTER, FS, FT-mixed, FT-multi, ALTER-enc, by the format in its config), and
alter.pretrain trains the base.
"""

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor, nn

from alter.data.sampler import ACTION_DIM, LOW_DIM_KEYS, Normaliser
from alter.errors import AlterError
from alter.models import edm
from alter.models.config import EvalConfig, ModelConfig
from alter.models.dit import DiT, FrozenEncoding, ObservationContext
from alter.study import ALTER, METHOD_NAMES, METHODS

if TYPE_CHECKING:
    from alter.models.residual import HeadConfig, HeadContext

CHECKPOINT_FORMAT = "alter.diffusion_policy/1"
ADAPTED_FORMAT = "alter.adapted_policy/1"
# the base parts that AdaptedPolicy.tune_base_encoder trains: how the observation is read (tokeniser,
# encoder blocks); the decoder over the action chunk stays frozen
TUNABLE_BASE = ("denoiser.network.observation.", "denoiser.network.encoder.")
POLICY_KINDS = ("base", *METHOD_NAMES)
ADAPTED_KINDS = tuple(
    name for name, method in METHODS.items() if method.start == "base+head"
)  # ALTER, ALTER-enc


class DiffusionPolicy(nn.Module):
    """EDM denoiser D (DiT inside) + normalisers + the sampler settings of `act`.

    `kind` says what trained it: "base" (alter pretrain), "FS", "FT-mixed" or "FT-multi" (alter adapt);
    it is stored in the checkpoint config (only when not "base").
    """

    def __init__(self, model: ModelConfig, sampling: EvalConfig | None = None, kind: str = "base"):
        super().__init__()
        if kind not in POLICY_KINDS:
            raise AlterError(f"policy kind {kind!r}: choose from {', '.join(POLICY_KINDS)}")
        self.kind = kind
        self.model_config = model
        self.eval_config = sampling or EvalConfig()
        self.denoiser = edm.Denoiser(DiT(model), model.sigma_data)
        norms = {"actions": Normaliser(ACTION_DIM)}
        if "state" in model.obs_keys:
            norms["state"] = Normaliser(model.state_dim)
        if "proprio" in model.obs_keys:
            norms["proprio"] = Normaliser(model.proprio_dim)
        self.normalisers = nn.ModuleDict(norms)

    @property
    def network(self) -> DiT:
        return self.denoiser.network

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    # --- observations ----------------------------------------------------------------------------

    def observation_tensors(self, batch: dict[str, Any]) -> dict[str, Tensor]:
        """Raw batched observations (numpy or tensors) -> normalised network inputs on the device."""
        out = {}
        for key in self.model_config.obs_keys:
            if key not in batch:
                raise AlterError(
                    f"observation has no {key!r}; this policy needs {list(self.model_config.obs_keys)}"
                )
            value = torch.as_tensor(
                np.asarray(batch[key]) if not isinstance(batch[key], Tensor) else batch[key]
            )
            self._check_size(key, value)
            value = value.to(self.device)
            out[key] = self.normalisers[key].normalise(value.float()) if key in LOW_DIM_KEYS else value
        return out

    def _check_size(self, key: str, value: Tensor) -> None:
        """A one-line error when an observation does not have the layout this policy was trained on."""
        model = self.model_config
        expected = {"state": model.state_dim, "proprio": model.proprio_dim}.get(key)
        got = value.shape[-1] if value.ndim else 0
        if key == "rgb":
            size = model.image_size
            ok = tuple(value.shape[-3:]) in ((size, size, 3), (3, size, size))
            expected, got = f"{size} x {size} images", f"{tuple(value.shape[-3:])}"
        else:
            ok = got == expected
        if not ok:
            raise AlterError(
                f"observation {key!r} is {got} wide; this {self.kind} policy was trained on "
                f"{expected}: it comes from another observation layout (an older alter, another scale's "
                "env settings); retrain the policy on data from this version, or evaluate it with the one "
                "it was trained with"
            )

    def stack_observations(self, observations: Sequence[dict[str, Any]]) -> dict[str, Tensor]:
        """A list of per-agent observation dicts -> one normalised batch."""
        keys = self.model_config.obs_keys
        missing = sorted({k for o in observations for k in keys if k not in o})
        if missing:
            raise AlterError(f"observation has no {missing[0]!r}; this policy needs {list(keys)}")
        return self.observation_tensors({k: np.stack([np.asarray(o[k]) for o in observations]) for k in keys})

    def encode(self, obs: dict[str, Tensor], drop: Tensor | None = None) -> ObservationContext:
        return self.network.encode(obs, drop)

    # --- acting ----------------------------------------------------------------------------------

    def denoise_fn(
        self, context: ObservationContext, uncond: ObservationContext | None = None, guidance: float = 1.0
    ):
        """D(x, sigma) for the sampler. With an unconditional context and guidance w != 1, the
        conditional and unconditional rows go through one network call and are combined by edm.guided."""
        if uncond is None or guidance == 1.0:
            context = self.network.cache_keys_values(context)
            return lambda x, sigma: self.denoiser(x, sigma, context)
        both = self.network.cache_keys_values(ObservationContext.cat([context, uncond]))

        def denoise(x: Tensor, sigma: Tensor) -> Tensor:
            d_cond, d_uncond = self.denoiser(torch.cat([x, x]), torch.cat([sigma, sigma]), both).chunk(2)
            return edm.guided(d_cond, d_uncond, guidance)

        return denoise

    @torch.inference_mode()
    def sample_normalised(
        self,
        obs: dict[str, Tensor],
        generator: torch.Generator | None,
        row_generators: Sequence[tuple[torch.Generator, int]] | None = None,
    ) -> Tensor:
        """z-scored action chunks (B, H, 7) from normalised observations."""
        cfg = self.eval_config
        batch = next(iter(obs.values())).shape[0]
        context = self.encode(obs)
        uncond = None
        if cfg.guidance != 1.0:
            uncond = self.encode(obs, drop=torch.ones(batch, dtype=torch.bool, device=self.device))
        shape = (batch, self.model_config.horizon, self.model_config.action_dim)
        denoise = self.denoise_fn(context, uncond, cfg.guidance)
        return edm.sample(
            denoise, shape, cfg.steps, cfg.sampler, generator, device=self.device, noise_scale=cfg.noise_scale,
            row_generators=row_generators,
        )  # fmt: skip

    @torch.inference_mode()
    def act(
        self,
        observations: Sequence[dict[str, Any]],
        generator: torch.Generator | int | None = None,
        row_generators: Sequence[tuple[torch.Generator, int]] | None = None,
    ) -> np.ndarray:
        """Action chunks (B, H, 7) in env units, clipped to [-1, 1], one per observation dict.

        `row_generators` [(generator, n), ...]: consecutive groups of n observations (e.g. the agents
        of several episodes in one call) draw their noise from their own generators, as separate
        `act(group, generator)` calls would.
        """
        if isinstance(generator, int):
            generator = torch.Generator().manual_seed(generator)
        was_training = self.training
        self.eval()
        try:
            z = self.sample_normalised(self.stack_observations(observations), generator, row_generators)
        finally:
            self.train(was_training)
        return self.normalisers["actions"].unnormalise(z).clamp(-1.0, 1.0).cpu().numpy()

    # --- what a checkpoint holds (alter.checkpoints writes and reads it) -------------------------

    def checkpoint_config(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """The JSON config that rebuilds this policy (format, kind unless "base", model, eval), with `extra`."""
        kind = {"kind": self.kind} if self.kind != "base" else {}
        return {
            "format": CHECKPOINT_FORMAT,
            **kind,
            "model": self.model_config.to_dict(),
            "eval": self.eval_config.to_dict(),
            **(extra or {}),
        }


# --- the adapted policy: frozen base + coordination head ---------------------------------------


@dataclass
class AdaptedContext:
    """The observation half of the adapted denoiser: the frozen base's context and the head's."""

    base: ObservationContext
    head: "HeadContext"


class AdaptedPolicy(DiffusionPolicy):
    """ALTER's policy: D_phi = D_base + Delta_phi with the base frozen (paper Sec. V-A).

    `self.denoiser` and `self.normalisers` are the base's (its EMA weights, requires_grad False, always
    in eval mode and run under no_grad); `self.head` is the coordination head (alter.models.residual).
    `act`, the sampler and the receding horizon are DiffusionPolicy's, with D_phi as the denoiser.

    Checkpoints (format alter.adapted_policy/1) hold the head's tensors and reference the base by
    path and sha256 (what training writes every checkpoint), or hold the base's tensors too
    (`embed_base=True`, what `alter select --export` writes); alter.checkpoints writes them
    (`save_policy`), starts a fresh head on a base (`fresh_adapted_policy`) and loads either
    (`load_adapted_policy` / `load_policy`).
    """

    def __init__(
        self,
        model: ModelConfig,
        head: "HeadConfig",
        sampling: EvalConfig | None = None,
        base_reference: dict[str, Any] | None = None,
    ):
        from alter.models.residual import CoordinationHead

        super().__init__(model, sampling, kind=ALTER)
        self.head_config = head
        self.head = CoordinationHead(model, head)
        self.base_reference = dict(base_reference or {})
        self.denoiser.requires_grad_(False)
        self.tuned_base_encoder = False  # tune_base_encoder(): a diagnostic variant, not the paper's ALTER
        # hold_base_on_replay(): the pretrained base's encoding, outside the module registry (see there)
        self.__dict__["frozen_encoding"] = None

    def tune_base_encoder(self) -> list[nn.Parameter]:
        """Make the base's observation tokeniser and encoder blocks (TUNABLE_BASE) trainable beside the
        head, D_base's decoder staying frozen: a diagnostic variant, not the paper's ALTER (its base no
        longer equals pi_base on source inputs). The checkpoints then hold those tensors too, and
        loading lays them over the base's. Returns the parameters it made trainable."""
        self.tuned_base_encoder = True
        tuned = [p for name, p in self.named_parameters() if name.startswith(TUNABLE_BASE)]
        for p in tuned:
            p.requires_grad_(True)
        return tuned

    def hold_base_on_replay(self) -> None:
        """With tune_base_encoder: keep a frozen copy of the base's observation encoding (tokeniser and
        encoder blocks, `frozen_encoding`), so that the replay term can hold the whole adapted denoiser
        D_phi, not only Delta, at the pretrained base's D_base on source inputs
        (alter.methods.alter_loss_terms); the decoder is the base's frozen one, shared. Training only:
        the copy is not a registered submodule, so it is not among the policy's parameters (not
        counted, not averaged by the EMA, not in a state dict or checkpoint) but moves with `.to()`;
        a loaded policy has none."""
        if not self.tuned_base_encoder:
            raise AlterError("hold_base_on_replay: call tune_base_encoder first (the encoding is frozen)")
        self.__dict__["frozen_encoding"] = FrozenEncoding(self.network)

    def release_base_hold(self) -> None:
        """Drop the frozen copy: the replay term is Delta's ||F||^2 again."""
        self.__dict__["frozen_encoding"] = None

    def _apply(self, fn, recurse: bool = True):
        """Module._apply (what .to(), .double() ... use), the unregistered frozen copy included."""
        super()._apply(fn, recurse)
        frozen = self.__dict__.get("frozen_encoding")
        if frozen is not None:
            frozen._apply(fn, recurse)
        return self

    def frozen_base_prediction(self, x: Tensor, sigma: Tensor, obs: dict[str, Tensor]) -> Tensor:
        """D_base(x, sigma, o) of the base as pretrained (frozen_encoding, the shared frozen decoder),
        under no_grad."""
        with torch.no_grad():
            return self.denoiser(x, sigma, self.frozen_encoding.encode(obs))

    # --- the frozen base and the adapted denoiser -------------------------------------------------

    def _base_grad(self):
        """no_grad around the base's forward pass, unless its encoding is tuned (tune_base_encoder)."""
        return contextlib.nullcontext() if self.tuned_base_encoder else torch.no_grad()

    def train(self, mode: bool = True) -> "AdaptedPolicy":
        """Train mode for the head only: the frozen base always runs in eval mode."""
        super().train(mode)
        self.denoiser.eval()
        return self

    def encode(self, obs: dict[str, Tensor], drop: Tensor | None = None) -> AdaptedContext:
        if drop is not None:
            raise AlterError(
                "classifier-free guidance is not supported by adapted policies; set eval.guidance: 1"
            )
        with self._base_grad():
            base = self.network.encode(obs)
        return AdaptedContext(base, self.head.encode(base, obs))

    def base_prediction(self, x: Tensor, sigma: Tensor, context: AdaptedContext) -> Tensor:
        """D_base(x, sigma, o) of the frozen base, under no_grad (with tune_base_encoder, gradients reach
        the tuned encoding through the frozen decoder)."""
        with self._base_grad():
            return self.denoiser(x, sigma, context.base)

    def adapted_denoise(self, x: Tensor, sigma: Tensor, context: AdaptedContext) -> Tensor:
        """D_phi(x, sigma, o) = D_base(x, sigma, o) + Delta_phi(x, sigma, o)."""
        d_base = self.base_prediction(x, sigma, context)
        return d_base + self.head.residual(x, sigma, d_base, context.head)

    def denoise_fn(self, context, uncond=None, guidance: float = 1.0):
        if uncond is not None or guidance != 1.0:
            raise AlterError(
                "classifier-free guidance is not supported by adapted policies; set eval.guidance: 1"
            )
        context = AdaptedContext(
            self.network.cache_keys_values(context.base), self.head.cache_keys_values(context.head)
        )
        return lambda x, sigma: self.adapted_denoise(x, sigma, context)

    # --- what a checkpoint holds (alter.checkpoints writes and reads it) -------------------------

    def checkpoint_config(
        self, extra: dict[str, Any] | None = None, embed_base: bool = False
    ) -> dict[str, Any]:
        """The JSON config that rebuilds this policy: the base referenced (base_reference), or embedded."""
        base = {"embedded": True} if embed_base else self.base_reference
        return {
            "format": ADAPTED_FORMAT,
            "kind": self.kind,
            "model": self.model_config.to_dict(),
            "head": self.head_config.to_dict(),
            "eval": self.eval_config.to_dict(),
            "base": base,
            **({"tuned_base_encoder": True} if self.tuned_base_encoder else {}),
            **(extra or {}),
        }

    def checkpoint_tensors(self, embed_base: bool = False) -> dict[str, Tensor]:
        """The head's tensors (with tune_base_encoder also the tuned base tensors; with embed_base all of
        the base's as well)."""
        state = self.state_dict()
        own = ("head.", *TUNABLE_BASE) if self.tuned_base_encoder else ("head.",)
        return state if embed_base else {k: v for k, v in state.items() if k.startswith(own)}
