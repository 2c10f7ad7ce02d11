"""Atomic writes: a reader (or a run cut off mid-write) never sees half a file or half a folder.

Every writer goes through a temporary file or folder in the target's own folder and renames it
into place with ``os.replace`` (atomic on one filesystem). The temporary file keeps the target's
suffix, since some writers pick the format from it (``cv2.FileStorage``). Files get the usual
permissions (0666 less the umask; folders 0777 less it), not ``tempfile``'s private 0600 and
0700. Written by hand: the standard library has no atomic write, and the ``atomicwrites``
package is unmaintained.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _umask()  # read once at import: os.umask is process-wide
_FILE_MODE, _FOLDER_MODE = 0o666 & ~_UMASK, 0o777 & ~_UMASK


def write_file_atomically(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path`` (same suffix), then rename it to
    ``path`` (creating the folder); the temporary file is removed if ``write`` raises."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp", dir=path.parent)
    os.close(fd)
    try:
        os.chmod(tmp, _FILE_MODE)
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path


def write_text_atomically(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return write_file_atomically(path, lambda tmp: tmp.write_text(text))


def write_json_atomically(path: str | Path, data: Any, sort_keys: bool = False) -> Path:
    """Write ``data`` as indented JSON (with a final newline) to ``path`` atomically."""
    return write_text_atomically(path, json.dumps(data, indent=2, sort_keys=sort_keys) + "\n")


def temporary_folder_beside(directory: str | Path) -> Path:
    """An empty temporary folder in ``directory``'s parent (created), to fill and then pass to
    :func:`replace_folder`."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=directory.parent))
    os.chmod(folder, _FOLDER_MODE)
    return folder


def replace_folder(filled: Path, directory: str | Path) -> Path:
    """Put the finished folder ``filled`` (from :func:`temporary_folder_beside`) in place of
    ``directory``: an existing one is first renamed aside, then removed once the new one is in
    place. A reader finds the old folder, the new one or (between the two renames) none, never a
    half-written one; a crash between them leaves the old one as ``.<name>.old-<pid>``."""
    directory = Path(directory)
    old = directory.with_name(f".{directory.name}.old-{os.getpid()}")
    shutil.rmtree(old, ignore_errors=True)
    if directory.exists():
        os.replace(directory, old)
    os.replace(filled, directory)
    shutil.rmtree(old, ignore_errors=True)
    return directory
