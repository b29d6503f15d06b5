"""Install environment.lock into the current interpreter's environment (used by `make setup`).

pip, asked for `torch==2.13.0` with hashes, prefers a registry link that carries its hash over a
local wheel, so on a machine that keeps the CPU build on disk it would still fetch the multi-GB CUDA
build. So torch goes first: pip picks the build it would pick without hashes (the local CPU wheel
where pip's configuration offers one), it is installed by URL and checked against the lock's torch
hashes, and only the registry build (which is a CUDA build on Linux) adds environment.cuda.lock.
Everything is installed with --require-hashes --no-deps: the lock is a complete closure.
"""

import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PIP = [sys.executable, "-m", "pip", "--disable-pip-version-check"]


def pip(*args: str) -> None:
    """Run pip; drop its warnings about configured local index folders that lack a package."""
    done = subprocess.run([*PIP, *args], stderr=subprocess.PIPE, text=True)
    for line in done.stderr.splitlines():
        if "is ignored: it is neither a file nor a directory" not in line:
            print(line, file=sys.stderr)
    if done.returncode != 0:
        sys.exit(f"install: pip {args[0]} failed (exit code {done.returncode})")


def torch_entry(lock: str) -> tuple[str, list[str]]:
    found = re.search(r"^torch==(\S+)((?: \\\n +--hash=sha256:[0-9a-f]{64})+)", lock, re.M)
    if not found:
        sys.exit("install: environment.lock has no torch entry with hashes; regenerate it with `make lock`")
    return found.group(1), re.findall(r"--hash=sha256:[0-9a-f]{64}", found.group(2))


def chosen_torch(version: str) -> tuple[str, str]:
    """(version, url) of the torch build pip would install here without hash constraints."""
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        cmd = [*PIP, "install", "--dry-run", "--ignore-installed", "--no-deps", "-q", "--report", str(report)]
        subprocess.run([*cmd, f"torch=={version}"], check=True, stderr=subprocess.DEVNULL)
        item = json.loads(report.read_text())["install"][0]
    return item["metadata"]["version"], item["download_info"]["url"]


def installed_torch() -> str | None:
    done = subprocess.run([*PIP, "show", "torch"], capture_output=True, text=True)
    found = re.search(r"^Version: (\S+)", done.stdout, re.M)
    return found.group(1) if found else None


def main() -> None:
    lock_text = (ROOT / "environment.lock").read_text()
    version, hashes = torch_entry(lock_text)
    have = installed_torch()
    if have is None or have.split("+")[0] != version:
        build, url = chosen_torch(version)
        with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as req:
            req.write(f"torch @ {url} " + " ".join(hashes) + "\n")
        pip("install", "-q", "--require-hashes", "--no-deps", "-r", req.name)
        Path(req.name).unlink()
        have = build
    locks = ["-r", str(ROOT / "environment.lock")]
    if "+cpu" not in have:
        locks += ["-r", str(ROOT / "environment.cuda.lock")]
    pip("install", "-q", "--require-hashes", "--no-deps", *locks)
    print(f"install: environment.lock installed (torch {have})")


if __name__ == "__main__":
    main()
