"""Small helpers shared by the node shells (no Node class here)."""
from __future__ import annotations

import gc
import os
import signal
import sys
import threading
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.parameter import Parameter

from coman_valve_ros.params import ParamSpec, by_name, choice_problem

from coman_valve_ros.transport.cdr import CdrError


def prefer_sim_time(node: Any) -> None:
    """Run ``node`` on the simulator's /clock unless the user chose otherwise.

    rclpy always pre-declares ``use_sim_time`` (default False) before the node's own code runs, so a
    "declare it if absent" default never applies. Set it True unless it was overridden by the caller
    (``parameter_overrides``) or on the command line (``--ros-args -p use_sim_time:=...`` / a params file);
    rclpy keeps both in ``Node._parameter_overrides`` (there is no public accessor).
    """
    if 'use_sim_time' not in getattr(node, '_parameter_overrides', {}):
        node.set_parameters([Parameter('use_sim_time', value=True)])


def descriptor_of(spec: ParamSpec) -> ParameterDescriptor:
    """The rclpy descriptor of ``spec``: type, description with unit, range, choices (as a note), read-only."""
    d = spec.default
    kind = (ParameterType.PARAMETER_BOOL if isinstance(d, bool) else
            ParameterType.PARAMETER_INTEGER if isinstance(d, int) else
            ParameterType.PARAMETER_DOUBLE if isinstance(d, float) else
            ParameterType.PARAMETER_STRING if isinstance(d, str) else
            ParameterType.PARAMETER_STRING_ARRAY if d and all(isinstance(x, str) for x in d) else
            ParameterType.PARAMETER_DOUBLE_ARRAY)
    desc = ParameterDescriptor(description=spec.full_description, type=kind, read_only=spec.read_only)
    if spec.range is not None:
        low, high = spec.range
        if kind == ParameterType.PARAMETER_INTEGER:
            desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high), step=1)]
        elif kind == ParameterType.PARAMETER_DOUBLE:
            desc.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    if spec.choices is not None:
        desc.additional_constraints = f'one of {list(spec.choices)}'
    return desc


def _plain(value: Any) -> Any:
    """A parameter value with arrays (list, array.array, numpy) as tuples, as the specs' defaults are."""
    return tuple(value) if isinstance(value, (list, tuple)) or hasattr(value, 'tolist') else value


