"""The console's local web server (pure: standard library only, no rclpy).

* ``GET /``: the page (``static/index.html`` with this start's token), ``GET /static/<file>``: its script and style;
* ``GET /events?token=...``: the live state as Server-Sent Events, one named event per channel (``model`` once,
  then ``state``, ``cloud``, ``overlay`` whenever the node publishes a new one): the page's EventSource;
* ``POST /command``: one JSON request (:mod:`.commands`), taken only from the console's own page
  (:mod:`.access`: Origin and token); the answer is JSON ``{"ok": bool, "message": str, ...}``;
* anything else, every CORS pre-flight (``OPTIONS``) and any request naming another host (DNS rebinding), is
  refused.

One request per connection (HTTP/1.0): nothing a refused request carried can be read as a second request on the
same connection, and an event stream ends with its connection.

Requests are served on threads (``ThreadingHTTPServer``); a command is handed to ``on_command`` (called on the
request's thread; the node passes it to its executor) and its answer returned to the page.
"""
from __future__ import annotations

import json
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from .access import ConsoleAccess
from .commands import ConsoleAction, ConsoleRequestError, parse_request

STATIC = Path(__file__).resolve().parent / 'static'
_TYPES = {'.js': 'application/javascript; charset=utf-8', '.css': 'text/css; charset=utf-8',
          '.html': 'text/html; charset=utf-8'}
MAX_BODY = 4096          # [bytes] of a command request
CHANNELS = ('model', 'state', 'cloud', 'overlay')


class ConsoleBindError(OSError):
    """The console could not listen on ``host``:``port`` (in use, or not an address of this machine)."""

    def __init__(self, host: str, port: int, cause: OSError) -> None:
        super().__init__(f'console cannot listen on {host}:{port}: {cause.strerror or cause} '
                         '(another console running? set the port parameter)')
        self.host, self.port = host, port


