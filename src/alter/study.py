"""The study, named once: its tasks, robots, adaptation methods, head sizes and runs.

Every other module, the workflow's rule files, the report and the benchmarks take these names from
here. The module imports nothing but the standard library, so the CLI's option choices and the
Snakefile read it without loading robosuite or torch.

    tasks     place_return, wipe_return (single-arm sources), place_wipe (the two-arm coordination task)
    robots    Kinova3 (default), XArm7 (docs/simulation.md says why)
    methods   ALTER, FS, FT-mixed, FT-multi (paper Sec. VI-B; alter.methods trains them), and ALTER-enc,
              a variant that is not the paper's (docs/departures.md, "ALTER-enc")
    sizes     XS, S, M, L coordination heads (paper Table 3; alter.models.sizing builds them)
    runs      "{method}/{size}/{budget}": ALTER and FS carry a head size (FS is matched to base + head),
              the fine-tuning baselines "full"
"""

from dataclasses import dataclass

PLACE_RETURN = "place_return"  # source task of robot 0's skill: carry the tray to a pad and back
WIPE_RETURN = "wipe_return"  # source task of robot 1's skill: wipe the dirt, bring the sponge to its pad
SOURCE_TASKS = (PLACE_RETURN, WIPE_RETURN)
COLLAB_TASK = "place_wipe"  # the two-arm task: robot 0 holds the tray off the dirt while robot 1 wipes
TASKS = (*SOURCE_TASKS, COLLAB_TASK)

ROBOTS = ("Kinova3", "XArm7")
ROBOT = "Kinova3"

PAPER_EPISODE_CAP = 1800  # the paper's hard cutoff in env steps (alter.envs.scene.EPISODE_CAP)
DEMO_MAX_ATTEMPTS = 10  # scripted-expert tries per demo slot before `alter demos` gives up (record_demos)


@dataclass(frozen=True)
class PanelKeys:
    """The keys of the `panels` config section that give one kind of evaluation panel its size, seed
    and lockstep group (alter.config.panel_options)."""

    episodes: str
    seed: str
    batch: str


# The protocol's evaluation panels: `alter evaluate --scale S --panel P` (the eval rules), and
# `alter select` (the selection panel). The ceiling diagnostic reuses the coordination panel's seed.
PANELS = {
    "source": PanelKeys("source_episodes", "source_seed", "batch_episodes"),
    "coordination": PanelKeys("coordination_episodes", "coordination_seed", "batch_episodes"),
    "ceiling": PanelKeys("ceiling_episodes", "coordination_seed", "batch_episodes"),
    "selection": PanelKeys("selection_episodes", "selection_seed", "selection_batch_episodes"),
}
# The ceiling diagnostic's panels (`alter evaluate --panel ceiling --partner NAME`, the eval_ceiling
# rule): the agents the scripted expert drives, and the base's agents that see their state without
# the partner's objects.
CEILING_PARTNERS: dict[str, tuple[tuple[int, ...], tuple[int, ...]]] = {
    "base": ((), ()),
    "expert1": ((1,), ()),
    "expert0": ((0,), ()),
    "experts": ((0, 1), ()),
    "base_hidden": ((), (0, 1)),
    "expert1_hidden": ((1,), (0,)),
    "expert0_hidden": ((0,), (1,)),
}


@dataclass(frozen=True)
class Method:
    """What distinguishes one adaptation method from another (nothing else does)."""

    name: str
    start: str  # "base+head": frozen base + fresh head; "base": the base's weights; "fresh": a new DiT
    trains: str  # "head"; "head+encoding": the head and the base's observation encoding; "all"
    streams: tuple[str, ...]  # ("collab", "replay") or ("collab",)
    loss: str  # "alter": L_coord + lambda_ret L_replay; "denoising": the plain EDM loss on every row
    in_paper: bool = True  # False: a variant this project adds; the tables mark it, the ablation skips it
    variant_of: str = ""  # a variant's description in the tables' captions (empty for the paper's)

    @property
    def tunes_base_encoding(self) -> bool:
        """The base's observation tokeniser and encoder train beside the head, and the replay term holds
        the adapted denoiser at the pretrained base's (AdaptedPolicy.tune_base_encoder, hold_base_on_replay)."""
        return self.trains == "head+encoding"

    @property
    def uses_replay(self) -> bool:
        return "replay" in self.streams

    @property
    def has_head_size(self) -> bool:
        """ALTER's head has a size, and FS is matched to base + that head; the fine-tunes have none."""
        return self.start in ("base+head", "fresh")

    def ignored_settings(self) -> frozenset[str]:
        """The keys of the `adapt` config section this method's training does not read."""
        ignored = set()
        if self.loss != "alter":
            ignored.add("retention_weight")
        if not self.uses_replay:
            ignored.add("replay_batch")
        if self.start != "base+head":
            ignored.add("zero_head_inputs")
        return frozenset(ignored)


