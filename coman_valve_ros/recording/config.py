"""What recorder_node records and how it runs: the defaults of its parameters, and the topic selection (pure).

The storage options are :class:`coman_valve_ros.recording.writer.RecorderOptions`; the rest is here.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from coman_valve_ros import names

from .topics import RateLimiter, TopicFilter, parse_rate_limits

DEFAULT_INCLUDE = (f'{names.NAMESPACE}/**', names.CLOCK, names.TF, names.TF_STATIC, names.ROBOT_DESCRIPTION)
# An RGB-D frame pair is ~2 MB: camera streams at 2 Hz; control topics are recorded in full.
DEFAULT_RATE_LIMITS = ('/coman/camera/**=2.0', f'{names.PERCEPTION_OVERLAY}=2.0')


@dataclass(frozen=True)
class RecordingConfig:
    """recorder_node's options besides storage.

    output_dir: root folder of the bags (relative: to the working dir); run_name: bag folder name ('' =
    ``run_<YYYYmmdd_HHMMSS>``); include / exclude: topic patterns (:mod:`.topics`; empty entries ignored);
    rate_limits: ``'<pattern>=<Hz>'`` per-topic maximum rates on the bag time axis, first match wins;
    discovery_period: graph polling period for new topics [s]; queue_depth: subscription history depth per
    topic [-]; publish_times: store DDS source timestamps and sequence numbers (rosbag2); include_hidden_topics:
    also record hidden topics (a name part starting with '_').
    """

    output_dir: str = 'bags'
    run_name: str = ''
    include: tuple[str, ...] = DEFAULT_INCLUDE
    exclude: tuple[str, ...] = ('',)
    rate_limits: tuple[str, ...] = DEFAULT_RATE_LIMITS
    discovery_period: float = 0.5
    queue_depth: int = 1000
    publish_times: bool = True
    include_hidden_topics: bool = False


def make_selection(include: Sequence[str], exclude: Sequence[str],
                   rate_limits: Sequence[str]) -> tuple[TopicFilter, RateLimiter]:
    """The topic filter and rate limiter of these patterns (empty entries ignored); PatternError if one is bad."""
    topic_filter = TopicFilter([s for s in include if s], [s for s in exclude if s])
    return topic_filter, RateLimiter(parse_rate_limits(rate_limits))


def is_hidden(topic: str) -> bool:
    """A hidden topic: one of its name parts starts with '_' (action feedback/status), as rosbag2 defines it."""
    return any(part.startswith('_') for part in topic.split('/'))
