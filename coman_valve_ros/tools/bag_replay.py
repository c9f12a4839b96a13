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
Python API: :func:`replay_bag` (publishes from a node you pass in).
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
    from coman_valve_ros.nodes.recorder_node import message_class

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


def replay_bag(path: str | Path, node: Any, *, rate: float = 1.0, start_offset: float = 0.0,
               topics: Sequence[str] | None = None, loop: bool = False, clock: bool = False,
               clock_rate: float = 100.0, recover: bool = False, delay: float = 0.5,
               wait_for_subscribers: float = 0.0, stop: threading.Event | None = None,
               log: Any = None) -> ReplayStats:
    """Publish the bag's messages from ``node`` (an rclpy Node) with the recorded timing.

    rate: time scale (2.0 = twice as fast) [-]; start_offset: bag time skipped at the start [s];
    topics: only these topics (None = all); loop: repeat until ``stop`` is set; clock: publish /clock
    with bag time at ``clock_rate`` [Hz]; recover: replay the readable part of a damaged bag instead of
    raising :class:`BagCorruptError`; delay: wait after creating publishers so subscribers match [s];
    wait_for_subscribers: first wait up to this long until every publisher has a subscriber [s].
    """
    from rosgraph_msgs.msg import Clock

    if not 0.0 < rate <= MAX_RATE:      # (False for NaN too)
        raise ReplayError(f'--rate must be in (0, {MAX_RATE:g}], got {rate}')
    if not (math.isfinite(start_offset) and start_offset >= 0.0):
        raise ReplayError(f'--start-offset must be finite and >= 0, got {start_offset}')
    if clock and not (math.isfinite(clock_rate) and clock_rate > 0.0):
        raise ReplayError(f'--clock rate must be finite and > 0, got {clock_rate}')
    for flag, value in (('--delay', delay), ('--wait-for-subscribers', wait_for_subscribers)):
        if not (math.isfinite(value) and value >= 0.0):
            raise ReplayError(f'{flag} must be finite and >= 0, got {value}')
    stop = stop or threading.Event()
    log = log or (lambda text: print(text, file=sys.stderr))
    reader = BagReader(path, recover=recover)
    info = reader.summary()  # without recover: raises BagCorruptError on a truncated file
    for problem in info.problems:
        log(f'bag_replay: WARNING: {problem} (replaying the readable part)')
    wanted: dict[str, TopicInfo] = dict(info.topics)
    if topics:
        missing = [t for t in topics if t not in wanted]
        if missing:
            log(f'bag_replay: WARNING: topics not in the bag: {missing}; bag has {sorted(wanted)}')
        wanted = {t: i for t, i in wanted.items() if t in set(topics)}
    if clock:
        wanted.pop(names.CLOCK, None)  # we are the clock now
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
    clock_pub = node.create_publisher(Clock, names.CLOCK, 10) if clock else None
    stats = ReplayStats(counts=dict.fromkeys(publishers, 0))
    if info.start_ns is None or not publishers:
        # a failure, not a quiet success: an empty bag, a --topics filter matching nothing, only unknown types
        raise ReplayError(f'nothing to replay in {reader.mcap_path}'
                          + (f' (selected topics: {sorted(topics)})' if topics else ''))
    t_first = info.start_ns + int(start_offset * 1e9)
    t_end = info.end_ns
    if t_end is not None and t_first > t_end:
        raise ReplayError(f'--start-offset {start_offset:g} s is beyond the bag '
                          f'({(t_end - info.start_ns) * 1e-9:.3f} s long)')
    started = time.monotonic()
    if wait_for_subscribers > 0.0:
        deadline = started + wait_for_subscribers
        while not stop.is_set() and time.monotonic() < deadline and any(
                p.get_subscription_count() == 0 for p in publishers.values()):
            stop.wait(0.02)
        lonely = [t for t, p in publishers.items() if p.get_subscription_count() == 0]
        if lonely:
            log(f'bag_replay: no subscriber after {wait_for_subscribers:.1f} s for {lonely}; going on')
    stop.wait(max(0.0, delay))

    while not stop.is_set():
        wall0 = time.monotonic()
        state = {'next_clock': wall0}

        def bag_now(wall: float) -> int:
            return t_first + int((wall - wall0) * rate * 1e9)

        def tick() -> None:
            if not node.context.ok():  # SIGINT/SIGTERM shut the context down
                stop.set()
            if clock_pub is None:
                return
            now = time.monotonic()
            if now >= state['next_clock']:
                # Bag time, never past the bag's end: a replayer that runs late (a loaded machine) must not
                # announce a time the bag does not have (the next pass starts again at t_first).
                ns = bag_now(now) if t_end is None else min(bag_now(now), t_end)
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
                clock_pub.publish(msg)
                state['next_clock'] = now + 1.0 / clock_rate

        try:
            for msg in reader.messages(set(publishers)):
                if msg.log_time < t_first:
                    continue
                _sleep_until(wall0 + (msg.log_time - t_first) / rate / 1e9, stop, tick)
                if stop.is_set():
                    break
                publishers[msg.topic].publish(msg.data)
                stats.counts[msg.topic] += 1
        except BagCorruptError as err:
            raise BagCorruptError(err.file, err.offset,
                                  f'{err.reason} (after publishing {stats.published} messages)') from err
        stats.problems = list(reader.result.problems)
        stats.loops += 1
        if not stats.published and not stop.is_set():
            # (the selected topics have channels but no messages from the offset on: --loop would re-read
            # the file in a tight loop that no signal ends)
            raise ReplayError(f'no message of {sorted(publishers)} from bag time {start_offset:g} s on')
        if not loop or not node.context.ok():
            break
    time.sleep(0.2)  # let reliable writers hand the last samples to DDS before the node goes
    stats.wall_time = time.monotonic() - started
    return stats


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


def _ros_free_args(argv: list[str]) -> list[str]:
    """``argv`` without a ``--ros-args ... [--]`` section (rclpy not imported yet)."""
    out, inside = [], False
    for arg in argv:
        if arg == '--ros-args':
            inside = True
        elif inside and arg == '--':
            inside = False
        elif not inside:
            out.append(arg)
    return out


def main(args: list[str] | None = None) -> None:
    argv = sys.argv[1:] if args is None else args
    options = build_parser().parse_args(_ros_free_args(argv))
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
        stats = replay_bag(options.bag, node, rate=options.rate, start_offset=options.start_offset,
                           topics=options.topics, loop=options.loop, clock=options.clock is not None,
                           clock_rate=options.clock if options.clock is not None else 100.0,
                           recover=options.recover,
                           delay=options.delay, wait_for_subscribers=options.wait_for_subscribers,
                           stop=stop)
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
