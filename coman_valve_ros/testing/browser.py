"""A headless Chromium driven by selenium, for the console's browser test, its benchmark and mission screenshots.

Uses the Chromium and chromedriver installed on the machine (Debian: ``apt-get install chromium chromium-driver``;
``make browser`` does it as root); :func:`find_chromium` says what is missing otherwise. WebGL is not needed:
the console draws its 3D view on a 2D canvas.
"""
from __future__ import annotations

import os
import shutil
from typing import Any

BROWSERS = ('chromium', 'chromium-browser', 'google-chrome', 'google-chrome-stable')
DRIVERS = ('chromedriver', 'chromium-driver')


class BrowserUnavailable(RuntimeError):
    """No headless Chromium can be started here; the message says what is missing and how to install it."""


def find_chromium() -> tuple[str, str]:
    """``(browser, driver)`` executables ($COMAN_CHROMIUM / $COMAN_CHROMEDRIVER first, then the PATH and
    /usr/lib/chromium); :class:`BrowserUnavailable` when one is missing."""
    browser = os.environ.get('COMAN_CHROMIUM') or next((p for b in BROWSERS if (p := shutil.which(b))), None)
    driver = (os.environ.get('COMAN_CHROMEDRIVER') or next((p for d in DRIVERS if (p := shutil.which(d))), None)
              or ('/usr/lib/chromium/chromedriver' if os.path.exists('/usr/lib/chromium/chromedriver') else None))
    missing = [what for what, path in (('Chromium', browser), ('chromedriver', driver)) if not path]
    if missing:
        raise BrowserUnavailable(f'no {" and no ".join(missing)} on this machine: install them with '
                                 '`sudo apt-get install chromium chromium-driver` (Debian/Ubuntu) or `make browser` '
                                 'as root, or point $COMAN_CHROMIUM / $COMAN_CHROMEDRIVER at them')
    return str(browser), str(driver)


def headless_chromium(width: int = 1400, height: int = 950) -> Any:
    """A selenium WebDriver of a fresh headless Chromium window ``width`` x ``height`` [px]; quit it after use."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError as exc:
        raise BrowserUnavailable(f'selenium is not installed ({exc}); `make setup` installs it') from exc
    browser, driver = find_chromium()
    options = Options()
    options.binary_location = browser
    for arg in ('--headless=new', '--no-sandbox', '--disable-gpu', '--disable-dev-shm-usage',
                '--no-first-run', '--disable-extensions', f'--window-size={width},{height}'):
        options.add_argument(arg)
    try:
        return webdriver.Chrome(service=Service(driver), options=options)
    except Exception as exc:
        raise BrowserUnavailable(f'{browser} with {driver} did not start: {exc}') from exc
