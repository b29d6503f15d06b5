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
# # Inspect the demonstration datasets
#
# What the policies learn from: episode lengths per mode, the actions of one episode, and the frames
# each robot's shoulder camera recorded (when the scale records images; `smoke` does). Set `SCALE`
# (or the environment variable `ALTER_SCALE`).

# %%
import os
from pathlib import Path

import matplotlib.pyplot as plt

from alter.data.store import read_demo, read_meta
from alter.report.frames import episodes_frame
from alter.study import COLLAB_TASK, SOURCE_TASKS

ROOT = Path.cwd() if (Path.cwd() / "Snakefile").exists() else Path.cwd().parent
SCALE = os.environ.get("ALTER_SCALE", "smoke")
DEMOS = ROOT / "data" / "demos" / SCALE
FILES = {task: DEMOS / "source" / f"{task}.hdf5" for task in SOURCE_TASKS} | {
    COLLAB_TASK: DEMOS / "collab.hdf5"
}
print({task: path.exists() for task, path in FILES.items()})

# %% [markdown]
# ## Episode lengths per mode

# %%
episodes = {task: episodes_frame(path) for task, path in FILES.items()}
for task, frame in episodes.items():
    print(task, read_meta(FILES[task])["n_agents"], "agent(s)")
    print(frame.groupby("mode")["length"].describe()[["count", "mean", "min", "max"]], "\n")

# %% [markdown]
# ## One two-arm episode: each agent's action trace
# Columns 0-5 are the delta pose in that robot's own base frame, column 6 the gripper.

# %%
demo = read_demo(FILES[COLLAB_TASK], 0)
figure, axes = plt.subplots(2, 1, figsize=(8, 4), sharex=True)
for agent, axis in enumerate(axes):
    axis.plot(demo["actions"][:, 7 * agent : 7 * agent + 7])
    axis.set_ylabel(f"agent {agent}")
axes[-1].set_xlabel("step")
axes[0].legend(["dx", "dy", "dz", "rx", "ry", "rz", "grip"], ncol=7, fontsize=7)
figure.tight_layout()

# %% [markdown]
# ## What each shoulder camera saw (first, middle and last step)

# %%
images = {key: value for key, value in demo["obs"].items() if key.endswith("_rgb")}
if images:
    steps = [0, len(demo["actions"]) // 2, len(demo["actions"]) - 1]
    figure, axes = plt.subplots(
        len(images), len(steps), figsize=(2.2 * len(steps), 2.2 * len(images)), squeeze=False
    )
    for row, (key, frames) in enumerate(sorted(images.items())):
        for col, step in enumerate(steps):
            axes[row][col].imshow(frames[step])
            axes[row][col].set_title(f"{key[:-4]} t={step}", fontsize=8)
            axes[row][col].axis("off")
else:
    print("this scale records no images (sim.obs has no rgb)")
