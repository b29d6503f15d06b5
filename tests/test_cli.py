import argparse
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from alter.cli import COMMAND_ORDER, PIPELINE_STAGES, build_parser, main


def help_pages(parser: argparse.ArgumentParser | None = None, path: tuple[str, ...] = ("alter",)):
    """(command words, parser) of `alter` and of every command and sub-command below it."""
    parser = parser or build_parser()
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from help_pages(sub, (*path, name))


PAGES = {" ".join(path): parser for path, parser in help_pages()}


def options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [
        a for a in parser._actions if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction)
    ]


@pytest.fixture
def wide(monkeypatch):
    """Help text on one line per option (argparse wraps to COLUMNS)."""
    monkeypatch.setenv("COLUMNS", "1000")


def test_help_lists_every_command_once_in_pipeline_order(capsys):
    try:
        main(["--help"])
    except SystemExit as done:
        assert done.code == 0
    out = capsys.readouterr().out
    listed = re.findall(r"^    (\S+)", out.split("COMMAND\n", 1)[1].split("\n\n", 1)[0], re.MULTILINE)
    registered = [name.split()[1] for name in PAGES if name.count(" ") == 1]
    assert len(set(COMMAND_ORDER)) == len(COMMAND_ORDER)
    assert not set(registered) - set(COMMAND_ORDER), "name the new command in alter.cli.COMMAND_ORDER"
    assert not set(COMMAND_ORDER) - set(registered), "alter.cli.COMMAND_ORDER names a command that is gone"
    assert listed == list(COMMAND_ORDER) == registered
    assert PIPELINE_STAGES[0] == "demos" and PIPELINE_STAGES[-1] == "paper"  # the epilog names the span
    assert f"{PIPELINE_STAGES[0]} ... {PIPELINE_STAGES[-1]} are the pipeline's stages" in out


@pytest.mark.parametrize("command", PAGES)
def test_every_command_has_a_description_and_a_line_in_its_parents_list(command):
    parser = PAGES[command]
    assert parser.description and parser.description.strip(), f"`{command}`: add_parser(description=...)"
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            lines = {pseudo.dest: pseudo.help for pseudo in action._choices_actions}
            for name in action.choices:
                assert lines.get(name), (
                    f"`{command} {name}`: add_parser(help=...), its line in `{command} --help`"
                )


def typed(default) -> str:
    """A default as one types it: a list as its items."""
    return " ".join(map(str, default)) if isinstance(default, list | tuple) else str(default)


@pytest.mark.parametrize("command", PAGES)
def test_every_option_shows_its_default_and_its_choices(command, wide):
    parser = PAGES[command]
    page = parser.format_help()  # every page renders (a stray % in a help text would raise)
    assert parser.description.split()[0] in page
    for action in options(parser):
        entry = " ".join(parser._get_formatter()._format_action(action).split())  # its lines in `page`
        name = action.option_strings[-1] if action.option_strings else action.dest
        default = action.default
        flag = action.nargs == 0  # store_true: the flag's absence is the default
        if default not in (None, "", [], argparse.SUPPRESS) and not flag:
            said = "(default" in (action.help or "")  # in words, e.g. "(default: the current folder)"
            assert said or f"(default: {typed(default)})" in entry, f"`{command} {name}`: {entry}"
        else:
            assert (
                "(default: None)" not in entry
                and "(default: [])" not in entry
                and "(default: False)" not in entry
            )
        for choice in action.choices or ():
            assert str(choice) in entry, f"`{command} {name}`: choice {choice} not listed: {entry}"


def test_defaults_show_as_typed_and_only_where_there_is_one(wide):
    evaluate = PAGES["alter evaluate"].format_help()
    assert "--task {place_return,wipe_return,place_wipe}" in evaluate
    assert "--robot {Kinova3,XArm7} the arm model (default: Kinova3)" in " ".join(evaluate.split())
    bench = " ".join(PAGES["alter bench caps"].format_help().split())
    assert "(default: 450 600 900 1200 1500 1800)" in bench and "(default: [450" not in bench
    log = PAGES["alter hardware log"].format_help()
    assert "(default: )" not in log and "(default: None)" not in log
    assert "(default: next free index of method and task)" in " ".join(log.split())


def test_help_imports_neither_torch_nor_robosuite():
    script = """
import contextlib, io, sys
from alter.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    for argv in (["--help"], ["evaluate", "--help"], ["bench", "adapt", "--help"]):
        try:
            main(argv)
        except SystemExit:
            pass
print(" ".join(sorted({name.split(".")[0] for name in sys.modules} & {"torch", "robosuite", "mujoco"})))
"""
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "", f"`alter --help` imported {done.stdout.strip()}"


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


def test_keep_freed_memory_sets_glibc_malloc_for_this_process_and_its_children():
    from alter.cli import MALLOC_SETTINGS, keep_freed_memory

    environ = {"PATH": "/bin"}
    said = keep_freed_memory(environ)
    if said is None:  # not glibc: nothing to set, nothing set
        assert environ == {"PATH": "/bin"}
        pytest.skip("no mallopt (not glibc)")
    assert environ == {"PATH": "/bin", **{name: str(value) for name, value in MALLOC_SETTINGS.items()}}
    assert said == " ".join(f"{name}={value}" for name, value in MALLOC_SETTINGS.items())
    for caller in ({"MALLOC_ARENA_MAX": "2"}, {"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=0"}):
        environ = dict(caller)  # the caller's own malloc settings win
        assert keep_freed_memory(environ) is None and environ == caller


def test_freed_memory_settings_change_no_number_a_policy_computes(tmp_path):
    """The same batched action chunks, to the bit, with glibc's defaults and with the CLI's settings
    (each in a fresh process, since glibc reads them at start-up)."""
    from alter.cli import MALLOC_SETTINGS

    script = tmp_path / "chunks.py"
    script.write_text(
        "import sys, numpy as np, torch\n"
        "from alter.benchmarks import synthetic_streams\n"
        "from alter.data.sampler import ChunkSampler\n"
        "from alter.models.config import get_scale\n"
        "from alter.pretrain import build_policy, scale_model\n"
        "torch.set_num_threads(1)\n"
        "torch.manual_seed(0)\n"
        "model = scale_model('smoke')\n"
        "sampler = ChunkSampler(synthetic_streams(model), model.horizon)\n"
        "policy = build_policy(model, get_scale('smoke').eval, sampler)\n"
        "for p in policy.network.parameters():\n"
        "    torch.nn.init.normal_(p, std=0.1)\n"
        "obs = sampler.sample(16, seed=1)\n"
        "rows = [{k: obs[k][i] for k in model.obs_keys} for i in range(16)]\n"
        "np.save(sys.argv[1], np.asarray(policy.act(rows, generator=0)))\n"
    )
    base_env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    outs = []
    for extra in ({}, {name: str(value) for name, value in MALLOC_SETTINGS.items()}):
        out = tmp_path / f"chunks{len(outs)}.npy"
        subprocess.run([sys.executable, str(script), str(out)], env={**base_env, **extra}, check=True)
        outs.append(np.load(out))
    assert np.array_equal(outs[0], outs[1])
