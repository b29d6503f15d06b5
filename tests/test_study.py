"""alter.study names the study once; the library's own tables of tasks, methods and sizes agree with it."""

import subprocess
import sys

from alter import study


def test_the_study_module_imports_only_the_standard_library():
    script = (
        "import sys; import alter.study, alter.commands, alter.data.layout; "
        "print(sorted(m for m in ('torch', 'robosuite', 'numpy', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_every_task_has_an_env_class_an_expert_modes_and_sub_goals():
    from alter.data.layout import SUBGOALS
    from alter.envs import ENV_CLASSES, scene
    from alter.experts.scripts import EXPERTS

    assert set(study.TASKS) == set(ENV_CLASSES) == set(EXPERTS) == set(scene.TASK_MODES) == set(SUBGOALS)
    assert {cls.TASK for cls in ENV_CLASSES.values()} == set(study.TASKS)
    assert [len(ENV_CLASSES[task].SLOTS) for task in study.TASKS] == [1, 1, 2]
    assert study.ROBOT in study.ROBOTS and set(scene.GRIPPERS) == set(study.ROBOTS)
    assert scene.EPISODE_CAP == study.PAPER_EPISODE_CAP


def test_methods_sizes_and_policy_kinds_come_from_the_study():
    from alter.hardware import METHODS as LOGGED_METHODS
    from alter.methods import METHODS, get_method
    from alter.models.sizing import PAPER_HEAD_PARAMETERS, PAPER_HEAD_SHAPES, SIZES
    from alter.policy import POLICY_KINDS

    assert METHODS is study.METHODS and get_method("FT-multi") is study.METHODS["FT-multi"]
    assert ("base", *study.METHOD_NAMES) == POLICY_KINDS
    assert (study.BASE, *study.PAPER_METHODS) == LOGGED_METHODS  # trial logs name the paper's methods
    assert study.PAPER_METHODS == ("ALTER", "FS", "FT-mixed", "FT-multi")
    assert (*study.PAPER_METHODS, "ALTER-enc") == study.METHOD_NAMES  # the variant after the paper's
    assert set(study.HARDWARE_METHODS) <= set(LOGGED_METHODS)
    assert SIZES == study.SIZES == tuple(PAPER_HEAD_SHAPES) == tuple(PAPER_HEAD_PARAMETERS)
    assert study.PRIMARY_SIZE in study.SIZES


def test_ignored_settings_are_the_ones_a_methods_training_does_not_read():
    """replay_batch: the batch (and so the train config) of a method without replay does not change;
    retention_weight: only ALTER's loss reads it (its workflow rerun: tests/workflow/test_rerun.py)."""
    from alter.methods import AdaptConfig
    from alter.models.config import TrainConfig

    base = TrainConfig()
    for method in study.METHODS.values():
        ignored = method.ignored_settings()
        same = AdaptConfig().train_config(base, method) == AdaptConfig(replay_batch=7).train_config(
            base, method
        )
        assert same == ("replay_batch" in ignored), method.name
        assert ("retention_weight" in ignored) == (method.loss != "alter"), method.name
        # only a method that builds a coordination head reads how the head starts (build_model)
        assert ("zero_head_inputs" in ignored) == (method.start != "base+head"), method.name
    assert study.METHODS["ALTER"].ignored_settings() == frozenset()
    assert study.METHODS["FT-multi"].ignored_settings() == {
        "retention_weight",
        "replay_batch",
        "zero_head_inputs",
    }


def test_runs_are_named_method_size_budget_and_the_ablation_holds_only_sized_methods():
    assert study.run_id("ALTER", "L", 20) == "ALTER/L/20"
    assert study.run_id("FT-mixed", "L", 20) == "FT-mixed/full/20"
    assert study.primary_runs(["FS", "FT-multi"], [20, 40], "L") == [
        "FS/L/20", "FS/L/40", "FT-multi/full/20", "FT-multi/full/40",
    ]  # fmt: skip
    assert study.ablation_runs(study.METHOD_NAMES, study.SIZES, 20, "L") == [
        "ALTER/XS/20", "ALTER/S/20", "ALTER/M/20", "FS/XS/20", "FS/S/20", "FS/M/20",
    ]  # fmt: skip
    assert [m for m in study.METHODS.values() if m.has_head_size] == [
        study.METHODS["ALTER"],
        study.METHODS["FS"],
        study.METHODS["ALTER-enc"],  # a head, but not in the paper's ablation
    ]
    assert study.SIZED_METHODS == ("ALTER", "FS")
    assert study.METHODS["ALTER-enc"].tunes_base_encoding and not study.METHODS["ALTER"].tunes_base_encoding
