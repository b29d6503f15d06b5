"""The base diffusion policy pi_base: observation of ONE agent -> action chunk (H x 7).

    policy = DiffusionPolicy.from_checkpoint("results/models/base")
    chunks = policy.act([obs_agent0, obs_agent1], generator=torch.Generator().manual_seed(0))
    # chunks: float32 numpy (B, H, 7) in env units (clipped to [-1, 1]); row i depends only on obs i

An observation is a dict with the keys of model.obs_keys: `state` (S,), `proprio` (P,) float arrays,
`rgb` uint8 (H, W, 3). The policy owns its normalisers (z-scores of actions, state and proprio as
buffers), so its checkpoint (safetensors + JSON config) is all an evaluation needs. `act` encodes
the observations once and reuses them for every denoiser call of the sampler; all rows of a batch
go through one network call per sampler step.

`AdaptedPolicy` is the same policy with ALTER's coordination head on top of a frozen base
(D = D_base + Delta_phi, alter.models.residual); `load_policy` loads any checkpoint (base, ALTER, FS,
FT-mixed, FT-multi) by the format and `kind` in its config.

`base_denoising_loss` is the EDM loss of the base policy for alter.train.train;
`pretrain_base` is what `alter pretrain` runs.
"""

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor, nn

from alter.data.sampler import ACTION_DIM, LOW_DIM_KEYS, Normaliser
from alter.errors import AlterError
from alter.models import edm
from alter.models.config import EvalConfig, ModelConfig, TrainConfig, get_scale
from alter.models.dit import DiT, ObservationContext
from alter.models.encoders import images_to_float, random_resized_crop
from alter.study import ALTER, METHOD_NAMES

if TYPE_CHECKING:
    from alter.models.residual import HeadConfig, HeadContext

