"""Where the robot model lives: ``sim/coman.urdf`` in the source tree or ``share/coman_valve_ros/sim``."""
from __future__ import annotations

import os
import sys
from pathlib import Path

PACKAGE = 'coman_valve_ros'
URDF_NAME = 'coman.urdf'


class ModelNotFoundError(FileNotFoundError):
    """The COMAN URDF was found nowhere; carries the list of places that were searched."""

    def __init__(self, searched: list[str]) -> None:
        super().__init__(f'{URDF_NAME} not found; searched: {searched}')
        self.searched = searched


def sim_dir() -> Path:
    """Folder holding the robot model and sim assets (source tree first, then installed share/).

    Order: $COMAN_VALVE_SIM_DIR, <repo>/sim next to the package (editable/source use),
    ament index share/coman_valve_ros/sim, <sys.prefix>/share/coman_valve_ros/sim.
    """
    candidates: list[Path] = []
    env = os.environ.get('COMAN_VALVE_SIM_DIR')
    if env:
        candidates.append(Path(env))
    candidates.append(Path(__file__).resolve().parents[2] / 'sim')
    try:  # installed with colcon: the ament index knows the share folder
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory(PACKAGE)) / 'sim')
    except Exception:  # noqa: BLE001 - not installed through ament, or ament_index missing
        pass
    candidates.append(Path(sys.prefix) / 'share' / PACKAGE / 'sim')
    for c in candidates:
        if (c / URDF_NAME).is_file():
            return c
    raise ModelNotFoundError([str(c) for c in candidates])


def coman_urdf_path() -> str:
    """Absolute path of ``coman.urdf`` (raises :class:`ModelNotFoundError` if absent)."""
    return str(sim_dir() / URDF_NAME)
