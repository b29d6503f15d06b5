"""`alter demos`, `alter experts`, `alter video`, `alter bench sim`: scripted demonstrations, expert
success rates, replays and simulator speed."""

import argparse
import json
import sys

from alter.commands import COLLAB_TASK, ROBOT, ROBOTS, TASKS, add_protocol_scale, bench_group, fill_from_scale
from alter.study import DEMO_MAX_ATTEMPTS, WIPE_RETURN

# `alter demos` without --scale or the option: a noise-free expert at full pace, state only
DEMO_DEFAULTS = {"obs": "state", "image_size": 84, "robot": ROBOT, "action_noise": 0.0, "noise_correlation": 0.0,
                 "gripper_noise": 0.0, "precise_noise": 1.0}  # fmt: skip


def parse_obs(text: str) -> tuple[str, ...]:
    from alter.errors import AlterError

    keys = tuple(k.strip() for k in text.split(",") if k.strip())
    if "state" not in keys or set(keys) - {"state", "rgb"}:
        raise AlterError(f"--obs {text!r}: use 'state' or 'state,rgb'")
    return keys


def resolve_demos(args: argparse.Namespace) -> None:
    """Fill `alter demos`' unset options from --scale (alter.config.demo_options), then DEMO_DEFAULTS."""
    from alter.config import demo_options

    fill_from_scale(args, lambda config: demo_options(config, args.task), DEMO_DEFAULTS, ("episodes", "seed"))


def demos(args: argparse.Namespace) -> int:
    import alter.envs as envs
    from alter.errors import AlterError
    from alter.experts.rollout import DemoNoise, format_timing, record_demos
    from alter.logs import stage

    resolve_demos(args)
    if args.episodes < 1:
        raise AlterError(f"--episodes {args.episodes}: must be at least 1")
    if not 0.0 <= args.action_noise <= 1.0:
        raise AlterError(f"--action-noise {args.action_noise}: must lie in [0, 1] (action units)")
    if not 0.0 <= args.noise_correlation < 1.0:
        raise AlterError(f"--noise-correlation {args.noise_correlation}: must lie in [0, 1)")
    if not 0.0 <= args.gripper_noise <= 1.0:
        raise AlterError(f"--gripper-noise {args.gripper_noise}: must lie in [0, 1] (a probability per step)")
    if not 0.0 <= args.precise_noise <= 1.0:
        raise AlterError(
            f"--precise-noise {args.precise_noise}: must lie in [0, 1] (a factor on --action-noise)"
        )
    pace = args.pace
    if pace is not None:
        if args.task != COLLAB_TASK:
            raise AlterError(
                f"--pace: only the two-arm task (place_wipe) has arms that wait, not {args.task}"
            )
        if not 0.0 < pace[0] <= pace[1] <= 1.0:
            raise AlterError(f"--pace {pace[0]} {pace[1]}: give LO HI with 0 < LO <= HI <= 1")
    if args.recoveries < 0 or (args.recoveries and args.task != WIPE_RETURN):
        raise AlterError(f"--recoveries {args.recoveries}: a count >= 0, for {WIPE_RETURN} only")
    noise = DemoNoise(args.action_noise, args.noise_correlation, args.gripper_noise, args.precise_noise,
                      tuple(pace) if pace is not None else None, args.recoveries)  # fmt: skip
    obs = parse_obs(args.obs)
    env = envs.make(
        args.task, robot=args.robot, obs=obs, image_size=args.image_size, max_steps=args.max_steps
    )
    try:
        with stage(f"demos {args.task}: {args.episodes} expert episodes -> {args.out}"):
            recorded = record_demos(env, args.episodes, args.seed, args.out, noise)
    finally:
        env.close()
    print(
        f"wrote {args.episodes} successful {args.task} episodes to {args.out} after {recorded['attempts']} attempts"
    )
    json.dump(recorded["expert_stats"], sys.stdout, indent=2, sort_keys=True)
    print()
    if "timing_stats" in recorded:
        print(format_timing(recorded["timing_stats"]))
    if "recovered_demos" in recorded:
        print(f"{recorded['recovered_demos']} of the {args.episodes} demos pick a lost sponge up again")
    return 0


def experts(args: argparse.Namespace) -> int:
    import alter.envs as envs
    from alter.experts.rollout import evaluate_expert
    from alter.io import write_json_atomic
    from alter.logs import stage

    env = envs.make(args.task, robot=args.robot, max_steps=args.max_steps)
    try:
        with stage(f"experts {args.task} ({args.robot}): {args.episodes} episodes"):
            report = {
                "task": args.task,
                "robot": args.robot,
                "seed": args.seed,
                "per_mode": evaluate_expert(env, args.episodes, args.seed),
            }
    finally:
        env.close()
    json.dump(report, sys.stdout, indent=2, sort_keys=True)
    print()
    if args.out:
        write_json_atomic(args.out, report)
    return 0


