"""bag_tf: the robot's frames from a recorded run alone, as tf2 would give them live.

Usage::

    bag_tf BAG [--target torso] [--source left_hand] [--at T] [--recover]

Reads ``/tf_static`` and ``/tf`` of the bag (a bag directory or ``.mcap`` file) into a
:class:`~coman_valve_ros.robot_state.tf_buffer.TfBuffer` and prints, as one JSON object, the pose of frame
``--source`` in frame ``--target`` at bag time ``--at`` [s, the stamps' sim time] (default: each transform's
latest): ``translation`` [m], ``quaternion`` (x y z w), the frames known, and whether ``/robot_description`` is in
the bag. Exit status 2 if the bag cannot be read, 1 if the look-up fails (the reason names the frames and times).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


from coman_valve_ros import names
from coman_valve_ros.core.rotations import matrix_to_quaternion
from coman_valve_ros.recording import BagError, BagReader
from coman_valve_ros.robot_state.tf_buffer import TfBuffer, TfLookupError
from coman_valve_ros.tools.plots import bag_decoders


def load_tf(path: str | Path, recover: bool = False) -> tuple[TfBuffer, str | None]:
    """The TF buffer of the bag at ``path`` and its ``/robot_description`` (the URDF text, or None)."""
    reader = BagReader(path, recover=recover)
    decoders = bag_decoders(reader, {names.TF, names.TF_STATIC, names.ROBOT_DESCRIPTION})
    buf, urdf = TfBuffer(), None
    for raw in reader.messages(set(decoders)):
        msg = decoders[raw.topic](raw.data)
        if raw.topic == names.ROBOT_DESCRIPTION:
            urdf = msg.data
            continue
        for tf in msg.transforms:
            buf.add_message(tf, static=raw.topic == names.TF_STATIC)
    return buf, urdf


def main(args: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog='bag_tf', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='bag directory or .mcap file')
    parser.add_argument('--target', default=names.FRAME_TORSO, help='frame to express the pose in (default: torso)')
    parser.add_argument('--source', default=names.FRAME_LEFT_HAND, help='frame whose pose is asked (default: '
                        'left_hand)')
    parser.add_argument('--at', type=float, default=None, help='bag time [s, sim] (default: the latest)')
    parser.add_argument('--recover', action='store_true', help='read the readable part of a damaged bag')
    options = parser.parse_args(args)
    try:
        buf, urdf = load_tf(options.bag, options.recover)
    except (BagError, OSError, ValueError) as err:
        print(f'bag_tf: ERROR: {err}', file=sys.stderr)
        sys.exit(2)
    out = {'target': options.target, 'source': options.source, 'at': options.at,
           'frames': sorted(buf.frames()), 'robot_description': urdf is not None}
    try:
        T = buf.lookup(options.target, options.source, options.at)
    except TfLookupError as err:
        print(json.dumps({**out, 'error': str(err)}))
        sys.exit(1)
    out.update(translation=[round(float(v), 6) for v in T[:3, 3]],
               quaternion=[round(float(v), 6) for v in matrix_to_quaternion(T[:3, :3])])
    print(json.dumps(out))


if __name__ == '__main__':
    main()
