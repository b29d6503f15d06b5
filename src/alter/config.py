"""The pipeline configuration: one YAML file per scale, validated against workflow/schemas/.

The same JSON schema serves Snakemake (`validate` in the Snakefile) and the library, so a bad key
fails the same way in both, with one line that names the key, the value and what is allowed.
Defaults are filled from the schema.
"""

import copy
import re
from pathlib import Path
from typing import Any

import jsonschema
import yaml
from referencing import Registry, Resource

from alter.errors import AlterError

ROOT = Path(__file__).resolve().parents[2]
SCHEMA_DIR = ROOT / "workflow" / "schemas"
CONFIG_DIR = ROOT / "workflow" / "config"
SCALES = ("smoke", "default", "paper", "paper-tiny")


def _read_yaml(path: Path) -> Any:
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise AlterError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise AlterError(f"{path}: is a folder, not a YAML file") from None
    except UnicodeDecodeError as error:
        raise AlterError(f"{path}: not UTF-8 text (byte {error.start}); fix or restore the file") from None
    except yaml.YAMLError as error:
        raise AlterError(f"{path}: not valid YAML ({' '.join(str(error).split())[:200]})") from None
    except RecursionError:
        raise AlterError(f"{path}: not valid YAML (nested too deeply)") from None


def _registry() -> Registry:
    resources = []
    for path in sorted(SCHEMA_DIR.glob("*.schema.yaml")):
        contents = _read_yaml(path)
        contents.setdefault("$schema", "https://json-schema.org/draft/2020-12/schema")
        resources.append((path.resolve().as_uri(), Resource.from_contents(contents)))
    return Registry().with_resources(resources)


def _validator_with_defaults() -> type:
    """A Draft 2020-12 validator that also fills `default` values, as Snakemake's validate does."""
    base = jsonschema.Draft202012Validator
    check_properties = base.VALIDATORS["properties"]

    def properties(validator, props, instance, schema):
        if isinstance(instance, dict):
            for name, sub in props.items():
                if "default" in sub:
                    instance.setdefault(name, copy.deepcopy(sub["default"]))
        yield from check_properties(validator, props, instance, schema)

    return jsonschema.validators.extend(base, {"properties": properties})


def _describe(error: jsonschema.ValidationError) -> str:
    key = ".".join(str(part) for part in error.absolute_path) or "(top level)"
    if error.validator == "additionalProperties":
        allowed = sorted(error.schema.get("properties", {}))
        unknown = sorted(set(error.instance) - set(allowed))
        return f"unknown key {key + '.' if error.absolute_path else ''}{unknown[0]!s}; allowed: {', '.join(allowed)}"
    return f"key {key} = {error.instance!r}: {error.message}"


def validate(config: dict, source: str = "config") -> dict:
    """Validate `config` in place (filling defaults) and return it; AlterError on the first problem."""
    problem = _problem(config)
    if problem:
        raise AlterError(f"{source}: {problem}")
    return config


def _problem(config: dict) -> str | None:
    """The first problem of `config` (schema, then cross-field constraints; defaults filled in place)."""
    schema_path = SCHEMA_DIR / "config.schema.yaml"
    schema = _read_yaml(schema_path)
    schema["$id"] = schema_path.resolve().as_uri()
    validator = _validator_with_defaults()(schema, registry=_registry())
    errors = sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path))
    if errors:
        return _describe(errors[0])
    return _cross_field_problem(config)


def _cross_field_problem(config: dict) -> str | None:
    """Constraints between keys that a JSON schema cannot state; the first one broken, else None."""
    model, run, adapt = config["model"], config["eval"], config["adapt"]
    if run["replan_every"] > model["horizon"]:
        return (
            f"eval.replan_every = {run['replan_every']} is more than model.horizon = {model['horizon']}; "
            "a chunk cannot execute more actions than it predicts"
        )
    if adapt["ablation_budget"] not in adapt["budgets"]:
        return f"adapt.ablation_budget = {adapt['ablation_budget']} is not one of adapt.budgets = {adapt['budgets']}"
    if adapt["size"] not in adapt["sizes"]:
        return f"adapt.size = {adapt['size']!r} is not one of adapt.sizes = {adapt['sizes']}"
    largest = max(adapt["budgets"])
    if config["demos"]["collab_episodes"] < largest:
        return (
            f"demos.collab_episodes = {config['demos']['collab_episodes']} is less than the largest "
            f"budget {largest} (adapt.budgets): the budgets are prefixes of the two-arm demos"
        )
    replay = adapt["replay"]["episodes_per_task"] * len(config["demos"]["source_episodes"])
    if replay < largest:
        return (
            f"adapt.replay.episodes_per_task = {adapt['replay']['episodes_per_task']} gives {replay} "
            f"rollouts in all, fewer than the largest budget {largest}: budget B pairs with B rollouts"
        )
    return None


_EXPONENT_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+")


