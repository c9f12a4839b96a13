"""Recording, reading and recovering rosbag2-compatible MCAP bags (pure: no rclpy; topic-generic).

Public API:
- :class:`Recorder`, :class:`RecorderOptions`: write serialised messages into ``<dir>/<run>/`` (MCAP +
  metadata.yaml, rosbag2 Jazzy format version 9).
- :class:`BagReader`, :func:`read_messages`, :func:`recover_bag`: read (or salvage) bags; damage is
  reported as :class:`BagCorruptError` naming the file and byte offset.
- :class:`RecordingConfig` (module ``config``): what recorder_node records.

The paper's figures from a bag (mission analysis) are :mod:`coman_valve_ros.tools.plots`.
"""
from .config import RecordingConfig
from .msgdefs import MessageDefinitionError, MessageDefinitionSource, message_class
from .qos import adapt_subscription, make_qos
from .reader import (BagCorruptError, BagError, BagReader, RawMessage, RecoveryReport, TopicInfo,
                     read_messages, recover_bag)
from .writer import BagSummary, Recorder, RecorderError, RecorderOptions, default_run_name


__all__ = ['BagCorruptError', 'BagError', 'BagReader', 'BagSummary', 'MessageDefinitionError',
           'MessageDefinitionSource', 'RawMessage', 'Recorder', 'RecorderError', 'RecorderOptions',
           'RecordingConfig', 'RecoveryReport', 'TopicInfo', 'adapt_subscription', 'default_run_name', 'make_qos',
           'message_class', 'read_messages', 'recover_bag']
