"""Locating robot description files: example-robot-data, the project's ``robots/`` folder,
and ``package://`` URIs inside URDFs.

example-robot-data ships no importable module; its files live under the installed
distribution's ``cmeel.prefix/share/example-robot-data/robots/``. We find them through
``importlib.metadata`` so no site-packages path is ever hard-coded.
"""

from __future__ import annotations

import importlib.metadata
import re
from functools import lru_cache
from pathlib import Path

from .exceptions import RobotSpecError

#: Prefix in robot specs that points into example-robot-data's ``robots/`` folder.
ERD_SCHEME = "example-robot-data://"

#: The project's folder of robot specs (``<repo>/robots``).
ROBOTS_DIR = Path(__file__).resolve().parent.parent / "robots"

#: The project's folder of camera files and board definitions (``<repo>/calib``).
CALIB_DIR = Path(__file__).resolve().parent.parent / "calib"


@lru_cache(maxsize=1)
def example_robot_data_dir() -> Path:
    """Absolute path of example-robot-data's ``robots/`` folder.

    Raises:
        RobotSpecError: the distribution is not installed or has no robots folder.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as err:
        raise RobotSpecError("example-robot-data is not installed; `pip install example-robot-data`") from err
    root = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not root.is_dir():
        raise RobotSpecError(f"example-robot-data is installed but {root} does not exist")
    return root


def resolve_asset_path(ref: str, relative_to: Path | None = None) -> Path:
    """Turn a spec's file reference into an absolute path.

    Args:
        ref: ``example-robot-data://<pkg>/urdf/x.urdf``, an absolute path, or a path relative to
            ``relative_to`` (the spec file's folder).
        relative_to: folder for relative paths.
    """
    if ref.startswith(ERD_SCHEME):
        return example_robot_data_dir() / ref[len(ERD_SCHEME) :]
    path = Path(ref).expanduser()
    if not path.is_absolute() and relative_to is not None:
        path = relative_to / path
    return path


_PACKAGE_URI = re.compile(r"package://+([^/\"']+)/")


def resolve_package_uris(urdf_xml: str, urdf_dir: Path | None = None) -> str:
    """Rewrite ``package://`` mesh URIs to absolute paths.

    ``package://example-robot-data/robots/...`` (and talos' ``package:///``) maps into
    example-robot-data; ``package://<pkg>/...`` maps to ``<erd>/<pkg>`` when that folder exists,
    else to a sibling folder of the URDF's folder.
    """
    erd = example_robot_data_dir()

    def repl(match: re.Match[str]) -> str:
        pkg = match.group(1)
        if pkg == "example-robot-data":
            return str(erd.parent) + "/"
        if (erd / pkg).is_dir():
            return str(erd / pkg) + "/"
        if urdf_dir is not None:
            for parent in [urdf_dir, *urdf_dir.parents]:
                if parent.name == pkg:
                    return str(parent) + "/"
        return match.group(0)

    return _PACKAGE_URI.sub(repl, urdf_xml)
