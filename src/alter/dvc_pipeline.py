"""DVC's view of the Snakemake pipeline, read from Snakemake's own DAG: `alter dvc yaml` writes dvc.yaml.

There is one DAG, Snakemake's; dvc.yaml is generated from it, one DVC stage per rule of a scale, so
that `dvc status`, `dvc repro`, `dvc push` / `dvc pull` and `dvc metrics` see the files Snakemake makes:

- cmd: Snakemake up to that rule (`snakemake --cores 2 --config scale=SCALE --until RULE`), so `dvc
  repro` and `snakemake --cores 2` make the same files.
- outs: every file that the rule's jobs declare, `persist: true` (Snakemake, not DVC, decides what to
  rerun). The metrics folder (METRICS) is DVC metrics that git tracks (`cache: false`); the PNG
  figures are DVC image plots.
- deps: every input of the rule's jobs; the git-tracked modules that its `alter` command imports (read
  from the source: the handler's own imports, then everything the modules they name import); the
  schemas (the Snakefile fills every rule's config defaults from them); the rule's .smk file.
- params: the keys of workflow/config/SCALE.yaml that the rule reads, measured rather than declared:
  each key of the file is changed in turn, in a scratch copy of the workflow, and belongs to every
  rule whose jobs then change (their parameters, their inputs, or which jobs there are), which is what
  Snakemake reruns on. A key that must be one of a list's items changes together with that list; a key
  that cannot change at all (`scale`, which names the file) is listed for every stage. A section whose
  every key a rule reads is listed as the section.

After a pull the files carry the times of their checkout, which Snakemake reads as "inputs newer than
outputs"; `pull` touches them in the DAG's order (`alter dvc pull`, `make pull`; docs/provenance.md).
"""

import ast
import contextlib
import copy
import io
import os
import shlex
import shutil
import subprocess
import tempfile
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from alter.errors import AlterError

CORES = 2  # what the stages' Snakemake runs use (the README's `snakemake --cores 2`)
METRICS = "results/{scale}/metrics"  # the metrics rule's folder: one small flat JSON per panel
PLOTS = ("results/{scale}/figures/", ".png")  # image plots: `dvc plots show` / `dvc plots diff`
PACKAGE = Path("src/alter")  # the library's sources, relative to the repository root


@dataclass(frozen=True)
class Rule:
    name: str
    shell: str
    snakefile: str  # the .smk file that defines it, relative to the root


@dataclass(frozen=True)
class Job:
    rule: str
    wildcards: tuple[tuple[str, str], ...]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    params: str  # Snakemake's non-derived params, as its params trigger compares them


# --- the DAG ----------------------------------------------------------------------------------------


def read_dag(root: Path, scale: str) -> tuple[list[Rule], list[Job]]:
    """The rules (in definition order) and every job of the scale's DAG, as if nothing had run yet.

    Targets: the default target plus every rule without wildcards, so that the report's rule is in
    the DAG whether or not this machine has TeX. The Snakemake API builds the DAG (`printrulegraph`); it
    keeps no public handle on the jobs, hence the workflow's `dag` attribute.
    """
    from snakemake.api import SnakemakeApi
    from snakemake.settings.types import (
        ConfigSettings,
        DAGSettings,
        OutputSettings,
        Quietness,
        ResourceSettings,
    )

    root = Path(root).resolve()
    here = os.getcwd()
    try:
        with (
            SnakemakeApi(OutputSettings(quiet={Quietness.ALL})) as api,
            contextlib.redirect_stdout(io.StringIO()),
            contextlib.redirect_stderr(io.StringIO()),
        ):
            workflow_api = api.workflow(
                resource_settings=ResourceSettings(cores=1),
                config_settings=ConfigSettings(config={"scale": scale}),
                snakefile=root / "Snakefile",
                workdir=root,
            )
            workflow = workflow_api._workflow  # parses the Snakefile
            made = [rule for rule in workflow.rules if rule.output]
            targets = {workflow.default_target} | {r.name for r in made if not r.has_wildcards()}
            workflow_api.dag(DAGSettings(targets=targets, forceall=True)).printrulegraph()
            jobs = [
                Job(
                    rule=job.rule.name,
                    wildcards=tuple(sorted(job.wildcards_dict.items())),
                    inputs=tuple(str(path) for path in job.input),
                    outputs=tuple(str(path) for path in job.output),
                    params=repr(sorted(repr(value) for value in job.non_derived_params)),
                )
                for job in workflow.dag.jobs
                if job.output
            ]
            rules = [
                Rule(r.name, r.shellcmd or "", os.path.relpath(r.snakefile, root))
                for r in made
                if any(job.rule == r.name for job in jobs)
            ]
    finally:
        os.chdir(here)
    return rules, jobs


