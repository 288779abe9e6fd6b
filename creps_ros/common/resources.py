"""Locate the package's data files (config/) on a ROS install and in a source tree.

colcon installs them under ``share/creps_ros``; in the pip development install
here (editable) they stay in the repository next to the package.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE = "creps_ros"


def share_directory() -> Path:
    """The directory holding ``config/`` and ``launch_scripts/``."""
    source_tree = Path(__file__).resolve().parents[2]
    if (source_tree / "config").is_dir() and (source_tree / "package.xml").is_file():
        return source_tree
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE))
    except Exception as exc:  # PackageNotFoundError, or ament_index not installed
        raise FileNotFoundError(
            f"cannot find the {PACKAGE} share directory (no source tree next to the package "
            f"and the ament index does not know it: {exc}); set AMENT_PREFIX_PATH"
        ) from exc


def config_path(name: str) -> Path:
    """Path of ``config/<name>``; raises FileNotFoundError naming what was looked for."""
    path = share_directory() / "config" / name
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    return path


def resolve_path(name: str) -> Path:
    """``name`` as given if that file exists, else ``config/<name>`` of the package (so
    ``policies/pallet_sim.json`` names the shipped policy); raises FileNotFoundError."""
    path = Path(name).expanduser()
    if path.is_file():
        return path
    try:
        return config_path(name)
    except FileNotFoundError:
        raise FileNotFoundError(f"no file {path} (nor config/{name} in the package)") from None
