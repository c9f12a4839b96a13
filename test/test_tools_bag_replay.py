"""bag_replay's options, checked when made (the replay itself: test/test_recording_replay.py)."""
from __future__ import annotations

import math

import pytest

from coman_valve_ros.tools.bag_replay import MAX_RATE, ReplayError, ReplayOptions


@pytest.mark.parametrize(('options', 'flag'), [
    ({'rate': 0.0}, '--rate'), ({'rate': math.nan}, '--rate'), ({'rate': MAX_RATE * 2}, '--rate'),
    ({'start_offset': -1.0}, '--start-offset'), ({'start_offset': math.inf}, '--start-offset'),
    ({'clock': True, 'clock_rate': 0.0}, '--clock rate'), ({'clock': True, 'clock_rate': math.nan}, '--clock rate'),
    ({'delay': -0.1}, '--delay'), ({'wait_for_subscribers': math.nan}, '--wait-for-subscribers'),
])
def test_bad_options_are_refused_by_their_flag(options: dict, flag: str) -> None:
    with pytest.raises(ReplayError, match=flag):
        ReplayOptions(**options)


def test_good_options_and_an_unused_clock_rate_pass() -> None:
    assert ReplayOptions().rate == 1.0
    assert ReplayOptions(rate=MAX_RATE, start_offset=2.0, delay=0.0, wait_for_subscribers=3.0).rate == MAX_RATE
    assert ReplayOptions(clock=False, clock_rate=math.nan).clock_rate != 0.0     # only checked with --clock
