import multiprocessing
import subprocess
import sys
from pathlib import Path

import pytest

from alter import hardware
from alter.errors import AlterError

ROOT = Path(__file__).resolve().parents[1]
HEADER = ",".join(hardware.COLUMNS) + "\n"


def write(tmp_path, rows: str, header: str = HEADER) -> Path:
    path = tmp_path / "trials.csv"
    path.write_text(header + rows)
    return path


def test_shipped_log_matches_the_paper_table():
    trials = hardware.read_log(ROOT / "data/hardware/trials.csv")
    summary = hardware.summarise(trials)
    assert summary["ALTER"]["coordination"]["successes"] == 18
    assert summary["FS"]["coordination"]["successes"] == 13
    assert summary["FT-mixed"]["lid_removal"]["successes"] == 11
    assert summary["Base"]["lid_removal"]["trials"] == 40
    assert all(t.operator == "paper-transcription" for t in trials)


@pytest.mark.parametrize(
    ("row", "message", "line"),
    [
        ("ALTR,coordination,1,yes,,,,,\n", "unknown method 'ALTR'", 3),
        ("ALTER,coordinaton,1,yes,,,,,\n", "unknown task 'coordinaton'", 3),
        ("ALTER,coordination,1,maybe,,,,,\n", "success 'maybe' is not yes or no", 3),
        ("ALTER,coordination,,yes,,,,,\n", "missing value for 'trial'", 3),
        ("ALTER,coordination,x,yes,,,,,\n", "trial 'x' is not a positive integer", 3),
        ("ALTER,coordination,1,yes,fast,,,,\n", "duration_s 'fast'", 3),
        ("ALTER,coordination,1,yes,,,,,\nALTER,coordination,1,no,,,,,\n", "duplicate trial 1", 4),
    ],
)
def test_each_problem_names_file_and_line(tmp_path, row, message, line):
    path = write(tmp_path, "FS,coordination,1,yes,,,,,\n" + row)
    with pytest.raises(AlterError) as error:
        hardware.read_log(path)
    first = str(error.value).splitlines()[0]
    assert message in first and f"{path}:{line}:" in first


def test_missing_column_and_missing_file(tmp_path):
    path = write(tmp_path, "ALTER,coordination,1\n", header="method,task,trial\n")
    with pytest.raises(AlterError, match="header lacks column"):
        hardware.read_log(path)
    with pytest.raises(AlterError, match="trial log not found"):
        hardware.read_log(tmp_path / "absent.csv")


def test_every_problem_is_reported(tmp_path):
    path = write(tmp_path, "ALTR,coordination,1,yes,,,,,\nALTER,coordination,2,maybe,,,,,\n")
    with pytest.raises(AlterError) as error:
        hardware.read_log(path)
    message = str(error.value)  # one line (the CLI's rule) with both problems
    assert len(message.splitlines()) == 1 and "unknown method 'ALTR'" in message and "'maybe'" in message


def test_append_numbers_trials_and_refuses_duplicates(tmp_path):
    path = tmp_path / "log.csv"
    first = hardware.append_trial(path, method="ALTER", task="coordination", success="yes")
    second = hardware.append_trial(path, method="ALTER", task="coordination", success="no", duration_s=41.5)
    assert (first.trial, second.trial) == (1, 2)
    with pytest.raises(AlterError, match="already logged"):
        hardware.append_trial(path, method="ALTER", task="coordination", trial=2, success="yes")
    with pytest.raises(AlterError, match="unknown method"):
        hardware.append_trial(path, method="alter", task="coordination", success="yes")
    assert len(hardware.read_log(path)) == 2


def _append_many(path: str, method: str, count: int) -> None:
    for _ in range(count):
        hardware.append_trial(path, method=method, task="coordination", success="yes")


def test_concurrent_writers_lose_no_record(tmp_path):
    path = str(tmp_path / "log.csv")
    methods = ["ALTER", "FS", "FT-mixed", "FT-multi"]
    workers = [multiprocessing.Process(target=_append_many, args=(path, m, 25)) for m in methods]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    trials = hardware.read_log(path)
    assert len(trials) == 100
    for method in methods:
        assert sorted(t.trial for t in trials if t.method == method) == list(range(1, 26))


def test_cli_log_and_validate(tmp_path):
    log = tmp_path / "log.csv"
    cmd = [sys.executable, "-m", "alter.cli", "hardware"]
    subprocess.run(
        [*cmd, "log", "--log", str(log), "--method", "FS", "--task", "lid_removal", "--success", "no"],
        check=True,
    )
    out = tmp_path / "summary.json"
    subprocess.run([*cmd, "validate", "--log", str(log), "--out", str(out)], check=True)
    assert '"trials": 1' in out.read_text()
