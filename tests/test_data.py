"""Demonstration datasets: collection, zarr layout round trip, training windows, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from geoprop_fk.camera import Camera
from geoprop_fk.data import DatasetError, DemoWindowDataset, EpisodeStore, EpisodeWriter
from geoprop_fk.sim import collect as collect_module
from geoprop_fk.sim.collect import collect_demos


@pytest.fixture(scope="module")
def demo_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demos") / "press.zarr"
    report = collect_demos("tabletop", "press_button", 2, out, image_size=(32, 32), progress=False)
    assert report.succeeded == 2 and report.path == out
    return out


def test_store_layout_and_attributes(demo_path: Path) -> None:
    import zarr

    root = zarr.open_group(str(demo_path), mode="r")
    ends = root["meta/episode_ends"][:]
    assert len(ends) == 2 and ends[-1] == root["data/action"].shape[0]
    assert root["data/img_front"].shape[1:] == (32, 32, 3) and root["data/img_front"].dtype == np.uint8
    attrs = dict(root.attrs)
    assert attrs["complete"] and attrs["robot"] == "panda" and attrs["task"] == "press_button"
    assert attrs["image_size"] == [32, 32] and attrs["joint_names"][0] == "panda_joint1"
    cam = attrs["cameras"]["front"]
    camera = Camera.from_dict(cam)
    assert camera.size == (32, 32)  # the calibration of the stored images travels with them


def test_windows_pad_at_episode_edges(demo_path: Path) -> None:
    ds = DemoWindowDataset(demo_path, obs_horizon=3, action_horizon=8)
    store = EpisodeStore(demo_path)
    first = ds[0]
    assert first["img_front"].shape == (3, 32, 32, 3) and first["qpos"].shape == (3, 8)
    assert first["valid"].tolist() == [False, False, True]
    assert torch.equal(first["qpos"][0], first["qpos"][2])  # padded with the first frame
    long = DemoWindowDataset(demo_path, obs_horizon=2, action_horizon=4, state_frames=5)  # the look-ahead's
    later = long[10]
    assert later["img_front"].shape == (2, 32, 32, 3) and later["qpos"].shape == (5, 8) and later["valid"].all()
    assert torch.equal(later["qpos"][-1], torch.as_tensor(store.array("qpos")[10]))
    end = int(store.episode_ends[0])
    last = ds[end - 1]
    assert last["action"].shape == (8, 8)
    # Actions start at the oldest observation frame (t - To + 1) and repeat the last action.
    assert torch.equal(last["action"][0], torch.as_tensor(store.array("action")[end - 3]))
    assert torch.equal(last["action"][2], last["action"][-1])
    second_episode = ds[end]
    assert second_episode["valid"].tolist() == [False, False, True]  # no leakage across episodes
    assert len(ds) == store.episode_ends[-1]
    stats = ds.stats["action"]
    actions = store.array("action")
    np.testing.assert_array_equal(stats["min"], actions.min(0))
    np.testing.assert_array_equal(stats["max"], actions.max(0))


def test_bad_datasets_are_named(tmp_path: Path, demo_path: Path) -> None:
    with pytest.raises(DatasetError, match="dataset not found"):
        EpisodeStore(tmp_path / "none.zarr")
    with pytest.raises(DatasetError, match=r"missing key 'data/wrist_image'"):
        DemoWindowDataset(demo_path, obs_keys=["wrist_image"])
    with pytest.raises(DatasetError, match="no episodes"):
        EpisodeWriter(tmp_path / "empty.zarr", {}).save()
    import zarr

    broken = zarr.open_group(str(tmp_path / "broken.zarr"), mode="w")
    broken.create_group("data")
    broken.attrs["complete"] = True
    with pytest.raises(DatasetError, match="missing group 'meta'"):
        EpisodeStore(tmp_path / "broken.zarr")
    half = zarr.open_group(str(tmp_path / "half.zarr"), mode="w")
    half.create_group("data")
    with pytest.raises(DatasetError, match="incomplete"):
        EpisodeStore(tmp_path / "half.zarr")
    empty = zarr.open_group(str(tmp_path / "zero.zarr"), mode="w")
    empty.create_group("data")
    empty.create_group("meta").create_array("episode_ends", data=np.zeros(0, dtype=np.int64))
    empty.attrs["complete"] = True
    with pytest.raises(DatasetError, match="empty"):
        EpisodeStore(tmp_path / "zero.zarr")


def test_interrupted_collection_leaves_no_dataset(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, demo_path: Path
) -> None:
    calls = {"n": 0}
    real = collect_module.record_episode

    def flaky(*args: object, **kwargs: object) -> object:
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(collect_module, "record_episode", flaky)
    out = tmp_path / "interrupted.zarr"
    calls["n"] = 1  # interrupted in the first demo: nothing to keep, nothing written
    with pytest.raises(KeyboardInterrupt):
        collect_demos("tabletop", "press_button", 3, out, image_size=(16, 16), progress=False)
    assert not out.exists() and list(tmp_path.iterdir()) == []
    calls["n"] = 0  # in the second: the first is kept (tests/test_sim.py runs the command)
    with pytest.warns(UserWarning, match="interrupted: keeping the 1 of 3 demos"):
        report = collect_demos("tabletop", "press_button", 3, out, image_size=(16, 16), progress=False)
    assert report.interrupted and EpisodeStore(out).n_episodes == 1
    # An existing dataset survives an interrupted re-collection into the same path.
    before = EpisodeStore(demo_path).episode_ends.tolist()
    calls["n"] = 0
    with pytest.raises(KeyboardInterrupt):
        collect_demos("tabletop", "press_button", 3, demo_path, image_size=(16, 16), progress=False, overwrite=True)
    assert EpisodeStore(demo_path).episode_ends.tolist() == before


def test_failed_demos_are_dropped_and_counted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = collect_module.record_episode
    seeds = []

    def half_fail(kind: str, env: object, seed: int) -> object:
        seeds.append(seed)
        ok, ep, config = real(kind, env, seed)
        return (ok and seed % 2 == 1), ep, config

    monkeypatch.setattr(collect_module, "record_episode", half_fail)
    report = collect_demos("tabletop", "press_button", 2, tmp_path / "d.zarr", image_size=(16, 16), progress=False)
    assert report.succeeded == 2 and report.failed == 2 and seeds == [0, 1, 2, 3]
    assert EpisodeStore(tmp_path / "d.zarr").attrs["n_failed"] == 2


def test_metaworld_collection(tmp_path: Path) -> None:
    report = collect_demos("metaworld", "button-press", 2, tmp_path / "mw.zarr", image_size=(32, 32), progress=False)
    store = EpisodeStore(report.path)
    assert store.attrs["robot"] == "sawyer" and "state" in store.keys and store.array("action").shape[1] == 4
    assert store.array("img_corner").shape[1:] == (32, 32, 3)


def test_an_existing_dataset_is_refused_unless_overwrite(tmp_path: Path, demo_path: Path) -> None:
    import shutil

    out = tmp_path / "d.zarr"
    shutil.copytree(demo_path, out)
    with pytest.raises(DatasetError, match=r"d.zarr already exists; pass overwrite=True \(--overwrite\) or append"):
        collect_demos("tabletop", "press_button", 1, out, image_size=(16, 16), progress=False)
    assert EpisodeStore(out).n_episodes == 2  # untouched
    collect_demos("tabletop", "press_button", 1, out, image_size=(16, 16), progress=False, overwrite=True)
    replaced = EpisodeStore(out)
    assert replaced.n_episodes == 1 and replaced.attrs["image_size"] == [16, 16]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.zarr"]  # no temporary or old copies left


def test_append_adds_episodes_with_new_seeds(tmp_path: Path, demo_path: Path) -> None:
    import shutil

    out = tmp_path / "d.zarr"
    shutil.copytree(demo_path, out)
    before = EpisodeStore(out)
    old_qpos, old_seeds = before.array("qpos"), before.episode_seeds.tolist()
    report = collect_demos("tabletop", "press_button", 1, out, image_size=(32, 32), progress=False, append=True)
    after = EpisodeStore(out)
    assert report.succeeded == 1 and report.total_episodes == 3 and after.n_episodes == 3
    seeds = after.episode_seeds.tolist()
    assert seeds[:2] == old_seeds and len(set(seeds)) == 3  # seed 0 was asked for; used seeds are skipped
    assert np.array_equal(after.array("qpos")[: len(old_qpos)], old_qpos)  # old episodes unchanged
    assert after.attrs["n_attempts"] == before.attrs["n_attempts"] + 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"task": "push_puck"}, "its task is 'press_button', the new episodes' 'push_puck'"),
        ({"image_size": (16, 16)}, r"its image_size is \[32, 32\], the new episodes' \[16, 16\]"),
        ({"robot": "so101"}, "its robot is 'panda', the new episodes' 'so101'"),
    ],
)
def test_append_refuses_an_incompatible_dataset(
    tmp_path: Path, demo_path: Path, kwargs: dict[str, object], message: str
) -> None:
    import shutil

    out = tmp_path / "d.zarr"
    shutil.copytree(demo_path, out)
    args = {"task": "press_button", "image_size": (32, 32), "robot": "panda", **kwargs}
    with pytest.raises(DatasetError, match=f"cannot append to .*d.zarr: {message}"):
        collect_demos(
            "tabletop",
            args["task"],
            1,
            out,
            image_size=args["image_size"],
            robot=args["robot"],
            progress=False,
            append=True,
        )
    assert EpisodeStore(out).n_episodes == 2
