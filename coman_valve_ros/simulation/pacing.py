"""The sim's clock policy (pure: no rclpy): paced mode's target sim time, and when each slower stream is due.

* :class:`PacedClock`: ``paced`` mode tracks ``real_time_factor`` x wall time from an anchor (0 = as fast as
  possible); a sim more than :data:`MAX_LAG` behind does not try to catch up, it restarts from now (slower).
* :class:`Schedule`: next publication [s sim] of each stream slower than the tick (clock, wrench, imu, ground
  truth, camera, walking status); a period of 0 publishes with every tick.
* :class:`Throttle`: at most one warning per key and period [s wall].
"""
from __future__ import annotations

import math
from collections.abc import Mapping

#: paced mode: a target this far ahead of the sim [s sim] means it fell behind (restart the pacing from now)
MAX_LAG = 0.25
#: sim-time comparisons tolerate this much float drift [s]
EPS = 1e-9


class PacedClock:
    """The sim time to reach now, from the anchor (``wall`` [s monotonic], ``sim`` [s sim])."""

    def __init__(self, wall: float, sim: float) -> None:
        self.restart(wall, sim)

    def restart(self, wall: float, sim: float) -> None:
        """Pace from (``wall``, ``sim``) on: after a change of clock mode or real-time factor, or falling behind."""
        self.wall_anchor, self.sim_anchor = wall, sim

    def target(self, rtf: float, now: float, sim_time: float, chunk: float) -> tuple[float, bool]:
        """(sim time to reach at wall time ``now`` [s], fell behind?) for ``real_time_factor`` ``rtf`` (<= 0:
        as fast as possible), the sim at ``sim_time`` [s] advancing in chunks of ``chunk`` [s]. Fallen behind:
        the pacing restarts from now and the target is one chunk ahead."""
        if rtf <= 0.0:
            return math.inf, False
        target = self.sim_anchor + rtf * (now - self.wall_anchor)
        if target - sim_time > MAX_LAG:
            self.restart(now, sim_time)
            return sim_time + chunk, True
        return target, False


class Schedule:
    """When each stream is next due [s sim]; ``periods`` [s sim] per stream name (0 = every tick)."""

    def __init__(self, periods: Mapping[str, float]) -> None:
        self.period = dict(periods)
        self.next = {name: 0.0 for name in self.period}

    @classmethod
    def of_rates(cls, rates: Mapping[str, float]) -> Schedule:
        """The schedule of ``rates`` [Hz sim] per stream (0 = every tick)."""
        return cls({name: 1.0 / rate if rate > 0.0 else 0.0 for name, rate in rates.items()})

    def reached(self, name: str, t: float) -> bool:
        """Is ``name`` due at sim time ``t`` [s] (without taking the slot)?"""
        return t + EPS >= self.next[name]

    def due(self, name: str, t: float) -> bool:
        """Is ``name`` due at sim time ``t`` [s]? If so its next slot is one period later."""
        if t + EPS >= self.next[name]:
            self.next[name] = t + self.period[name]
            return True
        return False

    def set_period(self, name: str, period: float, t: float) -> None:
        """A new period [s sim] from sim time ``t`` [s] on (a due slot later than one new period comes sooner)."""
        self.period[name] = period
        self.next[name] = min(self.next[name], t + period)

    def restart(self, t: float) -> None:
        """Every stream due at sim time ``t`` [s] (a world reset)."""
        self.next = {name: t for name in self.next}


class Throttle:
    """At most one message per key per period. (Not rclpy's throttled logging: it inspects the caller's frame on
    every call, slow in a 1 kHz loop.)"""

    def __init__(self) -> None:
        self._last: dict[str, float] = {}

    def ready(self, key: str, period: float, now: float) -> bool:
        """May ``key`` speak at wall time ``now`` [s], ``period`` [s] after it last did? If so it does now."""
        if now - self._last.get(key, -math.inf) >= period:
            self._last[key] = now
            return True
        return False
