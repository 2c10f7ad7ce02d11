"""``evaluate_policy``: roll a saved policy out over fixed seeds in parallel envs.

- Seeds: episode ``i`` runs env seed ``seed + i`` (default start 10_000, away from the
  demonstration seeds 0, 1, ...); the policy's diffusion noise for that episode comes from a
  ``torch.Generator`` seeded with the same number, so an episode's outcome depends on its seed
  only - not on ``n_envs`` or on which worker ran it.
- Parallel envs: gymnasium's ``AsyncVectorEnv`` (spawned subprocess workers that render
  themselves) for ``n_envs >= 2``, ``SyncVectorEnv`` for 1; autoreset disabled; a finished env is
  reset with the next seed through ``reset(seed=..., options={"reset_mask": mask})``. One batched
  sampling call per decision step in the main process; per-env observation histories and action
  queues (``policy.control``'s, the ones :meth:`DiffusionPolicy.select_action` keeps).
- Drift: ``camera=`` (a calibration of the raw env images, or several, episode ``i`` using
  ``cameras[i % K]``) or ``drift=`` (a :class:`DriftSetting` applied to the policy's camera) goes
  to the policy's encoder; the images stay the same. Encoders that take no camera ignore it.
- Camera moves: ``camera_move=`` (a :class:`DriftSetting`) moves the rendered camera itself, from
  step ``move_step`` of every episode (0: from its first frame), while the policy keeps its
  calibration: what happens when someone knocks the camera (tabletop).
- Online calibration: ``online_calibration="marker"`` puts the robot's ArUco marker on the
  gripper, detects it in every frame (the camera rendered at :func:`detection_size_for`'s size,
  in the worker) and keeps one :class:`~geoprop_fk.calibration.tracking.MarkerTracker` per
  episode, started from the calibration the policy would otherwise use; the policy acts with the
  tracked camera. ``online_calibration="keypoints"`` does the same markerless, with a trained
  keypoint detector (``keypoints=``, its folder) run in the worker on the camera rendered at the
  detector's image size, and a :class:`~geoprop_fk.calibration.tracking.KeypointTracker`. Each
  episode records the tracked calibration's final error against the camera that rendered it
  (``EpisodeResult.calibration``).
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from ..calibration import ONLINE_CALIBRATION
from ..calibration.online import extrinsics_error
from ..camera import Camera
from ..exceptions import GeoPropError
from ..policy.config import STATE_MODE_OF_ENV
from ..policy.control import ActionQueue, stack_windows
from .drift import DriftSetting
from .envs import EvaluationEnv, check_task
from .heldout import DEFAULT_START_SEED
from .result import EpisodeResult, EvaluationResult
from .video import check_video_path, write_episode_video


class _Tracking(NamedTuple):
    """Online calibration's set-up: the robot model (FK), what is detected (its ArUco marker or
    a keypoint detector), the detection image size, and the detector's folder (keypoints)."""

    robot: Any
    points: Any
    detection_size: tuple[int, int]
    keypoints: str | None = None


@dataclass
class _Slot:
    """The state of one vector-env worker: the episode it runs and its queues."""

    episode: int | None  # index into the seeds, None when idle
    history: Any
    generator: torch.Generator | None = None
    actions: ActionQueue = field(default_factory=ActionQueue)
    steps: int = 0
    initial_config: dict[str, list[float]] | None = None
    tracker: Any = None  # a MarkerTracker or KeypointTracker with online calibration


def _make_vector_env(env_fn: Any, n_envs: int) -> Any:
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode

    if n_envs == 1:
        return gym.vector.SyncVectorEnv([env_fn], autoreset_mode=AutoresetMode.DISABLED)
    return gym.vector.AsyncVectorEnv(
        [partial(env_fn, torch_threads=1)] * n_envs, context="spawn", autoreset_mode=AutoresetMode.DISABLED
    )


def _robot_name(policy: Any) -> str:
    """The tabletop robot spec of a policy: its config's, else its encoder's robot, else panda."""
    if policy.config.robot:
        return str(policy.config.robot)
    robot = getattr(policy.encoder, "robot", None)
    return str(getattr(robot, "name", None) or "panda")


def _camera_name(policy: Any) -> str:
    return policy.config.camera or policy.camera.name


