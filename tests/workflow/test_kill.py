"""A pipeline killed with kill -9 resumes to the same result; a second run in its folder is refused.

After the smoke DAG has run in the checkout (`make smoke`: the uninterrupted reference), a copy of
the tracked files runs the same command, `snakemake --cores 2 --config scale=smoke`, and its whole
process tree (Snakemake and every job it started) is killed with SIGKILL at three points:
- during the demos: an `alter demos` job is writing episodes (its progress bar is in its log, its
  file not yet in place);
- during training: the base policy has written its resume state but not its final weights (an
  adaptation run, if the base's ten steps pass between two polls);
- during an evaluation: an `alter evaluate` job is running its episodes.
After each kill Snakemake's lock is left behind, so the same command is refused (Snakemake says to
run --unlock); `snakemake --unlock` and the same command again go on from there. While the last
run works, a second `snakemake` started in the same folder is refused by the lock and the first run
finishes. Then the tables are byte-identical to the reference run's, and so is every evaluation
JSON once the fields that record how the run went (wall times, resumed episodes, and the checksum
over them) are set aside. No temporary file of a killed writer is left anywhere.

Slow (about one smoke DAG plus Snakemake's start-ups, 3-6 minutes on 2 cores): `make workflow-check`.
"""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from checkout import tracked_copy

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SNAKEMAKE = str(BIN / "snakemake")
COMMAND = [SNAKEMAKE, "--cores", "2", "--config", "scale=smoke"]
# Set aside when evaluation JSON is compared: how the run went (wall times, resumed episodes, and the
# checksum over them), and the sha256 of policy files, whose bytes record the selection's wall time
# and the absolute path of the base (the copy runs in another folder); the weights in those files
# are compared tensor for tensor instead.
VOLATILE = ("wall_time_s", "wall_s", "resumed_episodes", "content_sha256", "policy_sha256", "sha256")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (ROOT / "results/smoke/metrics.json").exists(),
        reason="needs the smoke DAG's outputs (make smoke)",
    ),
]


def environment() -> dict[str, str]:
    return {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}


def descendants(pid: int) -> list[int]:
    """Every process below `pid` (by parent pid, from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def command_lines(pids: list[int]) -> list[str]:
    lines = []
    for pid in pids:
        try:
            lines.append(Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode())
        except OSError:
            continue
    return lines


def kill_tree(process: subprocess.Popen) -> list[str]:
    """SIGKILL Snakemake and everything it started (its process group and every descendant)."""
    tree = descendants(process.pid)
    commands = command_lines(tree)
    os.killpg(process.pid, signal.SIGKILL)  # started in its own session: the group is the whole tree
    for pid in tree:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    process.wait()
    deadline = time.monotonic() + 10
    while any(alive(pid) for pid in tree) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(alive(pid) for pid in tree), "a process of the killed tree survived"
    return commands


def start(work: Path, log: Path) -> subprocess.Popen:
    with open(log, "a") as handle:
        return subprocess.Popen(COMMAND, cwd=work, env=environment(), stdout=handle, stderr=subprocess.STDOUT,
                                start_new_session=True)  # fmt: skip


def run_until(
    work: Path, log: Path, condition, what: str, poll_s: float, timeout_s: float = 1800
) -> list[str]:
    """Run the command until `condition(process)` holds (checked every `poll_s`), then kill its tree;
    returns the command lines it killed."""
    process = start(work, log)
    deadline = time.monotonic() + timeout_s
    while not condition(process):
        assert process.poll() is None, (
            f"the run ended (exit {process.returncode}) before {what}: {log.read_text()[-3000:]}"
        )
        assert time.monotonic() < deadline, f"no {what} within {timeout_s} s"
        time.sleep(poll_s)
    return kill_tree(process)


def refused_by_the_lock(work: Path) -> str:
    done = subprocess.run(COMMAND, cwd=work, env=environment(), capture_output=True, text=True, timeout=300)
    assert done.returncode != 0, "a run after kill -9 was not refused by Snakemake's lock"
    assert "Directory cannot be locked" in done.stdout + done.stderr
    return done.stdout + done.stderr


def unlock(work: Path) -> None:
    subprocess.run(
        [*COMMAND, "--unlock"], cwd=work, env=environment(), capture_output=True, check=True, timeout=300
    )


def stripped(value):
    """A JSON value without the fields that record how a run went."""
    if isinstance(value, dict):
        return {k: stripped(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [stripped(v) for v in value]
    return value


def canonical(path: Path) -> bytes:
    return json.dumps(stripped(json.loads(path.read_text())), sort_keys=True, indent=1).encode()


def leftovers(folder: Path) -> list[Path]:
    """Temporary files of an interrupted atomic write (alter.io.atomic_path): .NAME.HOST-PID.XXXX.SUFFIX."""
    pattern = re.compile(r"^\..+\.[A-Za-z0-9_-]+-\d+\.[^/]+$")
    return [
        p for p in folder.rglob(".*") if p.is_file() and pattern.match(p.name) and ".snakemake" not in p.parts
    ]


def compare_with_reference(smoke: Path, reference: Path) -> None:
    """Tables byte for byte, evaluation JSON without VOLATILE, every model's tensors one by one."""
    from safetensors.torch import load_file

    tables = sorted(p.name for p in (reference / "tables").iterdir())
    assert tables and sorted(p.name for p in (smoke / "tables").iterdir()) == tables
    for name in tables:
        assert (smoke / "tables" / name).read_bytes() == (reference / "tables" / name).read_bytes(), name
    panels = sorted(p.relative_to(reference) for p in (reference / "eval").rglob("*.json"))
    assert (
        len(panels) > 20 and sorted(p.relative_to(smoke) for p in (smoke / "eval").rglob("*.json")) == panels
    )
    for name in [*panels, Path("metrics.json")]:
        assert canonical(smoke / name) == canonical(reference / name), name
    models = sorted(p.relative_to(reference) for p in (reference / "models").rglob("*.safetensors"))
    assert (
        len(models) > 20
        and sorted(p.relative_to(smoke) for p in (smoke / "models").rglob("*.safetensors")) == models
    )
    for name in models:
        a, b = load_file(str(smoke / name)), load_file(str(reference / name))
        assert a.keys() == b.keys() and all(a[k].equal(b[k]) for k in a), name


