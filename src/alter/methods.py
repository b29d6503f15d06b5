"""ALTER and its three baselines (paper Sec. V-B, V-C, VI-B) as data for the one training loop.

A method is (where its weights start, which of them train, which data streams feed a batch,
which loss); alter.train.train does the rest, the same for all four:

    method     starts from                       trains          batch (paper scale)          loss
    ALTER      frozen base + zero coordination   the head only   256 collab + 256 replay      L_coord + lambda_ret L_replay
               head (Delta == 0)
    FS         a fresh DiT, widths matched to    everything      256 collab + 256 replay      denoising, one mean over the batch
               base + head (alter.models.sizing)
    FT-mixed   the base's EMA weights            everything      256 collab + 256 replay      denoising, one mean over the batch
    FT-multi   the base's EMA weights            everything      256 collab                   denoising

- L_coord (`coordination_loss`) = E[lambda(sigma) ||D_phi(x + sigma n, sigma, o) - x||^2] on the
  two-arm demos: every sample is ONE agent's observation and that agent's own action chunk (the
  sampler pools the agents' streams; no sample holds the partner's observation).
- L_replay (`replay_loss`) = E[lambda(sigma) ||Delta_phi(x + sigma n, sigma, o)||^2] on the replay,
  which is E[||F_phi||^2] exactly because lambda c_out^2 = 1.
- Both use the noise levels of base pretraining (ln sigma ~ N(p_mean, p_std^2)); "||.||^2" is a
  mean over the chunk's H x 7 entries, as in alter.models.edm.denoising_loss.

Data budgets (nested): the collab stream is the first B episodes of the two-arm file (file order,
demo_0 ... demo_{B-1}; `alter demos` writes modes round robin, so B = 20 holds 5 per mode). The
replay holds B single-arm episodes in all, as the paper pairs B two-arm demos with B distilled
rollouts: with F replay files, file i gives its first B // F episodes (+1 for the first B mod F
files), e.g. 10 place-return + 10 wipe-return rollouts at B = 20. FT-multi reads no replay.
"""

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from alter.data.sampler import ChunkSampler, MixedSampler, Stream, read_streams
from alter.errors import AlterError
from alter.models import edm
from alter.models.config import TrainConfig, _Config
from alter.study import METHODS, PRIMARY_SIZE, Method

COLLAB, REPLAY = 0, 1  # batch["source"]: which stream a row came from


def get_method(name: str) -> Method:
    if name not in METHODS:
        raise AlterError(f"method {name!r}: choose from {', '.join(METHODS)}")
    return METHODS[name]


