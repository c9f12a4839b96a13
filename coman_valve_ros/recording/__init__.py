"""Recording, reading, recovering and plotting rosbag2-compatible MCAP bags (pure: no rclpy).

Public API:
- :class:`Recorder`, :class:`RecorderOptions`: write serialised messages into ``<dir>/<run>/`` (MCAP +
  metadata.yaml, rosbag2 Jazzy format version 9).
- :class:`BagReader`, :func:`read_messages`, :func:`recover_bag`: read (or salvage) bags; damage is
  reported as :class:`BagCorruptError` naming the file and byte offset.
- :func:`plot_bag`: paper Fig. 7-9 and valve-angle PNGs from a bag (module ``plots``; imports matplotlib
  lazily).
"""
from .msgdefs import MessageDefinitionError, MessageDefinitionSource
from .qos import adapt_subscription, make_qos
from .reader import (BagCorruptError, BagError, BagReader, RawMessage, RecoveryReport, TopicInfo,
                     read_messages, recover_bag)
from .writer import BagSummary, Recorder, RecorderError, RecorderOptions, default_run_name


def plot_bag(path, out_dir=None, recover=False):  # noqa: ANN001, ANN201 - re-exported, see plots
    """See :func:`coman_valve_ros.recording.plots.plot_bag` (lazy import: matplotlib is heavy)."""
    from .plots import plot_bag as _plot_bag
    return _plot_bag(path, out_dir, recover=recover)


__all__ = ['BagCorruptError', 'BagError', 'BagReader', 'BagSummary', 'MessageDefinitionError',
           'MessageDefinitionSource', 'RawMessage', 'Recorder', 'RecorderError', 'RecorderOptions',
           'RecoveryReport', 'TopicInfo', 'adapt_subscription', 'default_run_name', 'make_qos',
           'plot_bag', 'read_messages', 'recover_bag']
