"""control_container: manipulation_node and impedance_planner_node composed in one process.

The two nodes are the same classes as their own executables, with the same names, topics, services and
parameters (``-p manipulation_node:control_rate:=1000.0``, or both params files), and they still talk only
over topics (ArmTargets, the fault latch). What composition changes is the transport between them and the
process count: one process takes each joint_states sample once for both, and an ArmTargets message goes
from one node to the other inside the process instead of through shared memory, a receive thread and a
second executor. On this 2-core machine a message between processes costs ~50-60 us to send and ~90 us to
receive (measured with an empty callback), so at 1 kHz that is what decides whether the control loop keeps
up beside the simulator (``test/benchmarks/bench_manipulation_rate.py --composed``).

Run: ``ros2 run coman_valve_ros control_container --ros-args --params-file config/manipulation.yaml
--params-file config/impedance.yaml``. Both nodes run on one EventsExecutor thread: a callback of one delays
the other's, which the benchmark's target age measures.
"""
from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException

from coman_valve_ros.nodes.common import spin_events
from coman_valve_ros.nodes.impedance_planner_node import ImpedancePlannerNode
from coman_valve_ros.nodes.manipulation_node import ManipulationNode


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    nodes = []
    try:
        # Constructed in the order of the data flow; a failing constructor still shuts down cleanly.
        nodes.append(ManipulationNode())
        nodes.append(ImpedancePlannerNode())
        spin_events(*nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
