"""bag_replay: publish a bag's messages onto their topics with the original timing and QoS.

Usage::

    bag_replay BAG [--rate R] [--start-offset S] [--topics T [T ...]] [--loop] [--clock [HZ]]
               [--recover] [--delay SEC] [--wait-for-subscribers SEC]

``BAG`` is a bag directory (rosbag2 layout) or an ``.mcap`` file. Messages are published serialised
(no deserialisation) in file order (= recording order), at ``t_wall = start + (t_log - t_first -
start_offset) / rate``. ``--clock`` publishes /clock with the bag time at HZ (default 100) so nodes with
``use_sim_time`` run on bag time; a recorded /clock is then not replayed. A truncated or corrupt bag
makes the tool exit with status 2 and a message naming the file and byte offset, unless ``--recover``
is given, in which case the readable part is replayed (and the damage reported).
Python API: :func:`replay` with :class:`ReplayOptions`, or :func:`replay_bag` with keywords (publishes from a
node you pass in).
"""
from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coman_valve_ros import names
from coman_valve_ros.recording import BagCorruptError, BagError, BagReader, TopicInfo
from coman_valve_ros.recording.msgdefs import message_class
from coman_valve_ros.recording.qos import QosDict

VOLATILE_DEPTH = 1000  # keep bursts (e.g. a slow subscriber) without loss for reliable topics
#: the fastest --rate [-]: beyond it the bag clock overflows /clock's int32 seconds within one bag
MAX_RATE = 1000.0


class ReplayError(RuntimeError):
    """The replay cannot run (bad options, unknown type, damaged bag without --recover)."""


@dataclass
class ReplayStats:
    """What a replay published: per-topic counts, loops done, damage met, and the wall time [s]."""

    counts: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    problems: list[BagCorruptError] = field(default_factory=list)
    wall_time: float = 0.0

    @property
    def published(self) -> int:
        return sum(self.counts.values())


def publisher_qos(offered: Sequence[QosDict]) -> Any:
    """The QoS to republish a topic with: the recorded publisher's reliability and durability."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    first = offered[0] if offered else {}
    latched = first.get('durability') == 'transient_local'
    depth = max(1, int(first.get('depth', 1) or 1)) if latched else VOLATILE_DEPTH
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if first.get('reliability') == 'best_effort'
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _message_class(type_name: str) -> Any:
    try:
        return message_class(type_name)
    except (ImportError, AttributeError, ValueError, TypeError) as err:   # (TypeError: a name like /x/y)
        raise ReplayError(f'cannot load message type {type_name!r}: {err}') from err


def _sleep_until(target: float, stop: threading.Event, tick: Any) -> None:
    """Sleep until monotonic ``target`` [s], calling ``tick()`` (e.g. /clock publishing) meanwhile."""
    while not stop.is_set():
        tick()
        remaining = target - time.monotonic()
        if remaining <= 0:
            return
        stop.wait(min(remaining, 0.01))


def _finite_non_negative(value: float) -> bool:
    return math.isfinite(value) and value >= 0.0


@dataclass(frozen=True)
class ReplayOptions:
    """How to replay: rate: time scale (2.0 = twice as fast) [-]; start_offset: bag time skipped at the start
    [s]; topics: only these topics (None = all); loop: repeat until stopped; clock: publish /clock with bag time
    at ``clock_rate`` [Hz]; recover: replay the readable part of a damaged bag instead of raising
    :class:`BagCorruptError`; delay: wait after creating publishers so subscribers match [s];
    wait_for_subscribers: first wait up to this long until every publisher has a subscriber [s].
    Checked when made: :class:`ReplayError` names the option (as its command-line flag)."""

    rate: float = 1.0
    start_offset: float = 0.0
    topics: Sequence[str] | None = None
    loop: bool = False
    clock: bool = False
    clock_rate: float = 100.0
    recover: bool = False
    delay: float = 0.5
    wait_for_subscribers: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.rate <= MAX_RATE:      # (False for NaN too)
            raise ReplayError(f'--rate must be in (0, {MAX_RATE:g}], got {self.rate}')
        if not _finite_non_negative(self.start_offset):
            raise ReplayError(f'--start-offset must be finite and >= 0, got {self.start_offset}')
        if self.clock and not (math.isfinite(self.clock_rate) and self.clock_rate > 0.0):
            raise ReplayError(f'--clock rate must be finite and > 0, got {self.clock_rate}')
        for flag, value in (('--delay', self.delay), ('--wait-for-subscribers', self.wait_for_subscribers)):
            if not _finite_non_negative(value):
                raise ReplayError(f'{flag} must be finite and >= 0, got {value}')


def _selected_topics(info: Any, options: ReplayOptions, log: Any) -> dict[str, TopicInfo]:
    """The bag's topics to replay: ``options.topics`` (those missing said), without /clock when we are the clock."""
    wanted: dict[str, TopicInfo] = dict(info.topics)
    if options.topics:
        missing = [t for t in options.topics if t not in wanted]
        if missing:
            log(f'bag_replay: WARNING: topics not in the bag: {missing}; bag has {sorted(wanted)}')
        wanted = {t: i for t, i in wanted.items() if t in set(options.topics)}
    if options.clock:
        wanted.pop(names.CLOCK, None)  # we are the clock now
    return wanted


