"""Run many `alter` command lines in one process, each as the CLI would run it (for the fuzz tests).

    python tests/cli_harness.py < cases.jsonl > results.jsonl

Each input line is {"id": ..., "argv": [...], "cwd": DIR}; each output line adds "code" (the exit
status main() returned, "traceback" when an exception escaped it, "timeout" after TIMEOUT_S), and the
"stdout" and "stderr" it wrote, file descriptors included (HDF5, tqdm, logging). One process saves
the ~2 s import of torch per case; a case that kills the process (a crash in a C library) shows as
a missing output line, and the case before it is the last line written.
"""

import json
import os
import signal
import sys
import tempfile
import traceback

TIMEOUT_S = 120


class CaseTimeout(Exception):
    pass


def _alarm(signum, frame):
    raise CaseTimeout


def run_case(argv: list[str], cwd: str) -> dict:
    from alter.cli import main

    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1), os.dup(2)
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        here = os.getcwd()
        signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(TIMEOUT_S)
        try:
            os.chdir(cwd)
            try:
                code = main(argv)
            except SystemExit as done:  # argparse
                code = done.code
            except CaseTimeout:
                code = "timeout"
            except BaseException:
                traceback.print_exc()
                code = "traceback"
        finally:
            signal.alarm(0)
            os.chdir(here)
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
        out.seek(0)
        err.seek(0)
        return {"code": code, "stdout": out.read().decode(errors="replace"),
                "stderr": err.read().decode(errors="replace")}  # fmt: skip


def main() -> None:
    results = os.fdopen(os.dup(1), "w")  # each case's fd 1 goes to its own capture
    for line in sys.stdin:
        case = json.loads(line)
        result = run_case(case["argv"], case["cwd"])
        results.write(json.dumps({"id": case["id"], **result}) + "\n")
        results.flush()


if __name__ == "__main__":
    main()
