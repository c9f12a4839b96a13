"""Bounded, isolated rclpy plumbing for tests and benchmarks.

Every test gets a private :class:`rclpy.context.Context` and a single-threaded executor built on it;
every wait spins with ``spin_once(timeout_sec=...)`` against a deadline, so no test can hang; teardown
destroys nodes, executor and context. DDS isolation (a unique ``ROS_DOMAIN_ID`` per test process and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) is set by :func:`isolate_dds` (:mod:`coman_valve_ros.dds`, over
``domain_coordinator``) before rclpy initialises.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from coman_valve_ros.dds import isolate_dds  # noqa: F401 - the harness's DDS isolation (re-exported)


class WaitTimeout(AssertionError):
    """A bounded wait ran out; carries what was being waited for and how long."""

    def __init__(self, what: str, timeout_sec: float) -> None:
        super().__init__(f'timed out after {timeout_sec:.1f} s waiting for {what}')
        self.what = what
        self.timeout_sec = timeout_sec


@dataclass
class RosHarness:
    """A private rclpy context + executor, and the nodes a test added to it."""

    context: Any
    executor: Any
    nodes: list[Any] = field(default_factory=list)

    @classmethod
    def create(cls) -> 'RosHarness':
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        context = rclpy.context.Context()
        rclpy.init(context=context)
        return cls(context=context, executor=SingleThreadedExecutor(context=context))

    def add(self, node: Any) -> Any:
        """Spin ``node`` with this harness's executor (and destroy it at teardown); returns it."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def make_node(self, name: str, **kwargs: Any) -> Any:
        """A plain helper node on this context (for test publishers/subscribers)."""
        from rclpy.node import Node

        return self.add(Node(name, context=self.context, **kwargs))

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` of wall time."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def wait_until(self, predicate: Callable[[], bool], timeout_sec: float, what: str = 'condition') -> None:
        """Spin until ``predicate()`` is true; raise :class:`WaitTimeout` after ``timeout_sec``."""
        deadline = time.monotonic() + timeout_sec
        while not predicate():
            if time.monotonic() >= deadline:
                raise WaitTimeout(what, timeout_sec)
            self.executor.spin_once(timeout_sec=0.05)

    @contextmanager
    def spinning(self) -> Iterator[None]:
        """Spin the executor on a background thread for the ``with`` block, for a test whose own thread blocks
        (a browser, an HTTP request). Inside it, wait with :func:`poll_until`, not :meth:`wait_until`."""
        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set():
                self.executor.spin_once(timeout_sec=0.02)

        thread = threading.Thread(target=spin, name='harness-spin', daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(timeout=10.0)

    def collect(self, msg_type: Any, topic: str, qos: Any = 10) -> list[Any]:
        """Subscribe ``topic`` from a helper node; returns the (growing) list of received messages."""
        received: list[Any] = []
        node = self.make_node(f'collector_{len(self.nodes)}')
        node.create_subscription(msg_type, topic, received.append, qos)
        return received

    def wait_for_messages(self, received: list[Any], count: int, timeout_sec: float,
                          what: str = 'messages') -> list[Any]:
        """Wait until ``received`` (from :meth:`collect`) holds ``count`` messages; returns it."""
        self.wait_until(lambda: len(received) >= count, timeout_sec, f'{count} {what}')
        return received

    def call_service(self, client: Any, request: Any, timeout_sec: float) -> Any:
        """Call a service client created on one of this harness's nodes; bounded by ``timeout_sec``."""
        self.wait_until(lambda: client.service_is_ready(), timeout_sec, f'service {client.srv_name}')
        future = client.call_async(request)
        self.wait_until(future.done, timeout_sec, f'response of {client.srv_name}')
        return future.result()

    def shutdown(self) -> None:
        """Destroy every node, the executor and the context (idempotent)."""
        import rclpy

        for node in reversed(self.nodes):
            try:
                self.executor.remove_node(node)
            except Exception:  # noqa: BLE001 - teardown must go on
                pass
            node.destroy_node()
        self.nodes.clear()
        self.executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=self.context)


def poll_until(predicate: Callable[[], Any], timeout_sec: float, what: str = 'condition',
               period: float = 0.02) -> Any:
    """Wait (without spinning: :meth:`RosHarness.spinning` does) until ``predicate()`` is truthy; returns it.
    Raises :class:`WaitTimeout` after ``timeout_sec`` [s wall]."""
    deadline = time.monotonic() + timeout_sec
    while not (value := predicate()):
        if time.monotonic() >= deadline:
            raise WaitTimeout(what, timeout_sec)
        time.sleep(period)
    return value