def _drift_setting(name: str, value: Any) -> DriftSetting:
    """``value`` if it is a DriftSetting; a clear error naming ``name`` otherwise."""
    if isinstance(value, DriftSetting):
        return value
    hint = " (a DriftPoint's is point.setting())" if hasattr(value, "setting") else ""
    raise GeoPropError(
        f"{name}= must be a DriftSetting, e.g. DriftSetting(translation_m=(0, 0, 0.02)) for 2 cm along the "
        f"optical axis{hint}, got {type(value).__name__} {value!r}"
    )


def _resolve_cameras(
    policy: Any, camera: Camera | Sequence[Camera] | None, drift: DriftSetting | None
) -> list[Camera] | None:
    if camera is not None and drift is not None:
        raise GeoPropError("give camera= (a drifted camera) or drift= (a drift of the policy's camera), not both")
    if drift is not None:
        return _drift_setting("drift", drift).cameras(policy.camera)
    if camera is None:
        return None
    cameras = [camera] if isinstance(camera, Camera) else list(camera)
    if not cameras or not all(isinstance(c, Camera) for c in cameras):
        raise GeoPropError(f"camera= must be a Camera or a non-empty list of Cameras, got {camera!r}")
    for c in cameras:
        if c.size != policy.camera.size:
            raise GeoPropError(
                f"camera= must calibrate the raw env images of {policy.camera.size} (the policy's recorded size), got {c.size}"
            )
    return cameras


def _camera_moves(
    policy: Any,
    env_kind: str,
    seeds: list[int],
    camera_move: DriftSetting | None,
    move_step: int,
    cameras: list[Camera] | None,
) -> dict[int, tuple[list[list[float]], int]] | None:
    """``{env seed: (moved T_cam_world, step)}`` of a camera move (None without one)."""
    if camera_move is None:
        return None
    if env_kind != "tabletop":
        raise GeoPropError(f"camera_move moves the tabletop's rendered camera; the {env_kind} env has no such option")
    if cameras is not None:
        raise GeoPropError(
            "give camera_move= (the rendered camera moves) or camera=/drift= (the calibration does), not both"
        )
    if move_step < 0:
        raise GeoPropError(f"move_step must be >= 0, got {move_step}")
    moved = _drift_setting("camera_move", camera_move).cameras(policy.camera)
    return {s: (moved[i % len(moved)].T_cam_world.double().tolist(), int(move_step)) for i, s in enumerate(seeds)}


def _tracking(
    policy: Any, env_kind: str, robot: str, online_calibration: str | None, keypoints: str | Path | None
) -> _Tracking | None:
    """What online calibration needs (robot model, marker or keypoint detector, detection size), or None."""
    if online_calibration is None:
        if keypoints is not None:
            raise GeoPropError("keypoints= is the detector of online_calibration='keypoints'; set that too")
        return None
    if online_calibration not in ONLINE_CALIBRATION:
        raise GeoPropError(
            f"online_calibration must be one of {ONLINE_CALIBRATION} or None, got {online_calibration!r}"
        )
    if env_kind != "tabletop":
        raise GeoPropError(f"online calibration runs on the tabletop, not on {env_kind}")
    from ..kinematics import RobotModel

    model = RobotModel.from_spec(robot, dtype=torch.float64)
    if online_calibration == "keypoints":
        from ..calibration.keypoints import KeypointDetector

        if keypoints is None:
            raise GeoPropError(
                "online_calibration='keypoints' needs keypoints= (a folder from calibrate train-keypoints)"
            )
        from ..calibration.tracking import tracker_for

        detector = KeypointDetector.load(keypoints)
        tracker_for(model, detector, policy.camera)  # its robot and aspect checked before any worker starts
        return _Tracking(model, detector, detector.image_size, str(keypoints))
    if keypoints is not None:
        raise GeoPropError("keypoints= goes with online_calibration='keypoints', not 'marker'")
    from ..calibration.tracking import detection_size_for
    from ..sim.scene import tabletop_layout

    marker = tabletop_layout(robot).marker
    if marker is None:
        raise GeoPropError(f"robot {robot!r} has no tabletop.marker in its spec: online calibration needs one")
    return _Tracking(model, marker, detection_size_for(policy.camera))