def _signature(jobs: list[Job]) -> dict[str, frozenset]:
    """Per rule, what Snakemake compares to decide a rerun: which jobs, their inputs and params."""
    by_rule: dict[str, set] = defaultdict(set)
    for job in jobs:
        by_rule[job.rule].add((job.wildcards, job.inputs, job.params))
    return {rule: frozenset(entries) for rule, entries in by_rule.items()}


# --- params: the config keys each rule reads, measured ---------------------------------------------


def _leaves(node: dict, prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in node.items():
        if isinstance(value, dict) and value:
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _schema_enums(root: Path) -> list[list]:
    """Every `enum` list of the schemas: the other values an enumerated key may take."""
    found = []

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            if isinstance(node.get("enum"), list):
                found.append(node["enum"])
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    for path in sorted((root / "workflow" / "schemas").glob("*.yaml")):
        walk(yaml.safe_load(path.read_text()))
    return found


def _variants(value: Any, enums: list[list]) -> list[Any]:
    """Changed values to try for one key, the likeliest valid first."""
    if isinstance(value, bool):
        return [not value]
    others = [v for enum in enums if value in enum for v in enum if v != value]
    if isinstance(value, int):
        return [*others, value + 1, value - 1, value * 2]
    if isinstance(value, float):
        return [*others, value + 0.5, value / 2 if value else 0.5, value - 0.5, value * 2]
    if isinstance(value, str):
        return [*others, value + "-changed"]
    if value is None:
        return [1, 1.0, [1.0, 1.0], "changed", True]
    if isinstance(value, list):
        out = []
        if value:
            out += [[first, *value[1:]] for first in _variants(value[0], enums)[:2]]
            out += [value[:-1], [*value, *_variants(value[-1], enums)[:1]]]
        return [v for v in out if v != value] + [[1], ["changed"]]
    return []


def _set_key(config: dict, key: str, value: Any) -> dict:
    changed = copy.deepcopy(config)
    node = changed
    *parents, leaf = key.split(".")
    for part in parents:
        node = node[part]
    node[leaf] = value
    return changed


def _scratch_workflow(root: Path, scratch: Path) -> None:
    """A copy of the workflow whose config files can be changed: the Snakefile and workflow/config
    copied, everything else linked (inputs such as data/ must exist for the DAG)."""
    for entry in root.iterdir():
        if entry.name.startswith(".") or entry.name in ("Snakefile", "workflow"):
            continue
        (scratch / entry.name).symlink_to(entry)
    shutil.copy2(root / "Snakefile", scratch / "Snakefile")
    (scratch / "workflow").mkdir()
    for entry in (root / "workflow").iterdir():
        if entry.name == "config":
            shutil.copytree(entry, scratch / "workflow" / "config")
        else:
            (scratch / "workflow" / entry.name).symlink_to(entry)


def _probe_keys(root: Path, scale: str, keys: list[str]) -> tuple[dict[str, set[str]], list[str]]:
    """Change each of `keys` in turn in a scratch copy of the workflow: ({rule: keys whose change
    changes its jobs}, [keys that no valid change of their own exists for])."""
    from alter.config import validate

    source = root / "workflow" / "config" / f"{scale}.yaml"
    config = yaml.safe_load(source.read_text())
    values = dict(_leaves(config))
    enums = _schema_enums(root)
    read: dict[str, set[str]] = defaultdict(set)
    unchangeable = []
    with tempfile.TemporaryDirectory(prefix="alter-dvc-") as tmp:
        scratch = Path(tmp)
        _scratch_workflow(root, scratch)
        baseline = _signature(read_dag(scratch, scale)[1])
        probe = scratch / "workflow" / "config" / f"{scale}.yaml"
        for key in keys:
            # A key that must be one of a list's items (adapt.size in adapt.sizes) changes with it;
            # the rules of that pair are then the key's (a superset when a rule reads only the list).
            lists = [k for k, v in values.items() if isinstance(v, list) and values[key] in v and k != key]
            changes = [{key: c} for c in _variants(values[key], enums)]
            changes += [
                {key: c, other: [*values[other], c]} for other in lists for c in _variants(values[key], enums)
            ]
            for change in changes:
                changed = config
                for name, value in change.items():
                    changed = _set_key(changed, name, value)
                try:
                    validate(copy.deepcopy(changed), str(source))
                except AlterError:
                    continue
                probe.write_text(yaml.safe_dump(changed, sort_keys=False))
                try:
                    signature = _signature(read_dag(scratch, scale)[1])
                except Exception:  # the Snakefile refused this config (e.g. a changed `scale`)
                    continue
                for rule in baseline.keys() | signature.keys():
                    if baseline.get(rule) != signature.get(rule):
                        read[rule].add(key)
                break
            else:
                unchangeable.append(key)
    return dict(read), unchangeable


def keys_read(root: Path, scale: str, rules: list[str], workers: int = 1) -> dict[str, set[str]]:
    """{rule: the dotted keys of workflow/config/SCALE.yaml it reads}, measured one key at a time
    (each probe parses the workflow anew, ~0.5 s; `workers` processes share the keys)."""
    root = Path(root).resolve()
    config = yaml.safe_load((root / "workflow" / "config" / f"{scale}.yaml").read_text())
    keys = [key for key, _ in _leaves(config)]
    chunks = [keys[at::workers] for at in range(workers)] if workers > 1 else [keys]
    if len(chunks) == 1:
        results = [_probe_keys(root, scale, keys)]
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(len(chunks), mp_context=context) as pool:
            results = list(pool.map(_probe_keys, [root] * len(chunks), [scale] * len(chunks), chunks))
    read: dict[str, set[str]] = {rule: set() for rule in rules}
    for found, unchangeable in results:
        for rule, names in found.items():
            read.setdefault(rule, set()).update(names)
        for names in read.values():
            names.update(unchangeable)
    return read


def probe_workers() -> int:
    """Probe processes: one per core, at most 4 (each probe is one core's work)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(4, cores))


def _collapse(keys: set[str], node: dict, prefix: str = "") -> list[str]:
    """The keys as DVC params: a section whose every key is read is named once."""
    out = []
    for key, value in node.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            inner = {leaf for leaf, _ in _leaves(value, f"{name}.")}
            if inner <= keys:
                out.append(name)
            else:
                out += _collapse(keys, value, f"{name}.")
        elif name in keys:
            out.append(name)
    return out


# --- deps: the modules an alter command imports ------------------------------------------------------


def _subcommand_handlers(shell: str) -> list[Callable]:
    """The handler function of every `alter ...` command in a rule's shell command."""
    import argparse

    from alter.cli import build_parser

    tokens = shlex.split(shell)
    handlers = []
    for at, token in enumerate(tokens):
        if token != "alter":
            continue
        parser, rest = build_parser(), tokens[at + 1 :]
        while rest:
            subparsers = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
            if not subparsers or rest[0] not in subparsers[0].choices:
                break
            parser, rest = subparsers[0].choices[rest[0]], rest[1:]
        handler = parser.get_default("func")
        if handler is None:
            raise AlterError(f"`{shell[:60]}...`: no alter command here that the CLI knows")
        handlers.append(handler)
    return handlers


def _module_file(root: Path, name: str) -> Path | None:
    """The source file of module `alter.x.y` under root/src/alter, or None if it is not one."""
    parts = name.split(".")
    if parts[0] != "alter":
        return None
    base = root / PACKAGE / Path(*parts[1:]) if len(parts) > 1 else root / PACKAGE
    for path in (base / "__init__.py", base.with_suffix(".py")):
        if path.is_file():
            return path
    return None


def _imports(root: Path, node: ast.AST) -> set[str]:
    """The alter modules an AST imports anywhere in it (a `from M import N` names N when N is one)."""
    names = set()
    for item in ast.walk(node):
        if isinstance(item, ast.Import):
            names.update(alias.name for alias in item.names)
        elif isinstance(item, ast.ImportFrom) and item.module and not item.level:
            names.add(item.module)
            names.update(f"{item.module}.{alias.name}" for alias in item.names)
    return {name for name in names if _module_file(root, name)}


def _top_level_imports(root: Path, tree: ast.Module) -> set[str]:
    outside = [n for n in tree.body if not isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)]
    return set().union(*(_imports(root, n) for n in outside)) if outside else set()


