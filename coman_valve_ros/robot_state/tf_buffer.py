"""Transform look-ups from recorded /tf and /tf_static (pure): what tf2's buffer answers, for a reader of a bag.

Each child frame has one parent (a tree, as tf2 requires). A static transform holds at every time; a dynamic
one is interpolated between its two samples around the asked time (translation linearly, rotation by slerp),
as tf2 does, and is not extrapolated: before its first or after its last sample the look-up fails with the
frames and times that were asked.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from coman_valve_ros.core.rotations import matrix_to_quaternion, quaternion_to_matrix


class TfLookupError(LookupError):
    """No transform ``target <- source`` at ``time`` [s] (None: the latest); ``reason`` says which link failed."""

    def __init__(self, target: str, source: str, time: float | None, reason: str) -> None:
        at = 'latest' if time is None else f't = {time:.6f} s'
        super().__init__(f'no transform {target} <- {source} at {at}: {reason}')
        self.target, self.source, self.time, self.reason = target, source, time, reason


@dataclass
class _Link:
    parent: str
    static: bool
    times: list[float] = field(default_factory=list)       # [s], ascending
    poses: list[np.ndarray] = field(default_factory=list)  # parent -> child [4, 4]


def _slerp(T0: np.ndarray, T1: np.ndarray, a: float) -> np.ndarray:
    q0 = np.array(matrix_to_quaternion(T0[:3, :3]))
    q1 = np.array(matrix_to_quaternion(T1[:3, :3]))
    if q0 @ q1 < 0.0:
        q1 = -q1
    dot = min(1.0, float(q0 @ q1))
    theta = math.acos(dot)
    if theta < 1e-9:
        q = q0
    else:
        q = (math.sin((1.0 - a) * theta) * q0 + math.sin(a * theta) * q1) / math.sin(theta)
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(*(q / np.linalg.norm(q)))
    T[:3, 3] = (1.0 - a) * T0[:3, 3] + a * T1[:3, 3]
    return T


def transform_matrix(transform: object) -> np.ndarray:
    """A geometry_msgs/Transform (anything with ``translation`` x y z and ``rotation`` x y z w) as ``[4, 4]`` [m]."""
    tr, q = transform.translation, transform.rotation  # type: ignore[attr-defined]
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(q.x, q.y, q.z, q.w)
    T[:3, 3] = (tr.x, tr.y, tr.z)
    return T


class TfBuffer:
    """Transforms by child frame; :meth:`lookup` composes them along the tree.

    ``cache_time`` [s]: a dynamic transform's samples older than its newest minus this are dropped (tf2's buffer
    keeps 10 s); None keeps all (a bag reader's whole history).
    """

    def __init__(self, cache_time: float | None = None) -> None:
        self._links: dict[str, _Link] = {}
        self.cache_time = cache_time

    def add_message(self, transform: object, static: bool = False) -> None:
        """Record a geometry_msgs/TransformStamped (its header frame -> child frame at its stamp)."""
        h = transform.header  # type: ignore[attr-defined]
        self.add(h.frame_id, transform.child_frame_id, h.stamp.sec + h.stamp.nanosec * 1e-9,  # type: ignore[attr-defined]
                 transform_matrix(transform.transform), static)  # type: ignore[attr-defined]

    def add(self, parent: str, child: str, stamp: float, T: np.ndarray, static: bool = False) -> None:
        """Record ``parent -> child`` = ``T`` [4, 4] at ``stamp`` [s]. A child that changes parent, or that is
        both static and dynamic, raises ValueError (tf2 refuses such a tree too)."""
        if not parent or not child or parent == child:
            raise ValueError(f'transform {parent!r} -> {child!r}: frame names must be two different non-empty names')
        if not np.all(np.isfinite(T)):
            raise ValueError(f'transform {parent} -> {child} at {stamp}: not finite')
        link = self._links.get(child)
        if link is None:
            link = self._links[child] = _Link(parent, static)
        elif link.parent != parent or link.static != static:
            raise ValueError(f'frame {child!r}: parent {parent!r} ({"static" if static else "dynamic"}) but '
                             f'already {link.parent!r} ({"static" if link.static else "dynamic"})')
        if static:
            link.times, link.poses = [stamp], [np.array(T, dtype=float)]
            return
        k = bisect.bisect_right(link.times, stamp)
        if k > 0 and link.times[k - 1] == stamp:
            link.poses[k - 1] = np.array(T, dtype=float)
        else:
            link.times.insert(k, stamp)
            link.poses.insert(k, np.array(T, dtype=float))
        if self.cache_time is not None and link.times[0] < link.times[-1] - self.cache_time:
            drop = bisect.bisect_left(link.times, link.times[-1] - self.cache_time)
            del link.times[:drop], link.poses[:drop]

    def frames(self) -> set[str]:
        return set(self._links) | {link.parent for link in self._links.values()}

    def parent(self, frame: str) -> str | None:
        link = self._links.get(frame)
        return None if link is None else link.parent

    def _pose(self, child: str, t: float | None, target: str, source: str) -> np.ndarray:
        link = self._links[child]
        if link.static or t is None:
            return link.poses[-1]
        k = bisect.bisect_right(link.times, t)
        if k == len(link.times):
            if link.times[-1] == t:
                return link.poses[-1]
            raise TfLookupError(target, source, t, f'{link.parent} -> {child} known only until '
                                f'{link.times[-1]:.6f} s (no extrapolation)')
        if k == 0:
            raise TfLookupError(target, source, t, f'{link.parent} -> {child} known only from '
                                f'{link.times[0]:.6f} s')
        t0, t1 = link.times[k - 1], link.times[k]
        return _slerp(link.poses[k - 1], link.poses[k], (t - t0) / (t1 - t0))

    def _to_root(self, frame: str) -> list[str]:
        chain = [frame]
        while chain[-1] in self._links:
            chain.append(self._links[chain[-1]].parent)
            if len(chain) > len(self._links) + 1:
                raise ValueError(f'frame {frame!r}: the parents form a loop')
        return chain

    def lookup(self, target: str, source: str, time: float | None = None) -> np.ndarray:
        """``target <- source`` [4, 4]: the pose of frame ``source`` in frame ``target`` at ``time`` [s] (None:
        each transform's latest). Raises :class:`TfLookupError`."""
        for f in (target, source):
            if f not in self.frames():
                raise TfLookupError(target, source, time, f'frame {f!r} unknown (frames: {sorted(self.frames())})')
        up_s, up_t = self._to_root(source), self._to_root(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            raise TfLookupError(target, source, time, f'not connected (roots {up_s[-1]!r} and {up_t[-1]!r})')

        def to_common(chain: list[str]) -> np.ndarray:
            T = np.eye(4)
            for child in chain[:chain.index(common)]:
                T = self._pose(child, time, target, source) @ T
            return T

        return np.linalg.inv(to_common(up_t)) @ to_common(up_s)
