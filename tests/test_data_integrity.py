"""Opening a dataset verifies it: every chunk present and matching the checksum written at
collection time, every array as long as the episodes say; errors name the key and the file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geoprop_fk.data import DatasetError, EpisodeStore, EpisodeWriter

EPISODE_LENGTHS = (120, 100, 77)  # 297 steps: data/qpos spans two 256-step chunks


def write_store(path: Path, lengths: tuple[int, ...] = EPISODE_LENGTHS, seed: int = 0) -> Path:
    """A synthetic store (no simulator): qpos/action rows and 8x8 images, never all zero."""
    rng = np.random.default_rng(seed)
    writer = EpisodeWriter(path, {"env": "synthetic", "task": "none", "robot": "none"})
    for e, n in enumerate(lengths):
        writer.add_episode(
            {
                "qpos": rng.uniform(0.1, 1.0, (n, 8)),
                "action": rng.uniform(0.1, 1.0, (n, 8)),
                "img_front": rng.integers(1, 255, (n, 8, 8, 3), dtype=np.uint8),
            },
            seed=10 + e,
        )
    return writer.save()


@pytest.fixture
def store_path(tmp_path: Path) -> Path:
    return write_store(tmp_path / "demos.zarr")


def test_a_sound_store_opens_and_reads_back(store_path: Path) -> None:
    store = EpisodeStore(store_path)
    assert store.n_steps == sum(EPISODE_LENGTHS) and store.episode_seeds.tolist() == [10, 11, 12]
    assert np.all(store.array("qpos") > 0)
    files = store.attrs["checksums"]["data/qpos"]
    assert {"c/0/0", "c/1/0", "zarr.json"} <= set(files)


def test_a_deleted_chunk_is_named_not_read_as_zeros(store_path: Path) -> None:
    (store_path / "data/qpos/c/1/0").unlink()
    unverified = EpisodeStore(store_path, verify=False)
    assert np.all(unverified.array("qpos")[256:] == 0)  # what zarr alone returns: silent zeros
    with pytest.raises(DatasetError, match=r"key 'data/qpos' is missing chunk file data/qpos/c/1/0"):
        EpisodeStore(store_path)


def test_an_all_zero_chunk_is_still_written(tmp_path: Path) -> None:
    writer = EpisodeWriter(tmp_path / "z.zarr", {})
    writer.add_episode({"gripper": np.zeros((10, 1)), "action": np.ones((10, 2))})
    EpisodeStore(writer.save())  # no false "missing chunk" for a chunk of zeros


def test_a_truncated_chunk_is_named(store_path: Path) -> None:
    chunk = store_path / "data/img_front/c/2/0/0/0"
    full = chunk.read_bytes()
    chunk.write_bytes(full[: len(full) // 2])
    with pytest.raises(
        DatasetError,
        match=rf"key 'data/img_front': file data/img_front/c/2/0/0/0 has {len(full) // 2} bytes, expected {len(full)}",
    ):
        EpisodeStore(store_path)
    # Without verification the codec error still names the key instead of a bare zstd message.
    with pytest.raises(DatasetError, match=r"key 'data/img_front' cannot be read"):
        EpisodeStore(store_path, verify=False).array("img_front")


def test_a_flipped_byte_is_named(store_path: Path) -> None:
    chunk = store_path / "data/action/c/0/0"
    raw = bytearray(chunk.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    chunk.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match=r"key 'data/action': file data/action/c/0/0 does not match its sha256"):
        EpisodeStore(store_path)


def test_an_array_shorter_than_the_episodes_is_named(store_path: Path) -> None:
    import zarr

    zarr.open_array(str(store_path / "data/qpos"), mode="r+").resize((250, 8))
    with pytest.raises(DatasetError, match=r"key 'data/qpos' has 250 steps but meta/episode_ends says 297"):
        EpisodeStore(store_path)


def test_a_store_without_checksums_still_gets_its_lengths_checked(tmp_path: Path) -> None:
    import zarr

    root = zarr.open_group(str(tmp_path / "old.zarr"), mode="w")
    root.create_group("data").create_array("qpos", data=np.ones((5, 2)))
    root.create_group("meta").create_array("episode_ends", data=np.array([3, 7], dtype=np.int64))
    root.attrs.update({"complete": True, "format": "geoprop-demos/1"})
    with pytest.raises(DatasetError, match=r"key 'data/qpos' has 5 steps but meta/episode_ends says 7"):
        EpisodeStore(tmp_path / "old.zarr")


def test_an_existing_store_is_not_replaced_without_overwrite(store_path: Path) -> None:
    writer = EpisodeWriter(store_path, {})
    writer.add_episode({"qpos": np.ones((4, 8))})
    with pytest.raises(DatasetError, match="already exists; pass overwrite=True"):
        writer.save()
    assert EpisodeStore(store_path).n_steps == sum(EPISODE_LENGTHS)
    writer.overwrite = True
    assert EpisodeStore(writer.save()).n_steps == 4
