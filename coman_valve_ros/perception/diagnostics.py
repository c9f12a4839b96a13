"""Why no valve is confirmed: counts of the rejection reasons between throttled reports (pure)."""
from __future__ import annotations

from collections import Counter


class RejectionReport:
    """Counts frames, confirmed estimates and the reasons a frame gave no confirmed valve; :meth:`due` says,
    at most once per period, what happened since the last report."""

    def __init__(self, now: float) -> None:
        """``now``: the time [s] (any monotonic clock) the first period starts at."""
        self.reasons: Counter[str] = Counter()
        self.last_detail = ''
        self.frames = 0
        self.confirmed = 0
        self._last_report = now

    def note(self, reason: str, detail: str) -> None:
        """A frame gave no confirmed valve because of ``reason`` (with ``detail``)."""
        self.reasons[reason] += 1
        self.last_detail = f'{reason}: {detail}'

    def due(self, now: float, period: float) -> str | None:
        """None until ``period`` [s] has passed since the last report; then the report text (None when no
        reason was noted), and the counts start again."""
        if now - self._last_report < period:
            return None
        self._last_report = now
        text = None
        if self.reasons:
            counts = ', '.join(f'{k} x{v}' for k, v in self.reasons.most_common())
            text = (f'{self.frames} frames, {self.confirmed} confirmed valve estimates; not confirmed because: '
                    f'{counts}; last: {self.last_detail}')
        self.reasons.clear()
        self.frames = self.confirmed = 0
        return text