@dataclass(frozen=True)
class AdaptConfig(_Config):
    """The training keys of the `adapt` section (workflow/schemas/adapt.schema.yaml; defaults = `default`)."""

    retention_weight: float = 1.0  # lambda_ret
    steps: int = 1800
    collab_batch: int = 64  # two-arm rows per step
    replay_batch: int = 64  # replay rows per step (methods with replay)
    checkpoint_every: int = 600
    log_every: int = 20
    size: str = PRIMARY_SIZE  # head size of the main comparison (FS is matched to base + this head)
    lr: dict = field(default_factory=dict)  # method -> its peak lr; a method not named: train.lr
    zero_head_inputs: bool = False  # ALTER's head starts with its input pathways at zero too (HeadConfig)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.lr) - set(METHODS))
        if unknown:
            raise AlterError(f"adapt.lr names method {unknown[0]!r}: choose from {', '.join(METHODS)}")
        if self.checkpoint_every % self.log_every:
            raise AlterError(
                f"adapt.checkpoint_every = {self.checkpoint_every} is not a multiple of "
                f"adapt.log_every = {self.log_every}"
            )

    def train_config(self, base: TrainConfig, method: Method, steps: int | None = None) -> TrainConfig:
        """The scale's TrainConfig (lr schedule, weight decay, clipping, EMA, noise levels) with this run's
        length and the method's peak lr (adapt.lr, else train.lr); the warm-up is capped at a tenth of the run."""
        steps = steps or self.steps
        every = min(self.checkpoint_every, steps)
        log_every = min(self.log_every, every)
        every -= every % log_every
        batch = self.collab_batch + (self.replay_batch if method.uses_replay else 0)
        return base.replace(
            steps=steps,
            lr=float(self.lr.get(method.name, base.lr)),
            batch_size=batch,
            checkpoint_every=every,
            log_every=log_every,
            cond_dropout=0.0,
            warmup_steps=min(base.warmup_steps, steps // 10),
        )


ADAPT_TRAIN_KEYS = tuple(AdaptConfig.__dataclass_fields__)


def adapt_section(config: dict[str, Any]) -> dict[str, Any]:
    """The `adapt` section of a loaded scale config, validated and filled from adapt.schema.yaml."""
    return _schema_section(config.get("adapt", {}), "adapt")


def panels_section(config: dict[str, Any]) -> dict[str, Any]:
    """The `panels` section of a loaded scale config, validated and filled from adapt.schema.yaml."""
    return _schema_section(config.get("panels", {}), "panels")


def _schema_section(values: dict[str, Any], name: str) -> dict[str, Any]:
    """Validate a copy of `values` against adapt.schema.yaml#/$defs/NAME, filling its defaults."""
    import copy

    from alter.config import SCHEMA_DIR, _describe, _read_yaml, _validator_with_defaults

    fragment = _read_yaml(SCHEMA_DIR / "adapt.schema.yaml")["$defs"][name]
    values = copy.deepcopy(values)
    errors = sorted(
        _validator_with_defaults()(fragment).iter_errors(values), key=lambda e: list(e.absolute_path)
    )
    if errors:
        raise AlterError(f"{name}: {_describe(errors[0])}")
    return values


def adapt_config(scale: str, overrides: Sequence[str] = ()) -> AdaptConfig:
    """The AdaptConfig of a scale (its `adapt` section; schema defaults where the scale has none), with
    dotted KEY=VALUE overrides."""
    from alter.config import load_config

    section = adapt_section(load_config(scale, tuple(overrides)))
    return AdaptConfig.from_dict({k: v for k, v in section.items() if k in ADAPT_TRAIN_KEYS}, "adapt")


# --- data: nested budgets ----------------------------------------------------------------------


def first_episodes(path: str | os.PathLike, obs_keys: Sequence[str], episodes: int) -> list[Stream]:
    """The agent streams of the first `episodes` episodes of a file (file order demo_0, demo_1, ...)."""
    streams = read_streams([path], obs_keys)
    names = sorted({s.episode for s in streams}, key=lambda e: int(e.rsplit("demo_", 1)[-1]))
    if len(names) < episodes:
        raise AlterError(
            f"{path}: holds {len(names)} episodes, the budget needs {episodes}; collect more "
            "(alter demos / alter distill --episodes)"
        )
    keep = set(names[:episodes])
    return [s for s in streams if s.episode in keep]


def replay_shares(budget: int, n_files: int) -> list[int]:
    """Episodes per replay file: B in all, B // F each and one more for the first B mod F files."""
    return [budget // n_files + (1 if i < budget % n_files else 0) for i in range(n_files)]


@dataclass
class AdaptationData:
    collab: list[Stream]
    replay: list[Stream]
    collab_file: str
    replay_files: list[str]
    replay_episodes: list[int]  # per replay file

    def describe(self) -> dict[str, Any]:
        from alter.provenance import file_sha256

        return {
            "collab": {"file": self.collab_file, "sha256": file_sha256(self.collab_file),
                       "episodes": len({s.episode for s in self.collab}), "streams": len(self.collab)},
            "replay": [
                {"file": f, "sha256": file_sha256(f), "episodes": n}
                for f, n in zip(self.replay_files, self.replay_episodes, strict=True)
            ],
        }  # fmt: skip


def adaptation_data(
    method: Method,
    collab: str | os.PathLike,
    budget: int,
    replay: Sequence[str | os.PathLike],
    obs_keys: Sequence[str],
) -> AdaptationData:
    """The budget's two-arm streams and (for methods with replay) its replay streams."""
    if budget < 1:
        raise AlterError(f"--budget {budget}: must be at least 1")
    collab_streams = first_episodes(collab, obs_keys, budget)
    if max(s.agent for s in collab_streams) < 1:
        raise AlterError(f"{collab}: single-agent episodes; --collab takes the two-arm demos")
    replay_files = [str(f) for f in replay] if method.uses_replay else []
    if method.uses_replay and not replay_files:
        raise AlterError(f"{method.name} trains on policy-distilled replay: pass --replay FILE.hdf5 ...")
    shares = replay_shares(budget, len(replay_files)) if replay_files else []
    replay_streams: list[Stream] = []
    for path, share in zip(replay_files, shares, strict=True):
        if share == 0:
            continue
        streams = first_episodes(path, obs_keys, share)
        if any(s.agent > 0 for s in streams):
            raise AlterError(f"{path}: multi-agent episodes; --replay takes single-arm replay files")
        replay_streams += streams
    return AdaptationData(collab_streams, replay_streams, str(collab), replay_files, shares)


def batch_sampler(
    method: Method, data: AdaptationData, horizon: int, config: AdaptConfig, seed: int
) -> Callable[[int], dict[str, np.ndarray]]:
    """sample_batch(step) for alter.train.train: collab rows first (source 0), then replay rows (source 1)."""
    collab = ChunkSampler(data.collab, horizon)
    if method.uses_replay:
        mixed = MixedSampler(
            [(collab, config.collab_batch), (ChunkSampler(data.replay, horizon), config.replay_batch)]
        )

        def sample_batch(step: int) -> dict[str, np.ndarray]:
            batch = mixed.sample([seed, 2, step])
            return {k: v for k, v in batch.items() if k not in ("stream", "t")}

    else:

        def sample_batch(step: int) -> dict[str, np.ndarray]:
            batch = collab.sample(config.collab_batch, [seed, 2, step])
            batch = {k: v for k, v in batch.items() if k not in ("stream", "t")}
            batch["source"] = np.full(config.collab_batch, COLLAB)
            return batch

    return sample_batch


# --- losses ------------------------------------------------------------------------------------


def coordination_loss(denoised: Tensor, x: Tensor, sigma: Tensor) -> Tensor:
    """L_coord = E[lambda(sigma) ||D_phi(x + sigma n, sigma, o) - x||^2] (D_phi = D_base + Delta_phi)."""
    s = edm._per_sample(sigma, x)
    return (edm.loss_weight(s) * (denoised - x) ** 2).mean()


def replay_loss(raw: Tensor) -> Tensor:
    """L_replay = E[lambda(sigma) ||Delta_phi||^2] = E[||F_phi||^2], since Delta = c_out F and lambda c_out^2 = 1."""
    return (raw**2).mean()


def alter_loss_terms(
    policy, batch: dict[str, Tensor], config: TrainConfig, retention_weight: float, generator: torch.Generator
) -> dict[str, Tensor]:
    """{"coordination", "replay", "total"} of one batch: one base pass (no_grad) and one head pass for all rows."""
    from alter.pretrain import training_inputs

    obs, x = training_inputs(policy, batch, config, generator)
    rows = x.shape[0]
    is_replay = (batch["source"] == REPLAY).to(x.device)
    sigma = edm.sample_training_sigma(rows, generator, config.p_mean, config.p_std).to(x.device)
    noise = torch.randn(x.shape, generator=generator).to(x.device)
    noised = x + edm._per_sample(sigma, x) * noise
    context = policy.encode(obs)
    d_base = policy.base_prediction(noised, sigma, context)
    raw = policy.head.raw(noised, sigma, d_base, context.head)
    denoised = d_base + edm.c_out(edm._per_sample(sigma, x), policy.model_config.sigma_data) * raw
    collab = ~is_replay
    coordination = (
        coordination_loss(denoised[collab], x[collab], sigma[collab]) if collab.any() else x.new_zeros(())
    )
    if is_replay.any() and policy.frozen_encoding is not None:
        # hold_base_on_replay: lambda ||D_phi - D_frozen||^2 = ||F + (D_base - D_frozen) / c_out||^2, the
        # replay penalty on the whole adapted denoiser (with the base's encoding frozen it is ||F||^2)
        rows_obs = {key: value[is_replay] for key, value in obs.items()}
        reference = policy.frozen_base_prediction(noised[is_replay], sigma[is_replay], rows_obs)
        c_out = edm.c_out(edm._per_sample(sigma[is_replay], x), policy.model_config.sigma_data)
        replay = replay_loss(raw[is_replay] + (d_base[is_replay] - reference) / c_out)
    else:
        replay = replay_loss(raw[is_replay]) if is_replay.any() else x.new_zeros(())
    return {"coordination": coordination, "replay": replay, "total": coordination + retention_weight * replay}


def alter_loss(config: TrainConfig, retention_weight: float):
    """loss_fn for alter.train.train: L = L_coord + lambda_ret L_replay (paper Sec. V-B)."""

    def loss_fn(policy, batch: dict[str, Tensor], generator: torch.Generator) -> Tensor:
        return alter_loss_terms(policy, batch, config, retention_weight, generator)["total"]

    return loss_fn


def method_loss(method: Method, config: TrainConfig, retention_weight: float):
    """ALTER's objective, or the plain EDM denoising loss (one mean over every row of the batch)."""
    from alter.pretrain import base_denoising_loss

    return alter_loss(config, retention_weight) if method.loss == "alter" else base_denoising_loss(config)


# --- models ------------------------------------------------------------------------------------


@dataclass
class MethodModel:
    policy: Any  # AdaptedPolicy (ALTER) or DiffusionPolicy (FS, FT-*)
    trainable: list[torch.nn.Parameter]
    checkpoint_tensors: Callable | None  # what the checkpoints hold (ALTER: the head only)
    info: dict[str, Any]  # goes into the checkpoint config


def build_model(
    method: Method,
    base_dir: str | os.PathLike,
    size: str,
    data: AdaptationData,
    seed: int,
    zero_head_inputs: bool = False,
    tune_base_encoder: bool = False,
    hold_base_on_replay: bool = False,
) -> MethodModel:
    """The starting weights and the trainable set of a method (`zero_head_inputs`: AdaptConfig's;
    `tune_base_encoder`: ALTER's head and the base's observation encoding, a diagnostic variant;
    `hold_base_on_replay`: its replay term on D_phi - D_base as pretrained, not Delta only). ALTER-enc
    (Method.tunes_base_encoding) is ALTER with both."""
    from alter.checkpoints import fresh_adapted_policy, load_diffusion_policy
    from alter.data.sampler import observation_dims
    from alter.models.sizing import base_parameters, head_config, head_parameters, match_from_scratch
    from alter.pretrain import build_policy

    torch.manual_seed(seed)
    base = load_diffusion_policy(base_dir)
    if base.kind != "base":
        raise AlterError(f"{base_dir}: a {base.kind} policy; --base takes the pretrained base policy")
    model = base.model_config
    head = head_config(model, size)
    if tune_base_encoder and method.start != "base+head":
        raise AlterError(f"--tune-base-encoder: {method.name} has no frozen base (ALTER only)")
    tune_base_encoder = tune_base_encoder or method.tunes_base_encoding
    hold_base_on_replay = hold_base_on_replay or method.tunes_base_encoding
    if method.start == "base+head":
        policy = fresh_adapted_policy(base_dir, head.replace(zero_inputs=zero_head_inputs))
        trainable = list(policy.head.parameters())
        if tune_base_encoder:
            trainable += policy.tune_base_encoder()
        if hold_base_on_replay:
            policy.hold_base_on_replay()
        policy.kind = method.name  # ALTER or ALTER-enc
        info = {"head_size": size, "trainable_parameters": sum(p.numel() for p in trainable)}
        if hold_base_on_replay:
            info["hold_base_on_replay"] = True
        return MethodModel(policy, trainable, lambda ema: ema.checkpoint_tensors(), info)
    if method.start == "base":
        base.kind = method.name
        info = {"initialised_from": {"path": str(base_dir), "sha256": _sha(base_dir)}}
        return MethodModel(base, list(base.parameters()), None, info)
    target = base_parameters(model) + head_parameters(model, head)
    match = match_from_scratch(model, target)
    dims = observation_dims(data.collab)
    policy = build_policy(
        match.model, base.eval_config, ChunkSampler(data.collab + data.replay, model.horizon), dims
    )
    policy.kind = method.name
    info = {"fs_match": match.to_dict() | {"head_size": size}}
    return MethodModel(policy, list(policy.parameters()), None, info)


def _sha(base_dir: str | os.PathLike) -> str:
    from alter.checkpoints import weights_file
    from alter.provenance import file_sha256

    return file_sha256(weights_file(base_dir))


# --- the whole run: what `alter adapt` does ----------------------------------------------------


def adapt(
    method_name: str,
    base_dir: str | os.PathLike,
    collab: str | os.PathLike,
    budget: int,
    replay: Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    scale: str,
    size: str | None = None,
    steps: int | None = None,
    seed: int = 0,
    threads: int | None = None,
    device: str | torch.device = "cpu",
    progress: bool = True,
    config: AdaptConfig | None = None,
    restart_changed: bool = False,
    overrides: Sequence[str] = (),
    tune_base_encoder: bool = False,
    hold_base_on_replay: bool = False,
):
    """Train one method on one budget; EMA checkpoints every adapt.checkpoint_every steps (for
    `alter select`). Returns alter.train's TrainResult. `restart_changed`: a run of another config,
    seed, base or data in out_dir is deleted, not refused. `overrides`: dotted KEY=VALUE changes of
    the scale's config (e.g. train.lr=0.003, adapt.collab_batch=32), recorded in the checkpoint.
    `tune_base_encoder` (ALTER only): the base's observation tokeniser and encoder train beside the
    head (AdaptedPolicy.tune_base_encoder), a diagnostic variant, not the paper's method;
    `hold_base_on_replay` (with it): the replay term holds D_phi at the pretrained base's D_base, so
    the tuned encoding is held on source inputs too (AdaptedPolicy.hold_base_on_replay)."""
    from alter.logs import stage
    from alter.models.config import get_scale
    from alter.train import check_resume_state, train

    if threads:
        torch.set_num_threads(threads)
    method = get_method(method_name)
    config = config or adapt_config(scale, overrides)
    size = size or config.size
    train_config = config.train_config(get_scale(scale, overrides).train, method, steps)
    check_resume_state(
        out_dir, restart_changed
    )  # before any data is read: a damaged run folder fails at once
    base_model = _base_model(base_dir)
    replay_note = f" + {budget} replay episodes" if method.uses_replay else ""
    # one stage, logged when it ends: an input refused on the way (base, data, run folder) is the only line
    with stage(
        f"adapt {method.name} on {budget} two-arm demos{replay_note}, {train_config.steps} steps -> {out_dir}"
    ):
        data = adaptation_data(method, collab, budget, replay, base_model.obs_keys)
        built = build_model(
            method,
            base_dir,
            size,
            data,
            seed,
            config.zero_head_inputs,
            tune_base_encoder,
            hold_base_on_replay,
        )
        sample_batch = batch_sampler(method, data, base_model.horizon, config, seed)
        extra = {
            "kind": method.name,
            "scale": scale,
            **({"overrides": list(overrides)} if overrides else {}),
            "adapt": {
                "method": method.name,
                "budget": budget,
                "size": size if method.has_head_size else None,  # FT-* have no head to size
                "retention_weight": config.retention_weight if method.loss == "alter" else None,
                "zero_head_inputs": config.zero_head_inputs if method.start == "base+head" else None,
                "collab_batch": config.collab_batch,
                "replay_batch": config.replay_batch if method.uses_replay else 0,
                **built.info,
            },
            "data": data.describe(),
        }
        checkpoint_config = built.policy.checkpoint_config(extra)
        loss_fn = method_loss(method, train_config, config.retention_weight)
        return train(
            built.policy,
            loss_fn,
            sample_batch,
            train_config,
            out_dir,
            trainable=built.trainable,
            checkpoint_config=checkpoint_config,
            seed=seed,
            threads=threads,
            device=device,
            progress=progress,
            description=f"adapt {method.name}",
            checkpoint_tensors=built.checkpoint_tensors,
            restart_changed=restart_changed,
        )


def _base_model(base_dir: str | os.PathLike):
    from alter.checkpoints import config_from_checkpoint, read_checkpoint_config, weights_file
    from alter.models.config import ModelConfig

    return config_from_checkpoint(
        ModelConfig, read_checkpoint_config(base_dir), "model", weights_file(base_dir)
    )
