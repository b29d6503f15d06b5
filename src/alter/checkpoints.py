"""Policy checkpoints on disk: the safetensors file, and writing, loading and exporting every policy kind.

A checkpoint is one safetensors file (FOLDER/model.safetensors, or an EMA checkpoint such as
FOLDER/checkpoints/ema_0100000.safetensors) whose metadata holds the JSON config that rebuilds the
policy and `content_sha256`, a checksum of its tensors and config (alter.integrity) verified on
every read; a policy folder has the same config beside it as config.json.

    save_policy(policy, "results/models/base")             # DiffusionPolicy or AdaptedPolicy
    policy = load_policy("results/models/base")            # any kind, by the format in its config

- `load_diffusion_policy`: base, FS, FT-mixed, FT-multi (format alter.diffusion_policy/1);
  `load_adapted_policy`: ALTER (alter.adapted_policy/1), whose referenced base is found by path and
  must have the stored sha256; `fresh_adapted_policy`: a new coordination head on a base folder.
- `export_policy`: a self-contained copy of any checkpoint (ALTER's base embedded).
- `weights_file`: a policy folder or file -> the weights file, the one place that rule lives.
- `save_weights` / `load_weights`: the file format itself (what alter.train writes every checkpoint with).
"""

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, safe_open, save_file
from torch import Tensor, nn

from alter.errors import AlterError
from alter.integrity import tensors_sha256
from alter.io import atomic_path, write_json_atomic
from alter.models.config import EvalConfig, ModelConfig
from alter.policy import ADAPTED_FORMAT, ADAPTED_KINDS, CHECKPOINT_FORMAT, AdaptedPolicy, DiffusionPolicy

if TYPE_CHECKING:
    from alter.models.residual import HeadConfig

FINAL_WEIGHTS = "model.safetensors"
CHECKPOINT_CHECKSUM = "content_sha256"  # safetensors metadata key: tensors_sha256(tensors, config)


# --- the file: safetensors + JSON config + checksum ------------------------------------------


def save_weights(
    module: nn.Module,
    path: str | os.PathLike,
    config: dict[str, Any],
    tensors: dict[str, Tensor] | None = None,
) -> None:
    """state_dict (or the `tensors` given) -> safetensors with `config` (JSON) in the metadata; atomic."""
    tensors = module.state_dict() if tensors is None else tensors
    tensors = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    text = json.dumps(config, sort_keys=True)
    metadata = {"config": text, CHECKPOINT_CHECKSUM: tensors_sha256(tensors, text)}
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=metadata)
        _sort_metadata(tmp)


def _sort_metadata(path: Path) -> None:
    """Rewrite a safetensors header with its metadata keys sorted. safetensors writes the metadata map
    in a random order per call (a Rust HashMap), so the same checkpoint would differ in bytes from one
    save to the next; with the keys sorted, a rerun writes a byte-identical file."""
    with open(path, "r+b") as handle:
        size = int.from_bytes(handle.read(8), "little")
        header = json.loads(handle.read(size))
        header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
        text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode()
        if len(text) > size:  # safetensors' own JSON is as compact: the same length, never longer
            raise AlterError(f"{path}: unexpected safetensors header; cannot sort its metadata")
        handle.seek(8)
        handle.write(text + b" " * (size - len(text)))  # the same padding as safetensors (spaces)


def load_weights(path: str | os.PathLike) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """(state_dict, config) of a safetensors checkpoint written by save_weights, its checksum verified."""
    fix = "delete it and rerun the stage that wrote it"
    if not Path(path).is_file():
        raise AlterError(f"{path}: checkpoint not found; train it first (alter pretrain / alter adapt)")
    try:
        with safe_open(str(path), "pt") as handle:
            metadata = handle.metadata() or {}
        tensors = load_file(str(path))
    except (OSError, SafetensorError, ValueError, RuntimeError) as error:
        detail = str(error).splitlines()[0] if str(error) else error.__class__.__name__
        raise AlterError(
            f"{path}: cannot read the checkpoint ({detail}); checkpoints are safetensors files written by "
            f"alter: {fix}"
        ) from None
    if "config" not in metadata:
        raise AlterError(f"{path}: no config in the safetensors metadata; not written by alter.train")
    if CHECKPOINT_CHECKSUM not in metadata:
        raise AlterError(
            f"{path}: no {CHECKPOINT_CHECKSUM} in its metadata (written by an older alter); {fix}"
        )
    if metadata[CHECKPOINT_CHECKSUM] != tensors_sha256(tensors, metadata["config"]):
        raise AlterError(
            f"{path}: tensors or config do not match its {CHECKPOINT_CHECKSUM}: the file is damaged; {fix}"
        )
    try:
        config = json.loads(metadata["config"])
    except json.JSONDecodeError as error:
        raise AlterError(f"{path}: its config is not valid JSON ({error.msg}); {fix}") from None
    if not isinstance(config, dict):
        raise AlterError(f"{path}: its config is a JSON {type(config).__name__}, not an object; {fix}")
    return tensors, config


def weights_file(path: str | os.PathLike) -> Path:
    """The weights file of a checkpoint: FOLDER/model.safetensors for a folder, else the path itself."""
    path = Path(path)
    return path / FINAL_WEIGHTS if path.is_dir() else path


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


