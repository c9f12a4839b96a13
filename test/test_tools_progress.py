"""Progress bars draw on a terminal only: nothing on a pipe or a log (stdout's JSON stays clean either way)."""
from __future__ import annotations

import io
import sys

from coman_valve_ros.tools.progress import progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_bar_on_a_terminal_and_none_on_a_pipe(monkeypatch) -> None:
    monkeypatch.setattr(sys, 'stderr', _Terminal())
    assert list(progress_bar(range(5), 5, 'reading bag', 'msg')) == [0, 1, 2, 3, 4]
    assert 'reading bag' in sys.stderr.getvalue() and '/5 ' in sys.stderr.getvalue()
    monkeypatch.setattr(sys, 'stderr', io.StringIO())
    bar = progress_bar(None, 3, 'Monte Carlo', 'trial')
    bar.update(3)
    bar.close()
    assert sys.stderr.getvalue() == ''
