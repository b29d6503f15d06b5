import os
import subprocess
import sys

from alter.cli import main


def test_help_lists_the_commands(capsys):
    try:
        main(["--help"])
    except SystemExit as done:
        assert done.code == 0
    out = capsys.readouterr().out
    for command in ("check-render", "config", "hardware"):
        assert command in out


def test_user_errors_are_one_line_with_exit_code_2():
    done = subprocess.run(
        [sys.executable, "-m", "alter.cli", "config", "--override", "threads=0"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0
    assert "key threads = 0" in done.stderr and "Traceback" not in done.stderr


def test_debug_shows_the_traceback():
    done = subprocess.run(
        [sys.executable, "-m", "alter.cli", "--debug", "config", "--override", "threads=0"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "Traceback" in done.stderr


def test_check_render_draws_a_frame(capsys):
    assert main(["check-render", "--size", "48"]) == 0
    assert "rendering ok" in capsys.readouterr().out


def test_omp_wait_policy_passive_only_when_sharing_cores(monkeypatch):
    from alter.cli import set_omp_wait_policy

    for name in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT"):
        monkeypatch.delenv(name, raising=False)
    assert set_omp_wait_policy(2, cores=2) is None  # the job owns the cores: keep the default spin
    assert set_omp_wait_policy(None, cores=2) is None
    assert "OMP_WAIT_POLICY" not in os.environ
    assert set_omp_wait_policy(1, cores=2) == "PASSIVE"  # siblings share the cores
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")  # the caller's choice wins
    assert set_omp_wait_policy(1, cores=2) is None
    assert os.environ["OMP_WAIT_POLICY"] == "ACTIVE"
