"""The boundary between geoprop-fk and its LeRobot plugin: the core imports nothing of the plugin
(it finds the plugin's checkpoints through an entry point), the plugin imports only public names of
the core, and both policies satisfy the interface the rollout drives."""

from __future__ import annotations

import ast
import importlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PLUGIN = REPO / "lerobot_policy_geoprop" / "src" / "lerobot_policy_geoprop"
FROZEN = Path(__file__).resolve().parent / "data" / "frozen_policies"

#: Every name the plugin imports from geoprop-fk (module -> names): all public. A new one belongs
#: here only if it is public in its module (the test checks that too).
PLUGIN_IMPORTS_FROM_CORE = {
    "geoprop_fk.camera": {"Camera", "CameraRig"},
    "geoprop_fk.data": {"image_key"},
    "geoprop_fk.data.lerobot_format": {"METADATA_FILE"},
    "geoprop_fk.data.lerobot_names": {"StateNameMap"},
    "geoprop_fk.exceptions": {"GeoPropError"},
    "geoprop_fk.kinematics": {"available_specs", "load_spec"},  # the spec names its errors list
    "geoprop_fk.nn": {"ENCODERS", "build_encoder"},
    "geoprop_fk.nn.encoder_base": {"StateVisionEncoder"},
    "geoprop_fk.policy": {
        "NormalisedOffsets",
        "ObservationHistory",
        "PolicyConfig",
        "PolicyView",
        "encoder_images_of_views",
        "executed_actions",
        "proprio_range",
        "state_tail",
    },
}


def core_imports_of_plugin() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for path in sorted(PLUGIN.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").startswith("geoprop_fk"):
                found.setdefault(node.module, set()).update(a.name for a in node.names)
            elif isinstance(node, ast.Import):
                assert not any(a.name.startswith("geoprop_fk") for a in node.names), f"{path}: import geoprop_fk..."
    return found


def private_uses_of_core_names() -> list[str]:
    """``Name._private`` in the plugin where Name was imported from geoprop_fk (e.g. a private method)."""
    uses = []
    for path in sorted(PLUGIN.glob("*.py")):
        tree = ast.parse(path.read_text())
        core = {
            a.asname or a.name
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").startswith("geoprop_fk")
            for a in node.names
        }
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in core
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
            ):
                uses.append(f"{path.name}:{node.lineno}: {node.value.id}.{node.attr}")
    return uses


def test_the_plugin_reaches_no_private_attribute_of_a_core_name() -> None:
    assert private_uses_of_core_names() == []


def test_the_core_imports_nothing_of_the_plugin_in_a_fresh_interpreter() -> None:
    code = (
        "import importlib, pkgutil, sys\n"
        "import geoprop_fk\n"
        "for m in pkgutil.walk_packages(geoprop_fk.__path__, 'geoprop_fk.'):\n"
        "    importlib.import_module(m.name)\n"
        "print(sorted(n for n in sys.modules if n.startswith('lerobot_policy_geoprop')))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.strip().splitlines()[-1] == "[]"


def test_no_core_source_names_the_plugin() -> None:
    named = [
        str(p.relative_to(REPO))
        for p in (REPO / "geoprop_fk").rglob("*.py")
        for node in ast.walk(ast.parse(p.read_text()))
        if (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("lerobot_policy_geoprop"))
        or (isinstance(node, ast.Import) and any(a.name.startswith("lerobot_policy_geoprop") for a in node.names))
    ]
    assert not named, f"geoprop_fk imports the plugin in {named}"


def test_the_plugin_imports_only_public_names_of_the_core() -> None:
    found = core_imports_of_plugin()
    assert found == PLUGIN_IMPORTS_FROM_CORE
    for module, names in found.items():
        assert not any(part.startswith("_") for part in module.split(".")), module
        mod = importlib.import_module(module)
        public = set(getattr(mod, "__all__", [n for n in dir(mod) if not n.startswith("_")]))
        assert names <= public, f"{module}: {sorted(names - public)} are not public"


def test_both_policies_are_what_the_rollout_drives_and_load_through_one_function() -> None:
    from geoprop_fk.evaluation import EvaluatedPolicy, EvaluatedPolicyConfig, load_policy
    from geoprop_fk.policy import DiffusionPolicy
    from lerobot_policy_geoprop import LeRobotPolicyBridge

    native = load_policy(FROZEN / "native" / "geoprop")
    bridge = load_policy(FROZEN / "lerobot" / "geoprop")  # through the plugin's entry point
    assert isinstance(native, DiffusionPolicy) and isinstance(bridge, LeRobotPolicyBridge)
    for policy in (native, bridge):
        assert isinstance(policy, EvaluatedPolicy) and isinstance(policy.config, EvaluatedPolicyConfig)
    assert bridge.to("cpu") is bridge  # the rollout's device move reaches the pre-processor too
    devices = [step.device for step in bridge.preprocessor.steps if hasattr(step, "tensor_device")]
    assert devices == ["cpu"]


def test_a_lerobot_folder_without_its_loader_is_refused_naming_the_plugin(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from geoprop_fk.evaluation import evaluated_policy
    from geoprop_fk.exceptions import GeoPropError

    folder = tmp_path / "checkpoint"
    shutil.copytree(FROZEN / "lerobot" / "geoprop", folder)
    monkeypatch.setattr(evaluated_policy, "policy_loaders", lambda: {})
    with pytest.raises(
        GeoPropError, match="type 'geoprop_diffusion' that no installed loader reads.*lerobot_policy_geoprop"
    ):
        evaluated_policy.load_policy(folder)
    with pytest.raises(GeoPropError, match="policy folder not found"):
        evaluated_policy.load_policy(tmp_path / "missing")
    assert json.loads((folder / "config.json").read_text())["type"] == "geoprop_diffusion"