def _handler_imports(root: Path, handler: Callable) -> set[str]:
    """What calling `handler` imports: its module's top level, the handler's body and the bodies of
    the module's functions that it calls (transitively)."""
    path = _module_file(root, handler.__module__)
    if path is None:
        raise AlterError(f"{handler.__module__}: not a module under {root / PACKAGE}")
    tree = ast.parse(path.read_text())
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    names = _top_level_imports(root, tree) | {handler.__module__}
    todo, done = [handler.__name__], set()
    while todo:
        name = todo.pop()
        if name in done or name not in functions:
            continue
        done.add(name)
        names |= _imports(root, functions[name])
        todo += [
            c.func.id
            for c in ast.walk(functions[name])
            if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)
        ]
    return names


def code_files(root: Path, shell: str) -> set[str]:
    """The library files (relative to root) that the `alter` commands of a shell command import."""
    from alter.cli import COMMAND_MODULES

    root = Path(root).resolve()
    shallow = {"alter.cli", *COMMAND_MODULES}  # the CLI imports these to build its parser
    start: set[str] = {"alter.cli"}
    for name in COMMAND_MODULES:
        path = _module_file(root, name)
        if path is not None:
            start |= {name} | _top_level_imports(root, ast.parse(path.read_text()))
    for handler in _subcommand_handlers(shell):
        start |= _handler_imports(root, handler)
    seen: set[str] = set()
    todo = list(start)
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for depth in range(1, len(parts) + 1):  # importing a.b.c runs a/__init__ and a/b/__init__
            module = ".".join(parts[:depth])
            if module in seen or _module_file(root, module) is None:
                continue
            seen.add(module)
            tree = ast.parse(_module_file(root, module).read_text())
            todo += _top_level_imports(root, tree) if module in shallow else _imports(root, tree)
    return {_module_file(root, module).relative_to(root).as_posix() for module in seen}


