"""Progress bars for long work (Monte Carlo trials, reading a long bag), only where a terminal is attached.

tqdm (the progress bar of the Python ecosystem: width, rate and time left, redraw throttling) on stderr, so a
command's JSON on stdout stays clean; disabled when stderr is not a terminal (CI logs, pipes, pytest).
"""
from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any


def progress_bar(items: Iterable[Any] | None, total: int | None, what: str, unit: str) -> Any:
    """A tqdm bar over ``items`` (None: updated by hand with ``.update(n)``) of ``total`` ``unit`` s, labelled
    ``what``; inert (no output) unless stderr is a terminal."""
    from tqdm import tqdm

    return tqdm(items, total=total, desc=what, unit=unit, file=sys.stderr, disable=not sys.stderr.isatty(),
                dynamic_ncols=True, leave=False, mininterval=0.5)