def _make_publishers(node: Any, wanted: dict[str, TopicInfo], log: Any) -> dict[str, Any]:
    """A publisher per topic with the recorded QoS; a topic that is not CDR or of an unknown type is skipped
    (and said)."""
    publishers = {}
    for name, topic in wanted.items():
        if topic.message_encoding != 'cdr':
            log(f'bag_replay: WARNING: {name} not replayed: messages encoded as {topic.message_encoding!r}, '
                'not CDR')
            continue
        try:
            msg_class = _message_class(topic.type_name)
        except ReplayError as err:
            log(f'bag_replay: WARNING: {name} not replayed: {err}')
            continue
        publishers[name] = node.create_publisher(msg_class, name, publisher_qos(topic.offered_qos))
    return publishers


def _wait_for_subscribers(publishers: dict[str, Any], timeout: float, stop: threading.Event, log: Any) -> None:
    """Up to ``timeout`` [s] until every publisher has a subscriber (those without one said)."""
    if timeout <= 0.0:
        return
    deadline = time.monotonic() + timeout
    while not stop.is_set() and time.monotonic() < deadline and any(
            p.get_subscription_count() == 0 for p in publishers.values()):
        stop.wait(0.02)
    lonely = [t for t, p in publishers.items() if p.get_subscription_count() == 0]
    if lonely:
        log(f'bag_replay: no subscriber after {timeout:.1f} s for {lonely}; going on')