def video(args: argparse.Namespace) -> int:
    import imageio.v2 as imageio
    import numpy as np

    import alter.envs as envs
    from alter.data.store import read_demo, validate
    from alter.envs.wrapper import FRONT_CAMERA
    from alter.errors import AlterError
    from alter.io import atomic_path
    from alter.logs import progress as progress_bar

    suffix = str(args.out).rsplit(".", 1)[-1].lower()
    if suffix not in ("gif", "mp4"):
        raise AlterError(f"--out {args.out}: write a .gif or an .mp4")
    if suffix == "mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise AlterError(
                f"--out {args.out}: mp4 needs the imageio-ffmpeg package, which this environment lacks; "
                "write a .gif instead (or pip install imageio-ffmpeg)"
            ) from None
    meta = validate(args.demo)
    demo = read_demo(args.demo, args.index)
    attrs = demo["attrs"]
    env = envs.make(meta["task"], robot=meta.get("robot", ROBOT), max_steps=meta.get("max_steps"))
    try:
        env.reset(seed=attrs["seed"], mode=attrs["mode_index"])
        if not np.allclose(env.flat_state(), demo["states"][0]):
            print(f"warning: {args.demo}: the stored initial state differs from this code's reset; "
                  "replaying the stored states anyway (dirt tiles may differ)", file=sys.stderr)  # fmt: skip
        frames = []
        cameras = [*env.cameras, FRONT_CAMERA]
        labels = [view_label(c, env.n_agents) for c in cameras]
        for t in progress_bar(range(0, len(demo["states"]), args.every), "video", "frame"):
            for k in range(max(0, t - args.every + 1), t + 1):  # keep the dirt mask in step
                env.replay_state(demo["states"][k])
            views = [
                labelled(env.render(c, args.size), text) for c, text in zip(cameras, labels, strict=True)
            ]
            frames.append(np.concatenate(views, axis=1))
    finally:
        env.close()
    fps = meta.get("control_freq", 20) / args.every
    with atomic_path(args.out) as tmp:
        if suffix == "gif":
            imageio.mimsave(tmp, frames, duration=1000.0 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=fps)
    print(f"wrote {args.out}: {len(frames)} frames of {demo['name']} ({attrs['task']}, {attrs['mode']}); "
          f"views, left to right: {'; '.join(labels)}")  # fmt: skip
    return 0


def view_label(camera: str, n_agents: int) -> str:
    """What a video's view shows: an agent's own camera (all its policy sees) or the scene camera."""
    from alter.envs.models import shoulder_camera_name

    for agent in range(n_agents):
        if camera == shoulder_camera_name(agent):
            return f"robot {agent}: its own camera"
    return "front view (no policy sees it)"


