"""After the smoke DAG (`make smoke`): its results travel through DVC. In a git repository holding the
checkout's tracked files and the smoke outputs, `dvc repro` of the smoke-scale dvc.yaml (`alter dvc
yaml --scale smoke`) records them and `dvc push` sends them to a temporary remote; a fresh clone in
another folder pulls them (`alter dvc pull`, what `make pull` runs) and finds `dvc status` clean,
`snakemake -n` with no job to plan, and the smoke metrics in `dvc metrics show`. The README's audit
walk-through then runs in that clone, at the smoke scale.

About 1.5-3 minutes on 2 cores: measuring the smoke dvc.yaml's params, fifteen Snakemake runs that
find nothing to do, hashing and copying the smoke outputs twice.
"""

import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest
from checkout import SMOKE_OUTPUTS, tracked_copy

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
VENV = BIN.parent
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
    tracked_copy(origin, SMOKE_OUTPUTS)  # with their times and Snakemake's metadata: the DAG is up to date
    git("init", "-q", cwd=origin)
    git("add", "-A", cwd=origin)  # dvc.yaml lists what git tracks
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


def test_after_the_pull_a_changed_setting_reruns_what_reads_it(trip):
    """The pull recorded Snakemake's metadata, so its params trigger still works in the clone."""
    config = trip["clone"] / "workflow/config/smoke.yaml"
    original = config.read_text()
    config.write_text(re.sub(r"retention_weight: [0-9.]+", "retention_weight: 0.5", original))
    try:
        done = run(str(BIN / "snakemake"), "-n", "--cores", "2", "--config", "scale=smoke", cwd=trip["clone"])
    finally:
        config.write_text(original)
    trained = re.findall(r"^\s+wildcards: (method=\S+), size", done.stdout, re.M)
    assert set(trained) == {"method=ALTER", "method=ALTER-enc"}, done.stdout[-2000:]  # lambda_ret's readers


def readme_walkthrough() -> list[str]:
    """The commands of the README's audit walk-through (the bash block after `<!-- audit -->`)."""
    text = (ROOT / "README.md").read_text()
    block = text.split("<!-- audit -->", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def test_the_readme_audit_walkthrough_runs_as_written(trip):
    """Each command of the walk-through, at the smoke scale (default -> smoke, budget 20 -> 2)."""
    shown = {}
    for line in readme_walkthrough():
        command = line.replace("default", "smoke").replace("ALTER/L/20", RUN)
        if command.startswith("make "):  # this checkout's environment, not a new one in the clone
            command = f"make -o {VENV}/.installed VENV={VENV} SCALE=smoke {command[5:]}"
        shown[" ".join(shlex.split(line)[:2])] = run("bash", "-c", command, cwd=trip["clone"]).stdout
    assert set(shown) == {"make pull", "dvc status", "grep ,ALTER,", "dvc metrics", "alter trace", "dvc dag"}
    assert "Data and pipelines are up to date" in shown["dvc status"]
    assert len(shown["grep ,ALTER,"].splitlines()) == 1
    assert f"results/smoke/metrics/{RUN}/coordination.json" in shown["dvc metrics"]
    chain: dict[str, str] = {}
    for line in shown["alter trace"].splitlines():  # ROLE  PATH  sha256 DIGEST STATUS  [STAGE]  NOTE
        chain.setdefault(line.split("  ")[0].strip(), line)
    assert "[dvc stage eval_coord]" in chain["panel"]
    assert " ok " in chain["policy"] and "[dvc stage select_checkpoint]" in chain["policy"]
    assert " ok " in chain["base_reference"] and "[dvc stage pretrain_base]" in chain["base_reference"]
    assert " ok " in chain["data.collab"] and "[dvc stage collab_demos]" in chain["data.collab"]
    assert "[not in DVC]" in chain["selected.chosen"]  # the run's checkpoints stay where it trained
    assert "pretrain_base" in shown["dvc dag"] and "eval_coord" in shown["dvc dag"]