class Replayer:
    """The timing loop: each pass publishes the bag's messages from ``t_first`` [ns bag time] on at
    ``wall0 + (t_log - t_first) / rate``, with /clock (``clock_pub``) ticking meanwhile; passes repeat while
    ``options.loop``, until ``stop`` is set or the node's context shuts down."""

    def __init__(self, reader: BagReader, node: Any, publishers: dict[str, Any], clock_pub: Any,
                 options: ReplayOptions, t_first: int, t_end: int | None, stop: threading.Event) -> None:
        self.reader, self.node, self.publishers, self.clock_pub = reader, node, publishers, clock_pub
        self.options, self.t_first, self.t_end, self.stop = options, t_first, t_end, stop
        self._wall0 = self._next_clock = time.monotonic()
        from rosgraph_msgs.msg import Clock

        self._clock_type = Clock

    def run(self, stats: ReplayStats) -> None:
        """Every pass, counting into ``stats``."""
        while not self.stop.is_set():
            self._pass(stats)
            stats.problems = list(self.reader.result.problems)
            stats.loops += 1
            if not stats.published and not self.stop.is_set():
                # (the selected topics have channels but no messages from the offset on: --loop would re-read
                # the file in a tight loop that no signal ends)
                raise ReplayError(f'no message of {sorted(self.publishers)} from bag time '
                                  f'{self.options.start_offset:g} s on')
            if not self.options.loop or not self.node.context.ok():
                break

    def _pass(self, stats: ReplayStats) -> None:
        self._wall0 = self._next_clock = time.monotonic()
        rate = self.options.rate
        try:
            for msg in self.reader.messages(set(self.publishers)):
                if msg.log_time < self.t_first:
                    continue
                _sleep_until(self._wall0 + (msg.log_time - self.t_first) / rate / 1e9, self.stop, self._tick)
                if self.stop.is_set():
                    break
                self.publishers[msg.topic].publish(msg.data)
                stats.counts[msg.topic] += 1
        except BagCorruptError as err:
            raise BagCorruptError(err.file, err.offset,
                                  f'{err.reason} (after publishing {stats.published} messages)') from err

    def _bag_now(self, wall: float) -> int:
        """[ns] the bag time at monotonic ``wall`` [s] of this pass."""
        return self.t_first + int((wall - self._wall0) * self.options.rate * 1e9)

    def _tick(self) -> None:
        """While waiting: notice a shut-down context (SIGINT/SIGTERM), publish /clock when it is due."""
        if not self.node.context.ok():
            self.stop.set()
        if self.clock_pub is None:
            return
        now = time.monotonic()
        if now >= self._next_clock:
            # Bag time, never past the bag's end: a replayer that runs late (a loaded machine) must not
            # announce a time the bag does not have (the next pass starts again at t_first).
            ns = self._bag_now(now) if self.t_end is None else min(self._bag_now(now), self.t_end)
            msg = self._clock_type()
            msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
            self.clock_pub.publish(msg)
            self._next_clock = now + 1.0 / self.options.clock_rate


def replay(path: str | Path, node: Any, options: ReplayOptions, stop: threading.Event | None = None,
           log: Any = None) -> ReplayStats:
    """Publish the bag's messages from ``node`` (an rclpy Node) with the recorded timing (see
    :class:`ReplayOptions`); ``stop`` ends it; ``log(text)`` says warnings (default: stderr)."""
    from rosgraph_msgs.msg import Clock

    stop = stop or threading.Event()
    log = log or (lambda text: print(text, file=sys.stderr))
    reader = BagReader(path, recover=options.recover)
    info = reader.summary()  # without recover: raises BagCorruptError on a truncated file
    for problem in info.problems:
        log(f'bag_replay: WARNING: {problem} (replaying the readable part)')
    publishers = _make_publishers(node, _selected_topics(info, options, log), log)
    clock_pub = node.create_publisher(Clock, names.CLOCK, 10) if options.clock else None
    stats = ReplayStats(counts=dict.fromkeys(publishers, 0))
    if info.start_ns is None or not publishers:
        # a failure, not a quiet success: an empty bag, a --topics filter matching nothing, only unknown types
        raise ReplayError(f'nothing to replay in {reader.mcap_path}'
                          + (f' (selected topics: {sorted(options.topics)})' if options.topics else ''))
    t_first = info.start_ns + int(options.start_offset * 1e9)
    if info.end_ns is not None and t_first > info.end_ns:
        raise ReplayError(f'--start-offset {options.start_offset:g} s is beyond the bag '
                          f'({(info.end_ns - info.start_ns) * 1e-9:.3f} s long)')
    started = time.monotonic()
    _wait_for_subscribers(publishers, options.wait_for_subscribers, stop, log)
    stop.wait(max(0.0, options.delay))
    Replayer(reader, node, publishers, clock_pub, options, t_first, info.end_ns, stop).run(stats)
    time.sleep(0.2)  # let reliable writers hand the last samples to DDS before the node goes
    stats.wall_time = time.monotonic() - started
    return stats


