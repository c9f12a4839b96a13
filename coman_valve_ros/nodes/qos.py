"""The QoS profiles of the graph, in one place, each with why it is chosen (nodes and tools import these)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: states and faults: the last one is what a late joiner needs (transient local, depth 1)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     history=HistoryPolicy.KEEP_LAST)
#: reading latched states: transient local (a late joiner gets the last one) and deep, so that two states published
#: in quick succession (an answer, then the motion's end) both reach a reader that was busy for a moment
STATES = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                    history=HistoryPolicy.KEEP_LAST)
#: commands: every one counts, none is replayed to a late joiner
COMMANDS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                      history=HistoryPolicy.KEEP_LAST)
#: per-step status of the walking base: every transition counts, and a step's EXECUTING stream may come in bursts
STATUS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
#: valve estimates: best effort matches reliable and best-effort publishers; only the newest counts
ESTIMATES = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
#: publishers of the 1 kHz streams: reliable, and deep enough never to block. A reliable KEEP_LAST writer whose
#: history is full of samples some reliable reader (the recorder, a test) has not acknowledged blocks publish()
#: in Fast DDS (up to its max_blocking_time); depth 20 rides out a 20 ms reader stall.
STREAM_OUT = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
#: 1 kHz sensor streams (joint_states, wrenches) read by controllers: only the newest sample is worth acting on.
#: Best effort, depth 1: a node that fell behind answers the latest state instead of working through stale ones
#: (lockstep has one tick in flight at a time, so it loses nothing), and no acknowledgements are exchanged.
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)

#: /tf (tf2's dynamic broadcaster profile): reliable, volatile, deep enough for a reader's short stall
TF_STREAM = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                       history=HistoryPolicy.KEEP_LAST)
#: /tf_static (tf2's static broadcaster profile): every static transform in one latched message
TF_LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                        history=HistoryPolicy.KEEP_LAST)


def with_depth(profile: QoSProfile, depth: int) -> QoSProfile:
    """``profile`` with another history depth (e.g. two valve estimates kept instead of one)."""
    return QoSProfile(depth=depth, reliability=profile.reliability, durability=profile.durability,
                      history=profile.history)
