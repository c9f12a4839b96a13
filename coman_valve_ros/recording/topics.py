"""Which topics to record, and at what rate: glob patterns and per-topic rate limits.

Pure module (no rclpy). Pattern syntax (matched against the full topic name):
``**`` = any characters including ``/``; ``*`` = any characters except ``/``; ``?`` = one character
except ``/``. So ``/coman/**`` is everything below ``/coman``, ``/coman/camera/*/image_raw`` the two
camera images.
"""
from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field


class PatternError(ValueError):
    """A topic pattern or a rate-limit entry cannot be understood; carries the offending text."""

    def __init__(self, text: str, reason: str) -> None:
        super().__init__(f'{text!r}: {reason}')
        self.text = text


def compile_pattern(pattern: str) -> re.Pattern[str]:
    """Regex for one glob pattern (see the module docstring)."""
    if not pattern or not pattern.startswith('/'):
        raise PatternError(pattern, 'a topic pattern must be an absolute name starting with "/"')
    out = []
    i = 0
    while i < len(pattern):
        if pattern.startswith('**', i):
            out.append('.*')
            i += 2
        elif pattern[i] == '*':
            out.append('[^/]*')
            i += 1
        elif pattern[i] == '?':
            out.append('[^/]')
            i += 1
        else:
            out.append(re.escape(pattern[i]))
            i += 1
    return re.compile(''.join(out) + r'\Z')


@dataclass
class TopicFilter:
    """A topic is recorded if it matches an include pattern and no exclude pattern."""

    include: Sequence[str] = ('/coman/**', '/clock')
    exclude: Sequence[str] = ()
    _inc: list[re.Pattern[str]] = field(init=False, repr=False)
    _exc: list[re.Pattern[str]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._inc = [compile_pattern(p) for p in self.include]
        self._exc = [compile_pattern(p) for p in self.exclude]

    def matches(self, topic: str) -> bool:
        return any(p.match(topic) for p in self._inc) and not any(p.match(topic) for p in self._exc)


def parse_rate_limits(entries: Iterable[str]) -> list[tuple[str, float]]:
    """``['/coman/camera/**=2.0', '/coman/imu:50', ...]`` -> ``[(pattern, max_rate_hz), ...]`` (> 0 [Hz])."""
    out = []
    for entry in entries:
        if not entry.strip():
            continue
        # ROS names contain neither '=' nor ':', so both separators are unambiguous.
        sep_at = max(entry.rfind('='), entry.rfind(':'))
        if sep_at < 0:
            raise PatternError(entry, 'rate limit must be "<pattern>=<max rate in Hz>" (or ":")')
        pattern, rate_text = entry[:sep_at], entry[sep_at + 1:]
        try:
            rate = float(rate_text)
        except ValueError:
            raise PatternError(entry, f'rate {rate_text!r} is not a number') from None
        if not rate > 0.0:
            raise PatternError(entry, f'rate {rate} Hz must be > 0')
        compile_pattern(pattern.strip())
        out.append((pattern.strip(), rate))
    return out


class RateLimiter:
    """Per-topic decimation on the bag's time axis: keep a message if >= 95 % of 1/rate has passed
    since the last kept one (the 5 % slack stops timing jitter from halving e.g. 10 Hz -> 2 Hz into
    1.67 Hz). The first matching pattern in the list decides a topic's rate; no match = unlimited."""

    SLACK = 0.95

    def __init__(self, limits: Sequence[tuple[str, float]] = ()) -> None:
        self.limits = [(compile_pattern(p), rate) for p, rate in limits]
        self._interval: dict[str, int | None] = {}
        self._last: dict[str, int] = {}
        self.dropped: dict[str, int] = {}

    def interval_ns(self, topic: str) -> int | None:
        """Minimum spacing kept for ``topic`` [ns], None when unlimited."""
        if topic not in self._interval:
            rate = next((r for p, r in self.limits if p.match(topic)), None)
            self._interval[topic] = None if rate is None else int(self.SLACK * 1e9 / rate)
        return self._interval[topic]

    def accept(self, topic: str, time_ns: int) -> bool:
        """Whether to keep a message of ``topic`` received at ``time_ns`` [ns]."""
        interval = self.interval_ns(topic)
        if interval is None:
            return True
        last = self._last.get(topic)
        # A clock jump backwards (sim reset) restarts the decimation instead of blocking it.
        if last is None or time_ns - last >= interval or time_ns < last:
            self._last[topic] = time_ns
            return True
        self.dropped[topic] = self.dropped.get(topic, 0) + 1
        return False
