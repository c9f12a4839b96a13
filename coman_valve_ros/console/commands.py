"""What the web pilot console accepts from its page (pure, no rclpy): one JSON object per request, checked field
by field as the topics' receivers check them, before anything is published.

A request is ``{"kind": ..., ...}``:

* ``{"kind": "switch", "word": "start" | "stop"}``: the manipulation switch (paper Sec. III-A);
* ``{"kind": "command", "word": "reach" | "grasp" | "rotate" | "release" | "disengage", "angle_deg": a}``:
  a valveTurnModule command; ``angle_deg`` [deg] only for rotate (0 or absent: the node's own angle);
* ``{"kind": "walk", "forward": f, "lateral": l, "rotate_deg": r}``: a flatWalk command, [m], [m], [deg]
  (all zero: stop);
* ``{"kind": "approach", "rotation_deg": a}``: walk to a stance from which the valve turns by ``a`` [deg].

Anything else (an unknown kind or field, a string for a number, NaN, a value out of range) raises
:class:`ConsoleRequestError` naming the field, and nothing is sent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from coman_valve_ros.interfaces import ManipulationCommandWord

SWITCH_WORDS = ('start', 'stop')
#: bounds of the console's fields; the receiving nodes apply their own (tighter) limits on top
MAX_ROTATE_DEG = 720.0        # one command turns at most two turns [deg]
MAX_WALK_FORWARD = 2.0        # [m]
MAX_WALK_LATERAL = 1.0        # [m]
MAX_WALK_ROTATE_DEG = 180.0   # [deg]

_FIELDS = {'switch': {'word'}, 'command': {'word', 'angle_deg'}, 'walk': {'forward', 'lateral', 'rotate_deg'},
           'approach': {'rotation_deg'}}


class ConsoleRequestError(ValueError):
    """A request the console refuses: ``field`` ('' for the whole request) and ``reason``."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f'{field}: {reason}' if field else reason)
        self.field, self.reason = field, reason


@dataclass(frozen=True)
class ConsoleAction:
    """A checked request: ``kind`` and its values in SI units (angles [rad], distances [m])."""

    kind: str
    word: str = ''
    angle: float = 0.0          # rotate [rad]; approach: the task's rotation [rad]
    forward: float = 0.0        # [m]
    lateral: float = 0.0        # [m]
    turn: float = 0.0           # flatWalk rotate [rad]

    def describe(self) -> str:
        if self.kind == 'switch':
            return f'switch {self.word}'
        if self.kind == 'command':
            return f'{self.word}' + (f' {math.degrees(self.angle):.1f} deg' if self.word == 'rotate' else '')
        if self.kind == 'walk':
            return (f'flatWalk forward {self.forward:.3f} m, lateral {self.lateral:.3f} m, '
                    f'rotate {math.degrees(self.turn):.1f} deg')
        return f'approach (task rotation {math.degrees(self.angle):.1f} deg)'


def _number(payload: dict[str, Any], field: str, bound: float) -> float:
    raw = payload.get(field, 0.0)
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ConsoleRequestError(field, f'must be a number, got {raw!r:.40}')
    try:
        value = float(raw)
    except OverflowError:
        raise ConsoleRequestError(field, 'is too large a number') from None
    if not math.isfinite(value):
        raise ConsoleRequestError(field, f'must be finite, got {value!r}')
    if abs(value) > bound:
        raise ConsoleRequestError(field, f'{value!r} is outside [-{bound:g}, {bound:g}]')
    return float(value)


def parse_request(payload: Any) -> ConsoleAction:
    """The :class:`ConsoleAction` of a decoded JSON ``payload``; :class:`ConsoleRequestError` if it is not one."""
    if not isinstance(payload, dict):
        raise ConsoleRequestError('', f'a request is a JSON object, got {type(payload).__name__}')
    kind = payload.get('kind')
    if not isinstance(kind, str) or kind not in _FIELDS:
        raise ConsoleRequestError('kind', f'{kind!r} is not one of {", ".join(_FIELDS)}')
    unknown = set(payload) - _FIELDS[kind] - {'kind'}
    if unknown:
        raise ConsoleRequestError(sorted(unknown)[0], f'not a field of a {kind} request')
    if kind == 'switch':
        word = payload.get('word')
        if not isinstance(word, str) or word not in SWITCH_WORDS:
            raise ConsoleRequestError('word', f'{word!r} is not start or stop')
        return ConsoleAction('switch', word=word)
    if kind == 'command':
        word = payload.get('word')
        words = [w.value for w in ManipulationCommandWord]
        if not isinstance(word, str) or word not in words:
            raise ConsoleRequestError('word', f'{word!r} is not one of {", ".join(words)}')
        angle = _number(payload, 'angle_deg', MAX_ROTATE_DEG)
        if word != ManipulationCommandWord.ROTATE and angle != 0.0:
            raise ConsoleRequestError('angle_deg', f'only rotate takes an angle, not {word}')
        return ConsoleAction('command', word=word, angle=math.radians(angle))
    if kind == 'walk':
        return ConsoleAction('walk', forward=_number(payload, 'forward', MAX_WALK_FORWARD),
                             lateral=_number(payload, 'lateral', MAX_WALK_LATERAL),
                             turn=math.radians(_number(payload, 'rotate_deg', MAX_WALK_ROTATE_DEG)))
    return ConsoleAction('approach', angle=math.radians(_number(payload, 'rotation_deg', MAX_ROTATE_DEG)))
