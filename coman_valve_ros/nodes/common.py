"""Small helpers shared by the node shells (no Node class here)."""
from __future__ import annotations

from typing import Any

from rclpy.parameter import Parameter


def prefer_sim_time(node: Any) -> None:
    """Run ``node`` on the simulator's /clock unless the user chose otherwise.

    rclpy always pre-declares ``use_sim_time`` (default False) before the node's own code runs, so a
    "declare it if absent" default never applies. Set it True unless it was overridden by the caller
    (``parameter_overrides``) or on the command line (``--ros-args -p use_sim_time:=...`` / a params file);
    rclpy keeps both in ``Node._parameter_overrides`` (there is no public accessor).
    """
    if 'use_sim_time' not in getattr(node, '_parameter_overrides', {}):
        node.set_parameters([Parameter('use_sim_time', value=True)])
