"""Refuse requests from foreign origins: the viewer's websocket and HTTP server.

Binding to 127.0.0.1 keeps other machines out, not other web pages: a page open in the
user's own browser can open `ws://127.0.0.1:8080` (browsers allow cross-origin websockets)
or reach the port through DNS rebinding (a name of the attacker's that resolves to
127.0.0.1). Every request, the websocket handshake included, is checked here before viser
sees it:

- `Host` must name the server itself: an IP literal, `localhost`, or a host listed in
  `allowed_hosts` (the bind address and the machine's names are added when binding to a
  non-loopback address), with the server's port. A rebinding attacker's name fails this.
- `Origin`, when present (browsers always send it on a websocket handshake and on
  cross-origin requests), must be `http://<the request's Host>`: the viewer's own page.
  Clients that are not browsers (tests, scripts) send none and cannot be driven by a page.
- `Sec-Fetch-Site: cross-site` (a browser's own verdict on a subresource request) is refused.

Refused requests get 403 and never reach viser's handlers. viser builds its websockets
server internally without a hook for this, so `guard_viser_server()` wraps
`websockets.asyncio.server.serve` while a server is being started (under a lock) and adds
the check to its `process_request`.
"""

from __future__ import annotations

import contextlib
import http
import ipaddress
import socket
import threading
from collections.abc import Iterable, Iterator
from urllib.parse import urlsplit

_LOCK = threading.Lock()
_LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost"})


def _split_host(value: str) -> tuple[str, int | None] | None:
    """('host', port) of a Host header value, or None where it does not parse."""
    try:
        parts = urlsplit(f"//{value.strip()}")
        return (parts.hostname or "").lower(), parts.port
    except ValueError:
        return None


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def default_allowed_hosts(bind_host: str) -> frozenset[str]:
    """Host names accepted besides IP literals and localhost: the bind address, and for a
    non-loopback bind the machine's own names."""
    names = {bind_host.lower()} if bind_host else set()
    if bind_host not in ("127.0.0.1", "::1", "localhost"):
        with contextlib.suppress(OSError):
            names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
    return frozenset(n for n in names if n)


def refusal(headers, port: int, allowed_hosts: Iterable[str] = ()) -> str | None:
    """Why a request with these headers must be refused (None: it may pass)."""
    host_value = headers.get("Host")
    if not host_value:
        return "no Host header"
    parsed = _split_host(host_value)
    if parsed is None:
        return f"bad Host header {host_value!r}"
    host, host_port = parsed
    allowed = {h.lower() for h in allowed_hosts} | _LOOPBACK_NAMES
    if not (_is_ip(host) or host in allowed):
        return f"Host {host_value!r} is not this server"
    if host_port is not None and host_port != port:
        return f"Host {host_value!r} names another port than {port}"
    origin = headers.get("Origin")
    if origin is not None:
        parts = urlsplit(origin)
        own = (host, host_port if host_port is not None else 80)
        try:
            theirs = ((parts.hostname or "").lower(), parts.port or 80)
        except ValueError:
            return f"bad Origin {origin!r}"
        if parts.scheme not in ("http", "https") or theirs != own:
            return f"foreign Origin {origin!r}"
    if headers.get("Sec-Fetch-Site") == "cross-site":
        return "a cross-site request"
    return None


def guarded_process_request(inner, allowed_hosts: Iterable[str] = ()):
    """A websockets `process_request` that refuses foreign requests with 403, then calls
    `inner` (viser's static file server; None for none)."""
    allowed = frozenset(allowed_hosts)

    def process_request(connection, request):
        port = connection.local_address[1]
        reason = refusal(request.headers, port, allowed)
        if reason is not None:
            return connection.respond(http.HTTPStatus.FORBIDDEN, f"refused: {reason}\n")
        return None if inner is None else inner(connection, request)

    return process_request


@contextlib.contextmanager
def guard_viser_server(bind_host: str = "127.0.0.1") -> Iterator[None]:
    """While a `viser.ViserServer` is constructed inside this block, its websockets server
    gets the origin check (module doc)."""
    import websockets.asyncio.server as ws_server

    allowed = default_allowed_hosts(bind_host)
    with _LOCK:
        original = ws_server.serve

        def serve(*args, process_request=None, **kwargs):
            return original(
                *args, process_request=guarded_process_request(process_request, allowed), **kwargs
            )

        ws_server.serve = serve
        try:
            yield
        finally:
            ws_server.serve = original
