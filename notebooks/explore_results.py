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

# %%
import os
from pathlib import Path

from alter.report.frames import hardware_frame

ROOT = Path.cwd() if (Path.cwd() / "Snakefile").exists() else Path.cwd().parent
SCALE = os.environ.get("ALTER_SCALE", "smoke")
RESULTS = ROOT / "results" / SCALE
REFERENCE = ROOT / "data" / "reference" / "paper.csv"
print(f"results: {RESULTS}")

# %% [markdown]
# ## Hardware trials
# Successes over trials per method and task, with 95 % Wilson intervals, beside the paper's counts.

# %%
hardware = hardware_frame(RESULTS / "eval" / "hardware" / "summary.json", REFERENCE)
hardware

# %%
hardware.pivot(index="method", columns="task", values="rate").round(1)