def git_tracked(root: Path) -> set[str]:
    try:
        listing = subprocess.run(
            ["git", "ls-files", "-z"], cwd=root, capture_output=True, text=True, check=True
        )
    except (OSError, subprocess.CalledProcessError) as error:
        raise AlterError(
            f"{root}: cannot list git's files ({error}); dvc.yaml is made in a git checkout"
        ) from None
    return set(filter(None, listing.stdout.split("\0")))


# --- dvc.yaml -------------------------------------------------------------------------------------------


def pipeline(root: Path, scale: str, workers: int = 1) -> dict:
    """The `stages` mapping of dvc.yaml for one scale."""
    root = Path(root).resolve()
    config_file = f"workflow/config/{scale}.yaml"
    if not (root / config_file).is_file():
        known = ", ".join(sorted(p.stem for p in (root / "workflow" / "config").glob("*.yaml")))
        raise AlterError(f"{root / config_file}: no such scale; the scales are {known}")
    try:
        rules, jobs = read_dag(root, scale)
    except Exception as error:
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise AlterError(
            f"{root / 'Snakefile'}: Snakemake could not build the DAG of scale {scale} ({first}); "
            f"`snakemake -n --config scale={scale}` shows why"
        ) from None
    tracked = git_tracked(root)
    config = yaml.safe_load((root / config_file).read_text())
    made = {path for job in jobs for path in job.outputs}
    metrics = METRICS.format(scale=scale)
    plots_dir, plots_suffix = PLOTS[0].format(scale=scale), PLOTS[1]
    schemas = sorted(path for path in tracked if path.startswith("workflow/schemas/"))
    stages = {}
    for rule in rules:
        own = [job for job in jobs if job.rule == rule.name]
        inputs = sorted({path for job in own for path in job.inputs})
        for path in inputs:
            if path not in made and path not in tracked:
                raise AlterError(
                    f"{path}: an input of rule {rule.name} that no rule makes and git does not track; "
                    "git add it (or make it in a rule), then regenerate dvc.yaml"
                )
        code = code_files(root, rule.shell)
        untracked = sorted(code - tracked)
        if untracked:
            raise AlterError(
                f"{untracked[0]}: imported by rule {rule.name}'s command but not tracked by git; "
                "git add it, then regenerate dvc.yaml"
            )
        code |= set(schemas)  # the Snakefile fills every rule's config defaults from them
        stage: dict[str, Any] = {
            "cmd": f"snakemake --cores {CORES} --config scale={scale} --until {rule.name}",
            "deps": inputs + sorted(code | {rule.snakefile}),
        }
        outputs = sorted({path for job in own for path in job.outputs})
        outs = [
            p for p in outputs if p != metrics and not (p.startswith(plots_dir) and p.endswith(plots_suffix))
        ]
        plots = [p for p in outputs if p.startswith(plots_dir) and p.endswith(plots_suffix)]
        if outs:
            stage["outs"] = [{path: {"persist": True}} for path in outs]
        if metrics in outputs:
            stage["metrics"] = [{metrics: {"cache": False, "persist": True}}]
        if plots:
            stage["plots"] = [{path: {"persist": True}} for path in plots]
        stages[rule.name] = stage
    read = keys_read(root, scale, list(stages), workers)  # last: the slow part, once the rest is sound
    for name, stage in stages.items():
        keys = _collapse(read[name], config)
        if keys:
            items = list(stage.items())
            stages[name] = dict([*items[:2], ("params", [{config_file: keys}]), *items[2:]])
    return stages