def _set_dotted(config: dict, assignment: str) -> None:
    where = f"--override {assignment}"
    key, sep, value = assignment.partition("=")
    if not sep or not all(key.split(".")):
        raise AlterError(f"{where}: expected KEY=VALUE, e.g. train.steps=100")
    node = config
    *parents, leaf = key.split(".")
    for depth, part in enumerate(parents):
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise AlterError(f"{where}: {'.'.join(parents[: depth + 1])} is not a section of keys")
    try:
        parsed = yaml.safe_load(value)
        # YAML 1.1 reads 1e-9 (no dot) as a string; on the command line it is meant as a number
        node[leaf] = (
            float(parsed) if isinstance(parsed, str) and _EXPONENT_NUMBER.fullmatch(parsed) else parsed
        )
    except yaml.YAMLError as error:
        raise AlterError(
            f"{where}: the value is not valid YAML ({' '.join(str(error).split())[:120]})"
        ) from None


def _override_source(overrides: list[str] | tuple[str, ...], problem: str) -> str:
    """The command-line overrides a problem of the overridden config is about (all of them if unclear)."""
    named = [o for o in overrides if o.partition("=")[0] in problem]
    return "--override " + " ".join(named or overrides)


def load_config(scale_or_path: str = "default", overrides: list[str] | tuple[str, ...] = ()) -> dict:
    """Load a scale by name (smoke/default/paper/paper-tiny) or a YAML file, apply KEY=VALUE overrides, validate."""
    if scale_or_path in SCALES:
        path = CONFIG_DIR / f"{scale_or_path}.yaml"
    elif scale_or_path.endswith((".yaml", ".yml")):
        path = Path(scale_or_path)
    else:
        raise AlterError(f"unknown scale {scale_or_path!r}; allowed: {', '.join(SCALES)} or a YAML file")
    config = _read_yaml(path)
    if not isinstance(config, dict):
        raise AlterError(f"{path}: expected a mapping of config keys")
    if not overrides:
        return validate(config, source=str(path))
    validate(copy.deepcopy(config), source=str(path))  # the file's own problems name the file
    for assignment in overrides:
        _set_dotted(config, assignment)
    problem = _problem(config)
    if problem:
        raise AlterError(f"{_override_source(overrides, problem)}: {problem}")
    return config


def _rollout_cap(config: dict, task: str) -> int:
    """The step cap of a policy's episodes in `task`: eval.max_steps when set, else sim.max_steps."""
    return config["eval"]["max_steps"] or config["sim"]["max_steps"][task]


def panel_options(config: dict, panel: str, task: str) -> dict[str, Any]:
    """The settings of one of the protocol's evaluation panels under a loaded config (load_config):
    `episodes`, `seed`, `batch_episodes`, `workers`, `robot` and `max_steps`, named as the options of
    `alter evaluate` and `alter select`. The cap is eval.max_steps when set, else the task's
    sim.max_steps; the ceiling diagnostic's is eval.max_steps or the paper's 1,800 steps (so that
    `alter bench caps` can show what a shorter two-arm cap costs), and it runs in one process."""
    from alter.study import PANELS, PAPER_EPISODE_CAP

    keys, panels = PANELS[panel], config["panels"]
    return {
        "episodes": panels[keys.episodes],
        "seed": panels[keys.seed],
        "batch_episodes": panels[keys.batch],
        "workers": 1 if panel == "ceiling" else panels["workers"],
        "robot": config["sim"]["robot"],
        "max_steps": (config["eval"]["max_steps"] or PAPER_EPISODE_CAP)
        if panel == "ceiling"
        else _rollout_cap(config, task),
    }


def replay_options(config: dict, task: str) -> dict[str, Any]:
    """The settings of a scale's policy-distilled replay of one source task (`alter distill --scale`),
    named as that command's options: adapt.replay, the robot, panels.workers and the task's cap."""
    replay = config["adapt"]["replay"]
    return {
        "episodes": replay["episodes_per_task"],
        "seed": replay["seed"],
        "max_attempts": replay["max_attempts"],
        "keep_failed": replay["keep_failed"],
        "fallback_failed": replay["fallback_failed"],
        "robot": config["sim"]["robot"],
        "workers": config["panels"]["workers"],
        "max_steps": _rollout_cap(config, task),
    }


def demo_options(config: dict, task: str) -> dict[str, Any]:
    """The settings of a scale's scripted demos of one task (`alter demos --scale`), named as that
    command's options: the source tasks' count and DART-style noise, the two-arm task's count and
    pacing (its demos carry no noise), the observation, the robot and the task's cap."""
    from alter.study import COLLAB_TASK

    demos, sim = config["demos"], config["sim"]
    out = {
        "seed": demos["seed"],
        "obs": ",".join(sim["obs"]),
        "image_size": sim["image_size"],
        "robot": sim["robot"],
        "max_steps": sim["max_steps"][task],
    }
    if task == COLLAB_TASK:
        out["episodes"] = demos["collab_episodes"]
        out["pace"] = list(demos["collab_pace"]) if demos["collab_pace"] else None
    else:
        out["episodes"] = demos["source_episodes"][task]
        for key in ("action_noise", "noise_correlation", "gripper_noise", "precise_noise"):
            out[key] = demos[key]
    return out
