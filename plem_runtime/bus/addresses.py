"""Whether a host or a Zenoh endpoint is loopback: the one test every part uses (the launch's
security warning, the bridge's and the AI server's token rules).

Built on :mod:`ipaddress` after resolving the name: a host is loopback when every address it
resolves to is. A name that does not resolve is not loopback, so the warning shows rather
than hides: a prefix test took ``127.example.com`` for loopback and suppressed it.
"""

from __future__ import annotations

import ipaddress
import socket


def is_loopback_host(host: str) -> bool:
    host = host.strip().strip("[]")
    if not host:
        return False
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except (socket.gaierror, UnicodeError, OSError):
        return False
    addresses = {info[4][0] for info in infos}
    return bool(addresses) and all(
        ipaddress.ip_address(a.split("%", 1)[0]).is_loopback for a in addresses)


def is_loopback_endpoint(endpoint: str) -> bool:
    """``tcp/127.0.0.1:7447``, ``tcp/[::1]:7447``, ``udp/localhost:7447``."""
    rest = endpoint.partition("/")[2] or endpoint
    rest = rest.split("#", 1)[0]
    if rest.startswith("["):
        host = rest[1:rest.find("]")] if "]" in rest else rest
    else:
        host = rest.rpartition(":")[0] if ":" in rest else rest
    return is_loopback_host(host)
