"""QoS profiles as rosbag2 (metadata version 9) writes them, and the YAML text MCAP channels carry.

Pure module (no rclpy). A profile is a plain dict with the keys of rosbag2's v9 serialisation
(``history``, ``depth``, ``reliability``, ``durability``, ``deadline``, ``lifespan``, ``liveliness``,
``liveliness_lease_duration``, ``avoid_ros_namespace_conventions``; durations as ``{sec, nsec}``).

Why this matters: ``rosbags``' directory reader pairs each ``metadata.yaml`` topic with an MCAP channel
only if their parsed offered QoS lists are equal; a mismatch silently yields no messages. The recorder
therefore serialises ONE list of dicts into both places (:func:`qos_yaml` for the channel metadata, the
list itself for metadata.yaml).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import yaml

QosDict = dict[str, Any]

# RMW_DURATION_INFINITE as rosbag2 writes it: {sec: 9223372036, nsec: 854775807}.
INFINITE_NS = 2**63 - 1

HISTORY = ('system_default', 'keep_last', 'keep_all', 'unknown')
RELIABILITY = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
DURABILITY = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
LIVELINESS = ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
              'best_available')


def duration_dict(nanoseconds: int) -> dict[str, int]:
    """``{sec, nsec}`` of a duration [ns]; 0 (rmw "default") is written as infinite, as rosbag2 does."""
    ns = INFINITE_NS if nanoseconds <= 0 or nanoseconds >= INFINITE_NS else int(nanoseconds)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def make_qos(*, reliability: str = 'reliable', durability: str = 'volatile', history: str = 'keep_last',
             depth: int = 10, deadline_ns: int = 0, lifespan_ns: int = 0, liveliness: str = 'automatic',
             lease_ns: int = 0, avoid_ros_namespace_conventions: bool = False) -> QosDict:
    """A QoS profile dict (rosbag2 v9 keys); enum values as lowercase words, durations [ns]."""
    for value, allowed in ((reliability, RELIABILITY), (durability, DURABILITY), (history, HISTORY),
                           (liveliness, LIVELINESS)):
        if value not in allowed:
            raise ValueError(f'QoS value {value!r} not one of {allowed}')
    return {
        'history': history,
        'depth': int(depth),
        'reliability': reliability,
        'durability': durability,
        'deadline': duration_dict(deadline_ns),
        'lifespan': duration_dict(lifespan_ns),
        'liveliness': liveliness,
        'liveliness_lease_duration': duration_dict(lease_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


def qos_yaml(profiles: Sequence[QosDict]) -> str:
    """The YAML text stored in an MCAP channel's ``offered_qos_profiles`` metadata entry."""
    if not profiles:
        return ''
    return yaml.safe_dump(list(profiles), default_flow_style=False, sort_keys=False).strip()


def parse_qos_yaml(text: str) -> list[QosDict]:
    """Inverse of :func:`qos_yaml` (also accepts rosbag2's own channel text)."""
    if not text.strip():
        return []
    data = yaml.safe_load(text)
    if not isinstance(data, list):
        raise ValueError(f'offered_qos_profiles is not a YAML list: {text[:80]!r}')
    return [dict(item) for item in data]


def adapt_subscription(profiles: Sequence[QosDict]) -> tuple[str, str]:
    """(reliability, durability) a recorder should subscribe with to match all offered profiles.

    Same rule as rosbag2: reliable only if every publisher is reliable (else best effort, which
    matches both); transient-local only if every publisher is transient-local (to get latched data).
    """
    if not profiles:
        return 'reliable', 'volatile'
    reliable = all(p.get('reliability') == 'reliable' for p in profiles)
    latched = all(p.get('durability') == 'transient_local' for p in profiles)
    return ('reliable' if reliable else 'best_effort'), ('transient_local' if latched else 'volatile')


def unmatched_publishers(reliability: str, durability: str, offered: Sequence[QosDict]) -> list[QosDict]:
    """The ``offered`` publisher profiles that a subscription with ``reliability`` and ``durability`` does not
    match: a best-effort publisher for a reliable subscription, a volatile one for a transient-local one."""
    return [p for p in offered
            if (reliability == 'reliable' and p['reliability'] != 'reliable')
            or (durability == 'transient_local' and p['durability'] != 'transient_local')]
