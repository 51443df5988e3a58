"""Who may use the robot's web endpoints: the bridge (rosbridge WebSocket and dashboard) and
the AI server's openpi server. One set of rules for both.

A web page is a stranger. Any page open in a browser on the robot PC may open a WebSocket to
``ws://127.0.0.1:9090`` (browsers do not apply the same-origin policy to WebSockets; they
only say where the page came from, in ``Origin``). An ``Origin: http://evil.example.com``
once switched the robot's mode through the bridge. So, by default:

- a request without ``Origin`` (a non-browser client: roslibpy, openpi-client, curl) is
  allowed;
- a request whose ``Origin`` is the server's own (a page it served: ``http://<host>:<port>``;
  for a loopback server also ``127.0.0.1``, ``localhost`` and ``[::1]`` on that port; for a
  wildcard bind also this machine's names) is allowed;
- any other ``Origin`` is refused at the handshake (HTTP 403, with the reason), unless the
  ``origins`` parameter names it (``http://robot-pc.local:9090``, exactly as the browser
  sends it).

A loopback server also answers only requests whose ``Host`` is a loopback name (or the
host of an allowed origin): a page whose name an attacker rebinds to 127.0.0.1 (DNS
rebinding) sends its own name in ``Host`` and is refused (HTTP 421).

:class:`ConnectionSlots` caps the WebSocket connections a server holds at once: the one over
the cap is refused at the handshake (HTTP 503, with the cap), not accepted and left to
starve the others.
"""

from __future__ import annotations

import asyncio
import socket
from typing import Any
from urllib.parse import urlsplit

from plem_runtime.bus.addresses import is_loopback_host

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
WILDCARD_HOSTS = ("0.0.0.0", "::", "[::]", "")


def normalize_origin(origin: str) -> str:
    """An origin as browsers send it: lowercase, no trailing slash, no default port."""
    text = origin.strip().rstrip("/").lower()
    for scheme, port in (("http://", ":80"), ("https://", ":443")):
        if text.startswith(scheme) and text.endswith(port):
            return text[:-len(port)]
    return text


def _url_host(host: str) -> str:
    host = host.strip()
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def own_origins(host: str, port: int) -> set[str]:
    """The origins of the pages this server serves (``http://<host>:<port>``, and its other
    names: loopback aliases for a loopback bind; those and this machine's names for a
    wildcard bind)."""
    names = {_url_host(host)} if host not in WILDCARD_HOSTS else set()
    if host in WILDCARD_HOSTS or is_loopback_host(host):
        names.update(LOOPBACK_NAMES)
    if host in WILDCARD_HOSTS:
        names.update(n for n in (socket.gethostname(), socket.getfqdn()) if n)
    return {normalize_origin(f"http://{n}:{port}") for n in names}


def _hostname(host_header: str) -> str:
    """The name part of a Host header (``[::1]:9090`` -> ``::1``, ``a:1`` -> ``a``)."""
    return urlsplit(f"//{host_header.strip()}").hostname or ""


class WebAccess:
    """The Origin and Host rules of one server listening on ``host:port``."""

    def __init__(self, host: str, port: int, origins: list[str] | tuple[str, ...] = ()) -> None:
        self.host, self.port = host, port
        self.extra = {normalize_origin(o) for o in origins}
        self.allowed = own_origins(host, port) | self.extra
        self.loopback = host not in WILDCARD_HOSTS and is_loopback_host(host)
        self._hosts = {_hostname(urlsplit(o).netloc) for o in self.extra}

    def refusal(self, headers: Any) -> tuple[int, str] | None:
        """(HTTP status, reason) for a request these rules refuse, or None."""
        try:
            origin, host = headers.get("Origin"), headers.get("Host", "")
        except LookupError:  # websockets' MultipleValuesError: which one would count?
            return 400, "more than one Origin or Host header"
        if origin is not None and normalize_origin(origin) not in self.allowed:
            return 403, (f"origin {origin[:100]!r} is not allowed: a page from another site "
                         "may not use this server. Allowed: requests without Origin, "
                         f"{', '.join(sorted(self.allowed))}. To allow it, add it to this "
                         "component's 'origins' parameter")
        if self.loopback:
            name = _hostname(host)
            if name and not (is_loopback_literal(name) or name in self._hosts):
                return 421, (f"this server listens on loopback and answers loopback names "
                             f"only, not {name[:100]!r} (a name rebound to 127.0.0.1?)")
        return None


def is_loopback_literal(name: str) -> bool:
    """A loopback address or ``localhost``, without resolving anything (a Host header
    naming anything else is not trusted to mean loopback)."""
    import ipaddress

    if name == "localhost" or name.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(name.strip("[]")).is_loopback
    except ValueError:
        return False


class ConnectionSlots:
    """At most ``limit`` connections at once. :meth:`take` is called in the handshake
    (``process_request``); the slot is given back when that connection closes, however it
    ends (a handshake that fails later closes it too)."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.used = 0

    def take(self, connection: Any) -> bool:
        if self.used >= self.limit:
            return False
        self.used += 1
        asyncio.ensure_future(self._give_back(connection))
        return True

    async def _give_back(self, connection: Any) -> None:
        try:
            await connection.wait_closed()
        finally:
            self.used -= 1

    def refusal(self) -> tuple[int, str]:
        return 503, (f"too many connections: this server takes at most {self.limit} at once; "
                     "close one, or raise its 'max_connections' parameter")
