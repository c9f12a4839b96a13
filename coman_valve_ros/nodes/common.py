"""Small helpers shared by the node shells (no Node class here)."""
from __future__ import annotations

import functools
import gc
import threading
from collections.abc import Callable, Container, Mapping
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.parameter import Parameter

from coman_valve_ros.transport.cdr import CdrError

_Callback = TypeVar('_Callback', bound=Callable[..., Any])
#: a KeyboardInterrupt caught inside a callback (:func:`quiet_at_shutdown`), re-raised by :func:`spin_events`
_INTERRUPTED = threading.Event()


def prefer_sim_time(node: Any) -> None:
    """Run ``node`` on the simulator's /clock unless the user chose otherwise.

    rclpy always pre-declares ``use_sim_time`` (default False) before the node's own code runs, so a
    "declare it if absent" default never applies. Set it True unless it was overridden by the caller
    (``parameter_overrides``) or on the command line (``--ros-args -p use_sim_time:=...`` / a params file);
    rclpy keeps both in ``Node._parameter_overrides`` (there is no public accessor).
    """
    if 'use_sim_time' not in getattr(node, '_parameter_overrides', {}):
        node.set_parameters([Parameter('use_sim_time', value=True)])


def quiet_at_shutdown(callback: _Callback) -> _Callback:
    """A node method used as a callback that ends quietly when a SIGINT / SIGTERM stops the node under it.

    The signal reaches a running callback in two ways: Python raises KeyboardInterrupt inside it, or rclpy's
    handler shuts the context down and the callback's next publish() raises "publisher's context is invalid".
    Either escaped into the EventsExecutor, which logged it as FATAL with a traceback before the node exited 0:
    about every second Ctrl-C of sim_node at 1 kHz. Here the KeyboardInterrupt is kept for
    :func:`spin_events` to raise outside the executor, and the error of a shut-down context is dropped. Any
    other exception, or one while the context is still up, propagates as before.
    """
    @functools.wraps(callback)
    def guarded(self: Any, *args: Any) -> Any:
        try:
            return callback(self, *args)
        except KeyboardInterrupt:
            _INTERRUPTED.set()
            return None
        except Exception:
            if self.context.ok():
                raise
            return None
    return guarded  # type: ignore[return-value]


def declare_float_parameters(node: Any, table: Mapping[str, tuple[float, str, tuple[float, float]]],
                             read_only: Container[str] = ()) -> None:
    """Declare ``name: (default, description, (min, max))`` float parameters with range descriptors."""
    for name, (default, description, (low, high)) in table.items():
        node.declare_parameter(name, float(default), ParameterDescriptor(
            description=description, read_only=name in read_only,
            floating_point_range=[FloatingPointRange(from_value=float(low), to_value=float(high))]))


def spin_events(*nodes: Any) -> None:
    """Spin ``nodes`` (usually one; several in ``control_container``) on one rclpy EventsExecutor until
    shutdown (the nodes' ``main()``).

    Why not ``rclpy.spin``: its SingleThreadedExecutor rebuilds the wait set in Python on every callback,
    ~90-110 us per message here; the EventsExecutor (C++, in rclpy since Jazzy 7.1.4) dispatches in ~6-35 us,
    which is what lets the 1 kHz control stream (joint_states, /clock, wrenches, targets) fit on two cores
    (test/benchmarks/bench_manipulation_rate.py). Tests keep composing nodes on a SingleThreadedExecutor.
    """
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    context = nodes[0].context
    executor = EventsExecutor(context=context)
    never = Future()   # spin until shutdown, in slices that return to Python
    try:
        for node in nodes:
            executor.add_node(node)
        # Everything built so far (modules, models, the nodes) lives as long as the process: move it out of the
        # cyclic collector's generations, so that a collection traverses only what the callbacks allocate.
        # Measured with the three 1 kHz nodes in one process: a full collection took 15-23 ms (that many
        # missed 1 kHz ticks) before, 0.1 ms after.
        gc.freeze()
        # Not executor.spin(): in rclpy 7.1.6 it ignores SIGINT/SIGTERM (the context's shutdown does not end
        # it). spin_until_future_complete returns to Python every 0.1 s, or raises ExternalShutdownException
        # at a shutdown, so a signal ends the loop. Not spin_once either: it returns to Python after every
        # callback, 50 instead of 32 us of CPU per message (measured at 2 kHz, 40-double messages).
        while context.ok():
            if _INTERRUPTED.is_set():
                raise KeyboardInterrupt     # caught in a callback (quiet_at_shutdown): the main()'s to handle
            try:
                executor.spin_until_future_complete(never, timeout_sec=0.1)
            except Exception:  # noqa: BLE001 - re-raised unless the context was just shut down
                # A SIGINT/SIGTERM shuts the context down while a callback runs: its publish() then raises
                # "publisher's context is invalid". That is the requested shutdown, not a failure (exit 0).
                if context.ok():
                    raise
    finally:
        executor.shutdown()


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
