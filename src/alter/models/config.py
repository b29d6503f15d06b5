"""Model, training and evaluation settings of the diffusion policy, and their values per scale.

The per-scale values live in the scale files workflow/config/SCALE.yaml (`get_scale` reads them);
workflow/schemas/policy.schema.yaml holds the keys and their defaults, which are also the defaults of
these dataclasses (tests/test_train.py checks that they agree).
Configs are plain frozen dataclasses so a checkpoint's config.json rebuilds the model without code
evaluation: `ModelConfig.from_dict(json.load(...))`.
"""

import dataclasses
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Self

from alter.devices import AMP_MODES  # TrainConfig.amp: the precision of a CUDA step
from alter.errors import AlterError

OBS_KEYS = ("rgb", "state", "proprio")
OBS_NORMS = ("zscore", "range")  # ModelConfig.obs_norm: how low-dimensional observations are scaled
STATE_TOKENIZERS = ("mlp", "objects")  # ModelConfig.state_tokenizer: one MLP, or one per object group
SAMPLER_NAMES = ("heun", "euler")
LR_SCHEDULES = ("constant", "cosine")


def _has_type(value: Any, annotation: Any) -> bool:
    """Whether a config value (as JSON or YAML gives it, lists made tuples) fits a field's annotation."""
    if isinstance(annotation, types.UnionType):
        return any(_has_type(value, option) for option in annotation.__args__)
    if annotation is type(None):
        return value is None
    if typing.get_origin(annotation) is tuple:
        return isinstance(value, tuple) and all(_has_type(v, typing.get_args(annotation)[0]) for v in value)
    if annotation is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, annotation) if isinstance(annotation, type) else True


