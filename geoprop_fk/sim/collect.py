"""Collect scripted demonstrations into a dataset (``geoprop-fk collect``): a zarr store, or a
LeRobotDataset (collected into a temporary zarr store, then converted)."""

from __future__ import annotations

import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from ..data import DatasetError, EpisodeWriter
from ..data.layout import observation_record
from ..data.store import APPEND_COMPATIBLE_ATTRS
from ..exceptions import GeoPropError
from .task_names import ENV_KINDS

#: Dataset formats ``collect_demos`` writes.
OUT_FORMATS = ("zarr", "lerobot")


@dataclass
class CollectionReport:
    path: Path
    succeeded: int
    failed: int
    steps: int
    seconds: float
    total_episodes: int
    interrupted: bool = False  # a Ctrl-C stopped the collection; the finished demos were written


def make_env(
    kind: str,
    task: str,
    image_size: tuple[int, int],
    robot: str = "panda",
    render_images: bool = True,
    marker: bool = False,
    wrist_camera: bool = False,
) -> Any:
    """A TabletopEnv or MetaWorldEnv by kind (``marker``: the tabletop robot's ArUco marker on its
    gripper; ``wrist_camera``: the tabletop robot's eye-in-hand camera ``wrist`` besides the others)."""
    if kind == "tabletop":
        from .tabletop import TabletopEnv

        return TabletopEnv(
            robot, task, image_size=image_size, render_images=render_images, marker=marker, wrist_camera=wrist_camera
        )
    if marker or wrist_camera:
        option = "marker" if marker else "wrist_camera"
        raise GeoPropError(f"{option}=True is a tabletop option; the {kind} env has none")
    if kind == "metaworld":
        from .metaworld_env import MetaWorldEnv

        return MetaWorldEnv(task, image_size=image_size, render_images=render_images)
    raise GeoPropError(f"unknown environment kind {kind!r}; choose one of {ENV_KINDS}")


def expert_actor(kind: str, env: Any) -> tuple[Any, Any]:
    """The scripted expert of an environment: (act() -> action, reset())."""
    if kind == "tabletop":
        from .experts import make_expert

        expert = make_expert(env.task.name)
        return lambda: expert.act(env), expert.reset
    from .metaworld_env import expert_policy

    policy = expert_policy(env.task)
    return lambda: policy.get_action(env.last_state), lambda: None


def record_episode(kind: str, env: Any, seed: int) -> tuple[bool, dict[str, np.ndarray], dict[str, list[float]] | None]:
    """Run the scripted expert once; returns (success, per-step arrays, the episode's initial
    configuration: object/goal positions from the reset's ``info["initial_config"]``)."""
    act, reset = expert_actor(kind, env)
    reset()
    obs, info = env.reset(seed=seed)
    steps: dict[str, list[np.ndarray]] = {}
    success = False
    for _ in range(env.max_steps):
        action = np.asarray(act(), dtype=np.float64)
        record = observation_record(obs)
        record["action"] = action
        for k, v in record.items():
            steps.setdefault(k, []).append(v)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated:
            success = True
            break
        if truncated:
            break
    return success, {k: np.stack(v) for k, v in steps.items()}, info.get("initial_config")


def _check_compatible(existing: dict[str, Any], new: dict[str, Any], path: Path) -> None:
    """Refuse to append episodes of another env/task/robot/image size/camera set to ``path``."""
    for key in APPEND_COMPATIBLE_ATTRS:
        if key == "cameras":
            old_cams, new_cams = existing.get(key, {}), new.get(key, {})
            if sorted(old_cams) != sorted(new_cams):
                raise DatasetError(
                    f"cannot append to {path}: its cameras are {sorted(old_cams)}, the new episodes' {sorted(new_cams)}"
                )
            for name in old_cams:
                if not _same_camera(old_cams[name], new_cams[name]):
                    raise DatasetError(f"cannot append to {path}: camera {name!r} has a different calibration")
        elif existing.get(key) != new.get(key):
            raise DatasetError(
                f"cannot append to {path}: its {key} is {existing.get(key)!r}, the new episodes' {new.get(key)!r}"
            )


