"""recorder_node: records every matching topic, serialised (no deserialisation), into a rosbag2 MCAP bag.

Thin rclpy shell around :class:`coman_valve_ros.recording.Recorder`. A steady-clock timer polls the
ROS graph every ``discovery_period`` seconds, so topics that appear later are picked up; each matching
topic gets a ``raw=True`` subscription whose QoS is adapted to its publishers (reliable only if all are
reliable, transient-local only if all are, as rosbag2 does). The bag is ``<output_dir>/<run_name>/``.

Time axis: a message's log time is the node clock at reception (sim time under ``use_sim_time``, which
is the default; messages received before the first /clock get time 0). Its publish time is the DDS
source timestamp (system time) and its sequence the publication sequence number, as rosbag2 stores them
(``publish_times`` true, the default). With ``publish_times`` false the publish time is the log time and
the sequence 0: the node then spins rclpy's EventsExecutor, which cannot hand a callback the message info
in rclpy 7.1.6 (SystemError) but costs about a third per message (62 vs 180 us with 30 topics, one core):
what the scenario runner uses to record a mission at full rate on two cores.

SIGINT / SIGTERM: the bag is finalised (footer, summary, metadata.yaml). SIGKILL: everything received
more than ``flush_period`` seconds (+ the 0.1 s flush-timer period) before the kill is in the file;
``coman_valve_ros.recording.recover_bag`` (or ``bag_replay --recover``) reads it.
"""
from __future__ import annotations

import signal
import sys
import threading
from typing import Any

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from coman_valve_ros.nodes.common import declare_specs, exit_if_stuck, prefer_sim_time, spin_events
from coman_valve_ros.params import ParamSpec, build, from_field
from coman_valve_ros.recording import (BagSummary, MessageDefinitionError, Recorder, RecorderError,
                                       RecorderOptions, adapt_subscription, make_qos)
from coman_valve_ros.recording.config import (DEFAULT_INCLUDE, DEFAULT_RATE_LIMITS, RecordingConfig,  # noqa: F401
                                              is_hidden, make_selection)
from coman_valve_ros.recording.msgdefs import message_class  # (tools import it from here too)
from coman_valve_ros.recording.qos import unmatched_publishers
from coman_valve_ros.recording.topics import PatternError

#: [s wall] how long DDS teardown may take after the bag is complete before the process exits anyway
TEARDOWN_TIMEOUT = 5.0
FLUSH_TIMER_PERIOD = 0.1  # [s] steady clock: how late after flush_period an idle bag is flushed
SELECTION = ('include', 'exclude', 'rate_limits')   # the parameters that may change at run time

PARAMETERS: tuple[ParamSpec, ...] = (
    from_field(RecordingConfig, 'output_dir', 'root folder of the bags (relative: to the working dir)',
               read_only=True),
    from_field(RecordingConfig, 'run_name', 'bag folder name; empty = run_<YYYYmmdd_HHMMSS>', read_only=True),
    from_field(RecordingConfig, 'include', 'topic patterns to record (** any, * one level)'),
    from_field(RecordingConfig, 'exclude', 'topic patterns never recorded (empty entries ignored)'),
    from_field(RecordingConfig, 'rate_limits',
               'per-topic maximum rates "<pattern>=<Hz>" on the bag time axis; first match wins'),
    from_field(RecorderOptions, 'compression', 'MCAP chunk compression: zstd | lz4 | none', read_only=True),
    from_field(RecorderOptions, 'chunk_size', 'uncompressed chunk size that triggers a write', 'B',
               read_only=True, range=(1024, 1 << 30)),
    from_field(RecorderOptions, 'flush_period', 'max time a message is held in memory only (the SIGKILL loss '
               'bound)', 's', read_only=True, range=(0.01, 3600.0)),
    from_field(RecorderOptions, 'fsync', 'fsync at every flush (survive power loss)', read_only=True),
    from_field(RecordingConfig, 'discovery_period', 'graph polling period for new topics', 's', read_only=True,
               range=(0.01, 60.0)),
    from_field(RecordingConfig, 'queue_depth', 'subscription history depth per topic', read_only=True,
               range=(1, 100000)),
    from_field(RecordingConfig, 'publish_times', 'store DDS source timestamps and sequence numbers (rosbag2); '
               'false: publish time = log time, cheaper spinning (see the module doc)', read_only=True),
    from_field(RecordingConfig, 'include_hidden_topics', 'also record hidden topics (a name part starting with '
               '"_", e.g. action feedback/status), like rosbag2 --include-hidden-topics', read_only=True),
)


