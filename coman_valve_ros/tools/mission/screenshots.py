"""``--screenshots``: the web console, as the pilot sees it, at three phases of a mission (at the stance after the
approach, in the first Rotate, at the end), saved as PNG under ``<bag>/screenshots/``.

A headless Chromium (:mod:`coman_valve_ros.testing.browser`) keeps the console page open for the whole mission,
so each picture is the live page, its 3D view and plots included. A browser that cannot start, or a picture that
cannot be taken, is reported (``problems``) and never fails the mission.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

PHASES = ('approached', 'rotating', 'done')


def _wait_for_page(url: str, timeout: float) -> None:
    """Until ``url`` answers (at most ``timeout`` [s wall]); RuntimeError after that."""
    import urllib.error
    import urllib.request

    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2.0):
                return
        except (urllib.error.URLError, OSError) as exc:
            if time.monotonic() > deadline:
                raise RuntimeError(f'no answer from {url} within {timeout:.0f} s: {exc}') from exc
            time.sleep(0.2)


class ConsoleScreenshots:
    """Open ``url`` in a headless Chromium; :meth:`take` saves the page as ``<folder>/<k>_<phase>.png``."""

    def __init__(self, url: str, folder: Path) -> None:
        from coman_valve_ros.testing.browser import BrowserUnavailable, headless_chromium

        self.url, self.folder = url, folder
        self.saved: list[str] = []
        self.problems: list[str] = []
        self._driver: Any = None
        try:
            _wait_for_page(url, 60.0)                  # console_node may still be starting
            self._driver = headless_chromium(1400, 950)
            self._driver.get(url)
        except BrowserUnavailable as exc:
            self.problems.append(f'no screenshots: {exc}')
        except Exception as exc:  # noqa: BLE001 - a page that does not load must not fail the mission
            self.problems.append(f'no screenshots: {url} did not load: {exc}')

    def take(self, phase: str, settle: float = 1.0) -> None:
        """Save the page now (once per ``phase``), after ``settle`` [s wall] for the page to draw the latest state."""
        if self._driver is None or any(Path(p).stem.endswith(phase) for p in self.saved):
            return
        try:
            deadline = time.monotonic() + 10.0
            while (self._driver.execute_script('return window.consoleStats ? window.consoleStats.states : 0') < 1
                   and time.monotonic() < deadline):
                time.sleep(0.1)
            time.sleep(settle)
            self.folder.mkdir(parents=True, exist_ok=True)
            path = self.folder / f'{len(self.saved) + 1}_{phase}.png'
            if not self._driver.save_screenshot(str(path)):
                raise RuntimeError('the browser returned no picture')
            self.saved.append(str(path))
        except Exception as exc:  # noqa: BLE001 - selenium raises many kinds; none may fail the mission
            self.problems.append(f'screenshot {phase}: {exc}')

    def close(self) -> None:
        if self._driver is not None:
            try:
                self._driver.quit()
            finally:
                self._driver = None
