"""What every results file carries: package versions, config hash, input hashes, wall time."""

import hashlib
import importlib.metadata
import json
import os
import platform
from pathlib import Path

PACKAGES = ("alter", "torch", "numpy", "mujoco", "robosuite", "h5py")


def package_versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def config_hash(config: object) -> str:
    """sha256 of the canonical JSON of a config (sorted keys), first 16 hex digits."""
    canonical = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def input_hashes(paths: list[str | os.PathLike]) -> dict[str, str]:
    return {str(Path(path)): file_sha256(path) for path in paths}
