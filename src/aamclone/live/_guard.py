"""Who may use ``aamclone live``'s server: Host allow-list, Origin check and token.

The same protections Jupyter's server puts on a local server that a browser can reach:

- **Host**: a request is served only under a name the server answers to (``127.0.0.1``,
  ``localhost``, ``[::1]``, the ``--host`` given, ``--allow-host`` names; with a wildcard
  ``--host`` also this machine's own names and addresses), on its own port. A page of another
  site whose name an attacker resolves to 127.0.0.1 (DNS rebinding) arrives with its own name in
  ``Host`` and is refused (400) before any handler runs.
- **Origin**: a request or WebSocket upgrade that a browser sends from another page carries that
  page's ``Origin``; only the server's own origin (the scheme and the ``Host`` asked for) passes
  (HTTP 403; a WebSocket is closed with 1008, policy violation, before any message). Requests
  without an ``Origin`` come from programs (OBS, curl), not from other sites' pages.
- **Token**: when one is set, every route needs it, as ``?token=...``, an ``Authorization: token
  ...`` (or ``Bearer``) header; the page passes on the one in its own URL (401 otherwise).

Everything here is plain ASGI, so it guards HTTP, the MJPEG streams and the WebSocket alike.
"""

from __future__ import annotations

import hmac
import html
import ipaddress
import json
import secrets
import socket
from dataclasses import dataclass, field
from urllib.parse import parse_qs, urlsplit

__all__ = ["Guard", "GuardMiddleware", "is_loopback", "is_wildcard", "new_token"]

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "::1")


def new_token() -> str:
    """A fresh random token (32 URL-safe characters)."""
    return secrets.token_urlsafe(24)


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address, IPv6 with or without brackets) is this machine
    only."""
    host = host.strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def is_wildcard(host: str) -> bool:
    """Whether binding to ``host`` listens on every interface (``0.0.0.0``, ``::``)."""
    try:
        return ipaddress.ip_address(host.strip("[]")).is_unspecified
    except ValueError:
        return False


def _own_names() -> set[str]:
    """This machine's host names and addresses (what a LAN peer puts in ``Host``)."""
    names: set[str] = set()
    for name in {socket.gethostname(), socket.getfqdn()}:
        if not name:
            continue
        names.add(name.lower())
        try:
            names.update(info[4][0].lower() for info in socket.getaddrinfo(name, None))
        except OSError:
            pass
    return names


def _split_host(value: str) -> tuple[str, int | None] | None:
    """``(name, port)`` of a ``Host`` header value (``[v6]:port``, ``name:port``, ``name``);
    None if malformed."""
    value = value.strip().lower()
    if not value:
        return None
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return None
        name, rest = value[1:end], value[end + 1 :]
        if rest and not rest.startswith(":"):
            return None
        port_text = rest[1:] if rest else ""
    elif value.count(":") == 1:
        name, port_text = value.split(":")
    elif ":" in value:
        return None  # an IPv6 address in Host must be bracketed
    else:
        name, port_text = value, ""
    if not port_text:
        return name, None
    if not port_text.isdigit():
        return None
    return name, int(port_text)


@dataclass
class Guard:
    """The rules: the names and port served, and the token (None: no token needed).

    ``port`` None accepts any port (an app run by a caller who has not said where it listens).
    """

    host: str = "127.0.0.1"
    port: int | None = None
    token: str | None = None
    allow_hosts: tuple[str, ...] = ()
    names: set[str] = field(init=False)

    def __post_init__(self) -> None:
        names = {*LOOPBACK_NAMES, *(h.strip("[]").lower() for h in self.allow_hosts)}
        if is_wildcard(self.host):
            names |= _own_names()
        else:
            names.add(self.host.strip("[]").lower())
        self.names = names

    def urls(self, names: list[str]) -> tuple[str, list[str]]:
        """The page's URL to open and each stream's (``source``, then ``names``: for OBS),
        with the token; a wildcard host is given as this machine's name."""
        host = socket.gethostname() if is_wildcard(self.host) else self.host
        base = f"http://{'[' + host + ']' if ':' in host else host}:{self.port}"
        query = f"?token={self.token}" if self.token else ""
        return f"{base}/{query}", [f"{base}/mjpeg/{n}{query}" for n in ["source", *names]]

    def check_host(self, value: str | None) -> str | None:
        """None if the ``Host`` header ``value`` names this server, else why not."""
        parts = _split_host(value or "")
        if parts is None:
            return f"bad Host header {value!r}"
        name, port = parts
        if name not in self.names:
            return (f"Host {value!r} is not a name this server answers to (give "
                    "--allow-host NAME to add one)")
        if self.port is not None and (port if port is not None else 80) != self.port:
            return f"Host {value!r} is not this server's port {self.port}"
        return None

    def check_origin(self, origin: str | None, host: str | None) -> str | None:
        """None if ``origin`` is absent (not a browser page) or the server's own, else why."""
        if origin is None:
            return None
        parts = urlsplit(origin)
        if parts.scheme not in ("http", "https") or not parts.netloc \
                or parts.netloc.lower() != (host or "").lower():
            return f"requests from {origin!r} are not allowed (only from this server's own page)"
        return None

    def check_token(self, query: str, authorization: str | None) -> str | None:
        """None if no token is needed or the right one is given, else why not."""
        if self.token is None:
            return None
        given = parse_qs(query).get("token", [None])[-1]
        if given is None and authorization:
            scheme, _, value = authorization.partition(" ")
            if scheme.lower() in ("token", "bearer"):
                given = value.strip()
        if given is None:
            return ("a token is needed: open the URL that aamclone live printed (with "
                    "?token=...)")
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            return "wrong token: open the URL that aamclone live printed"
        return None

    def check(self, scope: dict) -> tuple[int, str] | None:
        """``(status, message)`` refusing an ASGI ``scope``, or None to serve it."""
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers", [])}
        host = headers.get("host")
        why = self.check_host(host)
        if why:
            return 400, why
        why = self.check_origin(headers.get("origin"), host)
        if why:
            return 403, why
        why = self.check_token(scope.get("query_string", b"").decode("latin-1"),
                               headers.get("authorization"))
        if why:
            return 401, why
        return None


class GuardMiddleware:
    """ASGI middleware refusing what ``guard`` refuses, before the app sees it."""

    def __init__(self, app, guard: Guard) -> None:
        self.app, self.guard = app, guard

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        refused = self.guard.check(scope)
        if refused is None:
            return await self.app(scope, receive, send)
        status, message = refused
        if scope["type"] == "websocket":
            # Refused at the handshake: the browser sees the close, never a message.
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008, "reason": message[:120]})
            return
        accept = dict(scope.get("headers", [])).get(b"accept", b"")
        if b"text/html" in accept:  # a person at a browser: a page that says what to do
            body = (f"<!doctype html><title>aamclone live</title><p>{html.escape(message)}"
                    "</p>").encode()
            kind = b"text/html; charset=utf-8"
        else:
            body, kind = json.dumps({"error": message}).encode(), b"application/json"
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", kind),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})