def _same_camera(a: dict[str, Any], b: dict[str, Any]) -> bool:
    return a.keys() == b.keys() and all(
        np.allclose(np.asarray(a[k], dtype=np.float64), np.asarray(b[k], dtype=np.float64), atol=1e-9)
        if isinstance(a[k], list)
        else a[k] == b[k]
        for k in a
    )


def collect_demos(
    kind: str,
    task: str,
    n: int,
    out: str | Path,
    image_size: tuple[int, int] = (96, 96),
    seed: int = 0,
    robot: str = "panda",
    max_attempts: int | None = None,
    progress: bool = True,
    overwrite: bool = False,
    append: bool = False,
    out_format: str = "zarr",
    marker: bool = False,
    wrist_camera: bool = False,
) -> CollectionReport:
    """Collect ``n`` successful expert demonstrations (failed ones are dropped and counted,
    and a new seed is tried, up to ``max_attempts`` = 2n by default).

    An existing dataset at ``out`` is refused unless ``overwrite`` (replaced atomically) or
    ``append`` (episodes added atomically to a compatible dataset; seeds already used by it,
    successful or failed, are skipped).

    ``out_format="lerobot"`` writes a LeRobotDataset folder at ``out`` instead
    (:func:`~geoprop_fk.data.lerobot_format.write_lerobot_dataset`: videos, the camera
    calibrations and the robot spec in ``meta/geoprop.json``); the demos are collected into a
    temporary zarr store first, which is removed once converted (``append`` is zarr-only).

    ``marker``: the robot carries its ArUco marker (robots/panda.yaml's ``tabletop.marker``) in
    the images; the dataset's ``marker`` attribute holds it (None without).

    ``wrist_camera``: also record the robot's eye-in-hand camera (its spec's
    ``tabletop.wrist_camera``) as ``img_wrist``; the dataset's ``cameras`` attribute holds its
    intrinsics and mount (link, ``T_link_cam``), without fixed extrinsics: they follow FK.
    """
    if out_format not in OUT_FORMATS:
        raise GeoPropError(f"unknown dataset format {out_format!r}; choose one of {OUT_FORMATS}")
    if out_format == "lerobot":
        return _collect_lerobot(
            kind,
            task,
            n,
            Path(out),
            image_size,
            seed,
            robot,
            max_attempts,
            progress,
            overwrite,
            append,
            marker,
            wrist_camera,
        )
    import time

    if n < 1:
        raise GeoPropError(f"n must be >= 1, got {n}")
    if overwrite and append:
        raise GeoPropError("overwrite and append exclude each other: replace the dataset or add to it")
    out = Path(out)
    if out.exists() and not (overwrite or append):
        raise DatasetError(f"{out} already exists; pass overwrite=True (--overwrite) or append=True (--append)")
    if append and not out.exists():
        raise DatasetError(f"cannot append to {out}: it does not exist")
    existing = EpisodeWriter.appending(out) if append else None
    if existing is not None:  # cheap attributes first: refuse before building the environment
        wanted = {"env": kind, "task": task, "image_size": list(image_size)}
        if kind == "tabletop":
            wanted["robot"] = robot
        _check_compatible({k: existing.attrs.get(k) for k in wanted}, wanted, out)
    env = make_env(kind, task, image_size, robot, marker=marker, wrist_camera=wrist_camera)
    max_attempts = max_attempts or 2 * n
    # a mounted camera's calibration is its intrinsics and mount: its pose at reset says nothing
    cameras = {
        name: (cam.intrinsics_only() if cam.mount is not None else cam).to_dict() for name, cam in env.cameras.items()
    }
    attrs = {
        "env": kind,
        "task": task,
        "robot": getattr(env.robot, "name", robot),
        "joint_names": list(env.robot.joint_names),
        "ee_links": list(env.robot.ee_links),
        "image_size": list(image_size),
        "cameras": cameras,
        "seed": seed,
        "control_hz": 20 if kind == "tabletop" else 80,
        "action": "joint targets (robot.joint_names order)"
        if kind == "tabletop"
        else "xyz mocap delta (x0.01 m) + gripper effort",
        "marker": env.marker.to_dict() if getattr(env, "marker", None) is not None else None,
    }
    if existing is not None:
        try:
            _check_compatible(existing.attrs, attrs, out)
        except DatasetError:
            env.close()
            raise
        writer = existing
        used = set(existing.used_seeds)
        failed_seeds = [int(s) for s in existing.attrs.get("failed_seeds", [])]
    else:
        writer = EpisodeWriter(out, attrs, overwrite=overwrite)
        used, failed_seeds = set(), []
    n_before = len(writer.episodes)
    t0 = time.perf_counter()
    failed = steps = attempt = 0
    next_seed = seed
    bar = tqdm(total=n, desc=f"collect {task}", unit="demo", disable=not progress)
    interrupted = False
    try:
        while len(writer.episodes) - n_before < n and attempt < max_attempts:
            while next_seed in used:
                next_seed += 1
            episode_seed = next_seed
            used.add(episode_seed)
            ok, episode, initial_config = record_episode(kind, env, episode_seed)
            attempt += 1
            if ok:
                writer.add_episode(episode, seed=episode_seed, initial_config=initial_config)
                steps += len(episode["action"])
                bar.update(1)
            else:
                failed += 1
                failed_seeds.append(episode_seed)
            bar.set_postfix(failed=failed)
    except KeyboardInterrupt:  # keep the demos already recorded; the one in progress is dropped
        interrupted = True
        if len(writer.episodes) == n_before or overwrite:  # a dataset being replaced stays as it was
            raise
    finally:
        bar.close()
        env.close()
    added = len(writer.episodes) - n_before
    if not added:
        raise GeoPropError(f"the {task} expert failed all {attempt} attempts; nothing was written to {out}")
    if interrupted:
        warnings.warn(f"interrupted: keeping the {added} of {n} demos recorded so far", stacklevel=2)
    elif added < n:
        warnings.warn(f"only {added} of {n} demos succeeded in {attempt} attempts", stacklevel=2)
    writer.attrs.update(
        n_failed=int(writer.attrs.get("n_failed", 0)) + failed if existing is not None else failed,
        n_attempts=int(writer.attrs.get("n_attempts", 0)) + attempt if existing is not None else attempt,
        failed_seeds=failed_seeds,
    )
    path = writer.save()
    return CollectionReport(
        path, added, failed, steps, time.perf_counter() - t0, len(writer.episodes), interrupted=interrupted
    )


