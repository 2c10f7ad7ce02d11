"""``geoprop-fk evaluate``: roll a saved policy out, print a one-line summary, write JSON.

Options are validated before the policy or an env is loaded (one clear line for a missing
policy directory, an unknown task, a drift that does not parse); torch, MuJoCo and the policy
are imported inside the command, so building the parser (and ``--help``) stays cheap.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..calibration import ONLINE_CALIBRATION  # the package's init only: no torch
from ..cli_options import REQUIRED, add_options
from ..exceptions import GeoPropError
from ..sim.task_names import ENV_KINDS
from .heldout import DEFAULT_START_SEED  # numpy only: --help stays fast

POLICY_FILES = ("config.json", "model.safetensors", "camera.json")
DRIFT_MODES = ("calibration", "camera")
VIDEO_SUFFIXES = (".mp4", ".gif", ".png")


def add_parser(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser(
        "evaluate",
        help="roll a saved policy out over fixed seeds: success rate with a 95%% Wilson interval, JSON",
        description="Roll a saved policy out for --episodes episodes (env seeds --seed, --seed + 1, ...) in "
        "--envs parallel envs. Test-time drift (camera axes: x right, y down, z forward = depth; roll about z, "
        "pitch about x, yaw about y): --drift-mode calibration gives the policy a perturbed camera while the "
        "rendered images stay the same; --drift-mode camera moves the rendered camera itself (from step "
        "--move-step) while the policy keeps its calibration. --online-calibration marker keeps the policy's "
        "calibration online from the ArUco marker on the gripper, --online-calibration keypoints from the links a "
        "keypoint detector finds (--keypoints, from calibrate train-keypoints; markerless) (tabletop).",
    )
    video = "MP4/GIF video or PNG strip of the first episode with the projected EE (red) and grounding cell (orange)"
    seed = "first env seed; episode i runs seed + i, its diffusion noise is seeded the same"
    add_options(
        ev,
        ("--policy", REQUIRED, "saved policy directory (save_pretrained)"),
        ("--env", "tabletop", "environment kind", {"choices": ENV_KINDS}),
        ("--task", REQUIRED, "tabletop: press_button, push_puck, pick_place; metaworld: e.g. pick-place"),
        ("--episodes", 50, "episodes to roll out"),
        ("--seed", DEFAULT_START_SEED, seed, {"shown": f"{DEFAULT_START_SEED}, away from the demo seeds 0, 1, ..."}),
        ("--envs", 2, "parallel envs (subprocess workers when >= 2)"),
        ("--max-steps", None, "episode length limit", {"type": int, "shown": "the task's"}),
        ("--robot", None, "tabletop robot spec", {"shown": "the policy's"}),
        ("--drift-translation", None, "fixed drift of the policy's camera along its axes, m", {"metavar": "DX,DY,DZ"}),
        ("--drift-rotation", None, "fixed drift of the policy's camera, degrees", {"metavar": "ROLL,PITCH,YAW"}),
        ("--drift-random-translation", None, "random drifts: translation norm, m", {"type": float, "metavar": "M"}),
        ("--drift-random-rotation", None, "random drifts: degrees about a random axis", {"type": float}),
        ("--drift-samples", None, "random drifts; episode i uses drift i %% K", {"type": int, "metavar": "K"}),
        ("--drift-seed", 0, "seed of the random drifts"),
        ("--drift-mode", "calibration", "what drifts", {"choices": DRIFT_MODES}),
        ("--move-step", 0, "--drift-mode camera: the step the camera moves at (0: before the first frame)"),
        ("--online-calibration", None, "keep the calibration online (tabletop)", {"choices": ONLINE_CALIBRATION}),
        ("--marker", False, "the robot's ArUco marker in the images (implied by --online-calibration marker)"),
        (
            "--keypoints",
            None,
            "keypoint detector folder (calibrate train-keypoints) for --online-calibration keypoints",
        ),
        ("--video", None, f"{video}, drawn with the camera the policy used"),
        ("--out", None, "results JSON path"),
        ("--quiet", False, "no progress bar"),
    )
    ev.set_defaults(func=_evaluate, validate=_validate)


def drift_setting(args: argparse.Namespace) -> Any:
    """The :class:`DriftSetting` of the parsed options, or None (no drift)."""
    from .drift import DriftSetting, parse_triple

    fixed = args.drift_translation is not None or args.drift_rotation is not None
    random_ = any(
        getattr(args, k) is not None for k in ("drift_random_translation", "drift_random_rotation", "drift_samples")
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
    if args.move_step < 0:
        raise GeoPropError(f"--move-step must be >= 0, got {args.move_step}")
    if args.drift_mode == "camera" and args.drift is None:
        raise GeoPropError(
            "--drift-mode camera needs a drift to move the camera by (--drift-translation/--drift-rotation or --drift-random-*)"
        )
    if args.move_step and args.drift_mode != "camera":
        raise GeoPropError("--move-step is for --drift-mode camera (the calibration-only drift holds from the start)")
    if args.env != "tabletop" and (args.drift_mode == "camera" or args.online_calibration or args.marker):
        raise GeoPropError("--drift-mode camera, --online-calibration and --marker run on the tabletop env")
    if (args.online_calibration == "keypoints") != (args.keypoints is not None):
        raise GeoPropError("--online-calibration keypoints and --keypoints DIR go together")
    if args.keypoints is not None:
        from ..calibration.keypoints import CONFIG_FILE, WEIGHTS_FILE

        if not all((Path(args.keypoints) / f).is_file() for f in (CONFIG_FILE, WEIGHTS_FILE)):
            raise GeoPropError(
                f"--keypoints {args.keypoints} is not a keypoint detector folder ({CONFIG_FILE} and {WEIGHTS_FILE})"
            )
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
        drift=args.drift if args.drift_mode == "calibration" else None,
        camera_move=args.drift if args.drift_mode == "camera" else None,
        move_step=args.move_step,
        online_calibration=args.online_calibration,
        marker=args.marker,
        keypoints=args.keypoints,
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