def declare_specs(node: Any, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on ``node`` (overrides from the command line / a params file / ``parameter_overrides``
    apply; rclpy checks type, range and read-only) and return ``{name: value}``. A value outside its choices
    raises ValueError naming the parameter (rclpy has no choice list)."""
    table = by_name(specs)
    values = {}
    for name, spec in table.items():
        default = list(spec.default) if isinstance(spec.default, tuple) else spec.default
        value = node.declare_parameter(name, default, descriptor_of(spec)).value
        problem = choice_problem(table, name, value)
        if problem:
            raise ValueError(f'parameter {problem}')
        values[name] = _plain(value)
    return values


def spec_values(node: Any, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """The current ``{name: value}`` of the declared ``specs`` (arrays as tuples)."""
    out = {}
    for spec in specs:
        v = node.get_parameter(spec.name).value
        out[spec.name] = _plain(v)
    return out


#: a joint_states stamp this far ahead of the previous one, beyond what the wall time between them explains, is
#: another timeline, not a late sample [s]
TIME_JUMP_AHEAD = 1.0
#: the fastest a simulator (or a replayed bag) advances here [sim s per wall s]: PyBullet's COMAN steps at 2-6x
#: real time on this class of machine with nothing to render; 20 leaves a wide margin. A node that received
#: nothing for a while (a long planning callback, a starved process) sees sim time ahead by at most this x the
#: wall time it was away, which is a pause, not another timeline.
MAX_SIM_SPEED = 20.0


def time_jump(previous: float, t: float, back_tolerance: float, wall_elapsed: float = 0.0) -> str:
    """How a stamp ``t`` [s] left the timeline of ``previous`` [s], received ``wall_elapsed`` [s of wall time]
    apart: 'went back ... s' (more than ``back_tolerance`` [s] before it: a restarted robot, a looped bag),
    'jumped ... s ahead' (more than :data:`TIME_JUMP_AHEAD` beyond what :data:`MAX_SIM_SPEED` x
    ``wall_elapsed`` explains: wall-clock stamps, another robot, a bag over the sim), or '' (the same timeline;
    a gap the wall time explains is a pause of the receiver, e.g. an idle or a busy node)."""
    if t < previous - back_tolerance:
        return f'went back {previous - t:.3f} s'
    if t > previous + TIME_JUMP_AHEAD + MAX_SIM_SPEED * max(0.0, wall_elapsed):
        return f'jumped {t - previous:.3f} s ahead in {max(0.0, wall_elapsed):.3f} s of wall time'
    return ''


def spin_events(*nodes: Any, single_threaded: bool = False) -> None:
    """Spin ``nodes`` (usually one; several in ``control_container``) on one rclpy EventsExecutor until
    shutdown (the nodes' ``main()``); ``single_threaded``: on a SingleThreadedExecutor instead (for callbacks
    that need what the EventsExecutor cannot give, e.g. the message info), with the same signal handling.

    Why not ``rclpy.spin``: its SingleThreadedExecutor rebuilds the wait set in Python on every callback,
    ~90-110 us per message here; the EventsExecutor (C++, in rclpy since Jazzy 7.1.4) dispatches in ~6-35 us,
    which is what lets the 1 kHz control stream (joint_states, /clock, wrenches, targets) fit on two cores
    (test/benchmarks/bench_manipulation_rate.py). Tests keep composing nodes on a SingleThreadedExecutor.
    """
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    context = nodes[0].context
    if single_threaded:
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=context)
    else:
        executor = EventsExecutor(context=context)
    stop = Future()    # spin until shutdown or a signal, in slices that return to Python
    # SIGINT / SIGTERM only complete this future: rclpy's own handlers would shut the context down and raise
    # KeyboardInterrupt inside whatever 1 kHz callback runs (a publish on an invalid context, logged as FATAL).
    # This way the running callback ends normally, then the loop raises KeyboardInterrupt for main().
    previous = {}

    def on_signal(signum: int, _frame: Any) -> None:
        if not stop.done():
            stop.set_result(signum)     # ends spin_until_future_complete even while callbacks keep it busy

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        for node in nodes:
            executor.add_node(node)
        # Everything built so far lives as long as the process: keep it out of the cyclic collector's
        # generations, so that a collection (otherwise 15-23 ms: that many missed 1 kHz ticks) traverses only
        # what the callbacks allocate.
        gc.freeze()
        # Not executor.spin(): in rclpy 7.1.6 it ignores a context shutdown. Not spin_once: it returns to Python
        # after every callback (about 1.5x the CPU per message). spin_until_future_complete returns at a signal,
        # raises ExternalShutdownException at a shutdown, and returns every 0.1 s unless callbacks keep it busy.
        while context.ok():
            if stop.done():             # only a signal completes it
                raise KeyboardInterrupt
            try:
                executor.spin_until_future_complete(stop, timeout_sec=0.1)
            except Exception:
                # A context shut down elsewhere while a callback runs: its publish() then raises "publisher's
                # context is invalid". That is the requested shutdown, not a failure (exit 0).
                if context.ok():
                    raise
    finally:
        for sig, handler in previous.items():
            # (None: the handler was not Python's, i.e. rclpy's; the default ones end a second signal at once)
            signal.signal(sig, handler if handler is not None else
                          signal.default_int_handler if sig == signal.SIGINT else signal.SIG_DFL)
        executor.shutdown()


def run_node(node_class: type, args: list[str] | None = None) -> None:
    """A node executable's ``main()``, the Jazzy pattern: init, build ``node_class()``, spin it
    (:func:`spin_events`) until Ctrl-C or a shutdown, destroy it, shut down."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = node_class()
    try:
        spin_events(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def exit_if_stuck(seconds: float, exit_code: int, what: str) -> threading.Event:
    """Guard a teardown that may never return: unless the returned event is set within ``seconds`` [s wall],
    print why on stderr and end the process with ``exit_code`` at once (``os._exit``: no further clean-up).

    For what follows the part worth waiting for: e.g. recorder_node's DDS teardown after the bag is complete,
    where a DDS writer's destructor was seen to block for minutes (until SIGTERM)."""
    done = threading.Event()

    def guard() -> None:
        if not done.wait(seconds):
            print(f'{what} did not finish within {seconds:g} s: exiting anyway', file=sys.stderr, flush=True)
            sys.stdout.flush()
            os._exit(exit_code)

    threading.Thread(target=guard, name='exit_if_stuck', daemon=True).start()
    return done


def decode_raw(node: Any, raw: bytes, decoder: Any, msg_type: type) -> dict | None:
    """A message of a ``raw=True`` subscription as the dict of :class:`coman_valve_ros.transport.cdr.Decoder`
    (``sec``, ``nanosec``, ``frame_id``, fields; float64 fields as numpy arrays), or None after logging why.

    The template decoder reads the common layout; anything else goes through rclpy's deserializer (which
    accepts whatever rclpy would, and names what is wrong when it does not). A message that neither can read
    is dropped: the node keeps its last good input.
    """
    try:
        return decoder.decode(raw)
    except CdrError:
        pass
    from rclpy.serialization import deserialize_message

    try:
        return sample_of(deserialize_message(raw, msg_type), decoder.layout)
    except Exception as exc:  # noqa: BLE001 - any decoding failure: drop this message
        node.get_logger().error(f'{msg_type.__name__} dropped: cannot deserialize {len(raw)} bytes ({exc})',
                                throttle_duration_sec=2.0)
        return None


def sample_of(msg: Any, layout: Any) -> dict:
    """A deserialized message as the dict a :class:`cdr.Decoder` of ``layout`` gives (the fallback path)."""
    import numpy as np

    stamp = msg.header.stamp
    out = {'sec': stamp.sec, 'nanosec': stamp.nanosec, 'frame_id': msg.header.frame_id}
    for kind, name in layout.text:
        v = getattr(msg, name)
        out[name] = v if kind == 'string' else tuple(v)
    for item in layout.numbers:
        kind, name = item[0], item[1]
        v = getattr(msg, name)
        if kind == 'seq':
            out[name] = np.asarray(v, dtype=float)
        elif kind == 'bool':
            out[name] = bool(v)
        elif hasattr(v, 'orientation'):       # geometry_msgs/Pose
            p, o = v.position, v.orientation
            out[name] = np.array([p.x, p.y, p.z, o.x, o.y, o.z, o.w], dtype=float)
        else:                                 # geometry_msgs/Wrench
            f, t = v.force, v.torque
            out[name] = np.array([f.x, f.y, f.z, t.x, t.y, t.z], dtype=float)
    return out


class LatestMessage:
    """The newest message of a high-rate topic, taken only when the node needs it (no callback per message).

    For a node that needs e.g. joint_states (200-1000 Hz) only at the moments something else happens (a valve
    estimate, a 20 Hz tick): a subscription with a callback costs the executor a dispatch per message, ~30-60 us
    each here. This reader lives on a hidden helper node (``_<node>_latest_<n>``) that no executor spins: DDS
    keeps the newest sample (depth 1) and :meth:`take` reads it, as ``rclpy.wait_for_message`` does.
    """

    _count = 0

    def __init__(self, node: Any, msg_type: type, topic: str, qos: Any, *, raw: bool = False) -> None:
        from rclpy.node import Node

        LatestMessage._count += 1
        self._reader_node = Node(f'_{node.get_name()}_latest_{LatestMessage._count}', context=node.context,
                                 namespace=node.get_namespace(), start_parameter_services=False,
                                 enable_rosout=False)
        self._sub = self._reader_node.create_subscription(msg_type, topic, lambda _msg: None, qos, raw=raw)
        self._owner, self._args = node, (msg_type, topic, qos, raw)
        self.followed: Any = None      # the owner's own subscription, once it follows every message

    def follow(self, callback: Any) -> None:
        """From now on deliver every message to ``callback`` on the owner node (once; later calls do nothing)."""
        if self.followed is None:
            msg_type, topic, qos, raw = self._args
            self.followed = self._owner.create_subscription(msg_type, topic, callback, qos, raw=raw)

    def take(self) -> Any:
        """The newest message received since the last take (bytes if ``raw``), or None if none came since (always
        None once :meth:`follow` was called: the callback gets them)."""
        newest = None
        if self.followed is not None:
            return None
        with self._sub.handle:
            while (taken := self._sub.handle.take_message(self._sub.msg_type, self._sub.raw)) is not None:
                newest = taken[0]
        return newest

    def destroy(self) -> None:
        self._reader_node.destroy_node()
