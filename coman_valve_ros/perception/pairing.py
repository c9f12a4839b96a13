"""Pairing of colour and depth frames by stamp, and the frame bookkeeping of the perception node (pure).

``message_filters.TimeSynchronizer`` is not on this project's PyPI stack. The rules:

* a colour and a depth frame pair when their stamps differ by at most the tolerance (nearest first); frames of
  either stream older than a pair can no longer pair and are dropped; at most :data:`KEEP` unmatched frames
  per stream are kept (the oldest go first);
* a pair stamped at or before the last pair handed out is late (it would publish an older estimate after a
  newer one): it is not handed out;
* a frame stamped more than :data:`TIME_BACK_NS` before the last pair means time went back (a restarted sim, a
  replayed bag): the kept frames of the old timeline would never pair (their stamps stay ahead) and would evict
  the new ones, so pairing restarts (and the caller restarts its tracking: the track belongs to the old world).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: a frame this much older than the last pair handed out means time went back (not a late frame) [ns]
TIME_BACK_NS = 1_000_000_000
#: unmatched frames kept per stream
KEEP = 4


@dataclass
class Offered:
    """What one offered frame led to: a pair to process, and what to report (empty = nothing)."""

    pair: tuple[Any, Any] | None = None     # (colour, depth) to process
    time_went_back: str = ''                # pairing restarted: detail for the diagnostic
    out_of_order: str = ''                  # a late pair, not handed out: detail for the diagnostic


class FramePairer:
    """Pairs colour and depth frames by stamp [ns] (see the module docstring)."""

    def __init__(self) -> None:
        self._waiting: dict[bool, dict[int, Any]] = {True: {}, False: {}}   # is colour -> {stamp: frame}
        self.last_pair_ns: int | None = None     # colour stamp of the last pair handed out

    def offer(self, frame: Any, stamp: int, is_colour: bool, tolerance_ns: int) -> Offered:
        """Take a colour (``is_colour``) or depth ``frame`` stamped ``stamp`` [ns]; pair it with the other
        stream's nearest frame within ``tolerance_ns`` [ns] if there is one, else keep it."""
        out = Offered()
        if self.last_pair_ns is not None and stamp < self.last_pair_ns - TIME_BACK_NS:
            out.time_went_back = (f'frame stamped {(self.last_pair_ns - stamp) * 1e-9:.3f} s before the last pair: '
                                  'pairing and tracking restarted')
            self.reset()
        mine, other = self._waiting[is_colour], self._waiting[not is_colour]
        match = min(other, key=lambda k: abs(k - stamp), default=None)
        if match is None or abs(match - stamp) > tolerance_ns:
            mine[stamp] = frame
            while len(mine) > KEEP:
                del mine[min(mine)]
            return out
        partner = other.pop(match)
        for k in [k for k in other if k < match]:
            del other[k]
        for k in [k for k in mine if k <= stamp]:
            del mine[k]
        pair_ns = stamp if is_colour else match
        if self.last_pair_ns is not None and pair_ns <= self.last_pair_ns:
            out.out_of_order = (f'pair stamped {(self.last_pair_ns - pair_ns) * 1e-9:.3f} s before the last one '
                                'processed')
            return out
        self.last_pair_ns = pair_ns
        out.pair = (frame, partner) if is_colour else (partner, frame)
        return out

    def reset(self) -> None:
        """Forget the kept frames and the last pair."""
        for waiting in self._waiting.values():
            waiting.clear()
        self.last_pair_ns = None