def _collect_lerobot(
    kind: str,
    task: str,
    n: int,
    out: Path,
    image_size: tuple[int, int],
    seed: int,
    robot: str,
    max_attempts: int | None,
    progress: bool,
    overwrite: bool,
    append: bool,
    marker: bool = False,
    wrist_camera: bool = False,
) -> CollectionReport:
    """``collect_demos`` into a temporary zarr store, then converted to a LeRobotDataset at ``out``."""
    import time

    from ..data.lerobot_format import require_lerobot, write_lerobot_dataset

    if append:
        raise GeoPropError("append works on zarr stores only; collect to zarr, or write a new LeRobotDataset")
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} already exists; pass overwrite=True (--overwrite) to replace it")
    require_lerobot()  # before collecting: name the install line, not a failure after minutes
    t0 = time.perf_counter()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.zarr-", dir=out.parent))
    try:
        report = collect_demos(
            kind,
            task,
            n,
            tmp / "demos.zarr",
            image_size,
            seed,
            robot,
            max_attempts,
            progress,
            out_format="zarr",
            marker=marker,
            wrist_camera=wrist_camera,
        )
        write_lerobot_dataset(report.path, out, overwrite=overwrite)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return CollectionReport(
        out,
        report.succeeded,
        report.failed,
        report.steps,
        time.perf_counter() - t0,
        report.total_episodes,
        interrupted=report.interrupted,
    )
