"""Pretraining the base policy: its EDM denoising loss and what `alter pretrain` runs.

- `base_denoising_loss(train_config)`: the loss_fn alter.train.train minimises for the base (paper
  eq. 2), built on `training_inputs` (normalised observations with train-time augmentation,
  z-scored action chunks); FS and FT-* train with it too (alter.methods).
- `held_out_loss`: that objective of any policy on fixed draws of held-out rows, without gradients.
- `scale_model` / `build_policy`: a scale's model config sized to the env, and a fresh policy with
  normalisers fitted on the data.
- `pretrain_base`: read demos, fit normalisers, train, write the run folder.
"""

import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from alter.errors import AlterError
from alter.models import edm
from alter.models.config import EvalConfig, ModelConfig, TrainConfig, get_scale
from alter.models.encoders import images_to_float, random_resized_crop
from alter.policy import DiffusionPolicy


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
    row_groups: Callable[[np.ndarray], list[str]] | None = None,
) -> dict[str, Any]:
    """The training objective E[lambda(sigma) ||D(x + sigma n, sigma, o) - x||^2] of any policy (base,
    FS, FT-*, or ALTER's D_base + Delta) on the rows of `sampler` (a ChunkSampler), without gradients
    or augmentation: `batches` fixed batches of `rows`, the same rows, sigmas and noise for every
    policy given the same seed. Returns the mean over batches and their standard deviation; with
    `row_groups` (a batch's raw `state` rows -> one group name per row) also each group's mean loss
    and its row count under "groups"."""
    values, groups = [], {}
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
                errors = edm.denoising_errors(policy.denoise_fn(policy.encode(obs)), x, sigma, noise)
                values.append(float(errors.mean()))
                if row_groups is not None:
                    per_row = errors.mean(dim=tuple(range(1, errors.dim()))).tolist()
                    for name, value in zip(row_groups(drawn["state"]), per_row, strict=True):
                        groups.setdefault(name, []).append(value)
    finally:
        policy.train(was_training)
    result: dict[str, Any] = {
        "loss": float(np.mean(values)),
        "batch_std": float(np.std(values)),
        "batches": batches,
        "rows": rows,
    }
    if row_groups is not None:
        result["groups"] = {name: {"loss": float(np.mean(v)), "rows": len(v)} for name, v in groups.items()}
    return result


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
    return with_state_groups(model)


def with_state_groups(model: ModelConfig) -> ModelConfig:
    """`model` with the object groups of alter.envs' state layout filled in, where its state tokeniser
    is `objects` and they are not set yet (one clear error for a state of another length)."""
    if "state" not in model.obs_keys or model.state_tokenizer != "objects" or model.state_groups:
        return model
    from alter.envs.observations import STATE_DIM, object_groups

    if model.state_dim != STATE_DIM:
        raise AlterError(
            f"model.state_tokenizer = objects needs the {STATE_DIM}-D state layout of alter.envs; "
            f"the data's state has {model.state_dim} entries (set model.state_tokenizer: mlp)"
        )
    return model.replace(state_groups=object_groups())


def build_policy(
    model: ModelConfig, sampling: EvalConfig, sampler, data_dims: dict[str, int] | None = None
) -> DiffusionPolicy:
    """A fresh policy sized to the data (state/proprio/image dims) with normalisers fitted on it."""
    from alter.data.sampler import normalisers_from

    model = with_state_groups(model.replace(**(data_dims or {})))
    policy = DiffusionPolicy(model, sampling)
    for key, normaliser in normalisers_from(sampler, model.obs_norm).items():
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
    device: str | torch.device = "cpu",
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
