"""One config channel: `alter evaluate / select / distill / demos --scale S` take the protocol's
settings from the scale's config (alter.config.*_options), as the workflow's rules run them; an option
given beside --scale wins; without --scale the plain defaults apply and --episodes / --seed are needed."""

import pytest

from alter.cli import build_parser, main
from alter.commands.adapt import resolve_distill, resolve_select
from alter.commands.policy import resolve_panel
from alter.commands.sim import resolve_demos
from alter.config import load_config
from alter.errors import AlterError
from alter.study import CEILING_PARTNERS, PANELS


def parsed(*words):
    return build_parser().parse_args(list(words))


def test_each_panel_takes_its_keys_of_the_panels_section():
    config = load_config("default")
    panels, cap = config["panels"], config["sim"]["max_steps"]
    expected = {
        "source": (panels["source_episodes"], panels["source_seed"], panels["batch_episodes"], cap["wipe_return"]),
        "coordination": (panels["coordination_episodes"], panels["coordination_seed"], panels["batch_episodes"],
                         cap["place_wipe"]),
        "ceiling": (panels["ceiling_episodes"], panels["coordination_seed"], panels["batch_episodes"], 1800),
    }  # fmt: skip
    assert set(expected) | {"selection"} == set(PANELS)
    for panel, (episodes, seed, batch, max_steps) in expected.items():
        task = "wipe_return" if panel == "source" else "place_wipe"
        args = parsed("evaluate", "--policy", "P", "--task", task, "--scale", "default", "--panel", panel,
                      "--out", "o.json")  # fmt: skip
        resolve_panel(args)
        assert (args.episodes, args.seed, args.batch_episodes, args.max_steps) == (
            episodes,
            seed,
            batch,
            max_steps,
        )
        assert args.workers == (1 if panel == "ceiling" else panels["workers"]) and args.robot == "Kinova3"
        assert args.expert_agents == [] and args.hide_partner_objects == []
    args = parsed("select", "--run", "R", "--scale", "default", "--out", "o.json")
    resolve_select(args)
    assert (args.episodes, args.seed, args.batch_episodes, args.max_steps) == (
        panels["selection_episodes"], panels["selection_seed"], panels["selection_batch_episodes"], cap["place_wipe"]
    )  # fmt: skip


def test_smoke_caps_every_rollout_at_its_eval_max_steps():
    args = parsed("evaluate", "--policy", "P", "--task", "place_return", "--scale", "smoke", "--panel", "source",
                  "--out", "o.json")  # fmt: skip
    resolve_panel(args)
    assert args.max_steps == load_config("smoke")["eval"]["max_steps"] == 60


@pytest.mark.parametrize("partner", list(CEILING_PARTNERS))
def test_a_ceiling_partner_sets_the_expert_and_the_hidden_agents(partner):
    args = parsed("evaluate", "--policy", "P", "--task", "place_wipe", "--scale", "default", "--panel", "ceiling",
                  "--partner", partner, "--out", "o.json")  # fmt: skip
    resolve_panel(args)
    experts, hidden = CEILING_PARTNERS[partner]
    assert args.expert_agents == list(experts) and args.hide_partner_objects == list(hidden)
    assert not set(experts) & set(hidden)  # the base's arms are the ones that can be shown less


def test_options_given_beside_the_scale_win():
    args = parsed("evaluate", "--policy", "P", "--task", "place_wipe", "--scale", "default", "--panel",
                  "coordination", "--episodes", "5", "--max-steps", "300", "--batch-episodes", "5", "--out", "o")  # fmt: skip
    resolve_panel(args)
    assert (args.episodes, args.max_steps, args.batch_episodes, args.seed) == (5, 300, 5, 301)
    args = parsed("distill", "--policy", "P", "--task", "place_return", "--scale", "default", "--max-attempts", "7",
                  "--out", "o.hdf5")  # fmt: skip
    resolve_distill(args)
    replay = load_config("default")["adapt"]["replay"]
    assert (args.max_attempts, args.episodes, args.seed) == (7, replay["episodes_per_task"], replay["seed"])
    assert args.fallback_failed is replay["fallback_failed"] and args.keep_failed is replay["keep_failed"]


def test_demos_take_the_tasks_noise_or_pacing():
    demos = load_config("default")["demos"]
    source = parsed("demos", "--task", "place_return", "--scale", "default", "--out", "o.hdf5")
    resolve_demos(source)
    assert source.episodes == demos["source_episodes"]["place_return"] and source.pace is None
    assert (source.action_noise, source.noise_correlation, source.gripper_noise, source.precise_noise) == (
        demos["action_noise"], demos["noise_correlation"], demos["gripper_noise"], demos["precise_noise"]
    )  # fmt: skip
    collab = parsed("demos", "--task", "place_wipe", "--scale", "default", "--out", "o.hdf5")
    resolve_demos(collab)
    assert collab.episodes == demos["collab_episodes"] and collab.pace == list(demos["collab_pace"])
    assert collab.action_noise == 0.0 and collab.max_steps == 1200 and collab.obs == "state"


def test_without_a_scale_the_plain_defaults_and_episodes_and_seed_are_needed():
    args = parsed(
        "evaluate", "--policy", "P", "--task", "place_wipe", "--episodes", "3", "--seed", "1", "--out", "o"
    )
    resolve_panel(args)
    assert (args.workers, args.batch_episodes, args.robot, args.max_steps) == (1, 1, "Kinova3", None)
    with pytest.raises(AlterError, match=r"--episodes --seed: required \(or give --scale"):
        resolve_panel(parsed("evaluate", "--policy", "P", "--task", "place_wipe", "--out", "o"))
    with pytest.raises(AlterError, match="--scale and --panel: give both"):
        resolve_panel(
            parsed("evaluate", "--policy", "P", "--task", "place_wipe", "--scale", "default", "--out", "o")
        )
    with pytest.raises(AlterError, match="--partner base: only the ceiling panel"):
        resolve_panel(parsed("evaluate", "--policy", "P", "--task", "place_wipe", "--scale", "default", "--panel",
                             "coordination", "--partner", "base", "--out", "o"))  # fmt: skip
    args = parsed(
        "distill", "--policy", "P", "--task", "wipe_return", "--episodes", "2", "--seed", "0", "--out", "o"
    )
    resolve_distill(args)
    assert (args.max_attempts, args.keep_failed, args.fallback_failed) == (20, False, False)


def test_a_bad_scale_is_one_line_with_exit_code_2(capsys):
    code = main(["evaluate", "--policy", "P", "--task", "place_wipe", "--scale", "huge", "--panel", "source",
                 "--out", "o.json"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown scale 'huge'" in err[0]
