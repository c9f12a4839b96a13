"""Who may command the robot through the console (pure): its own page, nothing else.

Any web page open in the operator's browser can send requests to ``localhost``. Two checks keep them out:

* **Origin.** Browsers put the requesting page's origin on every cross-origin request and on every POST
  (``Origin: http://evil.example`` or ``http://127.0.0.1:9999``); a command is taken only when it equals one of
  the console's own origins (``http://<host>:<port>``, and the ``localhost`` / ``127.0.0.1`` aliases when bound to
  the loopback).
* **Host.** Every request must name the console itself in its ``Host`` header: a page of another name that its DNS
  points at 127.0.0.1 (DNS rebinding) gets neither the page, nor the token, nor the state.
* **Per-start token.** The page the console serves carries a random token (``secrets.token_urlsafe``, 128 bits),
  new at every start, that each command must echo in the ``X-Console-Token`` header. A foreign page cannot read
  the console's page (the browser's same-origin policy) and so never learns it; a custom header also makes the
  browser ask first (a CORS pre-flight), which the console never grants.

These keep out web pages, not people: a program on a machine that reaches the port can send any header. Bound to
the loopback (the default), that is only this machine's users; for remote piloting, tunnel the port (ssh -L)
rather than binding to every interface.
"""
from __future__ import annotations

import hmac
import secrets
from dataclasses import dataclass, field

LOOPBACK_NAMES = ('127.0.0.1', 'localhost')
WILDCARD_HOSTS = ('0.0.0.0', '')


def new_token() -> str:
    """A fresh per-start token (128 bits, URL-safe)."""
    return secrets.token_urlsafe(16)


@dataclass(frozen=True)
class ConsoleAccess:
    """The console's origins at ``host``:``port`` (plus ``extra_origins``, e.g. ``http://robot-pc:8080`` when
    bound to 0.0.0.0 and browsed by name) and its ``token``."""

    host: str
    port: int
    extra_origins: tuple[str, ...] = ()
    token: str = field(default_factory=new_token, repr=False)

    @property
    def hosts(self) -> frozenset[str]:
        """The ``Host`` headers (``name:port``) the console answers to."""
        names = {self.host} - set(WILDCARD_HOSTS)
        if self.host in LOOPBACK_NAMES or self.host in WILDCARD_HOSTS:
            names |= set(LOOPBACK_NAMES)
        extra = {o.rstrip('/').split('://', 1)[-1] for o in self.extra_origins}
        return frozenset({f'{h}:{self.port}' for h in names} | extra)

    @property
    def origins(self) -> frozenset[str]:
        return frozenset(f'http://{h}' for h in self.hosts)

    @property
    def loopback_only(self) -> bool:
        return self.host in LOOPBACK_NAMES

    def host_refusal(self, host: str | None) -> str:
        """'' when a request naming ``host`` (its Host header) is for this console, else why not."""
        if host is None or host.strip().lower() not in self.hosts:
            return f'host {host!r} is not this console ({", ".join(sorted(self.hosts))})'
        return ''

    def refusal(self, origin: str | None, token: str | None) -> str:
        """'' when a command with this ``Origin`` header and ``X-Console-Token`` may pass, else why not."""
        if origin is None:
            return 'no Origin header (only the console page may send commands)'
        if origin not in self.origins:
            return f'origin {origin!r} is not the console ({", ".join(sorted(self.origins))})'
        if not self.token_ok(token):
            return 'missing or wrong console token (reload the console page)'
        return ''

    def token_ok(self, token: str | None) -> bool:
        """Is ``token`` this start's token? (Compared in constant time.)"""
        return bool(token) and hmac.compare_digest(str(token).encode(), self.token.encode())
