"""Where a number comes from: the chain from a panel's results JSON to the policy it evaluated, the
checkpoint that policy was selected from, the base, the demonstrations and the config, with every
recorded sha256 checked against the file on disk (`alter trace`, the README's audit walk-through).

A panel JSON (results/SCALE/eval/...) records the policy folder and the sha256 of its weights. The
weights carry their config in the safetensors metadata: scale, seed, the training and adaptation
settings, and every file they were made from with its sha256 (the base's weights, the two-arm demos
and the replay files; for the base, its source demos). An adapted policy in `selected/` is the export
of the run's best EMA checkpoint (`selected.chosen`: its path, step and sha256, as selection.json
beside the panel records); the run's checkpoints stay where it trained, outside DVC.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from alter.errors import AlterError


@dataclass(frozen=True)
class Link:
    role: str  # where in the chain: "panel", "policy", or the config key that records the file
    path: str
    sha256: str | None  # what the later file records for it
    status: str  # "ok", "differs", "absent" or "" (nothing to check)
    stage: str  # the dvc.yaml stage that makes it, or "" (not in DVC)
    note: str


def dvc_stages(root: Path) -> dict[str, str]:
    """{output path: stage} of root/dvc.yaml (empty when there is none)."""
    path = Path(root) / "dvc.yaml"
    if not path.is_file():
        return {}
    stages = yaml.safe_load(path.read_text()).get("stages", {})
    owner = {}
    for name, stage in stages.items():
        for kind in ("outs", "metrics", "plots"):
            for entry in stage.get(kind, []):
                for out in entry if isinstance(entry, dict) else [entry]:
                    owner[out] = name
    return owner


def recorded_files(config: Any, where: str = "") -> list[tuple[str, str, str]]:
    """(config key, path, sha256) of every file a checkpoint config records with its hash."""
    found = []
    if isinstance(config, dict):
        path = config.get("path") or config.get("file")
        if isinstance(path, str) and isinstance(config.get("sha256"), str):
            found.append((where, path, config["sha256"]))
        for key, value in config.items():
            if key == "files" and isinstance(value, dict):
                found += [(f"{where}.files" if where else "files", p, h) for p, h in value.items()]
            elif isinstance(value, dict | list):
                found += recorded_files(value, f"{where}.{key}" if where else key)
    elif isinstance(config, list):
        for at, value in enumerate(config):
            found += recorded_files(value, f"{where}[{at}]")
    return found


def _weights(path: str) -> str:
    """A policy folder names its weights file (alter.checkpoints keeps them as FOLDER/model.safetensors)."""
    return path if Path(path).suffix else (Path(path) / "model.safetensors").as_posix()


def _check(
    root: Path, role: str, path: str, sha256: str | None, owner: dict[str, str], note: str = ""
) -> Link:
    from alter.provenance import file_sha256

    file = root / path
    if not sha256:
        status = ""
    elif not file.is_file():
        status = "absent"
    else:
        status = "ok" if file_sha256(file) == sha256 else "differs"
    return Link(role, path, sha256, status, owner.get(path, ""), note)


def _describe(config: dict) -> str:
    adapt = config.get("adapt") or {}
    if adapt:
        head = f", head {adapt['head_size']}" if adapt.get("head_size") else ""
        parts = [f"{adapt.get('method')} on {adapt.get('budget')} two-arm demos{head}"]
    else:
        parts = [config.get("kind") or config.get("format", "")]
    if "step" in config:
        parts.append(f"step {config['step']}")
    parts.append(f"scale {config.get('scale')}, seed {config.get('seed')}")
    return "; ".join(str(p) for p in parts if p)


def trace(panel_file: str | Path, root: str | Path = ".") -> list[Link]:
    """The chain behind one panel JSON, each recorded hash checked (paths relative to root)."""
    from alter.checkpoints import read_checkpoint_config
    from alter.metrics import success_summary
    from alter.report.results import read_result

    root = Path(root)
    owner = dvc_stages(root)
    panel_path = Path(panel_file)
    panel = read_result(root / panel_path)
    if "policy_path" not in panel:
        raise AlterError(
            f"{panel_path}: not a panel JSON of `alter evaluate` (no policy_path); trace an eval/ file"
        )
    summary = success_summary(panel["successes"], panel["episodes"])
    low, high = summary["ci95"]
    links = [
        Link(
            "panel",
            panel_path.as_posix(),
            None,
            "",
            owner.get(panel_path.as_posix(), ""),
            f"{panel['task']}: {panel['successes']}/{panel['episodes']} = {summary['rate']:.1f} % "
            f"[{low:.1f}, {high:.1f}], panel seed {panel.get('panel_seed')}, "
            f"cap {(panel.get('eval') or {}).get('max_steps')}",
        )
    ]
    todo = [("policy", _weights(panel["policy_path"]), panel.get("policy_sha256"))]
    seen = set()
    while todo:
        role, path, sha256 = todo.pop(0)
        if path in seen:
            continue
        seen.add(path)
        note, config = "", None
        if path.endswith(".safetensors") and (root / path).is_file():
            config = read_checkpoint_config(root / path)
            note = _describe(config)
        links.append(_check(root, role, path, sha256, owner, note))
        if config is not None and role != "selected.chosen":
            todo += [
                (f"{role} > {key}" if role != "policy" else key, _weights(p), h)
                for key, p, h in recorded_files(config)
            ]
    return links


def format_links(links: list[Link]) -> str:
    width = max(len(link.role) for link in links)
    lines = []
    for link in links:
        digest = f"sha256 {link.sha256[:12]} {link.status}" if link.sha256 else ""
        stage = f"[dvc stage {link.stage}]" if link.stage else "[not in DVC]"
        fields = [f"{link.role:<{width}}", link.path, digest, stage, link.note]
        lines.append("  ".join(f for f in fields if f))
    return "\n".join(lines)
