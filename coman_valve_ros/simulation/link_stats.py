"""How well the controller keeps up with the simulated robot, measured where it matters: at the robot.

Pure module (no rclpy). sim_node feeds it every tick it publishes (the joint_states stamp) and every
JointImpedanceCommand it receives (its header stamp, which by the lockstep contract is the stamp of the
joint_states it answers), and publishes :meth:`ControllerLinkStats.summary` on /diagnostics once per wall
second. Measuring here, instead of in a separate monitor process, costs no extra subscriptions on the 1 kHz
streams (each reader costs its publisher a delivery), so the numbers are not inflated by the measurement.
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

#: Ticks remembered for matching commands to the tick they answer (older answers count as unmatched).
HISTORY_TICKS = 256


class ControllerLinkStats:
    """Counts over a window (reset by :meth:`summary`) of ticks published and commands received.

    A command *answers* tick ``n`` when its stamp equals that tick's stamp. It arrived *within the tick* when no
    later tick had been published yet; its *age* is the number of ticks published after the one it answers;
    its *latency* [us] is wall time from the tick's publication to the command's arrival.
    """

    def __init__(self) -> None:
        self._ticks: OrderedDict[int, tuple[int, float]] = OrderedDict()   # stamp [ns] -> (index, wall [s])
        self._index = -1
        self._answered: set[int] = set()
        self.reset()

    def reset(self) -> None:
        """Start a new window (the tick history is kept, so answers to earlier ticks still match)."""
        self.n_ticks = 0
        self.n_commands = 0
        self.n_unmatched = 0
        self.n_answered = 0
        self.n_in_tick = 0
        self._ages: list[int] = []
        self._latency_s: list[float] = []

    def tick(self, stamp_ns: int, wall_s: float) -> None:
        """A tick (joint_states) with this stamp was published at ``wall_s`` (a monotonic clock [s])."""
        self._index += 1
        self._ticks[stamp_ns] = (self._index, wall_s)
        if len(self._ticks) > HISTORY_TICKS:
            old, _ = self._ticks.popitem(last=False)
            self._answered.discard(old)
        self.n_ticks += 1

    def command(self, stamp_ns: int, wall_s: float) -> None:
        """A command stamped ``stamp_ns`` arrived at ``wall_s``."""
        self.n_commands += 1
        entry = self._ticks.get(stamp_ns)
        if entry is None:
            self.n_unmatched += 1           # not a tick of ours (another robot's stamp, or too old)
            return
        index, wall_tick = entry
        age = self._index - index
        self._ages.append(age)
        self._latency_s.append(wall_s - wall_tick)
        if stamp_ns not in self._answered:     # a tick answered twice counts once, in both fractions
            self._answered.add(stamp_ns)
            self.n_answered += 1
            self.n_in_tick += age == 0

    def summary(self, window_s: float) -> dict[str, float]:
        """Rates over the window of ``window_s`` wall seconds, then start a new window.

        Keys: ticks_per_s, commands_per_s, fraction_answered (ticks answered / ticks), fraction_in_tick
        (answered before the next tick / ticks), age_ticks_median / _p99, latency_us_median / _p99 (NaN when
        no command matched), unmatched_commands.
        """
        w = max(window_s, 1e-9)
        ages = np.asarray(self._ages, dtype=float)
        lat = np.asarray(self._latency_s, dtype=float) * 1e6
        n = max(self.n_ticks, 1)

        def pct(a: np.ndarray, q: float) -> float:
            return float(np.percentile(a, q)) if a.size else float('nan')
        out = {'ticks_per_s': self.n_ticks / w, 'commands_per_s': self.n_commands / w,
               'fraction_answered': min(1.0, self.n_answered / n), 'fraction_in_tick': min(1.0, self.n_in_tick / n),
               'age_ticks_median': pct(ages, 50), 'age_ticks_p99': pct(ages, 99),
               'latency_us_median': pct(lat, 50), 'latency_us_p99': pct(lat, 99),
               'unmatched_commands': float(self.n_unmatched)}
        self.reset()
        return out


def link_health(stats: dict) -> tuple[bool, str]:
    """(healthy?, one-line summary) of a :meth:`ControllerLinkStats.summary`: healthy while every tick gets its
    command (>= 99 %) or none is published; not when some go unanswered (a late controller is held to its last
    command, and in lockstep it slows the sim down instead)."""
    healthy = stats['fraction_answered'] >= 0.99 or stats['ticks_per_s'] == 0
    return healthy, f"{stats['ticks_per_s']:.0f} ticks/s, {stats['fraction_answered']:.0%} answered"
