"""The locked environment: pins that matter, and robosuite running without the packages we drop."""

import importlib.metadata
import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DROPPED = ("mink", "qpsolvers", "pynput")


def test_key_pins():
    assert importlib.metadata.version("mujoco") == "3.9.0"
    assert importlib.metadata.version("robosuite") == "1.5.2"
    assert importlib.metadata.version("torch").split("+")[0] == "2.13.0"
    assert importlib.metadata.version("snakemake").startswith("9.")
    assert importlib.metadata.version("dvc").startswith("3.")


def test_lock_has_hashes_for_every_pin_and_both_torch_builds():
    text = (ROOT / "environment.lock").read_text()
    entries = re.findall(r"^([A-Za-z0-9_.-]+)==\S+((?: \\\n +--hash=sha256:[0-9a-f]{64})+)", text, re.M)
    pins = re.findall(r"^[A-Za-z0-9_.-]+==", text, re.M)
    assert len(entries) == len(pins) > 100
    torch_hashes = dict(entries)["torch"]
    assert torch_hashes.count("--hash") >= 2  # the CPU build and the registry's wheels
    for name in (*DROPPED, "opencv-python"):
        assert f"\n{name}==" not in text


def test_robosuite_runs_without_the_dropped_gui_and_ik_packages():
    for name in DROPPED:
        assert importlib.util.find_spec(name) is None, f"{name} should not be installed"
    with pytest.raises(importlib.metadata.PackageNotFoundError):
        importlib.metadata.version("opencv-python")
    import robosuite

    env = robosuite.make(
        "Lift",
        robots="Panda",
        has_renderer=False,
        has_offscreen_renderer=True,
        use_camera_obs=True,
        camera_names="agentview",
        camera_heights=48,
        camera_widths=48,
        hard_reset=False,
    )
    try:
        obs = env.reset()
        for _ in range(3):
            obs, *_ = env.step(np.zeros(env.action_dim))
        frame = obs["agentview_image"]
        assert frame.shape == (48, 48, 3) and frame.dtype == np.uint8
        assert frame.std() > 5  # a real picture, not a blank frame
    finally:
        env.close()
