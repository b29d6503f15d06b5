# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Explore the results
#
# Loads a scale's results folder and shows our numbers beside the paper's. Set `SCALE` (or the
# environment variable `ALTER_SCALE`) to the scale whose results you want; CI runs this on `smoke`.
# Every number here comes from `alter.report.frames`, which builds each frame from the same table
# functions `alter tables` uses, so the frames and results/SCALE/tables/*.csv agree. Rates are in
# percent with 95 % Wilson intervals (`ci95_low`, `ci95_high`); `paper` is the paper's value where it
# reports one. A table whose files are missing shows one line saying so.

# %%
import os
from pathlib import Path

import pandas as pd

from alter.report.frames import (
    ceiling_frame,
    cells,
    compare_frames,
    coordination_frame,
    figure,
    hardware_frame,
    head_size_frame,
    learning_curve_frame,
    load_results,
    outcomes_frame,
    retention_frame,
    show,
    subgoal_frame,
    summary,
)

pd.set_option("display.max_columns", 40)
ROOT = Path.cwd() if (Path.cwd() / "Snakefile").exists() else Path.cwd().parent
SCALE = os.environ.get("ALTER_SCALE", "smoke")
RESULTS = ROOT / "results" / SCALE
REFERENCE = ROOT / "data" / "reference" / "paper.csv"
results = load_results(RESULTS, REFERENCE)  # the runs of workflow/config/SCALE.yaml
summary(results)

# %% [markdown]
# ## Coordination (Table I)
# Two-arm coordination success of each method at each two-arm demonstration budget, on the
# coordination panel of the checkpoint that selection picked (`checkpoint`). `single_demos` is the
# single-arm replay beside the two-arm demos (none for FT-multi).

# %%
coordination = coordination_frame(results)
show(coordination)

# %%
show(cells(coordination, ["budget"], "method"))

# %% [markdown]
# ## Sub-goals
# How far the coordination episodes got: the tray lifted, off the dirt and the sponge lifted at any
# time; wiped, sponge on its pad and tray on its marker at the end; `success` needs all of them.
# Not in the paper: it shows where a failing method stops. `tray_error_cm` is the median distance of
# the tray from its return marker.

# %%
subgoals = subgoal_frame(results)
show(cells(subgoals, ["budget", "method"], "subgoal"))

# %% [markdown]
# ## Source retention (Table II)
# Success on the two single-arm source tasks after adaptation, with the coordination head active;
# `combined` pools both panels. The base policy (budget 0) is what adaptation should keep.

# %%
retention = retention_frame(results)
show(cells(retention, ["budget", "method"], "task"))

# %% [markdown]
# ## Head size (Table III)
# ALTER at each coordination-head size beside FS with the same total parameters, at the ablation
# budget: coordination success and combined source success (`metric`), with the share of the
# parameters each trains.

# %%
head_size = head_size_frame(results)
show(head_size)

# %%
show(cells(head_size, ["size", "method"], "metric"))

# %% [markdown]
# ## Ceiling diagnostic
# The two-arm scene without a coordination head: the frozen base on both arms, beside a scripted
# partner, and the scripted experts together; "partner hidden" arms see their source scene. It bounds
# what a head must add to each arm's frozen skill. Not in the paper.

# %%
ceiling = ceiling_frame(results)
show(cells(ceiling, ["robot0", "robot1"], "subgoal"))

# %% [markdown]
# ## Hardware trials (Table IV)
# Successes over trials per method and task on the xArm7, beside the paper's counts. `transcribed`
# says whether the trials are the paper's own, transcribed from its table, rather than logged anew.

# %%
hardware = hardware_frame(results)
show(hardware)

# %%
show(cells(hardware, ["method"], "task"))

# %% [markdown]
# ## Episodes
# One row per evaluated episode of every panel read: the base's and each run's source panels, the
# coordination panels and the ceiling panels, with the episode's seed, mode, length, success and its
# sub-goal values. Filter it to look at one run or mode.

# %%
outcomes = outcomes_frame(results)
show(outcomes)

# %%
show(outcomes[outcomes["panel"] == "coordination"])

# %% [markdown]
# ## Learning curves
# Selection-panel success of every saved checkpoint of each main-study run, with the rates of two
# sub-goals (tray off the dirt, dirt wiped); `chosen` marks the checkpoint selection picked, the one
# the coordination panel evaluates.

# %%
curves = learning_curve_frame(results)
show(curves)

# %% [markdown]
# ## Figures
# The PNGs `alter figures` wrote to results/SCALE/figures.
#
# Coordination success against the two-arm budget per method; open diamonds are the paper's values.

# %%
figure(results, "coordination")

# %% [markdown]
# Combined source success per method and budget; the dashed line is the base policy.

# %%
figure(results, "retention")

# %% [markdown]
# Coordination against combined source success for each head size: circles ALTER, squares FS.

# %%
figure(results, "head_size")

# %% [markdown]
# Selection-panel success (with its 95 % band) and two sub-goal rates against the adaptation step,
# one column per budget; the large open circle is the selected checkpoint.

# %%
figure(results, "learning_curves")

# %% [markdown]
# Hardware success per task and method with intervals; black diamonds are the paper's values.

# %%
figure(results, "hardware")

# %% [markdown]
# ## Compare two results folders
# Set `RESULTS_A` and `RESULTS_B` (or the environment variables `ALTER_RESULTS_A`, `ALTER_RESULTS_B`)
# to two results folders, e.g. two scales, or an older run copied aside. Each folder's runs come from
# the scale its name gives; for a folder named otherwise pass
# `config=alter.config.load_config("SCALE")` to `load_results`. Both default to `RESULTS`, so the
# difference here is zero. `difference` is B's rate minus A's, in percentage points; compare it with
# the two intervals. Any frame above can be compared this way on its key columns.

# %%
RESULTS_A = Path(os.environ.get("ALTER_RESULTS_A", RESULTS))
RESULTS_B = Path(os.environ.get("ALTER_RESULTS_B", RESULTS))
a, b = load_results(RESULTS_A, REFERENCE), load_results(RESULTS_B, REFERENCE)
print(summary(a), summary(b), sep="\n")
show(compare_frames(coordination_frame(a), coordination_frame(b), on=["budget", "method"]))

# %%
show(compare_frames(retention_frame(a), retention_frame(b), on=["budget", "method", "task"]))
