"""Where the robot model lives: ``sim/coman.urdf`` in the source tree or ``share/coman_valve_ros/sim``.

Pure and layer-neutral (core kinematics, the simulator and the tools all look the model up here).
"""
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


def package_prefixes() -> list[Path]:
    """Install prefixes that may hold this package (``lib/<pkg>/<exe>``, ``share/<pkg>/...``): the one the ament
    index names (a colcon or apt install, where ``sys.prefix`` is ``/usr``), then ``sys.prefix`` (the venv)."""
    prefixes: list[Path] = []
    try:
        from ament_index_python.packages import get_package_prefix
        prefixes.append(Path(get_package_prefix(PACKAGE)))
    except Exception:  # noqa: BLE001 - not installed through ament, or ament_index missing
        pass
    if Path(sys.prefix) not in prefixes:
        prefixes.append(Path(sys.prefix))
    return prefixes


def sim_dir() -> Path:
    """Folder holding the robot model and sim assets (source tree first, then installed share/).

    Order: $COMAN_VALVE_SIM_DIR, <repo>/sim next to the package (editable/source use),
    ament index share/coman_valve_ros/sim, <sys.prefix>/share/coman_valve_ros/sim.
    """
    candidates: list[Path] = []
    env = os.environ.get('COMAN_VALVE_SIM_DIR')
    if env:
        candidates.append(Path(env))
    candidates.append(Path(__file__).resolve().parents[1] / 'sim')
    candidates += [prefix / 'share' / PACKAGE / 'sim' for prefix in package_prefixes()]
    for c in candidates:
        if (c / URDF_NAME).is_file():
            return c
    raise ModelNotFoundError([str(c) for c in candidates])


def coman_urdf_path() -> str:
    """Absolute path of ``coman.urdf`` (raises :class:`ModelNotFoundError` if absent)."""
    return str(sim_dir() / URDF_NAME)