def evaluate_policy(
    policy: Any,
    env_kind: str,
    task: str,
    n_episodes: int,
    seed: int = DEFAULT_START_SEED,
    n_envs: int = 2,
    max_steps: int | None = None,
    camera: Camera | Sequence[Camera] | None = None,
    drift: DriftSetting | None = None,
    robot: str | None = None,
    video_path: str | Path | None = None,
    progress: bool = True,
    device: str | torch.device | None = None,
    env_class: type | None = None,
    camera_move: DriftSetting | None = None,
    move_step: int = 0,
    online_calibration: str | None = None,
    marker: bool = False,
    keypoints: str | Path | None = None,
) -> EvaluationResult:
    """Roll ``policy`` out for ``n_episodes`` episodes (env seeds ``seed .. seed + n - 1``).

    Args:
        policy: a :class:`geoprop_fk.policy.DiffusionPolicy` or the directory of a saved one (ours,
            or a LeRobot ``geoprop_diffusion`` policy: lerobot-train's ``pretrained_model`` folder).
        env_kind: ``tabletop`` (joint-state policies) or ``metaworld`` (Cartesian policies).
        task: the env's task (``pick_place``; MetaWorld ``pick-place``).
        n_envs: parallel envs (subprocess workers when >= 2; capped at ``n_episodes``).
        max_steps: episode length limit (None: the task's).
        camera: calibration(s) of the raw env images the policy uses instead of its own (drift).
        drift: a :class:`DriftSetting` applied to the policy's camera (exclusive with ``camera``).
        robot: tabletop robot spec (default: the policy's).
        video_path: ``.mp4``/``.gif`` video or ``.png`` strip of the first episode with the
            projected EE and grounding cell drawn with the camera the policy used.
        device: where the policy runs (e.g. ``"cuda"``; None: where it is). The envs step on the
            CPU either way, and each episode's diffusion noise is drawn on the CPU, so an episode's
            noise does not depend on the device.
        env_class: the flat gym env every worker builds (default :class:`EvaluationEnv`); another
            simulator goes in behind the same constructor arguments and observation keys (it must
            be importable by name: the workers are spawned).
        camera_move: a :class:`DriftSetting` of the rendered camera itself (tabletop): episode
            ``i`` renders through ``camera_move.cameras(policy.camera)[i % K]`` from step
            ``move_step`` on; the policy keeps its calibration (or tracks it online).
        online_calibration: ``"marker"``: keep the policy's camera calibrated from the ArUco
            marker on the gripper (tabletop robots whose spec has ``tabletop.marker``; the
            marker is then in the images); ``"keypoints"``: from the links the keypoint
            detector ``keypoints`` finds (markerless).
        marker: the marker in the images without online calibration (the same images as with
            it: for a policy trained on demonstrations collected with the marker).
        keypoints: the folder of a :class:`~geoprop_fk.calibration.keypoints.KeypointDetector`
            (``geoprop-fk calibrate train-keypoints``), with ``online_calibration="keypoints"``.

    Returns:
        :class:`EvaluationResult` (per-episode seed/success/steps, rate, Wilson interval, time).
    """
    from tqdm import tqdm

    t0 = time.perf_counter()
    video_path = check_video_path(video_path) if video_path is not None else None  # before the episodes
    policy, source, task = _checked_policy(policy, env_kind, task, n_episodes, n_envs, max_steps, device)
    cameras = _resolve_cameras(policy, camera, drift)
    seeds = [int(seed) + i for i in range(n_episodes)]
    trained_for = _robot_name(policy)
    if robot is not None and env_kind == "tabletop" and getattr(policy.encoder, "robot", None) is not None:
        from ..kinematics.spec import load_spec

        wanted, own = load_spec(robot), policy.encoder.robot
        if list(wanted.joint_names or []) != list(own.joint_names) and wanted.name != own.name:
            raise GeoPropError(
                f"robot={robot!r} ({wanted.name}) is not the robot the policy reads joint states of ({own.name}, "
                f"joints {own.joint_names}); leave robot out to use the policy's"
            )
    robot = robot or trained_for
    moves = _camera_moves(policy, env_kind, seeds, camera_move, move_step, cameras)
    tracking = _tracking(policy, env_kind, robot, online_calibration, keypoints)
    n_envs = min(n_envs, n_episodes)
    keys = list(dict.fromkeys([*policy.observation_keys, "ee_pos"]))
    where = (env_kind, task, policy.camera.size, _camera_name(policy), keys, robot)
    if marker and env_kind != "tabletop":
        raise GeoPropError(f"marker=True puts the marker on the tabletop robot's gripper; the {env_kind} env has none")
    env_options: dict[str, Any] = {"marker": True} if marker else {}
    seen = getattr(policy.config, "cameras", None) or ()
    if len(seen) > 1:  # the policy's other cameras (e.g. the wrist) render beside its first
        env_options["extra_cameras"] = tuple(seen)[1:]
    if moves or tracking:
        env_options["camera_moves"] = moves
    if tracking is not None:
        detection = (
            {"keypoints": tracking.keypoints} if tracking.keypoints else {"marker_detection": tracking.detection_size}
        )
        env_options |= detection
    venv = _make_vector_env(partial(env_class or EvaluationEnv, *where, max_steps, **env_options), n_envs)
    bar = tqdm(total=n_episodes, desc=f"evaluate {task}", unit="episode", disable=not progress)
    try:
        env_max_steps = int(venv.get_attr("max_steps")[0])
        _warn_if_camera_differs(policy, venv)
        rollout = _Rollout(policy, venv, seeds, cameras, video_path, bar, tracking, moves)
        rollout.start(np.ones(n_envs, dtype=bool))
        startup_s = time.perf_counter() - t0  # policy load, worker start-up, first resets
        episodes = rollout.run()
    finally:
        bar.close()
        venv.close()
    if video_path is not None and rollout.frames:
        used: Camera | list[Camera] = cameras[0] if cameras else policy.camera
        if tracking is not None:  # each frame drawn with the calibration the policy acted on
            used = [c if c is not None else used for c in rollout.frame_cameras]  # type: ignore[misc]
        write_episode_video(video_path, rollout.frames, used, policy, fps=20 if env_kind == "tabletop" else 40)
    label = drift.label() if drift is not None else ("custom camera" if cameras else "no drift")
    extra: dict[str, Any] = {"start_seed": int(seed), "startup_s": startup_s}
    if camera_move is not None:
        label = f"camera moved ({camera_move.label().removeprefix('drift ')}) from step {move_step}"
        extra["camera_move"] = {**camera_move.to_dict(), "step": int(move_step)}
    if online_calibration is not None:
        label += f", online calibration ({online_calibration})"
        extra["online_calibration"] = online_calibration
    return EvaluationResult(
        env=env_kind,
        task=task,
        encoder=policy.config.encoder,
        episodes=episodes,
        n_envs=n_envs,
        wall_s=time.perf_counter() - t0,
        max_steps=env_max_steps,
        drift=drift.to_dict() if drift is not None else None,
        drift_label=label,
        policy=source,
        extra=extra,
    )


