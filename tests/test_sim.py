"""Simulation test bed: tabletop scenes, camera agreement with the renderer, experts, MetaWorld."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.exceptions import GeoPropError
from geoprop_fk.sim.experts import run_expert_episode
from geoprop_fk.sim.tabletop import TabletopEnv


@pytest.mark.parametrize("robot", ["panda", "so101", "ur5"])
def test_tabletop_loads_and_renders(robot: str) -> None:
    env = TabletopEnv(robot, "press_button", image_size=(64, 48))
    try:
        obs, info = env.reset(seed=0)
        assert obs["images"]["front"].shape == (48, 64, 3) and obs["images"]["front"].dtype == np.uint8
        assert obs["images"]["front"].std() > 5  # not a blank frame
        assert obs["qpos"].shape == (env.robot.num_joints,)
        assert set(info["cameras"]) == {"front", "side"}
        assert np.allclose(obs["qpos"], env.robot.home().numpy(), atol=0.05)  # home keyframe
    finally:
        env.close()


def test_observation_and_action_contract() -> None:
    env = TabletopEnv("panda", "push_puck", image_size=(32, 32))
    try:
        obs, info = env.reset(seed=3)
        ee = env.robot(torch.as_tensor(obs["qpos"])).position.numpy()
        assert np.abs(ee - obs["ee_pos"]).max() < 1e-9  # our FK agrees with the simulator
        assert obs["gripper"].shape == (1,) and 0.0 <= obs["gripper"][0] <= 1.0
        target = obs["qpos"].copy()
        target[0] += 0.2
        for _ in range(15):
            obs, _, _, _, _ = env.step(target)
            # while moving too, the EE pose is the one of the observed joint state (MuJoCo's mj_step
            # alone leaves it one physics step behind, up to 1.4 mm here)
            fk = env.robot(torch.as_tensor(obs["qpos"]))
            assert np.abs(fk.position.numpy() - obs["ee_pos"]).max() < 1e-9
        assert abs(obs["qpos"][0] - target[0]) < 0.02  # joint-position control tracks
        with pytest.raises(GeoPropError, match=r"action must be joint targets of shape \(8,\)"):
            env.step(np.zeros(3))
        with pytest.raises(GeoPropError, match="unknown tabletop task 'stack'"):
            TabletopEnv("panda", "stack")
    finally:
        env.close()


def test_step_refuses_joint_targets_far_outside_the_limits() -> None:
    from geoprop_fk.exceptions import JointInputError

    env = TabletopEnv("panda", "press_button", render_images=False)
    try:
        obs, _ = env.reset(seed=0)
        before = env.data.qpos.copy()
        far = obs["qpos"].copy()
        far[1] = 100.0
        with pytest.raises(JointInputError, match=r"1 of 8 joint values are outside .* 'panda_joint2' = 100"):
            env.step(far)
        with pytest.raises(JointInputError, match="degrees instead of radians"):
            env.step(np.rad2deg(obs["qpos"]))
        assert np.array_equal(env.data.qpos, before)  # nothing was simulated
        env.step(obs["qpos"])  # targets inside the limits are accepted
    finally:
        env.close()


def test_random_placement_depends_on_the_seed() -> None:
    env = TabletopEnv("panda", "pick_place", render_images=False)
    a = env.reset(seed=1)[1]["objects"]["cube"]
    b = env.reset(seed=2)[1]["objects"]["cube"]
    c = env.reset(seed=1)[1]["objects"]["cube"]
    assert not np.allclose(a, b) and np.allclose(a, c)


def test_projected_ee_matches_the_rendered_ee_marker() -> None:
    """A sphere on the EE site (the TCP), rendered alone (robot and objects hidden)."""
    from geoprop_fk.sim.marker_check import tabletop_ee_pixel_error

    assert tabletop_ee_pixel_error(224, seed=0) <= 1.0
    assert tabletop_ee_pixel_error(96, seed=4) <= 1.0


@pytest.mark.parametrize("task", ["press_button", "push_puck", "pick_place"])
def test_expert_succeeds(task: str) -> None:
    env = TabletopEnv("panda", task, render_images=False)
    results = [run_expert_episode(env, seed)[0] for seed in (11, 12, 13)]
    assert all(results), results


# ---------------------------------------------------------------- MetaWorld


def test_metaworld_camera_matches_the_renderer_and_fk_matches_mujoco() -> None:
    from geoprop_fk.sim.marker_check import metaworld_ee_pixel_error
    from geoprop_fk.sim.metaworld_env import MetaWorldEnv

    env = MetaWorldEnv("pick-place", image_size=(64, 48))
    try:
        obs, _ = env.reset(seed=0)
        hand = env.robot(torch.as_tensor(obs["qpos"])).position.numpy()[0]
        assert np.abs(hand - obs["ee_pos"][0]).max() < 1e-9 and np.abs(hand - env.data.body("hand").xpos).max() < 1e-9
        assert obs["images"]["corner"].shape == (48, 64, 3)
    finally:
        env.close()
    assert metaworld_ee_pixel_error("pick-place", 224) <= 1.0
    assert metaworld_ee_pixel_error("basketball", 96, seed=3) <= 1.0


@pytest.mark.parametrize("task", ["button-press", "pick-place"])
def test_metaworld_expert_succeeds(task: str) -> None:
    from geoprop_fk.sim.metaworld_env import MetaWorldEnv, expert_policy

    env = MetaWorldEnv(task, render_images=False)
    policy = expert_policy(task)
    try:
        wins = 0
        for seed in (0, 1):
            env.reset(seed=seed)
            for _ in range(env.max_steps):
                _, _, terminated, truncated, _ = env.step(policy.get_action(env.last_state))
                if terminated or truncated:
                    break
            wins += terminated
        assert wins == 2
    finally:
        env.close()


def test_metaworld_unknown_task_lists_known() -> None:
    from geoprop_fk.sim.metaworld_env import MetaWorldEnv

    with pytest.raises(GeoPropError, match=r"unknown MetaWorld task 'pick-plaice'; known tasks: \[.*'pick-place'"):
        MetaWorldEnv("pick-plaice")


def test_torchvision_after_a_render_does_not_crash() -> None:
    """triton (via torchvision -> torch._dynamo) segfaulted when imported after Mesa's GL loaded."""
    import subprocess
    import sys

    code = (
        "import geoprop_fk\n"
        "from geoprop_fk.sim.tabletop import TabletopEnv\n"
        "env = TabletopEnv('panda', 'press_button', image_size=(32, 32)); env.reset(seed=0); env.close()\n"
        "import torchvision; torchvision.models.resnet18(weights=None); print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-1500:]


def test_missing_gl_backend_is_a_clear_error() -> None:
    """With a backend that cannot work here (GLFW without a display) the error says what to do."""
    import os
    import subprocess
    import sys

    code = (
        "import geoprop_fk\n"
        "from geoprop_fk.exceptions import GeoPropError\n"
        "from geoprop_fk.sim.tabletop import TabletopEnv\n"
        "env = TabletopEnv('panda', 'press_button', image_size=(16, 16), render_images=False)\n"
        "try:\n"
        "    env.render()\n"
        "except GeoPropError as err:\n"
        "    print('CLEAR:', err)\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "PYOPENGL_PLATFORM")}
    env["MUJOCO_GL"] = "glfw"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert "CLEAR:" in out.stdout and "libegl1" in out.stdout and "MUJOCO_GL" in out.stdout, (
        out.stdout + out.stderr[-1000:]
    )


# ---------------------------------------------------------------- SO-101 in the tabletop
@pytest.mark.parametrize(("task", "seeds"), [("press_button", range(8)), ("push_puck", range(4))])
def test_so101_expert_succeeds_in_its_own_workspace(task: str, seeds: range) -> None:
    """The spec's tabletop layout puts the objects where the SO-101 reaches with its tool down."""
    env = TabletopEnv("so101", task, render_images=False)
    (x_lo, x_hi), (y_lo, y_hi) = env.task.workspace
    assert (x_lo, x_hi, y_lo, y_hi) == (*env.layout.workspace_x, *env.layout.workspace_y)
    outcomes = []
    for seed in seeds:
        env.reset(seed=seed)
        for xy in env.task.object_positions(env.model, env.data).values():
            assert x_lo <= xy[0] <= x_hi and y_lo <= xy[1] <= y_hi
        outcomes.append(run_expert_episode(env, seed)[0])
    assert all(outcomes), dict(zip(seeds, outcomes, strict=True))


def _workspace_image_fraction(camera, layout) -> float:
    """Fraction of the image the layout's workspace rectangle (table top) covers (shoelace area)."""
    (x0, x1), (y0, y1) = layout.workspace_x, layout.workspace_y
    corners = torch.tensor([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]], dtype=torch.float64)
    uv, _, visible = camera.project(corners)
    assert visible.all()
    u, v = uv[:, 0].numpy(), uv[:, 1].numpy()
    return 0.5 * abs(u @ np.roll(v, 1) - v @ np.roll(u, 1)) / (camera.width * camera.height)


def test_panda_layout_is_the_default_and_so101_cameras_frame_its_workspace() -> None:
    from geoprop_fk.sim.scene import DEFAULT_CAMERAS, TabletopLayout, tabletop_cameras, tabletop_layout
    from geoprop_fk.sim.tasks import WORKSPACE_X, WORKSPACE_Y

    panda_layout = tabletop_layout("panda")  # the default layout, with the marker and wrist camera of robots/panda.yaml
    assert panda_layout.marker is not None and panda_layout.wrist_camera is not None
    assert replace(panda_layout, marker=None, wrist_camera=None) == TabletopLayout()
    assert tabletop_cameras("panda") == DEFAULT_CAMERAS
    assert (TabletopLayout().workspace_x, TabletopLayout().workspace_y) == (WORKSPACE_X, WORKSPACE_Y)
    so101, panda = tabletop_layout("so101"), TabletopLayout()
    assert set(so101.camera_specs) == set(DEFAULT_CAMERAS)
    envs = {
        "so101": TabletopEnv("so101", "press_button", image_size=(64, 64), render_images=False),
        "so101 in the Panda's cameras": TabletopEnv(
            "so101", "press_button", image_size=(64, 64), render_images=False, cameras=DEFAULT_CAMERAS
        ),
        "panda": TabletopEnv("panda", "press_button", image_size=(64, 64), render_images=False),
    }
    for name in DEFAULT_CAMERAS:
        own = _workspace_image_fraction(envs["so101"].camera(name), so101)
        default = _workspace_image_fraction(envs["so101 in the Panda's cameras"].camera(name), so101)
        reference = _workspace_image_fraction(envs["panda"].camera(name), panda)
        # the SO-101's smaller workspace fills its images at least as the Panda's fills the defaults
        assert own >= reference and own > 3 * default, (name, own, reference, default)


def test_tool_down_is_a_rotation_pointing_at_the_table() -> None:
    from geoprop_fk.sim.scene import TabletopLayout

    for yaw in (0.0, 90.0, 180.0):
        R = TabletopLayout(down_yaw_deg=yaw).tool_down()
        assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(R[:, 2], [0, 0, -1])  # TCP z axis at the table
        assert np.isclose(np.degrees(np.arctan2(R[1, 0], R[0, 0])) % 360, yaw % 360)


def test_tabletop_section_errors_name_the_bad_value(tmp_path) -> None:
    from geoprop_fk.exceptions import RobotSpecError
    from geoprop_fk.kinematics import load_spec
    from geoprop_fk.sim.scene import tabletop_layout

    text = load_spec("so101").source.read_text().split("tabletop:")[0]
    urdf = str(load_spec("so101").description_path)
    text = text.replace("example-robot-data://so_arm_description/urdf/so101.urdf", urdf)
    cases = {
        "  workspace_x: [0.3, 0.2]\n": r"tabletop.workspace_x must be \[lo, hi\] with lo < hi, got \[0.3, 0.2\]",
        "  press_open: 1\n": "tabletop.press_open must be true or false, got 1",
        "  reach: 0.3\n": r"tabletop must be a mapping with keys from \[.*'workspace_x'.*\], got \{'reach': 0.3\}",
        "  cameras:\n    front: {eye: [1, 0], target: [0, 0, 0]}\n": r"tabletop.cameras.front.eye must be a list of 3",
    }
    for i, (section, message) in enumerate(cases.items()):
        path = tmp_path / f"robot{i}.yaml"
        path.write_text(text + "tabletop:\n" + section)
        with pytest.raises(RobotSpecError, match=message):
            tabletop_layout(str(path))


def test_position_priority_ik_reaches_positions_a_weighted_step_gives_up() -> None:
    """5-DoF SO-101: with the rotation only in the position task's null space the tool reaches
    the target position exactly where the tool-down rotation cannot be held; the weighted
    stacked step trades position for rotation."""
    from geoprop_fk.kinematics import RobotModel
    from geoprop_fk.sim.ik import solve_ik
    from geoprop_fk.sim.scene import TabletopLayout

    robot = RobotModel.from_spec("so101", dtype=torch.float64)
    down = TabletopLayout(down_yaw_deg=180.0).tool_down()
    q0 = robot.home().double().numpy()
    errors = {}
    for priority in (True, False):
        worst = 0.0
        for target in ([0.2, 0.0, 0.12], [0.3, 0.1, 0.1], [0.18, -0.1, 0.14]):  # tool-down out of reach
            q = q0.copy()
            for _ in range(20):
                q = solve_ik(robot, q, np.array(target), down, position_priority=priority)
            ee = robot(torch.as_tensor(q)).position.numpy()[0]
            worst = max(worst, float(np.linalg.norm(ee - target)))
        errors[priority] = worst
    assert errors[True] < 1e-3 < errors[False], errors


def test_env_kind_of_names_each_tasks_environment_and_refuses_unknown_ones() -> None:
    from geoprop_fk.sim.task_names import env_kind_of

    assert env_kind_of("press_button") == "tabletop"
    assert env_kind_of("push-wall") == "metaworld" and env_kind_of("sweep-into-v3") == "metaworld"
    with pytest.raises(GeoPropError, match="unknown task 'push_wall'.*press_button.*push-wall"):
        env_kind_of("push_wall")


def test_ctrl_c_during_collect_keeps_the_finished_demos(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A Ctrl-C (KeyboardInterrupt) in the third demo: the two finished ones are written, the
    command says how to add the rest (exit 130), and --append continues with new seeds."""
    import geoprop_fk.sim.collect as collect
    from geoprop_fk.cli import main
    from geoprop_fk.data import EpisodeStore

    record, calls = collect.record_episode, []

    def interrupted_third(*args: object, **kwargs: object) -> object:
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return record(*args, **kwargs)

    monkeypatch.setattr(collect, "record_episode", interrupted_third)
    out = tmp_path / "demos.zarr"
    argv = ["collect", "--task", "press_button", "--n", "5", "--size", "32", "--out", str(out), "--quiet"]
    with pytest.warns(UserWarning, match="interrupted: keeping the 2 of 5 demos"):
        assert main(argv) == 130
    assert "wrote 2 demos" in (printed := capsys.readouterr().out) and "--append --n 3" in printed
    assert EpisodeStore(out).n_episodes == 2
    monkeypatch.setattr(collect, "record_episode", record)
    assert main([*argv[:4], "1", *argv[5:], "--append"]) == 0
    assert EpisodeStore(out).n_episodes == 3