CHECKPOINT_FORMAT = "alter.diffusion_policy/1"
ADAPTED_FORMAT = "alter.adapted_policy/1"
POLICY_KINDS = ("base", *METHOD_NAMES)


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

    # --- checkpoints -----------------------------------------------------------------------------

    def checkpoint_config(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        kind = {"kind": self.kind} if self.kind != "base" else {}
        return {
            "format": CHECKPOINT_FORMAT,
            **kind,
            "model": self.model_config.to_dict(),
            "eval": self.eval_config.to_dict(),
            **(extra or {}),
        }

    def save(self, path: str | os.PathLike, extra: dict[str, Any] | None = None) -> None:
        """Write DIR/model.safetensors and DIR/config.json."""
        from alter.io import write_json_atomic
        from alter.train import FINAL_WEIGHTS, save_weights

        config = self.checkpoint_config(extra)
        save_weights(self, Path(path) / FINAL_WEIGHTS, config)
        write_json_atomic(Path(path) / "config.json", config)

    @classmethod
    def from_checkpoint(
        cls, path: str | os.PathLike, sampling: EvalConfig | None = None, device: str | torch.device = "cpu"
    ) -> "DiffusionPolicy":
        """Load DIR (its model.safetensors) or one .safetensors file (e.g. DIR/checkpoints/ema_0100000...).

        `sampling` overrides the sampler settings stored in the checkpoint.
        """
        from alter.train import FINAL_WEIGHTS, load_weights

        path = Path(path)
        file = path / FINAL_WEIGHTS if path.is_dir() else path
        state, config = load_weights(file)
        if config.get("format") != CHECKPOINT_FORMAT:
            raise AlterError(f"{file}: format {config.get('format')!r} is not {CHECKPOINT_FORMAT}")
        model = config_from_checkpoint(ModelConfig, config, "model", file)
        sampling = sampling or config_from_checkpoint(EvalConfig, config, "eval", file, {})
        policy = DiffusionPolicy(model, sampling, kind=config.get("kind", "base"))
        _load_tensors(policy, state, file)
        return policy.to(device).eval()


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
    path and sha256 (`save(..., embed_base=False)`, what training writes every checkpoint), or hold
    the base's tensors too (`embed_base=True`, what `alter select --export` writes): either loads
    with `AdaptedPolicy.from_checkpoint` / `load_policy`.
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

    @classmethod
    def from_base(
        cls, base_path: str | os.PathLike, head: "HeadConfig", sampling: EvalConfig | None = None
    ) -> "AdaptedPolicy":
        """A fresh head (Delta == 0) on the frozen base checkpoint DIR (its model.safetensors EMA weights)."""
        from alter.provenance import file_sha256
        from alter.train import FINAL_WEIGHTS, load_weights

        file = _weights_file(base_path)
        state, config = load_weights(file)
        if config.get("format") != CHECKPOINT_FORMAT or config.get("kind", "base") != "base":
            raise AlterError(f"{file}: not a base policy checkpoint (format {config.get('format')!r}, "
                             f"kind {config.get('kind', 'base')!r}); pass the folder `alter pretrain` wrote")  # fmt: skip
        model = config_from_checkpoint(ModelConfig, config, "model", file)
        sampling = sampling or config_from_checkpoint(EvalConfig, config, "eval", file, {})
        reference = {
            "path": str(Path(base_path) / FINAL_WEIGHTS if Path(base_path).is_dir() else base_path),
            "resolved": str(file.resolve()),
            "sha256": file_sha256(file),
        }
        policy = cls(model, head, sampling, reference)
        missing, unexpected = _load_tensors(policy, state, file, strict=False)
        if unexpected or any(not key.startswith("head.") for key in missing):
            raise AlterError(
                f"{file}: base weights do not fit the model config (unexpected {unexpected[:3]})"
            )
        return policy.eval()

    # --- the frozen base and the adapted denoiser -------------------------------------------------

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
        with torch.no_grad():
            base = self.network.encode(obs)
        return AdaptedContext(base, self.head.encode(base, obs))

    def base_prediction(self, x: Tensor, sigma: Tensor, context: AdaptedContext) -> Tensor:
        """D_base(x, sigma, o) of the frozen base, under no_grad."""
        with torch.no_grad():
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

    # --- checkpoints -------------------------------------------------------------------------------

    def checkpoint_config(
        self, extra: dict[str, Any] | None = None, embed_base: bool = False
    ) -> dict[str, Any]:
        base = {"embedded": True} if embed_base else self.base_reference
        return {
            "format": ADAPTED_FORMAT,
            "kind": self.kind,
            "model": self.model_config.to_dict(),
            "head": self.head_config.to_dict(),
            "eval": self.eval_config.to_dict(),
            "base": base,
            **(extra or {}),
        }

    def checkpoint_tensors(self, embed_base: bool = False) -> dict[str, Tensor]:
        """The head's tensors (and, with embed_base, the frozen base's as well)."""
        state = self.state_dict()
        return state if embed_base else {k: v for k, v in state.items() if k.startswith("head.")}

    def save(
        self, path: str | os.PathLike, extra: dict[str, Any] | None = None, embed_base: bool = False
    ) -> None:
        """Write DIR/model.safetensors and DIR/config.json (the base referenced, or embedded)."""
        from alter.io import write_json_atomic
        from alter.train import FINAL_WEIGHTS, save_weights

        config = self.checkpoint_config(extra, embed_base)
        save_weights(self, Path(path) / FINAL_WEIGHTS, config, self.checkpoint_tensors(embed_base))
        write_json_atomic(Path(path) / "config.json", config)

    @classmethod
    def from_checkpoint(
        cls,
        path: str | os.PathLike,
        sampling: EvalConfig | None = None,
        device: str | torch.device = "cpu",
        base_path: str | os.PathLike | None = None,
    ) -> "AdaptedPolicy":
        """Load an adapted checkpoint (DIR or a .safetensors file); a referenced base is found by its
        stored path (as given, then resolved) or `base_path`, and must have the stored sha256."""
        from alter.models.residual import HeadConfig
        from alter.train import load_weights

        file = _weights_file(path)
        state, config = load_weights(file)
        if config.get("format") != ADAPTED_FORMAT:
            raise AlterError(f"{file}: format {config.get('format')!r} is not {ADAPTED_FORMAT}")
        model = config_from_checkpoint(ModelConfig, config, "model", file)
        head = config_from_checkpoint(HeadConfig, config, "head", file)
        sampling = sampling or config_from_checkpoint(EvalConfig, config, "eval", file, {})
        reference = config.get("base", {})
        if not reference.get("embedded"):
            base_state, _ = load_weights(_find_base(file, reference, base_path))
            state = {**base_state, **state}
        else:
            reference = {}
        policy = cls(model, head, sampling, reference)
        _load_tensors(policy, state, file)
        return policy.to(device).eval()


def config_from_checkpoint(cls: type, config: dict[str, Any], key: str, file: Path, default: Any = None):
    """cls.from_dict of one section of a checkpoint's config (model, head, eval); AlterError naming the file."""
    value = config.get(key, default)
    fix = "the checkpoint is damaged or not written by alter; rerun the stage that wrote it"
    if not isinstance(value, dict):
        raise AlterError(f"{file}: its config has no '{key}' section; {fix}")
    try:
        return cls.from_dict(value, source=f"{file} {key}")
    except AlterError as error:
        raise AlterError(f"{error}; {fix}") from None


def _load_tensors(module: nn.Module, state: dict[str, Tensor], file: Path, strict: bool = True):
    """module.load_state_dict(state); a tensor of another name, shape or dtype is an AlterError naming the file."""
    expected = module.state_dict()
    for name, tensor in state.items():
        if name in expected and tensor.dtype != expected[name].dtype:
            raise AlterError(
                f"{file}: tensor {name} is {tensor.dtype}, the model holds {expected[name].dtype}"
            )
    try:
        return module.load_state_dict(state, strict=strict)
    except RuntimeError as error:
        detail = " ".join(str(error).split())[:200]
        raise AlterError(
            f"{file}: its tensors do not fit the model its config describes ({detail})"
        ) from None


def _weights_file(path: str | os.PathLike) -> Path:
    from alter.train import FINAL_WEIGHTS

    path = Path(path)
    return path / FINAL_WEIGHTS if path.is_dir() else path


def _find_base(file: Path, reference: dict[str, Any], override: str | os.PathLike | None) -> Path:
    """The referenced base weights: `override`, else the stored path, else the stored resolved path;
    its sha256 must be the stored one."""
    from alter.provenance import file_sha256

    candidates = [_weights_file(override)] if override else []
    candidates += [Path(reference[k]) for k in ("path", "resolved") if reference.get(k)]
    for candidate in candidates:
        if candidate.is_file():
            digest = file_sha256(candidate)
            if digest != reference.get("sha256"):
                raise AlterError(
                    f"{file}: its base {candidate} has sha256 {digest[:12]}..., the head was trained on "
                    f"{str(reference.get('sha256'))[:12]}...; retrain the head or point at the right base"
                )
            return candidate
    raise AlterError(
        f"{file}: cannot find its base policy (looked for {', '.join(map(str, candidates)) or 'nothing'}); "
        "run from the folder it was trained in, or export a self-contained copy with `alter select --export`"
    )


def read_checkpoint_config(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON config stored in a checkpoint (DIR or .safetensors); the whole checkpoint is read, so
    its checksum (tensors and config) is verified before the config is used."""
    from alter.train import load_weights

    return load_weights(_weights_file(path))[1]


def load_policy(
    path: str | os.PathLike, sampling: EvalConfig | None = None, device: str | torch.device = "cpu"
) -> DiffusionPolicy:
    """Any policy checkpoint: base / FS / FT-* (DiffusionPolicy) or ALTER (AdaptedPolicy), by its format."""
    config = read_checkpoint_config(path)
    if config.get("format") == ADAPTED_FORMAT:
        return AdaptedPolicy.from_checkpoint(path, sampling, device)
    return DiffusionPolicy.from_checkpoint(path, sampling, device)


# --- training ---------------------------------------------------------------------------------


def training_inputs(
    policy: DiffusionPolicy, batch: dict[str, Tensor], config: TrainConfig, generator: torch.Generator
) -> tuple[dict[str, Tensor], Tensor]:
    """(normalised observations with train-time augmentation, z-scored action chunks)."""
    obs = policy.observation_tensors(batch)
    if "rgb" in obs:
        images = images_to_float(obs["rgb"])
        obs["rgb"] = random_resized_crop(images, generator) if config.random_crop else images
    return obs, policy.normalisers["actions"].normalise(batch["actions"].float())


def base_denoising_loss(config: TrainConfig):
    """loss_fn(policy, batch, generator): E[lambda(sigma) ||D(x + sigma n, sigma, o) - x||^2] (paper eq. 2).

    With train.cond_dropout > 0 the observation of each row is dropped with that probability
    (classifier-free guidance).
    """

    def loss_fn(policy: DiffusionPolicy, batch: dict[str, Tensor], generator: torch.Generator) -> Tensor:
        obs, x = training_inputs(policy, batch, config, generator)
        rows = x.shape[0]
        drop = None
        if config.cond_dropout > 0:
            drop = (torch.rand(rows, generator=generator) < config.cond_dropout).to(x.device)
        context = policy.encode(obs, drop)
        sigma = edm.sample_training_sigma(rows, generator, config.p_mean, config.p_std).to(x.device)
        noise = torch.randn(x.shape, generator=generator).to(x.device)
        return edm.denoising_loss(lambda y, s: policy.denoiser(y, s, context), x, sigma, noise)

    return loss_fn


def held_out_loss(
    policy: DiffusionPolicy,
    sampler,
    config: TrainConfig,
    batches: int = 24,
    rows: int = 64,
    seed: int = 0,
) -> dict[str, float]:
    """The training objective E[lambda(sigma) ||D(x + sigma n, sigma, o) - x||^2] of any policy (base,
    FS, FT-*, or ALTER's D_base + Delta) on the rows of `sampler` (a ChunkSampler), without gradients
    or augmentation: `batches` fixed batches of `rows`, the same rows, sigmas and noise for every
    policy given the same seed. Returns the mean over batches and their standard deviation."""
    values = []
    was_training = policy.training
    policy.eval()
    try:
        with torch.no_grad():
            for b in range(batches):
                drawn = sampler.sample(rows, [seed, 0, b])
                batch = {k: torch.as_tensor(v) for k, v in drawn.items() if k not in ("stream", "t")}
                generator = torch.Generator().manual_seed(
                    int(np.random.SeedSequence([seed, 1, b]).generate_state(1)[0])
                )
                obs = policy.observation_tensors(batch)
                if "rgb" in obs:
                    obs["rgb"] = images_to_float(obs["rgb"])
                x = policy.normalisers["actions"].normalise(batch["actions"].float())
                sigma = edm.sample_training_sigma(rows, generator, config.p_mean, config.p_std)
                noise = torch.randn(x.shape, generator=generator)
                denoise = policy.denoise_fn(policy.encode(obs))
                values.append(float(edm.denoising_loss(denoise, x, sigma, noise)))
    finally:
        policy.train(was_training)
    return {
        "loss": float(np.mean(values)),
        "batch_std": float(np.std(values)),
        "batches": batches,
        "rows": rows,
    }


def scale_model(scale: str, state_dim: int | None = None, proprio_dim: int | None = None):
    """The scale's ModelConfig with observation sizes filled (flags, else the env's layout)."""
    model = get_scale(scale).model
    changes = {}
    if state_dim is not None:
        changes["state_dim"] = state_dim
    if proprio_dim is not None:
        changes["proprio_dim"] = proprio_dim
    model = model.replace(**changes)
    needs = {"state_dim": "state" in model.obs_keys, "proprio_dim": "proprio" in model.obs_keys}
    if any(needs[key] and getattr(model, key) == 0 for key in needs):
        from alter.envs import PROPRIO_DIM, STATE_DIM

        env_dims = {"state_dim": STATE_DIM, "proprio_dim": PROPRIO_DIM}
        model = model.replace(**{k: env_dims[k] for k in needs if needs[k] and getattr(model, k) == 0})
    return model


def build_policy(
    model: ModelConfig, sampling: EvalConfig, sampler, data_dims: dict[str, int] | None = None
) -> DiffusionPolicy:
    """A fresh policy sized to the data (state/proprio/image dims) with normalisers fitted on it."""
    from alter.data.sampler import normalisers_from

    model = model.replace(**(data_dims or {}))
    policy = DiffusionPolicy(model, sampling)
    for key, normaliser in normalisers_from(sampler).items():
        if key in policy.normalisers:
            policy.normalisers[key].load_state_dict(normaliser.state_dict())
    return policy


def pretrain_base(
    data: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    model: ModelConfig,
    train_config: TrainConfig,
    sampling: EvalConfig,
    seed: int = 0,
    threads: int | None = None,
    device: str = "cpu",
    progress: bool = True,
    scale: str | None = None,
    restart_changed: bool = False,
    overrides: Sequence[str] = (),
):
    """Read demos, fit normalisers, train the base policy with the EDM loss; returns the TrainResult.

    `restart_changed`: a run of another config, seed or data in out_dir is deleted, not refused.
    `overrides`: the KEY=VALUE changes that made model/train_config/sampling from `scale` (recorded)."""
    from alter.data.sampler import ChunkSampler, observation_dims, read_streams
    from alter.logs import stage
    from alter.provenance import input_hashes
    from alter.train import check_resume_state, train

    if threads:
        torch.set_num_threads(threads)
    check_resume_state(
        out_dir, restart_changed
    )  # before the data is read: a damaged run folder fails at once
    # one stage, logged when it ends: an input refused on the way (data, resume state) is the only line
    with stage(f"pretrain base policy on {len(data)} demo file(s), {train_config.steps} steps -> {out_dir}"):
        streams = read_streams(data, model.obs_keys)
        sampler = ChunkSampler(streams, model.horizon)
        dims = observation_dims(streams)
        if "rgb" in model.obs_keys and dims.get("image_size") != model.image_size:
            raise AlterError(
                f"{data[0]}: images are {dims.get('image_size')} px but model.image_size = {model.image_size}; "
                "collect at that size or change the scale"
            )
        torch.manual_seed(seed)
        policy = build_policy(model, sampling, sampler, dims)
        extra = {
            "data": {
                "files": input_hashes(list(data)),
                "streams": len(streams),
                "samples": sampler.n_samples,
            },
            "scale": scale,
            **({"overrides": list(overrides)} if overrides else {}),
        }
        batch_size = train_config.batch_size

        def sample_batch(step: int) -> dict[str, np.ndarray]:
            batch = sampler.sample(batch_size, seed=[seed, 1, step])
            return {k: v for k, v in batch.items() if k not in ("stream", "t")}

        return train(
            policy,
            base_denoising_loss(train_config),
            sample_batch,
            train_config,
            out_dir,
            checkpoint_config=policy.checkpoint_config(extra),
            seed=seed,
            threads=threads,
            device=device,
            progress=progress,
            description="pretrain",
            restart_changed=restart_changed,
        )


# --- benchmark --------------------------------------------------------------------------------


def synthetic_streams(model: ModelConfig, episodes: int = 8, length: int = 100, seed: int = 0):
    """Random in-memory streams with the model's observation shapes (for benchmarks)."""
    from alter.data.sampler import Stream

    rng = np.random.default_rng(seed)
    streams = []
    for index in range(episodes):
        obs = {}
        if "state" in model.obs_keys:
            obs["state"] = rng.normal(size=(length, model.state_dim)).astype(np.float32)
        if "proprio" in model.obs_keys:
            obs["proprio"] = rng.normal(size=(length, model.proprio_dim)).astype(np.float32)
        if "rgb" in model.obs_keys:
            size = model.image_size
            obs["rgb"] = rng.integers(0, 256, (length, size, size, 3), dtype=np.uint8)
        actions = rng.uniform(-1, 1, (length, ACTION_DIM)).astype(np.float32)
        streams.append(Stream("bench", f"m{index % 2}", f"bench:{index}", 0, obs, actions))
    return streams


BATCHED_CHUNKS = 16  # observations per act() call in the batched latency figure


def benchmark(
    model: ModelConfig,
    train_config: TrainConfig,
    sampling: EvalConfig,
    train_steps: int,
    batch_size: int,
    act_repeats: int = 20,
    threads: int | None = None,
    head_sizes: Sequence[str] = (),
) -> dict[str, Any]:
    """Training samples/s (the real loop: loss, AdamW, EMA, prefetch) and inference latency on this CPU;
    with `head_sizes`, ALTER's chunk latency with a head of each size on the same base."""
    import tempfile
    import time

    from alter.data.sampler import ChunkSampler
    from alter.models.dit import parameter_breakdown
    from alter.train import train

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    sampler = ChunkSampler(synthetic_streams(model), model.horizon)
    policy = build_policy(model, sampling, sampler)
    config = train_config.replace(
        steps=train_steps + 3, batch_size=batch_size, checkpoint_every=10**9, log_every=1
    )
    starts: dict[int, float] = {}

    def sample_batch(step: int) -> dict[str, np.ndarray]:
        starts[step - 1] = time.perf_counter()  # batch k + 1 is prefetched when step k starts
        batch = sampler.sample(batch_size, seed=[0, step])
        return {k: v for k, v in batch.items() if k not in ("stream", "t")}

    with tempfile.TemporaryDirectory() as scratch:
        result = train(
            policy,
            base_denoising_loss(config),
            sample_batch,
            config,
            scratch,
            progress=False,
            threads=threads,
        )
    train_seconds = starts[train_steps + 1] - starts[1]  # steps 1 .. train_steps (step 0 warms up)
    policy.eval()
    obs = sampler.sample(2, seed=1)
    single = [{k: obs[k][0] for k in model.obs_keys}]
    pair = [single[0], {k: obs[k][1] for k in model.obs_keys}]
    policy.act(single, generator=0)  # warm-up

    def timed(fn, repeats: int) -> float:
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        return (time.perf_counter() - start) / repeats * 1e3

    with torch.no_grad():
        tensors = policy.stack_observations(single)
        context = policy.network.cache_keys_values(policy.encode(tensors))  # as the sampler calls it
        x = torch.randn(1, model.horizon, model.action_dim)
        sigma = torch.ones(1)
        encode_ms = timed(lambda: policy.encode(tensors), act_repeats)
        call_ms = timed(lambda: policy.denoiser(x, sigma, context), act_repeats * 5)
    chunk_ms = timed(lambda: policy.act(single, generator=0), act_repeats)
    pair_ms = timed(lambda: policy.act(pair, generator=0), act_repeats)
    # many episodes' agents in one call: per-call overheads amortise, FLOPs dominate
    crowd = [single[0]] * BATCHED_CHUNKS
    crowd_ms = timed(lambda: policy.act(crowd, generator=0), max(3, act_repeats // 4))
    adapted = {}
    for size in head_sizes:  # ALTER: the same base plus a coordination head of each size
        from alter.models.sizing import head_config

        alter_policy = AdaptedPolicy(model, head_config(model, size), sampling)
        alter_policy.load_state_dict(policy.state_dict(), strict=False)
        alter_policy.eval()
        alter_policy.act(single, generator=0)  # warm-up
        alter_ms = timed(lambda p=alter_policy: p.act(single, generator=0), act_repeats)
        alter_pair_ms = timed(lambda p=alter_policy: p.act(pair, generator=0), act_repeats)
        alter_crowd_ms = timed(lambda p=alter_policy: p.act(crowd, generator=0), max(3, act_repeats // 4))
        adapted[size] = {
            "trainable_parameters": sum(p.numel() for p in alter_policy.head.parameters()),
            "chunk_ms": alter_ms,
            "two_agent_chunks_ms": alter_pair_ms,
            "chunk_ms_vs_base": alter_ms / chunk_ms,
            f"chunks_x{BATCHED_CHUNKS}_ms": alter_crowd_ms,
            f"chunks_x{BATCHED_CHUNKS}_ms_vs_base": alter_crowd_ms / crowd_ms,
        }
    return {
        "parameters": parameter_breakdown(policy.network),
        "train": {
            "batch_size": batch_size,
            "steps_timed": train_steps,
            "samples_per_s": train_steps * batch_size / train_seconds,
            "s_per_step": train_seconds / train_steps,
            # share of the loop's wall time not spent blocked on the prefetched batch (target >= 0.9)
            "compute_fraction": 1.0 - result.data_wait_s / result.wall_time_s,
            "data_wait_ms_per_step": 1e3 * result.data_wait_s / (train_steps + 3),
        },
        "inference": {
            "sampler": sampling.sampler,
            "sampler_steps": sampling.steps,
            "denoiser_calls_per_chunk": edm.denoiser_calls(sampling.sampler, sampling.steps),
            "encode_ms": encode_ms,
            "denoiser_call_ms": call_ms,
            "chunk_ms": chunk_ms,
            "two_agent_chunks_ms": pair_ms,
            f"chunks_x{BATCHED_CHUNKS}_ms": crowd_ms,
        },
        "alter_inference": adapted,
        "threads": torch.get_num_threads(),
    }


def export_policy(
    checkpoint: str | os.PathLike, out_dir: str | os.PathLike, extra: dict[str, Any] | None = None
) -> DiffusionPolicy:
    """A self-contained copy of any checkpoint as OUT/model.safetensors + OUT/config.json.

    ALTER checkpoints get the frozen base's tensors embedded (the reference is kept as
    `base_reference`), so the export loads without the base folder; the rest of the stored config
    (training, data, step) is kept, with `extra` added.
    """
    config = read_checkpoint_config(checkpoint)
    policy = load_policy(checkpoint)
    reserved = ("format", "kind", "model", "eval", "head", "base")
    keep = {k: v for k, v in config.items() if k not in reserved} | dict(extra or {})
    if isinstance(policy, AdaptedPolicy):
        keep["base_reference"] = config.get("base", {})
        policy.save(out_dir, keep, embed_base=True)
    else:
        policy.save(out_dir, keep)
    return policy