ALTER = "ALTER"  # the method of the paper; the others are its baselines
FS, FT_MIXED, FT_MULTI = "FS", "FT-mixed", "FT-multi"
# Not the paper's: ALTER whose base observation encoding trains too, held at the pretrained base on
# the replay rows (lambda ||D_phi - D_base||^2 with D_base as pretrained, which for ALTER is ||F||^2)
ALTER_ENC = "ALTER-enc"
METHODS = {
    ALTER: Method(ALTER, "base+head", "head", ("collab", "replay"), "alter"),
    FS: Method(FS, "fresh", "all", ("collab", "replay"), "denoising"),
    FT_MIXED: Method(FT_MIXED, "base", "all", ("collab", "replay"), "denoising"),
    FT_MULTI: Method(FT_MULTI, "base", "all", ("collab",), "denoising"),
    ALTER_ENC: Method(
        ALTER_ENC,
        "base+head",
        "head+encoding",
        ("collab", "replay"),
        "alter",
        in_paper=False,
        variant_of="ALTER whose base observation encoding trains too, held at the pretrained base on"
        " the replay rows",
    ),
}
METHOD_NAMES = tuple(METHODS)  # the tables' and figures' order: the paper's four, then the variant
PAPER_METHODS = tuple(name for name, method in METHODS.items() if method.in_paper)
# the head-size ablation's methods (paper Table III): ALTER and FS, which is matched to base + head
SIZED_METHODS = tuple(name for name in PAPER_METHODS if METHODS[name].has_head_size)
BASE = "Base"  # the frozen source policy, as tables and trial logs name it
HARDWARE_METHODS = (BASE, ALTER, FS, FT_MIXED)  # the policies of the paper's xArm trials (Table IV)
HARDWARE_DEMOS = 69  # two-arm demos behind each adapted policy of those trials (the paper's hardware section)

SIZES = ("XS", "S", "M", "L")
PRIMARY_SIZE = "L"  # the head of the paper's main experiments
FULL = "full"  # the size folder of a run without a head size (the fine-tuning baselines)

# Keys of the `adapt` config section that choose runs or feed other rules, not the training of one run.
RUN_PICKERS = frozenset({"size", "sizes", "ablation_budget", "budgets", "methods", "replay"})


def run_size(method: str, size: str) -> str:
    """The size folder of a run of `method` with head size `size`."""
    return size if METHODS[method].has_head_size else FULL


def run_id(method: str, size: str, budget: int) -> str:
    """A run's folder under results/SCALE/models and results/SCALE/eval: "{method}/{size}/{budget}"."""
    return f"{method}/{run_size(method, size)}/{budget}"


def primary_runs(methods, budgets, size: str) -> list[str]:
    """The main study: every method at every budget, with the main head size."""
    return [run_id(method, size, budget) for method in methods for budget in budgets]


def scale_runs(adapt: dict) -> list[str]:
    """Every adaptation run of a scale, from its `adapt` config section: the main study, then the ablation."""
    primary = primary_runs(adapt["methods"], adapt["budgets"], adapt["size"])
    return primary + ablation_runs(adapt["methods"], adapt["sizes"], adapt["ablation_budget"], adapt["size"])


def ablation_runs(methods, sizes, budget: int, primary_size: str) -> list[str]:
    """The head-size ablation: the sized methods (ALTER, FS) at the other sizes, at one budget."""
    return [
        run_id(method, size, budget)
        for method in methods
        if method in SIZED_METHODS
        for size in sizes
        if size != primary_size
    ]
