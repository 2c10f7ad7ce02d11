"""``geoprop-fk evaluate``: roll a saved policy out, print a one-line summary, write JSON.

Options are validated before the policy or an env is loaded (one clear line for a missing
policy directory, an unknown task, a drift that does not parse); torch, MuJoCo and the policy
are imported inside the command, so building the parser (and ``--help``) stays cheap.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..exceptions import GeoPropError

ENV_KINDS = ("tabletop", "metaworld")  # mirrors geoprop_fk.evaluation.envs.ENV_KINDS (fast --help)
DEFAULT_START_SEED = 10_000  # mirrors geoprop_fk.evaluation.rollout.DEFAULT_START_SEED
POLICY_FILES = ("config.json", "model.safetensors", "camera.json")
VIDEO_SUFFIXES = (".mp4", ".gif", ".png")


def add_parser(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser(
        "evaluate",
        help="roll a saved policy out over fixed seeds: success rate with a 95%% Wilson interval, JSON",
        description="Roll a saved policy out for --episodes episodes (env seeds --seed, --seed + 1, ...) in "
        "--envs parallel envs. Test-time drift: the policy gets a perturbed camera while the rendered images "
        "stay the same (camera axes: x right, y down, z forward = depth; roll about z, pitch about x, yaw about y).",
    )
    ev.add_argument("--policy", required=True, help="saved policy directory (save_pretrained) (required)")
    ev.add_argument("--env", default="tabletop", choices=ENV_KINDS, help="environment kind (default: %(default)s)")
    ev.add_argument(
        "--task", required=True, help="tabletop: press_button, push_puck, pick_place; metaworld: e.g. pick-place"
    )
    ev.add_argument("--episodes", type=int, default=50, help="episodes to roll out (default: %(default)s)")
    ev.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_START_SEED,
        help="first env seed; episode i runs seed + i, its diffusion noise is seeded the same "
        "(default: %(default)s, away from the demonstration seeds 0, 1, ...)",
    )
    ev.add_argument(
        "--envs", type=int, default=2, help="parallel envs (subprocess workers when >= 2) (default: %(default)s)"
    )
    ev.add_argument("--max-steps", type=int, default=None, help="episode length limit (default: the task's)")
    ev.add_argument("--robot", default=None, help="tabletop robot spec (default: the policy's)")
    ev.add_argument(
        "--drift-translation",
        default=None,
        metavar="DX,DY,DZ",
        help="fixed drift of the policy's camera along its axes, metres (default: none)",
    )
    ev.add_argument(
        "--drift-rotation",
        default=None,
        metavar="ROLL,PITCH,YAW",
        help="fixed drift of the policy's camera, degrees (default: none)",
    )
    ev.add_argument(
        "--drift-random-translation",
        type=float,
        default=None,
        metavar="M",
        help="random drifts: translation norm in metres (with --drift-samples) (default: none)",
    )
    ev.add_argument(
        "--drift-random-rotation",
        type=float,
        default=None,
        metavar="DEG",
        help="random drifts: rotation angle in degrees about a random axis (default: none)",
    )
    ev.add_argument(
        "--drift-samples",
        type=int,
        default=None,
        metavar="K",
        help="number of random drifts; episode i uses drift i %% K (default: 1 with random drifts)",
    )
    ev.add_argument("--drift-seed", type=int, default=0, help="seed of the random drifts (default: %(default)s)")
    ev.add_argument(
        "--video",
        default=None,
        help="MP4/GIF video or PNG strip of the first episode with the projected EE (red) and grounding cell "
        "(orange), drawn with the camera the policy used (default: none)",
    )
    ev.add_argument("--out", default=None, help="results JSON path (default: none)")
    ev.add_argument("--quiet", action="store_true", help="no progress bar (default: off)")
    ev.set_defaults(func=_evaluate, validate=_validate)


def drift_setting(args: argparse.Namespace) -> Any:
    """The :class:`DriftSetting` of the parsed options, or None (no drift)."""
    from .drift import DriftSetting, parse_triple

    fixed = args.drift_translation is not None or args.drift_rotation is not None
    random_ = (
        args.drift_random_translation is not None
        or args.drift_random_rotation is not None
        or args.drift_samples is not None
    )
    if fixed and random_:
        raise GeoPropError(
            "--drift-translation/--drift-rotation (one fixed drift) exclude --drift-random-* / --drift-samples"
        )
    if fixed:
        t = parse_triple(args.drift_translation, "--drift-translation") if args.drift_translation else (0.0, 0.0, 0.0)
        r = parse_triple(args.drift_rotation, "--drift-rotation") if args.drift_rotation else (0.0, 0.0, 0.0)
        return DriftSetting(t, r)
    if random_:
        samples = 1 if args.drift_samples is None else args.drift_samples
        if samples < 1:
            raise GeoPropError(f"--drift-samples must be >= 1, got {samples}")
        if samples > args.episodes:
            raise GeoPropError(
                f"--drift-samples {samples} exceeds --episodes {args.episodes}: some drifts would not run"
            )
        return DriftSetting.random(
            args.drift_random_translation or 0.0, args.drift_random_rotation or 0.0, samples, args.drift_seed
        )
    return None


def _validate(args: argparse.Namespace) -> None:
    for name in ("episodes", "envs"):
        if getattr(args, name) < 1:
            raise GeoPropError(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.max_steps is not None and args.max_steps < 1:
        raise GeoPropError(f"--max-steps must be >= 1, got {args.max_steps}")
    policy = Path(args.policy)
    if not policy.is_dir():
        raise GeoPropError(f"policy directory not found: {policy}")
    missing = [f for f in POLICY_FILES if not (policy / f).is_file()]
    if missing:
        raise GeoPropError(
            f"{policy} is not a saved policy: {', '.join(missing)} missing (write it with save_pretrained)"
        )
    if args.video is not None and Path(args.video).suffix.lower() not in VIDEO_SUFFIXES:
        raise GeoPropError(f"--video must end in one of {VIDEO_SUFFIXES}, got {args.video!r}")
    args.drift = drift_setting(args)
    from .envs import check_task

    args.task = check_task(args.env, args.task)
    if args.robot is not None and args.env == "tabletop":
        from ..kinematics.spec import load_spec

        load_spec(args.robot)


def _evaluate(args: argparse.Namespace) -> int:
    from .rollout import evaluate_policy

    result = evaluate_policy(
        args.policy,
        args.env,
        args.task,
        args.episodes,
        seed=args.seed,
        n_envs=args.envs,
        max_steps=args.max_steps,
        drift=args.drift,
        robot=args.robot,
        video_path=args.video,
        progress=not args.quiet,
    )
    print(result.summary())
    if args.out is not None:
        print(f"wrote {result.to_json(args.out)}")
    if args.video is not None:
        print(f"wrote {args.video}")
    return 0
