"""ControllerLinkStats (pure): which tick a command answers, its age and latency, per window."""
from __future__ import annotations

import math

import pytest

from coman_valve_ros.simulation.link_stats import HISTORY_TICKS, ControllerLinkStats

MS = 1_000_000  # [ns]


def test_answers_ages_latency_and_unmatched() -> None:
    s = ControllerLinkStats()
    s.tick(1 * MS, 10.000)
    s.command(1 * MS, 10.0004)          # within its tick, 400 us
    s.tick(2 * MS, 10.001)
    s.tick(3 * MS, 10.002)
    s.command(2 * MS, 10.0025)          # after tick 3 was out: age 1, 1500 us
    s.command(2 * MS, 10.0026)          # duplicate answer: counted as a command, not as a second answer
    s.command(99 * MS, 10.003)          # no such tick
    out = s.summary(0.004)
    assert out['ticks_per_s'] == pytest.approx(750.0) and out['commands_per_s'] == pytest.approx(1000.0)
    assert out['fraction_answered'] == pytest.approx(2 / 3) and out['fraction_in_tick'] == pytest.approx(1 / 3)
    assert out['age_ticks_median'] == 1.0 and out['age_ticks_p99'] == 1.0
    assert out['latency_us_median'] == pytest.approx(1500.0) and out['unmatched_commands'] == 1.0
    # a new window; the history is kept, so a late answer to tick 3 still matches
    s.command(3 * MS, 10.0031)
    out = s.summary(1.0)
    assert out['ticks_per_s'] == 0.0 and out['commands_per_s'] == 1.0 and out['unmatched_commands'] == 0.0
    assert out['latency_us_median'] == pytest.approx(1100.0)


def test_a_tick_answered_twice_in_time_counts_once() -> None:
    s = ControllerLinkStats()
    s.tick(1 * MS, 1.0)
    s.command(1 * MS, 1.0002)
    s.command(1 * MS, 1.0003)           # the controller answered the same tick again
    s.tick(2 * MS, 1.001)               # tick 2 gets no answer
    out = s.summary(0.002)
    assert out['fraction_answered'] == pytest.approx(0.5) and out['fraction_in_tick'] == pytest.approx(0.5)


def test_empty_window_and_forgotten_ticks() -> None:
    s = ControllerLinkStats()
    out = s.summary(1.0)
    assert out['fraction_answered'] == 0.0 and math.isnan(out['latency_us_median'])
    for i in range(HISTORY_TICKS + 10):
        s.tick(i * MS, i * 1e-3)
    s.command(0, 1.0)                   # older than the history: unmatched, not a huge age
    assert s.summary(1.0)['unmatched_commands'] == 1.0