def render(scale: str, stages: dict) -> str:
    header = (
        f"# The pipeline at scale {scale}, generated from Snakemake's DAG by `alter dvc yaml --scale {scale}`\n"
        "# (make dvc-yaml): do not edit. One stage per rule; what each field holds: docs/provenance.md.\n"
        "# tests/test_dvc_yaml.py fails when this file differs from what the DAG says.\n"
    )
    body = yaml.safe_dump({"stages": stages}, sort_keys=False, width=1000, default_flow_style=False)
    return header + body


def dvc_yaml(root: Path, scale: str, workers: int = 1) -> str:
    """The text of dvc.yaml for a scale, from the DAG of the workflow under root."""
    return render(scale, pipeline(root, scale, workers))


def committed_scale(path: Path) -> str:
    """The scale a generated dvc.yaml describes (from its stages' commands)."""
    try:
        stages = yaml.safe_load(Path(path).read_text())["stages"]
        command = next(iter(stages.values()))["cmd"]
        return command.split("--config scale=")[1].split()[0]
    except (FileNotFoundError, TypeError, KeyError, IndexError, StopIteration, yaml.YAMLError):
        raise AlterError(
            f"{path}: not a dvc.yaml written by `alter dvc yaml`; regenerate it: alter dvc yaml --scale default"
        ) from None


# --- after a pull: Snakemake's view of the pulled files -------------------------------------------


def pull(root: Path, scale: str, remote: str | None = None) -> None:
    """`dvc pull`, then `snakemake --touch --forceall` once `dvc status` is clean.

    Pulled files carry the time of their checkout, in no particular order, so Snakemake would rerun
    most jobs (44 of 48 at the smoke scale, docs/provenance.md). Touching every output in the DAG's
    order gives them consistent times, and records Snakemake's metadata (params, code) for each job,
    so a later change of a setting still reruns what reads it. Touching is only right when the files
    are what this checkout's code and config make, which a clean `dvc status` says.
    """
    import json

    def run(*command: str) -> subprocess.CompletedProcess:
        done = subprocess.run(command, cwd=root, capture_output=True, text=True)
        if done.returncode != 0:
            lines = (done.stderr or done.stdout).strip().splitlines() or ["(no output)"]
            raise AlterError(f"`{' '.join(command)}` failed: {lines[-1]}")
        return done

    run("dvc", "pull", *(["--remote", remote] if remote else []))
    changed = json.loads(run("dvc", "status", "--json").stdout or "{}")
    if changed:
        stage, what = next(iter(changed.items()))
        raise AlterError(
            f"dvc.lock: pulled, but stage {stage} differs from this checkout ({json.dumps(what)[:120]}); "
            "the results were recorded with other code, config or data: `dvc repro` remakes them"
        )
    run("snakemake", "--touch", "--forceall", "--cores", "1", "--config", f"scale={scale}")
