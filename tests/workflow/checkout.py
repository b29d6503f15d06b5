"""Copies of this checkout for the workflow tests: the git-tracked files, optionally with the smoke
run's outputs (their times and Snakemake's metadata, so the DAG is up to date in the copy)."""

import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SMOKE_OUTPUTS = (
    "results/smoke",
    "data/demos/smoke",
    "data/replay/smoke",
    "paper/build/smoke",
    ".snakemake/metadata",
)


def tracked_copy(work: Path, outputs: tuple[str, ...] = ()) -> Path:
    """`work` holding every file git tracks here, then the folders `outputs` where they exist."""
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True)
    for name in tracked.stdout.splitlines():
        source = ROOT / name
        if source.is_file():
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, work / name)
    for name in outputs:
        if (ROOT / name).exists():
            shutil.copytree(ROOT / name, work / name, copy_function=shutil.copy2, symlinks=True)
    return work