def labelled(image, text: str, band: int = 18):
    """An (H, W, 3) uint8 view with a dark band on top that names it (H + band, W, 3)."""
    import numpy as np
    from PIL import Image, ImageDraw, ImageFont

    strip = Image.new("RGB", (image.shape[1], band), (24, 24, 24))
    font = ImageFont.load_default(size=max(8, band - 6))
    ImageDraw.Draw(strip).text((4, band // 2), text, fill=(235, 235, 235), font=font, anchor="lm")
    return np.concatenate([np.asarray(strip, dtype=np.uint8), image], axis=0)


def bench_sim(args: argparse.Namespace) -> int:
    from alter.envs.bench import benchmark
    from alter.io import write_json_atomic
    from alter.logs import stage

    with stage("bench sim"):
        report = benchmark(robot=args.robot, tasks=args.tasks, steps=args.steps, image_size=args.image_size)
    json.dump(report, sys.stdout, indent=2, sort_keys=True)
    print()
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}", file=sys.stderr)
    if args.frames:
        from alter.envs.bench import write_render_comparison, write_sample_frames

        for path in write_sample_frames(args.frames, robot=args.robot):
            print(f"wrote {path}", file=sys.stderr)
        for path in write_render_comparison(args.frames, size=args.image_size, robot=args.robot):
            print(f"wrote {path}", file=sys.stderr)
    return 0


def _add_demos_parser(subparsers: argparse._SubParsersAction) -> None:
    """`alter demos`: scripted-expert demonstrations into an HDF5 episode file."""
    parser = subparsers.add_parser(
        "demos",
        help="scripted expert demonstrations -> HDF5 (successful episodes only)",
        description="Record a task's scripted-expert demonstrations into an HDF5 episode file, keeping "
        f"successful episodes only (up to {DEMO_MAX_ATTEMPTS} attempts per episode).",
    )
    parser.add_argument("--task", required=True, choices=TASKS)
    add_protocol_scale(parser, "the demos' count, seed, noise or pacing, observation, robot and cap")
    parser.add_argument("--episodes", type=int, help="successful episodes to keep (required without --scale)")
    parser.add_argument(
        "--seed", type=int, help="base seed; episode k's seed derives from it (required without --scale)"
    )
    parser.add_argument("--out", required=True, help="output .hdf5 (written atomically)")
    parser.add_argument("--obs", help="'state' or 'state,rgb' (default: state)")
    parser.add_argument(
        "--image-size",
        type=int,
        help=f"camera image size in pixels (with rgb; default: {DEMO_DEFAULTS['image_size']})",
    )
    parser.add_argument("--robot", choices=ROBOTS, help=f"the arm model (default: {ROBOT})")
    parser.add_argument("--max-steps", type=int, default=None, help="episode cap (default: 1800)")
    parser.add_argument(
        "--action-noise",
        type=float,
        help="std of the noise added to the executed pose actions (recorded actions stay the expert's; "
        "default: 0)",
    )
    parser.add_argument(
        "--noise-correlation", type=float, help="AR(1) coefficient of that noise over time (default: 0)"
    )
    parser.add_argument(
        "--gripper-noise",
        type=float,
        help="per-step probability of a false 2-6 step close while the expert holds the gripper open "
        "(default: 0)",
    )
    parser.add_argument(
        "--precise-noise",
        type=float,
        help="factor on the pose noise while lowering and releasing an object at its goal (default: 1, "
        "no change)",
    )
    parser.add_argument(
        "--pace",
        type=float,
        nargs=2,
        metavar=("LO", "HI"),
        default=None,
        help="place_wipe: slow one arm per demo by a factor in [LO, HI] (even demos the sponge arm, odd "
        "the tray arm), so that the demos show each arm waiting for the other (default: both at full pace)",
    )
    parser.add_argument(
        "--recoveries",
        type=int,
        default=0,
        metavar="N",
        help="wipe_return: the expert picks up a sponge it lost (fingers closed on nothing) again, at most "
        "N times an episode (default: 0, never)",
    )
    parser.set_defaults(func=demos)


def _add_experts_parser(subparsers: argparse._SubParsersAction) -> None:
    """`alter experts`: a task's scripted-expert success rate and episode length per mode."""
    parser = subparsers.add_parser(
        "experts",
        help="scripted-expert success rate and episode length per mode (JSON)",
        description="Run a task's scripted expert and report its success rate and mean episode length "
        "per mode, as JSON.",
    )
    parser.add_argument("--task", required=True, choices=TASKS)
    parser.add_argument("--episodes", type=int, default=60, help="episodes in all, spread over the modes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--robot", default=ROBOT, choices=ROBOTS, help="the arm model")
    parser.add_argument("--max-steps", type=int, default=None, help="episode cap (default: 1800)")
    parser.add_argument("--out", default=None, help="also write the JSON here")
    parser.set_defaults(func=experts)


def _add_video_parser(subparsers: argparse._SubParsersAction) -> None:
    """`alter video`: replay a stored episode, both shoulder views beside a front view."""
    parser = subparsers.add_parser(
        "video",
        help="replay a stored episode: both shoulder views + a front view",
        description="Replay a stored episode of an episode file into a GIF or an MP4 that shows the "
        "robots' shoulder cameras beside a front view.",
    )
    parser.add_argument("--demo", required=True, help="episode file (.hdf5)")
    parser.add_argument("--index", type=int, default=0, help="demo index K (data/demo_K)")
    parser.add_argument("--out", required=True, help="output .gif or .mp4")
    parser.add_argument("--size", type=int, default=128, help="pixels per view (square)")
    parser.add_argument("--every", type=int, default=1, help="keep every n-th step")
    parser.set_defaults(func=video)


def _add_bench_sim_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench sim`: env steps/s, render and reset times and the physics bound."""
    parser = bench.add_parser(
        "sim",
        help="env steps/s, render ms/frame, reset ms, physics bound (JSON)",
        description="Time the simulated tasks on this machine: environment steps per second, rendering "
        "and reset times, and the bound that physics alone sets, as JSON.",
    )
    parser.add_argument("--out", default="results/bench/sim.json")
    parser.add_argument("--robot", default=ROBOT, choices=ROBOTS, help="the arm model")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--steps", type=int, default=200, help="env steps timed per measurement")
    parser.add_argument("--image-size", type=int, default=84, help="rendered frame size in pixels")
    parser.add_argument(
        "--frames",
        default=None,
        help="also write one sample PNG per task and camera here, and stock / full-mesh / low-poly frames",
    )
    parser.set_defaults(func=bench_sim)


def register(subparsers: argparse._SubParsersAction) -> None:
    _add_demos_parser(subparsers)
    _add_experts_parser(subparsers)
    _add_video_parser(subparsers)
    bench = bench_group(subparsers)
    _add_bench_sim_parser(bench)
