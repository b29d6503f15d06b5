"""`alter check-render` (setup's proof that headless rendering works) and `alter config`."""

import argparse
import json
import os
import sys


def check_render(args: argparse.Namespace) -> int:
    """Render one offscreen frame of a lit box and check it is not blank."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco
    import numpy as np

    from alter.errors import AlterError

    xml = """<mujoco><worldbody><light pos="0 0 2"/>
      <camera name="eye" pos="0 -0.6 0.3" xyaxes="1 0 0 0 0.45 0.9"/>
      <geom type="plane" size="1 1 0.1" rgba="0.3 0.3 0.3 1"/>
      <geom type="box" pos="0 0 0.1" size="0.1 0.1 0.1" rgba="0.9 0.1 0.1 1"/>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    try:
        renderer = mujoco.Renderer(model, args.size, args.size)
    except Exception as error:  # the GL backend could not start
        raise AlterError(
            f"offscreen rendering with MUJOCO_GL={os.environ['MUJOCO_GL']} failed ({error}); "
            "install the system packages: requirements/system-packages.sh"
        ) from error
    try:
        renderer.update_scene(data, camera="eye")
        frame = renderer.render()
    finally:
        renderer.close()
    red = (frame[..., 0] > 150) & (frame[..., 1] < 80)
    if frame.shape != (args.size, args.size, 3) or red.mean() < 0.02 or np.ptp(frame) == 0:
        raise AlterError(f"offscreen frame with MUJOCO_GL={os.environ['MUJOCO_GL']} is blank or wrong")
    print(f"rendering ok: MUJOCO_GL={os.environ['MUJOCO_GL']}, {args.size}x{args.size} frame, "
          f"{100 * red.mean():.0f}% of pixels show the red box")  # fmt: skip
    return 0


def show_config(args: argparse.Namespace) -> int:
    from alter.config import load_config

    json.dump(load_config(args.scale, args.override), sys.stdout, indent=2, sort_keys=True)
    print()
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "check-render",
        help="render one offscreen frame to prove rendering works",
        description="Render one offscreen MuJoCo frame of a lit box and check that it is not blank: the "
        "proof that headless rendering works on this machine (MUJOCO_GL picks the backend, default egl).",
    )
    parser.add_argument("--size", type=int, default=64, help="frame width and height in pixels")
    parser.set_defaults(func=check_render)

    parser = subparsers.add_parser(
        "config",
        help="print the validated configuration of a scale",
        description="Print a scale's configuration as JSON, validated against workflow/schemas with every "
        "default filled in, after any dotted overrides.",
    )
    parser.add_argument(
        "--scale", default="default", help="smoke, default, paper or paper-tiny (or a YAML file)"
    )
    parser.add_argument("--override", nargs="*", default=[], metavar="KEY=VALUE",
                        help="dotted overrides, e.g. train.steps=100")  # fmt: skip
    parser.set_defaults(func=show_config)
