"""What :func:`~geoprop_fk.evaluation.evaluate_policy` rolls out, and how a saved folder becomes one.

:class:`EvaluatedPolicy` is the interface the rollout calls (a ``typing.Protocol``): our
:class:`~geoprop_fk.policy.DiffusionPolicy` satisfies it, and so does the LeRobot plugin's bridge
(``lerobot_policy_geoprop.LeRobotPolicyBridge``). :func:`load_policy` reads a saved folder: first
through the loaders other packages register under the entry-point group :data:`LOADER_GROUP`
(each returns None for a folder that is not its own; the plugin registers one for its
``lerobot-train`` checkpoints), then as our own ``save_pretrained`` folder. This package imports no
plugin: a plugin finds us, not the other way round.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from ..exceptions import GeoPropError

if TYPE_CHECKING:
    import torch

    from ..camera import Camera

#: Entry-point group of saved-policy loaders: ``name = "module:function"``, the function taking a
#: folder and returning an :class:`EvaluatedPolicy`, or None when the folder is not its kind.
LOADER_GROUP = "geoprop_fk.policy_loaders"
PLUGIN_INSTALL_HINT = "pip install -e '.[lerobot]' -e ./lerobot_policy_geoprop"


@runtime_checkable
class EvaluatedPolicyConfig(Protocol):
    """The configuration fields the rollout reads (all of them in :class:`~geoprop_fk.policy.PolicyConfig`)."""

    encoder: str  # encoder name (geoprop, vanilla, ...)
    robot: str | None  # robot spec name or path (joint mode)
    camera: str | None  # the env camera the policy sees (its first, with several)
    cameras: tuple[str, ...] | None  # every env camera the policy sees, in order (None: camera alone)
    state_mode: str  # joint | cartesian
    obs_horizon: int  # To: image frames per decision
    action_horizon: int  # Ta: actions per predicted chunk
    n_action_steps: int  # actions executed per chunk
    action_dim: int
    image_size: tuple[int, int] | None  # (W, H) the images are resized to
    crop_size: tuple[int, int] | None  # (W, H) centre crop at inference


@runtime_checkable
class EvaluatedPolicy(Protocol):
    """A policy the rollout drives: one decision per ``n_action_steps`` control steps.

    The rollout keeps one :meth:`new_history` per env, batches their windows
    (:func:`~geoprop_fk.policy.stack_windows`), calls :meth:`predict_action` and executes
    :meth:`executed_actions` of the chunk.
    """

    config: EvaluatedPolicyConfig
    camera: Camera  # the calibration the policy was trained with (raw image size)
    encoder: Any  # its observation encoder (``robot``: the FK model in joint mode)

    @property
    def image_key(self) -> str:  # the frame key of its camera's images (img_<camera>)
        ...

    @property
    def observation_keys(self) -> list[str]:  # the frame keys a history keeps
        ...

    def new_history(self) -> Any:  # an ObservationHistory of its window length
        ...

    def predict_action(
        self,
        batch: Mapping[str, torch.Tensor],
        camera: Camera | None = None,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:  # (B, Ta, action_dim) in the env's action units
        ...

    def executed_actions(self, chunk: torch.Tensor) -> torch.Tensor:  # (B, n_action_steps, action_dim)
        ...

    def eval(self) -> Any: ...

    def to(self, device: Any) -> Any: ...


def policy_loaders() -> dict[str, Callable[[Path], EvaluatedPolicy | None]]:
    """The loaders installed packages register under :data:`LOADER_GROUP` (name -> function)."""
    return {ep.name: ep.load() for ep in entry_points(group=LOADER_GROUP)}


def load_policy(directory: str | Path) -> EvaluatedPolicy:
    """A saved policy folder -> the policy: a registered loader's (a LeRobot checkpoint through the
    plugin), or our :meth:`DiffusionPolicy.from_pretrained <geoprop_fk.policy.DiffusionPolicy.from_pretrained>`."""
    path = Path(directory)
    if not path.is_dir():
        raise GeoPropError(f"policy folder not found: {path}")
    loaders = policy_loaders()
    for loader in loaders.values():
        policy = loader(path)
        if policy is not None:
            return policy
    kind = _lerobot_type(path)
    if kind is not None:  # LeRobot configs carry a policy type; ours do not
        raise GeoPropError(
            f"{path} is a LeRobot policy of type {kind!r} that no installed loader reads (loaders: {sorted(loaders)}); "
            f"a geoprop_diffusion checkpoint needs the plugin: {PLUGIN_INSTALL_HINT}"
        )
    from ..policy import DiffusionPolicy

    return DiffusionPolicy.from_pretrained(path)


def _lerobot_type(path: Path) -> str | None:
    try:
        kind = json.loads((path / "config.json").read_text()).get("type")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None
    return kind if isinstance(kind, str) else None
