"""The version of what an episode file holds, for the workflow's rerun triggers.

Snakemake reruns a job when its rule's code, params or inputs change, not when the library that
writes its output does. The demo and replay rules therefore carry DATA_VERSION among their params:
a file written under another version is made again by the next `snakemake` run.

DATA_VERSION has two parts:
- LAYOUT_FINGERPRINT: a hash of the observation and file layout (the `state` and `proprio` fields
  and their widths, the action width, the store's format version). tests/test_store.py recomputes it
  and fails with the new value when the layout changes, so it cannot drift.
- DATA_REVISION: bump it by hand when the experts, the scenes or the controller change what a demo
  holds without changing its layout (docs/data-format.md, "Versions").

PANEL_VERSION does the same for the evaluation rules, RESULTS_VERSION for the hardware summary (below).

This module imports nothing heavy: the Snakefile reads it when it builds the DAG.
"""

from alter.study import COLLAB_TASK, PLACE_RETURN, WIPE_RETURN

DATA_REVISION = 3
LAYOUT_FINGERPRINT = "7c6f0680"  # format version 2: checksums on every dataset and group
DATA_VERSION = f"r{DATA_REVISION}-{LAYOUT_FINGERPRINT}"

# The evaluation panels' JSON (alter.panels.evaluate_panel): its fields, the per-episode fields and
# the sub-goals of each task. The eval rules carry PANEL_VERSION among their params, so panels written
# by an alter whose reports lack a field the tables read are evaluated again. tests/test_policy.py
# checks these tuples against what evaluate_panel writes and tests/test_envs.py the sub-goal names.
PANEL_FIELDS = (
    "batch_episodes", "config_hash", "content_sha256", "env", "episodes", "eval", "expert_agents", "hide_partner",
    "modes", "panel_seed", "per_episode", "policy_path", "policy_sha256", "resumed_episodes", "subgoals",
    "success_rate", "successes", "task", "versions", "wall_time_s", "workers",
)  # fmt: skip
EPISODE_FIELDS = ("index", "length", "mode", "plans", "seed", "subgoals", "success", "wall_s")
SUBGOALS = {
    PLACE_RETURN: ("tray_error_cm", "tray_home", "tray_lifted"),
    WIPE_RETURN: ("coverage", "sponge_home", "sponge_lifted", "wiped"),
    COLLAB_TASK: (
        "coverage", "sponge_arm_at_bar", "sponge_home", "sponge_lifted", "tray_arm_at_sponge", "tray_cleared",
        "tray_error_cm", "tray_home", "tray_lifted", "wiped",
    ),
}  # fmt: skip
PANEL_REVISION = 2  # bump by hand when a panel's numbers change meaning with the same fields


def _panel_fingerprint() -> str:
    import hashlib
    import json

    fields = {"panel": PANEL_FIELDS, "episode": EPISODE_FIELDS, "subgoals": SUBGOALS}
    return hashlib.sha256(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:8]


PANEL_VERSION = f"p{PANEL_REVISION}-{_panel_fingerprint()}"

# Every results JSON carries content_sha256, the checksum its readers require (alter.io). Panels follow
# PANEL_VERSION (content_sha256 is among PANEL_FIELDS) and the files made from the demos follow
# DATA_VERSION; the hardware summary is made from the trial log alone, so its rule carries this. Bump it
# when what every results JSON carries changes.
RESULTS_VERSION = "j1"


def layout_fingerprint() -> str:
    """The fingerprint of the layout the code writes now (imports the env's field tables)."""
    import hashlib
    import json

    from alter.data.sampler import ACTION_DIM
    from alter.data.store import FORMAT_VERSION
    from alter.envs.observations import PROPRIO_FIELDS, STATE_FIELDS

    layout = {
        "state": [list(field) for field in STATE_FIELDS],
        "proprio": [list(field) for field in PROPRIO_FIELDS],
        "action": ACTION_DIM,
        "format_version": FORMAT_VERSION,
    }
    return hashlib.sha256(json.dumps(layout, sort_keys=True).encode()).hexdigest()[:8]
