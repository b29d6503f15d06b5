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


def test_omp_wait_policy_passive_when_sharing_cores_short_spin_otherwise(monkeypatch):
    from alter.cli import SPIN_COUNT, set_omp_wait_policy

    for name in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT"):
        monkeypatch.delenv(name, raising=False)
    assert set_omp_wait_policy(1, cores=2) == "OMP_WAIT_POLICY=PASSIVE"  # siblings share the cores
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE" and "GOMP_SPINCOUNT" not in os.environ
    monkeypatch.delenv("OMP_WAIT_POLICY")
    for threads in (2, None):  # the job owns its cores: a short spin
        monkeypatch.delenv("GOMP_SPINCOUNT", raising=False)
        assert set_omp_wait_policy(threads, cores=2) == f"GOMP_SPINCOUNT={SPIN_COUNT}"
        assert os.environ["GOMP_SPINCOUNT"] == str(SPIN_COUNT) and "OMP_WAIT_POLICY" not in os.environ
    monkeypatch.delenv("GOMP_SPINCOUNT")
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")  # the caller's choice wins
    assert set_omp_wait_policy(1, cores=2) is None
    assert os.environ["OMP_WAIT_POLICY"] == "ACTIVE" and "GOMP_SPINCOUNT" not in os.environ