def replay_bag(path: str | Path, node: Any, *, rate: float = 1.0, start_offset: float = 0.0,
               topics: Sequence[str] | None = None, loop: bool = False, clock: bool = False,
               clock_rate: float = 100.0, recover: bool = False, delay: float = 0.5,
               wait_for_subscribers: float = 0.0, stop: threading.Event | None = None,
               log: Any = None) -> ReplayStats:
    """:func:`replay` with the options as keywords (see :class:`ReplayOptions`)."""
    options = ReplayOptions(rate=rate, start_offset=start_offset, topics=topics, loop=loop, clock=clock,
                            clock_rate=clock_rate, recover=recover, delay=delay,
                            wait_for_subscribers=wait_for_subscribers)
    return replay(path, node, options, stop, log)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='bag_replay', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='bag directory or .mcap file')
    parser.add_argument('--rate', type=float, default=1.0, help='time scale (2 = twice as fast)')
    parser.add_argument('--start-offset', type=float, default=0.0, help='skip this much bag time [s]')
    parser.add_argument('--topics', nargs='+', default=None, help='only these topics')
    parser.add_argument('--loop', action='store_true', help='repeat until interrupted')
    parser.add_argument('--clock', nargs='?', type=float, const=100.0, default=None, metavar='HZ',
                        help='publish /clock with bag time at HZ (default 100)')
    parser.add_argument('--recover', action='store_true', help='replay the readable part of a damaged bag')
    parser.add_argument('--delay', type=float, default=0.5,
                        help='wait after creating publishers, for subscribers to match [s]')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='SEC',
                        help='before the delay, wait up to SEC until every topic has a subscriber')
    return parser


def _replay_options(args: argparse.Namespace) -> ReplayOptions:
    """The command line's options (raises :class:`ReplayError` for a bad one)."""
    return ReplayOptions(rate=args.rate, start_offset=args.start_offset, topics=args.topics, loop=args.loop,
                         clock=args.clock is not None, clock_rate=args.clock if args.clock is not None else 100.0,
                         recover=args.recover, delay=args.delay, wait_for_subscribers=args.wait_for_subscribers)


def main(args: list[str] | None = None) -> None:
    from rclpy.utilities import remove_ros_args

    argv = sys.argv[1:] if args is None else args
    options = build_parser().parse_args(remove_ros_args(['bag_replay', *argv])[1:])
    if not options.recover:  # fail fast, before starting ROS, on a damaged or missing bag
        try:
            BagReader(options.bag).summary()
        except BagCorruptError as err:
            print(f'bag_replay: ERROR: {err}\n  (use --recover to replay the readable part)',
                  file=sys.stderr)
            sys.exit(2)
        except BagError as err:
            print(f'bag_replay: ERROR: {err}', file=sys.stderr)
            sys.exit(2)
    import rclpy

    rclpy.init(args=['bag_replay', *argv])
    node = rclpy.create_node('bag_replay')
    stop = threading.Event()
    status = 0
    try:
        stats = replay(options.bag, node, _replay_options(options), stop=stop)
        print(f'bag_replay: published {stats.published} messages {stats.counts} in '
              f'{stats.wall_time:.2f} s ({stats.loops} pass(es))', file=sys.stderr)
        for problem in stats.problems:
            print(f'bag_replay: damaged bag: {problem}', file=sys.stderr)
    except BagCorruptError as err:
        print(f'bag_replay: ERROR: {err}\n  (use --recover to replay the readable part)', file=sys.stderr)
        status = 2
    except (BagError, ReplayError) as err:
        print(f'bag_replay: ERROR: {err}', file=sys.stderr)
        status = 2
    except KeyboardInterrupt:
        stop.set()
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if status:
        sys.exit(status)


if __name__ == '__main__':
    main()