class _Channels:
    """The newest payload of each SSE channel, versioned; writers notify the streaming threads."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.data: dict[str, bytes] = {}
        self.version: dict[str, int] = dict.fromkeys(CHANNELS, 0)
        self.closed = False
        self.clients = 0          # open event streams (pages watching)

    def put(self, channel: str, payload: Any) -> None:
        body = json.dumps(payload, separators=(',', ':')).encode()
        with self.cond:
            self.data[channel] = body
            self.version[channel] += 1
            self.cond.notify_all()


class ConsoleServer:
    """Serve the console at ``host``:``port`` (0: any free port; :attr:`port` tells which)."""

    def __init__(self, host: str, port: int, on_command: Callable[[ConsoleAction], dict[str, Any]],
                 extra_origins: tuple[str, ...] = (), log: Callable[[str], None] = print) -> None:
        self.channels = _Channels()
        self.on_command, self.log = on_command, log
        self.commands_refused = 0
        self._lock = threading.Lock()
        self.streams: set[Any] = set()      # sockets of the open event streams (closed by close())
        handler = type('Handler', (_Handler,), {'console': self})
        try:
            self.httpd = ThreadingHTTPServer((host, port), handler)
        except OSError as exc:
            raise ConsoleBindError(host, port, exc) from exc
        self.httpd.daemon_threads = True
        self.port = int(self.httpd.server_address[1])
        self.access = ConsoleAccess(host, self.port, tuple(extra_origins))
        page = (STATIC / 'index.html').read_text()
        self.page = page.replace('{{TOKEN}}', self.access.token).encode()
        self._thread = threading.Thread(target=self.httpd.serve_forever, name='console-http', daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = self.access.host
        return f'http://{"127.0.0.1" if host in ("0.0.0.0", "") else host}:{self.port}/'

    @property
    def watched(self) -> bool:
        """Is a page open? (The node skips building state nobody sees.)"""
        return self.channels.clients > 0

    def publish(self, channel: str, payload: Any) -> None:
        """Send ``payload`` (JSON-able) on ``channel`` to every open page (and to pages that connect later)."""
        self.channels.put(channel, payload)

    def refused(self, why: str) -> None:
        with self._lock:
            self.commands_refused += 1
        self.log(f'console: command refused: {why}')

    def close(self) -> None:
        import socket

        with self.channels.cond:
            self.channels.closed = True
            self.channels.cond.notify_all()
        with self._lock:
            streams = list(self.streams)
        for s in streams:                       # the pages see the end of their stream at once
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self.httpd.shutdown()
        self.httpd.server_close()


class _Handler(BaseHTTPRequestHandler):
    console: ConsoleServer
    protocol_version = 'HTTP/1.0'      # one request per connection (see the module doc)
    timeout = 10.0                     # [s] a client that sends nothing (or reads nothing) is dropped

    def log_message(self, format: str, *args: Any) -> None:
        pass                                                     # requests are not logged one by one

    def _reply(self, status: int, body: bytes, ctype: str = 'application/json', extra: dict | None = None) -> None:
        self.send_response(status)
        self.send_header('Content-Type', ctype)
        self.send_header('Content-Length', str(len(body)))
        self.send_header('Cache-Control', 'no-store')
        self.send_header('X-Content-Type-Options', 'nosniff')
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, **fields: Any) -> None:
        self._reply(status, json.dumps(fields).encode())

    def _foreign_host(self) -> bool:
        """Refuse (403) a request naming another host; True when refused."""
        refusal = self.console.access.host_refusal(self.headers.get('Host'))
        if refusal:
            self._json(403, ok=False, message=refusal)
        return bool(refusal)

    def do_GET(self) -> None:
        if self._foreign_host():
            return
        url = urlsplit(self.path)
        if url.path in ('/', '/index.html'):
            # the page may not be framed by another site (it holds the token)
            self._reply(200, self.console.page, _TYPES['.html'],
                        {'X-Frame-Options': 'DENY', 'Content-Security-Policy': "frame-ancestors 'none'"})
        elif url.path.startswith('/static/'):
            name = url.path[len('/static/'):]
            path = STATIC / name
            if '/' in name or name.startswith('.') or not path.is_file():
                self._json(404, ok=False, message=f'no such file {url.path}')
            else:
                self._reply(200, path.read_bytes(), _TYPES.get(path.suffix, 'application/octet-stream'))
        elif url.path == '/events':
            token = parse_qs(url.query).get('token', [''])[0]
            if not self.console.access.token_ok(token):
                self._json(403, ok=False, message='missing or wrong console token')
            else:
                self._stream()
        else:
            self._json(404, ok=False, message=f'no such page {url.path}')

    def _stream(self) -> None:
        self.send_response(200)
        self.send_header('Content-Type', 'text/event-stream')
        self.send_header('Cache-Control', 'no-store')
        self.end_headers()
        ch, sent = self.console.channels, dict.fromkeys(CHANNELS, 0)
        with ch.cond:
            ch.clients += 1
        with self.console._lock:
            self.console.streams.add(self.connection)
        try:
            while True:
                with ch.cond:
                    ch.cond.wait_for(lambda: ch.closed or any(ch.version[c] != sent[c] for c in CHANNELS), 5.0)
                    if ch.closed:
                        return
                    due = [(c, ch.data[c]) for c in CHANNELS if ch.version[c] != sent[c]]
                    sent.update({c: ch.version[c] for c, _ in due})
                out = b''.join(b'event: ' + c.encode() + b'\ndata: ' + body + b'\n\n' for c, body in due)
                self.wfile.write(out or b': keepalive\n\n')
                self.wfile.flush()
        except OSError:            # BrokenPipe, ConnectionReset, a write timeout: the page went away
            return
        finally:
            with ch.cond:
                ch.clients -= 1
            with self.console._lock:
                self.console.streams.discard(self.connection)

    def do_POST(self) -> None:
        if urlsplit(self.path).path != '/command':
            self._json(404, ok=False, message=f'no such endpoint {self.path}')
            return
        refusal = (self.console.access.host_refusal(self.headers.get('Host')) or
                   self.console.access.refusal(self.headers.get('Origin'), self.headers.get('X-Console-Token')))
        if refusal:
            self.console.refused(refusal)
            self._json(403, ok=False, message=refusal)
            return
        try:
            length = int(self.headers.get('Content-Length') or 0)
        except ValueError:
            length = -1
        if not 0 < length <= MAX_BODY:
            self._json(400, ok=False, message=f'a command body is 1-{MAX_BODY} bytes (Content-Length), got '
                                              f'{self.headers.get("Content-Length")!r:.20}')
            return
        try:
            action = parse_request(json.loads(self.rfile.read(length)))
        except (ValueError, TypeError, RecursionError, UnicodeDecodeError) as exc:
            # ConsoleRequestError and JSONDecodeError are ValueErrors; a deeply nested body is a RecursionError
            if isinstance(exc, ConsoleRequestError):
                self._json(400, ok=False, field=exc.field, message=f'refused: {exc}')
            else:
                self._json(400, ok=False, field='', message=f'refused: not a JSON request ({type(exc).__name__}: '
                                                            f'{exc!s:.200})')
            return
        self._json(200, **self.console.on_command(action))

    def do_OPTIONS(self) -> None:
        # No CORS pre-flight is ever granted: a foreign page's command never gets as far as the POST.
        self._json(403, ok=False, message='cross-origin requests are not accepted')
