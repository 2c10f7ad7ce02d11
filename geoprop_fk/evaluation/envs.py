"""``EvaluationEnv``: a TabletopEnv or MetaWorldEnv as a flat gym.Env for vector envs.

Gymnasium's vector envs share observations through flat spaces, so the env's nested
``{"images": {cam: HWC}, ...}`` becomes the dataset layout ``{"img_<cam>": HWC, "qpos": ...,
...}`` (what :class:`geoprop_fk.policy.ObservationHistory` reads), restricted to the keys the
policy needs, and ``info`` keeps only ``success``, ``step`` and, at reset, the episode's ``initial_config`` (object
and goal positions as JSON text; no Camera objects through pipes).
Only the policy's cameras are rendered.
"""

from __future__ import annotations

import json
import multiprocessing
from typing import Any

import gymnasium as gym
import numpy as np

from ..exceptions import GeoPropError
from ..sim.task_names import ENV_KINDS, check_task  # noqa: F401 - re-exported for the evaluation


def _box_like(value: np.ndarray) -> gym.spaces.Box:
    if value.dtype == np.uint8:
        return gym.spaces.Box(0, 255, value.shape, np.uint8)
    return gym.spaces.Box(-np.inf, np.inf, value.shape, np.float64)


class EvaluationEnv(gym.Env):
    """One evaluation env (built inside a vector-env worker).

    Args:
        kind: ``tabletop`` or ``metaworld``.
        task: the env's task name.
        image_size: (W, H) of the rendered images (the policy's recorded size).
        camera_name: the camera the policy sees (the only one rendered).
        keys: observation keys to return (dataset layout, e.g. ``["img_front", "qpos"]``).
        robot: tabletop robot spec.
        max_steps: episode length limit (None: the task's).
        torch_threads: torch threads in this process (1 in subprocess workers, so the env
            workers and the main process's batched inference do not oversubscribe the cores).
        marker: the robot's ArUco marker on the gripper, in every image (tabletop; a policy
            trained on demonstrations collected with ``--marker`` sees it too).
        marker_detection: (W, H) to also render the camera at and detect the marker in (implies
            ``marker``): the observations get its corners ``detected_uv_px`` (4, 2) (NaN when not
            seen) and ``detected_confidence`` (4,).
        keypoints: a saved :class:`~geoprop_fk.calibration.keypoints.KeypointDetector` (folder)
            to run on every frame (markerless; exclusive with ``marker_detection``): the camera
            rendered at the detector's image size (the observation's own image when that is the
            size); the observations get its links' ``detected_uv_px`` (K, 2) and
            ``detected_confidence`` (K,).
        camera_moves: ``{env seed: (T_cam_world (4, 4) as lists, step)}``: in that episode the
            rendered camera moves there at that step (0: from the first frame); it is back at
            its own pose at every reset.
        extra_cameras: further cameras the policy sees, rendered every step beside
            ``camera_name`` (tabletop; ``wrist``: the robot's eye-in-hand camera). Camera moves
            and detection apply to ``camera_name`` alone.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        kind: str,
        task: str,
        image_size: tuple[int, int],
        camera_name: str,
        keys: list[str],
        robot: str = "panda",
        max_steps: int | None = None,
        torch_threads: int | None = None,
        marker: bool = False,
        marker_detection: tuple[int, int] | None = None,
        keypoints: str | None = None,
        camera_moves: dict[int, tuple[list[list[float]], int]] | None = None,
        extra_cameras: tuple[str, ...] = (),
    ) -> None:
        super().__init__()
        if torch_threads is not None and multiprocessing.parent_process() is not None:
            # only in a worker: AsyncVectorEnv also builds one env in the main process (for its spaces)
            import torch

            torch.set_num_threads(torch_threads)
        if kind == "tabletop":
            from ..sim.scene import tabletop_cameras
            from ..sim.tabletop import TabletopEnv

            cameras = tabletop_cameras(robot)  # the robot's scene cameras (the SO-101 has its own)
            names = [camera_name, *extra_cameras]
            unknown = [n for n in names if n not in cameras and n != "wrist"]
            if unknown:
                raise GeoPropError(
                    f"the tabletop has no camera {unknown[0]!r}; cameras: {sorted(cameras)} and 'wrist' (eye-in-hand)"
                )
            self.env: Any = TabletopEnv(
                robot,
                task,
                image_size=image_size,
                cameras={n: cameras[n] for n in names if n != "wrist"},
                max_steps=max_steps,
                marker=marker or marker_detection is not None,
                wrist_camera="wrist" in names,
            )
        elif kind == "metaworld":
            from ..sim.metaworld_env import MetaWorldEnv

            if extra_cameras:
                raise GeoPropError(
                    f"the metaworld env renders one camera; the policy also asks for {list(extra_cameras)}"
                )
            self.env = MetaWorldEnv(task, image_size=image_size, camera_name=camera_name, max_steps=max_steps or 500)
        else:
            raise GeoPropError(f"unknown environment kind {kind!r}; choose one of {ENV_KINDS}")
        if kind != "tabletop" and (marker or marker_detection is not None or keypoints or camera_moves):
            raise GeoPropError(f"marker or keypoint detection and camera moves are tabletop options, not {kind}'s")
        if marker_detection is not None and keypoints:
            raise GeoPropError("give marker_detection= or keypoints=, not both")
        self.kind, self.keys, self.camera_name = kind, list(keys), camera_name
        self.detector: Any = None
        self.detection_size, self.detection_samples = marker_detection, 4  # the marker needs sharp edges
        if marker_detection is not None:
            from ..markers import MarkerDetector

            self.detector = MarkerDetector(self.env.marker)
        elif keypoints:
            from ..calibration.keypoints import KeypointDetector

            self.detector = KeypointDetector.load(keypoints)
            self.detection_size, self.detection_samples = self.detector.image_size, 0  # as it was trained
        if self.detector is not None:
            self.keys += ["detected_uv_px", "detected_confidence"]
        self.camera_moves = {
            int(k): (np.asarray(T, dtype=np.float64), int(at)) for k, (T, at) in (camera_moves or {}).items()
        }
        self._own_pose = self.env.camera(camera_name).T_cam_world.double().numpy() if kind == "tabletop" else None
        self._move: tuple[np.ndarray, int] | None = None
        self._steps = 0
        self.max_steps = int(self.env.max_steps)
        self.action_space = gym.spaces.Box(
            np.asarray(self.env.action_space.low, np.float64),
            np.asarray(self.env.action_space.high, np.float64),
            dtype=np.float64,
        )
        obs, _ = self.env.reset(seed=0)
        self.observation_space = gym.spaces.Dict({k: _box_like(v) for k, v in self._flat(obs).items()})

    def _flat(self, obs: dict[str, Any]) -> dict[str, np.ndarray]:
        from ..data.layout import observation_record

        record = observation_record(obs)
        if self.detector is not None:
            own = obs["images"].get(self.camera_name)
            if own is not None and tuple(own.shape[1::-1]) == self.detection_size and not self.detection_samples:
                image = own
            else:
                image = self.env.render_camera(self.camera_name, self.detection_size, samples=self.detection_samples)
            found = self.detector.detect(image)
            record["detected_uv_px"], record["detected_confidence"] = found.uv_px, found.confidence
        missing = [k for k in self.keys if k not in record]
        if missing:
            raise GeoPropError(f"the {self.kind} env's observations lack {missing} (they have {sorted(record)})")
        return {k: np.asarray(record[k]) for k in self.keys}

    @staticmethod
    def _small_info(info: dict[str, Any]) -> dict[str, Any]:
        small = {"success": bool(info["success"]), "step": int(info["step"])}
        if "initial_config" in info:  # at reset: the episode's object/goal positions, as JSON text
            small["initial_config"] = json.dumps(info["initial_config"])
        return small

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if self._own_pose is not None and self.camera_moves:
            self.env.move_camera(self.camera_name, self._own_pose)
            self._move = self.camera_moves.get(int(seed)) if seed is not None else None
            if self._move is not None and self._move[1] == 0:
                self.env.move_camera(self.camera_name, self._move[0])
        obs, info = self.env.reset(seed=seed)
        self._steps = 0
        return self._flat(obs), self._small_info(info)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        self._steps += 1
        if self._move is not None and self._move[1] == self._steps:
            self.env.move_camera(self.camera_name, self._move[0])  # the frame after step k shows the move
        obs, reward, terminated, truncated, info = self.env.step(np.asarray(action))
        return self._flat(obs), float(reward), bool(terminated), bool(truncated), self._small_info(info)

    def camera_dict(self) -> dict[str, Any]:
        """The calibration of the rendered camera (``Camera.to_dict``; plain data for the pipes)."""
        return self.env.cameras[self.camera_name].to_dict()

    def close(self) -> None:
        self.env.close()
