"""Synthetic bags for tests: a rosbags type store that knows the project's own messages."""
from __future__ import annotations

from typing import Any


def typestore(*msg_types: str) -> Any:
    """A rosbags ROS 2 Jazzy type store with ``msg_types`` (e.g. ``'coman_valve_msgs/msg/ImpedanceState'``)
    registered from their full definitions (:class:`coman_valve_ros.recording.MessageDefinitionSource`), to
    serialize messages for :class:`coman_valve_ros.recording.Recorder`."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from coman_valve_ros.recording import MessageDefinitionSource

    store = get_typestore(Stores.ROS2_JAZZY)
    defs = MessageDefinitionSource()
    for name in msg_types:
        store.register(get_types_from_msg(defs.full_text(name), name))
    return store