def _tuples(value: Any) -> Any:
    """JSON's and YAML's lists as tuples, nested lists too."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list | tuple) else value


def _type_name(annotation: Any) -> str:
    return annotation.__name__ if isinstance(annotation, type) else str(annotation)


class _Config:
    """from_dict / to_dict with a one-line error for an unknown key."""

    @classmethod
    def from_dict(cls, values: dict[str, Any], source: str = "config") -> Self:
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        unknown = sorted(set(values) - names)
        if unknown:
            raise AlterError(f"{source}: unknown key {unknown[0]}; allowed: {', '.join(sorted(names))}")
        values = {k: _tuples(v) for k, v in values.items()}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if f.name in values and not _has_type(values[f.name], f.type):
                raise AlterError(
                    f"{source}: {f.name} = {values[f.name]!r} is not of type {_type_name(f.type)}"
                )
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)  # type: ignore[call-overload]
        return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    def replace(self, **changes: Any) -> Self:
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


@dataclass(frozen=True)
class ModelConfig(_Config):
    """Base denoiser: observation tokenisers + DiT trunk (see alter.models.dit)."""

    obs_keys: tuple[str, ...] = ("state", "proprio")  # which of rgb / state / proprio the policy sees
    image_size: int = 128  # square RGB input; (size/32)^2 image tokens
    resnet_width: int = 64  # ResNet-18 stem width (64 = the standard 64-128-256-512 channels)
    state_dim: int = 0  # filled from the data at pretraining
    proprio_dim: int = 0  # filled from the data at pretraining
    # how `state` and `proprio` are scaled before the tokenisers (alter.data.sampler.Normaliser):
    # "zscore" (mean / std) or "range" (the training data's min-max mapped onto [-1, 1])
    obs_norm: str = "zscore"
    state_tokens: int = 4  # tokens made from the `state` vector
    # the state tokeniser's MLP also reads proprio, so its first layer can form object-minus-gripper
    # offsets directly (a closed-loop reach needs them; the proprio token stays as well)
    state_with_proprio: bool = False
    # "mlp": one MLP reads the whole state; "objects": one MLP per object group of `state_groups` (each
    # with proprio, as above) makes state_tokens / len(state_groups) tokens, so an object that a
    # source scene never showed beside the others enters through its own tokens (docs/policy.md)
    state_tokenizer: str = "mlp"
    state_groups: tuple[tuple[int, ...], ...] = ()  # indices into `state` per group; filled at pretraining
    d_model: int = 128
    depth: int = 2  # encoder blocks = decoder blocks
    heads: int = 4
    ff_dim: int = 512
    horizon: int = 20  # prediction horizon H (action-chunk length)
    action_dim: int = 7  # x_dim: 6-D delta pose + gripper
    noise_embed_dim: int = 16  # Fourier features of c_noise before the MLP
    cross_attention: bool = False  # decoder blocks also attend to the encoder tokens
    dropout: float = 0.0
    sigma_data: float = 1.0

    def __post_init__(self) -> None:
        bad = [key for key in self.obs_keys if key not in OBS_KEYS]
        if bad or not self.obs_keys:
            raise AlterError(f"model.obs_keys = {list(self.obs_keys)}: choose from {', '.join(OBS_KEYS)}")
        if self.obs_norm not in OBS_NORMS:
            raise AlterError(f"model.obs_norm = {self.obs_norm!r}: choose from {', '.join(OBS_NORMS)}")
        if self.state_tokenizer not in STATE_TOKENIZERS:
            raise AlterError(
                f"model.state_tokenizer = {self.state_tokenizer!r}: choose from {', '.join(STATE_TOKENIZERS)}"
            )
        if self.state_groups and self.state_tokens % len(self.state_groups):
            raise AlterError(
                f"model.state_tokens = {self.state_tokens} is not divisible by the {len(self.state_groups)} "
                "object groups of model.state_tokenizer = objects"
            )
        if self.d_model % self.heads:
            raise AlterError(f"model.d_model = {self.d_model} is not divisible by model.heads = {self.heads}")


@dataclass(frozen=True)
class TrainConfig(_Config):
    """One training run (alter.train.train): AdamW (constant or cosine lr), EMA, periodic EMA checkpoints."""

    steps: int = 3000
    batch_size: int = 256
    lr: float = 2e-4
    lr_schedule: str = "constant"  # or "cosine": lr decays to 0 at the last step (alter.train.lr_at)
    warmup_steps: int = 0  # linear warm-up from 0 over the first steps
    weight_decay: float = 1e-4
    grad_clip: float = 10.0
    ema_decay: float = 0.999
    ema_warmup: bool = True  # decay_n = min(ema_decay, (1 + n) / (10 + n)); off = the paper's plain EMA
    checkpoint_every: int = 500  # EMA checkpoint (safetensors) and resumable state every K steps
    log_every: int = 50  # rows of loss.csv
    cond_dropout: float = 0.0  # classifier-free guidance: drop the observation with this probability
    random_crop: bool = True  # random resized crop (area 0.8-1.0) of images, training only
    p_mean: float = -1.2  # ln sigma ~ N(p_mean, p_std^2)
    p_std: float = 1.2
    # precision of a CUDA step (alter.devices.AMP_MODES): auto = TF32 + bf16 autocast of the forward
    # and loss where supported, tf32 = no autocast, fp32 = neither; the CPU always computes in float32
    amp: str = "auto"

    def __post_init__(self) -> None:
        if self.amp not in AMP_MODES:
            raise AlterError(f"train.amp = {self.amp!r}: choose from {', '.join(AMP_MODES)}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise AlterError(
                f"train.lr_schedule = {self.lr_schedule!r}: choose from {', '.join(LR_SCHEDULES)}"
            )
        if self.checkpoint_every % self.log_every:
            raise AlterError(
                f"train.checkpoint_every = {self.checkpoint_every} is not a multiple of train.log_every = "
                f"{self.log_every} (a resumed run's loss.csv rows would not line up)"
            )


@dataclass(frozen=True)
class EvalConfig(_Config):
    """Receding-horizon execution and the ODE sampler used by DiffusionPolicy.act."""

    sampler: str = "heun"  # heun (Karras Algorithm 1) or euler
    steps: int = 10  # sampler steps N (Heun: 2N - 1 denoiser calls)
    guidance: float = 1.0  # classifier-free guidance weight (1 = off; needs train.cond_dropout > 0)
    noise_scale: float = 1.0  # initial noise as a fraction of sigma_max (1 = the exact sampler)
    replan_every: int = 15  # execute this many actions of each chunk, then replan
    max_steps: int | None = None  # episode cap in env steps; None = the env's own max_steps

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLER_NAMES:
            raise AlterError(f"eval.sampler = {self.sampler!r}: choose from {', '.join(SAMPLER_NAMES)}")
        if not 0.0 <= self.noise_scale <= 1.0:
            raise AlterError(f"eval.noise_scale = {self.noise_scale}: must lie in [0, 1]")


@dataclass(frozen=True)
class Scale:
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model.to_dict(), "train": self.train.to_dict(), "eval": self.eval.to_dict()}


def get_scale(name: str, overrides: Sequence[str] = ()) -> Scale:
    """The model, train and eval settings of a scale (a name or a YAML file), from its config file,
    with dotted KEY=VALUE overrides (alter.config.load_config)."""
    from alter.config import load_config

    config = load_config(name, tuple(overrides))
    return Scale(
        model=ModelConfig.from_dict(config["model"], "model"),
        train=TrainConfig.from_dict(config["train"], "train"),
        eval=EvalConfig.from_dict(config["eval"], "eval"),
    )