def running_job_logs(process: subprocess.Popen, command: str) -> list[Path]:
    """The log files of the jobs of `process` now running `alter COMMAND` (from their shell's command line)."""
    logs = []
    for line in command_lines(descendants(process.pid)):
        if f"alter {command} " in line and (match := re.search(r"> (\S+\.log) 2>&1", line)):
            logs.append(Path(match.group(1)))
    return logs


PROGRESS_LINE = re.compile(r"\d+% \d+/\d+ ")  # a progress line in a job log (alter.logs.LOG_BAR_FORMAT)


def in_episodes(process: subprocess.Popen, work: Path, command: str) -> bool:
    """A job running `alter COMMAND` has started its progress bar (it is past its set-up, in its episodes):
    the bar's first line (0 of N) is in its log."""
    return any(PROGRESS_LINE.search((work / log).read_text(errors="replace"))
               for log in running_job_logs(process, command) if (work / log).exists())  # fmt: skip


def test_kill_9_at_three_points_then_the_same_command_gives_the_same_tables(tmp_path):
    reference = subprocess.run([SNAKEMAKE, "-n", "--cores", "2", "--config", "scale=smoke"], cwd=ROOT,
                               env=environment(), capture_output=True, text=True, check=True)  # fmt: skip
    assert "Nothing to be done" in reference.stdout + reference.stderr, (
        "the reference smoke run is not complete"
    )
    work = tracked_copy(tmp_path / "checkout")
    smoke = work / "results/smoke"
    started = time.monotonic()

    def training_between_checkpoints(process) -> bool:
        models = smoke / "models"
        runs = [models / "base", *models.glob("*/*/*")] if models.exists() else []
        return any((run / "train_state.pt").exists() and not (run / "train.json").exists() for run in runs)

    # (what, when, the job that must be among the killed, poll interval: the base's last steps are short)
    demos = (
        "demo episodes being written",
        lambda process: in_episodes(process, work, "demos"),
        " demos ",
        0.1,
    )
    training = ("training with a resume state", training_between_checkpoints, r" (pretrain|adapt) ", 0.005)
    evaluation = (
        "an evaluation in its episodes",
        lambda process: in_episodes(process, work, "evaluate"),
        " evaluate ",
        0.1,
    )
    for index, (what, condition, job, poll_s) in enumerate([demos, training, evaluation]):
        killed = run_until(work, tmp_path / f"run{index}.log", condition, what, poll_s)
        assert any(re.search(f"alter{job}", line) for line in killed), (what, killed)
        jobs = sorted({m.group(0) for line in killed if (m := re.search(r"alter \w+ .*?--out \S+", line))})
        print(
            f"kill {index + 1}, {what}: {'; '.join(j.split(' ', 2)[1] + ' ' + j.rsplit(' ', 1)[1] for j in jobs)}"
        )
        refused_by_the_lock(work)
        unlock(work)

    # the last run goes to the end; a second run started beside it is refused, the first one finishes
    log = tmp_path / "run3.log"
    process = start(work, log)
    deadline = time.monotonic() + 600
    while "Select jobs to execute" not in log.read_text():
        assert process.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
        time.sleep(0.2)
    second = subprocess.run(COMMAND, cwd=work, env=environment(), capture_output=True, text=True, timeout=300)
    assert second.returncode != 0 and "Directory cannot be locked" in second.stdout + second.stderr
    assert process.wait(timeout=3600) == 0, log.read_text()[-3000:]
    print(f"kill test: three kills and the rerun to the end in {time.monotonic() - started:.0f} s")

    compare_with_reference(smoke, ROOT / "results/smoke")
    assert leftovers(work / "results") == [] and leftovers(work / "data") == []
    assert list(smoke.rglob("*.episodes.jsonl")) == []  # every panel's journal removed with its JSON in place