def _find_base(file: Path, reference: dict[str, Any], override: str | os.PathLike | None) -> Path:
    """The referenced base weights: `override`, else the stored path, else the stored resolved path;
    its sha256 must be the stored one."""
    from alter.provenance import file_sha256

    candidates = [weights_file(override)] if override else []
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


# --- policies --------------------------------------------------------------------------------


def save_policy(
    policy: DiffusionPolicy,
    folder: str | os.PathLike,
    extra: dict[str, Any] | None = None,
    embed_base: bool = False,
) -> None:
    """Write FOLDER/model.safetensors and FOLDER/config.json (`extra` added to the policy's config).

    An AdaptedPolicy writes its head's tensors and references the base by path and sha256, or with
    `embed_base` holds the base's tensors too; a DiffusionPolicy writes all its tensors.
    """
    if isinstance(policy, AdaptedPolicy):
        config = policy.checkpoint_config(extra, embed_base)
        tensors = policy.checkpoint_tensors(embed_base)
    else:
        config, tensors = policy.checkpoint_config(extra), None
    save_weights(policy, Path(folder) / FINAL_WEIGHTS, config, tensors)
    write_json_atomic(Path(folder) / "config.json", config)


def load_diffusion_policy(
    path: str | os.PathLike, sampling: EvalConfig | None = None, device: str | torch.device = "cpu"
) -> DiffusionPolicy:
    """A base, FS or FT-* checkpoint: FOLDER (its model.safetensors) or one .safetensors file (e.g.
    FOLDER/checkpoints/ema_0100000.safetensors). `sampling` overrides the stored sampler settings."""
    file = weights_file(path)
    state, config = load_weights(file)
    if config.get("format") != CHECKPOINT_FORMAT:
        raise AlterError(f"{file}: format {config.get('format')!r} is not {CHECKPOINT_FORMAT}")
    model = config_from_checkpoint(ModelConfig, config, "model", file)
    sampling = sampling or config_from_checkpoint(EvalConfig, config, "eval", file, {})
    policy = DiffusionPolicy(model, sampling, kind=config.get("kind", "base"))
    _load_tensors(policy, state, file)
    return policy.to(device).eval()


def fresh_adapted_policy(
    base_path: str | os.PathLike, head: "HeadConfig", sampling: EvalConfig | None = None
) -> AdaptedPolicy:
    """A fresh head (Delta == 0) on the frozen base checkpoint FOLDER (its model.safetensors EMA
    weights) or file; the policy references the base by path (as given for a file), resolved path
    and sha256."""
    from alter.provenance import file_sha256

    file = weights_file(base_path)
    state, config = load_weights(file)
    if config.get("format") != CHECKPOINT_FORMAT or config.get("kind", "base") != "base":
        raise AlterError(f"{file}: not a base policy checkpoint (format {config.get('format')!r}, "
                         f"kind {config.get('kind', 'base')!r}); pass the folder `alter pretrain` wrote")  # fmt: skip
    model = config_from_checkpoint(ModelConfig, config, "model", file)
    sampling = sampling or config_from_checkpoint(EvalConfig, config, "eval", file, {})
    reference = {
        "path": str(file if Path(base_path).is_dir() else base_path),
        "resolved": str(file.resolve()),
        "sha256": file_sha256(file),
    }
    policy = AdaptedPolicy(model, head, sampling, reference)
    missing, unexpected = _load_tensors(policy, state, file, strict=False)
    if unexpected or any(not key.startswith("head.") for key in missing):
        raise AlterError(f"{file}: base weights do not fit the model config (unexpected {unexpected[:3]})")
    return policy.eval()


def load_adapted_policy(
    path: str | os.PathLike,
    sampling: EvalConfig | None = None,
    device: str | torch.device = "cpu",
    base_path: str | os.PathLike | None = None,
) -> AdaptedPolicy:
    """An adapted (ALTER) checkpoint, FOLDER or a .safetensors file; a referenced base is found by
    `base_path`, else its stored path (as given, then resolved), and must have the stored sha256."""
    from alter.models.residual import HeadConfig

    file = weights_file(path)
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
    policy = AdaptedPolicy(model, head, sampling, reference)
    kind = config.get("kind", policy.kind)
    if kind not in ADAPTED_KINDS:
        raise AlterError(f"{file}: kind {kind!r} is not an adapted policy's ({', '.join(ADAPTED_KINDS)})")
    policy.kind = kind
    if config.get("tuned_base_encoder"):  # its checkpoint's base tensors lie over the base's
        policy.tune_base_encoder()
    _load_tensors(policy, state, file)
    return policy.to(device).eval()


def read_checkpoint_config(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON config stored in a checkpoint (DIR or .safetensors); the whole checkpoint is read, so
    its checksum (tensors and config) is verified before the config is used."""
    return load_weights(weights_file(path))[1]


def load_policy(
    path: str | os.PathLike, sampling: EvalConfig | None = None, device: str | torch.device = "cpu"
) -> DiffusionPolicy:
    """Any policy checkpoint: base / FS / FT-* (DiffusionPolicy) or ALTER (AdaptedPolicy), by its format."""
    config = read_checkpoint_config(path)
    if config.get("format") == ADAPTED_FORMAT:
        return load_adapted_policy(path, sampling, device)
    return load_diffusion_policy(path, sampling, device)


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
        save_policy(policy, out_dir, keep, embed_base=True)
    else:
        save_policy(policy, out_dir, keep)
    return policy
