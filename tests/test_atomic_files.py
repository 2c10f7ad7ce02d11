"""geoprop_fk.atomic_files: nothing half-written, nothing left behind, the usual file mode."""

from __future__ import annotations

import json
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from geoprop_fk.atomic_files import (
    replace_folder,
    temporary_folder_beside,
    write_file_atomically,
    write_json_atomically,
    write_text_atomically,
)


@pytest.mark.parametrize(("umask", "file_mode", "folder_mode"), [(0o022, 0o644, 0o755), (0o027, 0o640, 0o750)])
def test_files_get_the_umasks_mode_not_tempfiles_private_one(
    tmp_path: Path, umask: int, file_mode: int, folder_mode: int
) -> None:
    """In a fresh interpreter with its own umask (the mode is read at import; this process's umask
    and modules stay untouched)."""
    code = (
        "import os, sys\n"
        f"os.umask({umask})\n"
        "from pathlib import Path\n"
        "import geoprop_fk.atomic_files as atomic\n"
        "out = Path(sys.argv[1])\n"
        "atomic.write_text_atomically(out / 'a.txt', 'x')\n"
        "atomic.replace_folder(atomic.temporary_folder_beside(out / 'f'), out / 'f')\n"
    )
    run = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == file_mode
    assert stat.S_IMODE((tmp_path / "f").stat().st_mode) == folder_mode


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
