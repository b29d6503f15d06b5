"""After the smoke DAG (`make smoke`): its results travel through DVC. In a git repository holding the
checkout's tracked files and the smoke outputs, `dvc repro` of the smoke-scale dvc.yaml (`alter dvc
yaml --scale smoke`) records them, `dvc push` sends them to a temporary remote; a fresh clone in
another folder then pulls them (`alter dvc pull`, what `make pull` runs) and finds `dvc status` clean,
`snakemake -n` with no job to plan, and the smoke metrics in `dvc metrics show`. The README's audit
walk-through runs in that clone, at the smoke scale.

About 2-4 minutes on 2 cores: a dozen Snakemake runs that find nothing to do, then hashing and
copying the smoke outputs twice.
"""

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
OUTPUTS = (
    "results/smoke",
    "data/demos/smoke",
    "data/replay/smoke",
    "paper/build/smoke",
    ".snakemake/metadata",
)
RUN = "ALTER/L/2"  # the smoke scale's ALTER run (workflow/config/smoke.yaml: head L, budget 2)

pytestmark = pytest.mark.skipif(
    not (ROOT / "results/smoke/metrics.json").exists(), reason="needs the smoke DAG's outputs (make smoke)"
)


def run(*command: str, cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "DVC_NO_ANALYTICS": "1"}
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, env=env)
    if check and done.returncode != 0:
        raise AssertionError(f"{' '.join(command)} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}")
    return done


def git(*args: str, cwd: Path) -> None:
    run("git", "-c", "user.name=ci", "-c", "user.email=ci@localhost", *args, cwd=cwd)


def planned_jobs(workdir: Path) -> int:
    """The number of jobs `snakemake -n` would run."""
    done = run(str(BIN / "snakemake"), "-n", "--cores", "2", "--config", "scale=smoke", cwd=workdir)
    if "Nothing to be done" in done.stdout:
        return 0
    match = re.search(r"^total\s+(\d+)", done.stdout, re.M)
    assert match, done.stdout
    return int(match.group(1))


@pytest.fixture(scope="module")
def trip(tmp_path_factory) -> dict:
    start = time.monotonic()
    base = tmp_path_factory.mktemp("dvc")
    origin, clone, remote = base / "origin", base / "clone", base / "remote"
    tracked = run("git", "ls-files", cwd=ROOT).stdout.splitlines()
    for name in tracked:
        if (ROOT / name).is_file():
            (origin / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, origin / name)
    for name in OUTPUTS:  # with their times and Snakemake's metadata: the DAG is up to date there
        if (ROOT / name).exists():
            shutil.copytree(ROOT / name, origin / name, copy_function=shutil.copy2, symlinks=True)
    git("init", "-q", cwd=origin)
    run(str(BIN / "alter"), "dvc", "yaml", "--scale", "smoke", "--out", "dvc.yaml", cwd=origin)
    run("dvc", "remote", "modify", "--local", "local", "url", str(remote), cwd=origin)
    repro = run("dvc", "repro", cwd=origin)
    git("add", "-A", cwd=origin)
    git("add", "-f", "results/smoke/metrics", cwd=origin)  # git tracks only the published scales' metrics
    git("commit", "-q", "-m", "smoke run", cwd=origin)
    run("dvc", "push", cwd=origin)
    recorded = time.monotonic()

    git("clone", "-q", str(origin), str(clone), cwd=base)
    run("dvc", "remote", "modify", "--local", "local", "url", str(remote), cwd=clone)
    before = json.loads(run("dvc", "status", "--json", cwd=clone).stdout)
    metrics_before = run("dvc", "metrics", "show", cwd=clone).stdout
    pull = run(str(BIN / "alter"), "dvc", "pull", "--scale", "smoke", cwd=clone)
    return {
        "origin": origin,
        "clone": clone,
        "repro": repro.stdout + repro.stderr,
        "before": before,
        "metrics_before": metrics_before,
        "pull": pull.stdout,
        "record_s": recorded - start,
        "total_s": time.monotonic() - start,
    }


def test_dvc_repro_after_the_smoke_run_records_it_without_rerunning_a_job(trip):
    assert "Nothing to be done" in trip["repro"]
    assert not re.search(r"^rule \w+:", trip["repro"], re.M)  # Snakemake planned no job in any stage


def test_a_fresh_clone_reports_no_code_or_config_changed(trip):
    """Before the pull only the outputs are missing: dvc.lock hashed what git tracks, nothing else."""
    changed = [
        (stage, path, state)
        for entry in trip["before"].values()
        for stage in entry
        if isinstance(stage, dict)
        for kind in ("changed deps", "changed outs")
        for path, state in stage.get(kind, {}).items()
    ]
    assert changed, trip["before"]  # the outputs are not pulled yet
    modified = [(path, state) for _, path, state in changed if state not in ("deleted", "not in cache")]
    assert not modified, modified
    assert all(not path.startswith(("src/", "workflow/")) for _, path, _ in changed)


def test_the_metrics_travel_with_git(trip):
    assert f"results/smoke/metrics/{RUN}/coordination.json" in trip["metrics_before"]


def test_after_the_pull_dvc_status_is_clean(trip):
    done = run("dvc", "status", cwd=trip["clone"])
    assert "Data and pipelines are up to date" in done.stdout, done.stdout
    done = run("dvc", "data", "status", "--not-in-remote", cwd=trip["clone"])
    assert "No changes" in done.stdout, done.stdout


def test_after_the_pull_snakemake_has_nothing_to_do(trip):
    assert planned_jobs(trip["clone"]) == 0


def test_metrics_show_prints_the_smoke_rates(trip):
    shown = run("dvc", "metrics", "show", cwd=trip["clone"]).stdout
    panel = json.loads((trip["clone"] / f"results/smoke/eval/{RUN}/coordination.json").read_text())
    row = next(
        line for line in shown.splitlines() if line.startswith(f"results/smoke/metrics/{RUN}/coordination")
    )
    header = shown.splitlines()[0].split()
    values = dict(zip(header, row.split(), strict=True))
    assert int(values["episodes"]) == panel["episodes"]
    assert float(values["success"]) == round(100 * panel["successes"] / panel["episodes"], 1)


def test_metrics_diff_names_a_changed_rate(trip):
    clone = trip["clone"]
    row = clone / f"results/smoke/metrics/{RUN}/coordination.json"
    original = row.read_text()
    changed = json.loads(original) | {"success": 12.5}
    try:
        row.write_text(json.dumps(changed))
        diff = run("dvc", "metrics", "diff", cwd=clone).stdout
    finally:
        row.write_text(original)
    assert re.search(rf"results/smoke/metrics/{RUN}/coordination\.json\s+success\s+\S+\s+12\.5", diff), diff
