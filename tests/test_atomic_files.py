"""geoprop_fk.atomic_files: nothing half-written, nothing left behind, the usual file mode."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from geoprop_fk.atomic_files import (
    replace_folder,
    temporary_folder_beside,
    write_file_atomically,
    write_json_atomically,
    write_text_atomically,
)


def test_files_get_the_umasks_mode_not_tempfiles_private_one(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    try:
        import importlib

        import geoprop_fk.atomic_files as atomic

        importlib.reload(atomic)  # the mode is read at import
        path = atomic.write_text_atomically(tmp_path / "a.txt", "x")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644
        folder = atomic.replace_folder(atomic.temporary_folder_beside(tmp_path / "f"), tmp_path / "f")
        assert stat.S_IMODE(folder.stat().st_mode) == 0o755
    finally:
        os.umask(mask)
        importlib.reload(atomic)


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = write_json_atomically(tmp_path / "sub" / "r.json", {"b": 1, "a": 2}, sort_keys=True)
    assert path.read_text() == '{\n  "a": 2,\n  "b": 1\n}\n'

    def broken(tmp: Path) -> None:
        tmp.write_text("half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_file_atomically(path, broken)
    assert json.loads(path.read_text()) == {"a": 2, "b": 1}
    assert sorted(p.name for p in path.parent.iterdir()) == ["r.json"]


def test_the_temporary_file_keeps_the_suffix_a_format_is_chosen_by(tmp_path: Path) -> None:
    seen: list[str] = []
    write_file_atomically(tmp_path / "cam.yaml", lambda tmp: (seen.append(tmp.suffix), tmp.write_text("a: 1"))[-1])
    assert seen == [".yaml"]
    write_text_atomically(tmp_path / "cam.yaml", "a: 2")
    assert (tmp_path / "cam.yaml").read_text() == "a: 2"


def test_replace_folder_swaps_a_whole_folder_and_leaves_nothing_beside_it(tmp_path: Path) -> None:
    target = tmp_path / "policy"
    for version in ("old", "new"):
        filled = temporary_folder_beside(target)
        assert filled.parent == tmp_path and not any(filled.iterdir())
        (filled / "weights.txt").write_text(version)
        if version == "old":
            (filled / "only_in_old.txt").write_text("stale")
        replace_folder(filled, target)
    assert sorted(p.name for p in target.iterdir()) == ["weights.txt"]
    assert (target / "weights.txt").read_text() == "new"
    assert [p.name for p in tmp_path.iterdir()] == ["policy"]