def _checked_policy(
    policy: Any,
    env_kind: str,
    task: str,
    n_episodes: int,
    n_envs: int,
    max_steps: int | None,
    device: str | torch.device | None,
) -> tuple[Any, str | None, str]:
    """(the policy, loaded when given as a folder and in eval mode on ``device``; that folder or
    None; the checked task name)."""
    from .evaluated_policy import load_policy

    if n_episodes < 1 or n_envs < 1:
        raise GeoPropError(f"n_episodes and n_envs must be >= 1, got {n_episodes} and {n_envs}")
    if max_steps is not None and max_steps < 1:
        raise GeoPropError(f"max_steps must be >= 1 or None, got {max_steps}")
    task = check_task(env_kind, task)
    source = None
    if isinstance(policy, (str, Path)):
        source = str(policy)
        policy = load_policy(policy)
    wanted_mode = STATE_MODE_OF_ENV[env_kind]
    if policy.config.state_mode != wanted_mode:
        raise GeoPropError(
            f"a {env_kind} env needs a policy with state_mode={wanted_mode!r}, this one has {policy.config.state_mode!r}"
        )
    if device is not None:
        policy.to(device)
    return policy.eval(), source, task


class _Rollout:
    """Episodes ``seeds`` over the workers of ``venv``: each worker runs one episode at a time
    (its :class:`_Slot`), a finished worker starts the next seed, an idle one holds still."""

    def __init__(
        self,
        policy: Any,
        venv: Any,
        seeds: list[int],
        cameras: list[Camera] | None,
        video_path: str | Path | None,
        bar: Any,
        tracking: _Tracking | None = None,
        moves: dict[int, tuple[list[list[float]], int]] | None = None,
    ) -> None:
        self.policy, self.venv, self.seeds, self.cameras, self.bar = policy, venv, seeds, cameras, bar
        self.tracking, self.moves = tracking, moves or {}
        self.record_video = video_path is not None
        self.n_envs = venv.num_envs
        low, high = venv.single_action_space.low, venv.single_action_space.high
        self.idle_action = (low + high) / 2.0
        self.last_action = np.tile(self.idle_action, (self.n_envs, 1))
        #: an idle worker repeats its last joint target; a Cartesian (delta) one sends the idle action
        self.hold_last = policy.config.state_mode == "joint"
        self.slots = [_Slot(None, policy.new_history()) for _ in range(self.n_envs)]
        self.next_episode = 0
        self.results: dict[int, EpisodeResult] = {}
        self.frames: list[tuple[np.ndarray, np.ndarray]] = []
        self.frame_cameras: list[Camera | None] = []  # with online calibration: the camera each frame was acted on with

    def start(self, mask: np.ndarray) -> None:
        """Reset the masked envs with the next seeds (idle ones re-use their last seed)."""
        reset_seeds: list[int | None] = [None] * self.n_envs
        for i in np.flatnonzero(mask):
            slot = self.slots[i]
            if self.next_episode < len(self.seeds):
                slot.episode, self.next_episode = self.next_episode, self.next_episode + 1
                slot.generator = torch.Generator().manual_seed(self.seeds[slot.episode])
            else:
                slot.episode, slot.generator = None, None
            reset_seeds[i] = self.seeds[slot.episode] if slot.episode is not None else self.seeds[-1]
            slot.history.reset()
            slot.actions.clear()
            slot.steps = 0
        options = None if mask.all() else {"reset_mask": mask}
        new_obs, reset_info = self.venv.reset(seed=reset_seeds, options=options)
        configs = reset_info.get("initial_config")
        for i in np.flatnonzero(mask):
            slot = self.slots[i]
            if slot.episode is not None:
                slot.initial_config = json.loads(configs[i]) if configs is not None else None
                slot.history.push({k: v[i] for k, v in new_obs.items()})
                if self.tracking is not None:
                    self._start_tracker(slot)
                    self._track(slot, new_obs, i)
                self._keep_frame(slot, new_obs, i)

    def _start_camera(self, slot: _Slot) -> Camera:
        """The calibration the policy would use in the slot's episode without online calibration."""
        return self.cameras[_drift_index(slot.episode, self.cameras)] if self.cameras else self.policy.camera

    def _start_tracker(self, slot: _Slot) -> None:
        from ..calibration.tracking import tracker_for

        if slot.tracker is None:
            t = self.tracking
            slot.tracker = tracker_for(t.robot, t.points, self.policy.camera, t.detection_size)  # type: ignore[union-attr]
        slot.tracker.reset(self._start_camera(slot))

    def _track(self, slot: _Slot, obs: dict[str, np.ndarray], i: int) -> None:
        slot.tracker.observe(obs["qpos"][i], obs["detected_uv_px"][i], obs["detected_confidence"][i])

    def _calibration_record(self, slot: _Slot) -> dict[str, Any] | None:
        """At the episode's end: the tracked calibration's error against the rendering camera, and
        the error of the calibration the policy would have used without online calibration."""
        if slot.tracker is None:
            return None
        seed = self.seeds[slot.episode]  # type: ignore[index]
        move = self.moves.get(seed)
        moved = move is not None and slot.steps >= move[1]
        truth = np.asarray(move[0]) if moved else self.policy.camera.T_cam_world.double().numpy()  # type: ignore[index]
        end_mm, end_deg = extrinsics_error(slot.tracker.calibrator.T_cam_world, truth)
        start_mm, start_deg = extrinsics_error(self._start_camera(slot).T_cam_world.double().numpy(), truth)
        return {
            "uncorrected_error_mm": start_mm,
            "uncorrected_error_deg": start_deg,
            "final_error_mm": end_mm,
            "final_error_deg": end_deg,
            "updates": slot.tracker.updates,
            "alarm": bool(slot.tracker.calibrator.alarm),
        }

    def _keep_frame(self, slot: _Slot, obs: dict[str, np.ndarray], i: int) -> None:
        """Keep episode 0's frame for the video (after the frame's calibration update, if any)."""
        if slot.episode == 0 and self.record_video:
            self.frames.append((obs[self.policy.image_key][i].copy(), obs["ee_pos"][i].copy()))
            self.frame_cameras.append(slot.tracker.camera if slot.tracker is not None else None)

    def refill_queues(self) -> None:
        """One batched sampling call per camera for the workers whose action queue ran empty."""
        cfg = self.policy.config
        groups: dict[int, list[int]] = {}
        for i, slot in enumerate(self.slots):
            if slot.episode is not None and slot.actions.empty:
                groups.setdefault(_drift_index(slot.episode, self.cameras), []).append(i)
        if self.tracking is not None:  # every episode has its own tracked camera
            groups = {i: [i] for members in groups.values() for i in members}
        for k, members in groups.items():
            batch = stack_windows([self.slots[i].history.window() for i in members])
            noise = torch.stack(
                [torch.randn(cfg.action_horizon, cfg.action_dim, generator=self.slots[i].generator) for i in members]
            )
            if self.tracking is not None:
                camera = self.slots[k].tracker.camera
            else:
                camera = self.cameras[k] if self.cameras else None
            chunk = self.policy.predict_action(batch, camera=camera, noise=noise)
            executed = self.policy.executed_actions(chunk).cpu().numpy().astype(np.float64)
            for j, i in enumerate(members):
                self.slots[i].actions.refill(executed[j])

    def next_actions(self) -> np.ndarray:
        """(n_envs, action_dim): each running worker's next action; idle ones hold still."""
        actions = np.empty(self.last_action.shape)  # float64; the queued actions pass through last_action's dtype
        for i, slot in enumerate(self.slots):
            if slot.episode is not None:
                self.last_action[i] = slot.actions.pop()
                actions[i] = self.last_action[i]
            else:
                actions[i] = self.last_action[i] if self.hold_last else self.idle_action
        return actions

    def record_step(self, obs: dict[str, np.ndarray], terminated: Any, truncated: Any, info: dict) -> np.ndarray:
        """Count the step, finish the episodes that ended; returns which workers are done."""
        done = np.zeros(self.n_envs, dtype=bool)
        for i, slot in enumerate(self.slots):
            slot.steps += 1
            finished = bool(terminated[i] or truncated[i])
            if slot.episode is None:
                done[i] = finished
                continue
            if not finished:
                slot.history.push({k: v[i] for k, v in obs.items()})
                if slot.tracker is not None:
                    self._track(slot, obs, i)
            self._keep_frame(slot, obs, i)
            if not finished:
                continue
            success = bool(terminated[i]) or bool(np.asarray(info.get("success", [False] * self.n_envs))[i])
            e = slot.episode
            final = np.asarray(obs["ee_pos"][i], dtype=np.float64).reshape(-1, 3).tolist()
            self.results[e] = EpisodeResult(
                self.seeds[e],
                success,
                slot.steps,
                _drift_index(e, self.cameras),
                final,
                slot.initial_config,
                self._calibration_record(slot),
            )
            self.bar.update(1)
            self.bar.set_postfix(success=sum(r.success for r in self.results.values()))
            done[i] = True
        return done

    def run(self) -> list[EpisodeResult]:
        """Step until every episode has finished (after :meth:`start` of every worker)."""
        n_episodes = len(self.seeds)
        while len(self.results) < n_episodes:
            if all(s.episode is None for s in self.slots):  # a guard: without it a lost episode loops forever
                lost = sorted(set(range(n_episodes)) - set(self.results))
                raise RuntimeError(f"evaluate_policy: episodes {lost} were started but no env runs them (a bug)")
            self.refill_queues()
            obs, _, terminated, truncated, info = self.venv.step(self.next_actions())
            done = self.record_step(obs, terminated, truncated, info)
            if done.any() and len(self.results) < n_episodes:
                self.start(done)
        return [self.results[e] for e in range(n_episodes)]


def _drift_index(episode: int | None, cameras: list[Camera] | None) -> int:
    return 0 if not cameras or episode is None else episode % len(cameras)


def _warn_if_camera_differs(policy: Any, venv: Any) -> None:
    """Warn when the env's camera is not the one the policy was trained with (other scene/size)."""
    env_camera = Camera.from_dict(venv.call("camera_dict")[0])
    K_ok = np.allclose(env_camera.K.double().numpy(), policy.camera.K.double().numpy(), atol=1e-3)
    T_ok = np.allclose(env_camera.T_cam_world.double().numpy(), policy.camera.T_cam_world.double().numpy(), atol=1e-4)
    if not (K_ok and T_ok and env_camera.size == policy.camera.size):
        warnings.warn(
            f"the env's camera {env_camera.name!r} differs from the policy's recorded camera "
            f"(intrinsics equal: {K_ok}, extrinsics equal: {T_ok}); was the policy trained on this env?",
            stacklevel=3,
        )