def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """An rclpy QoS profile as the rosbag2 v9 dict the bag stores."""
    def word(policy: Any) -> str:
        return policy.name.lower()

    return make_qos(reliability=word(qos.reliability), durability=word(qos.durability),
                    history=word(qos.history), depth=qos.depth, deadline_ns=qos.deadline.nanoseconds,
                    lifespan_ns=qos.lifespan.nanoseconds, liveliness=word(qos.liveliness),
                    lease_ns=qos.liveliness_lease_duration.nanoseconds,
                    avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


def subscription_qos(reliability: str, durability: str, depth: int) -> QoSProfile:
    """The recording subscription's profile for the adapted ``reliability`` / ``durability`` words."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                      else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if durability == 'transient_local'
                      else DurabilityPolicy.VOLATILE)


class RecorderNode(Node):
    """Records discovered topics matching include/exclude patterns to an MCAP bag (see module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder_node', **kwargs)
        prefer_sim_time(self)
        values = declare_specs(self, PARAMETERS)
        try:
            config = build(RecordingConfig, values, PARAMETERS)
            self._filter, self._limiter = make_selection(config.include, config.exclude, config.rate_limits)
            options = build(RecorderOptions, values, PARAMETERS)
        except (PatternError, RecorderError) as err:
            raise ValueError(f'recorder_node: bad parameter: {err}') from err
        self._queue_depth = config.queue_depth
        self._hidden = config.include_hidden_topics
        self.publish_times = config.publish_times
        self.recorder = Recorder.create(config.output_dir, config.run_name or None, options)
        self._subs: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._sub_qos: dict[str, tuple[str, str]] = {}
        self.failure = ''  # set when an I/O error stopped the recording
        self.qos_mismatches: set[str] = set()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery_timer = self.create_timer(config.discovery_period, self.discover, clock=steady)
        self._flush_timer = self.create_timer(FLUSH_TIMER_PERIOD, self._flush_if_due, clock=steady)
        self.get_logger().info(f'recording to {self.recorder.path} ({options.compression}, flush every '
                               f'{options.flush_period:.2f} s)')
        self.discover()

    # --- parameters ---------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        values = {n: self.get_parameter(n).value for n in SELECTION}
        for param in params:
            if param.name in values:
                values[param.name] = param.value
        try:
            selection = make_selection(values['include'], values['exclude'], values['rate_limits'])
        except PatternError as err:
            return SetParametersResult(successful=False, reason=str(err))
        # New patterns apply to topics discovered from now on; already-recorded topics stay recorded.
        self._filter, self._limiter = selection
        self._skipped.clear()
        return SetParametersResult(successful=True)

    # --- discovery ----------------------------------------------------------------------------
    def discover(self) -> None:
        """Subscribe every matching topic that has publishers and is not subscribed yet."""
        if self.recorder.closed or self.failure:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._skipped or (topic not in self._subs and not self._filter.matches(topic)):
                continue
            if not self._hidden and is_hidden(topic):
                continue
            publishers = [i for i in self.get_publishers_info_by_topic(topic)
                          if (i.node_name, i.node_namespace) != (self.get_name(), self.get_namespace())]
            if topic in self._subs:
                self._check_late_publishers(topic, publishers)
            elif publishers:    # (without one, the offered QoS is unknown)
                if not self._record(topic, types, publishers):
                    return

    def _record(self, topic: str, types: list[str], publishers: list[Any]) -> bool:
        """Add ``topic`` to the bag and subscribe it (or skip it, logged); False if the bag cannot be written."""
        type_name = publishers[0].topic_type if publishers[0].topic_type else types[0]
        if len(types) > 1:
            self.get_logger().warning(f'{topic} has several types {types}; recording {type_name}')
        try:
            msg_type = message_class(type_name)
        except (ImportError, AttributeError, ValueError) as err:
            self.get_logger().error(f'{topic}: cannot load type {type_name} ({err}); not recorded')
            self._skipped.add(topic)
            return True
        offered = [qos_to_dict(i.qos_profile) for i in publishers]
        type_hash = str(publishers[0].topic_type_hash) if publishers[0].topic_type_hash else None
        if type_hash and not type_hash.startswith('RIHS'):
            type_hash = None  # unknown hash representation: fall back to the installed .json
        try:
            self.recorder.add_topic(topic, type_name, offered, type_hash)
        except (MessageDefinitionError, RecorderError) as err:
            self.get_logger().error(f'{topic}: {err}; not recorded')
            self._skipped.add(topic)
            return True
        except OSError as err:          # the channel records are flushed at once: disk full, I/O error
            self._fail(f'cannot write to {self.recorder.path}: {err}')
            return False
        for warning in self.recorder.warnings:
            self.get_logger().warning(warning)
        self.recorder.warnings.clear()
        reliability, durability = adapt_subscription(offered)
        # No QoS event handlers: rclpy's SingleThreadedExecutor puts each in its wait set, which
        # nearly doubles the cost of every recorded message (316 -> 180 us with 30 topics); QoS
        # mismatches are reported by _check_late_publishers instead.
        self._subs[topic] = self.create_subscription(
            msg_type, topic, self._make_callback(topic), subscription_qos(reliability, durability, self._queue_depth),
            raw=True, event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self._sub_qos[topic] = (reliability, durability)
        self.get_logger().info(f'recording {topic} [{type_name}] ({reliability}, {durability})')
        return True

    def _check_late_publishers(self, topic: str, publishers: list[Any]) -> None:
        """Warn (once) if a publisher that appeared after subscribing cannot match our QoS.

        The subscription QoS is fixed when a topic is first seen (re-subscribing would duplicate
        latched samples); a later best-effort publisher does not match a reliable subscription, and a
        later volatile one does not match a transient-local subscription: its messages are not recorded.
        """
        if topic in self.qos_mismatches or not publishers:
            return
        reliability, durability = self._sub_qos[topic]
        bad = unmatched_publishers(reliability, durability, [qos_to_dict(i.qos_profile) for i in publishers])
        if bad:
            self.qos_mismatches.add(topic)
            self.get_logger().warning(
                f'{topic}: a publisher offers {bad[0]["reliability"]}/{bad[0]["durability"]}, which does '
                f'not match the recording subscription ({reliability}/{durability}, chosen when the topic '
                'appeared): its messages are NOT recorded')

    def _make_callback(self, topic: str) -> Any:
        recorder, clock = self.recorder, self.get_clock()

        # rclpy picks the callback type from its signature: one that binds a single argument gets no message
        # info (what the EventsExecutor path needs), one that takes two gets it.
        def record(data: bytes, info: dict[str, Any] | None = None) -> None:
            now = clock.now().nanoseconds
            if recorder.closed or self.failure or not self._limiter.accept(topic, now):
                return
            publish = info.get('source_timestamp', now) if info else now
            sequence = (info.get('publication_sequence_number', 0) or 0) if info else 0
            try:
                recorder.write(topic, data, now, publish, sequence)
            except OSError as err:  # disk full, folder removed...: stop cleanly, keep what is on disk
                self._fail(f'writing {topic} failed: {err}')

        def record_with_info(data: bytes, info: dict[str, Any]) -> None:
            record(data, info)
        return record_with_info if self.publish_times else record

    def _flush_if_due(self) -> None:
        if self.failure:
            return
        try:
            self.recorder.maybe_flush()
        except OSError as err:
            self._fail(f'flushing failed: {err}')

    def _fail(self, reason: str) -> None:
        """Stop recording after an I/O error (logged once); the flushed part of the bag stays readable."""
        self.failure = reason
        self.get_logger().error(f'recording stopped: {reason}. The bag holds what was flushed before; '
                                'read it with recover_bag / bag_replay --recover')
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        self._skipped.update(t for t, _ in self.get_topic_names_and_types())

    # --- life cycle ---------------------------------------------------------------------------
    @property
    def topics(self) -> list[str]:
        """Topics being recorded."""
        return sorted(self._subs)

    def close(self) -> BagSummary:
        """Finalise the bag (idempotent); logs per-topic counts and what rate limits dropped."""
        if self.recorder.closed:
            return self.recorder.summary()
        try:
            summary = self.recorder.close()
        except OSError as err:
            self.failure = self.failure or f'finalising {self.recorder.path} failed: {err}'
            self.get_logger().error(f'finalising {self.recorder.path} failed: {err}')
            return self.recorder.summary()
        dropped = {t: n for t, n in self._limiter.dropped.items() if n}
        text = (f'bag {summary.path}: {summary.message_count} messages {summary.counts}; '
                f'rate-limited away: {dropped}')
        if self.context.ok():
            self.get_logger().info(text)
        else:  # after SIGINT/SIGTERM the context is gone and /rosout with it
            print(f'[recorder_node] {text}', file=sys.stderr)
        return summary

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)  # SIGINT / SIGTERM end the spin (spin_events) and the bag is finalised
    try:
        node = RecorderNode()
    except (ValueError, RecorderError, OSError, ParameterException) as err:
        # (ParameterException: a parameter of the wrong type or out of its range, e.g. flush_period:=2)
        rclpy.logging.get_logger('recorder_node').error(f'cannot start recording: {err}')
        rclpy.try_shutdown()
        raise SystemExit(1) from None
    try:
        # Signals only end the spin (spin_events): with rclpy.spin, Ctrl-C raised KeyboardInterrupt wherever the
        # main thread was, possibly inside a write, losing up to a chunk before close() finalised the bag.
        spin_events(node, single_threaded=node.publish_times)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # A second Ctrl-C while the bag is finalised (well under a second) would cut the summary short.
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        node.close()
        # The bag is complete. What is left is DDS teardown, where a writer's destructor once blocked for
        # minutes: bounded, so a stopped recorder always exits.
        done = exit_if_stuck(TEARDOWN_TIMEOUT, 1 if node.failure else 0, 'recorder_node: DDS teardown')
        node.destroy_node()
        rclpy.try_shutdown()
        done.set()
    if node.failure:        # recording stopped on an I/O error (disk full): a failed run, whatever ended it
        raise SystemExit(1)


if __name__ == '__main__':
    main()
