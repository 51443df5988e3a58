"""What every command that joins a robot's Zenoh network shares: the ``--connect`` and
``--config`` options, and the client session they open (``plem list``, ``echo``, ``hz``,
``monitor``, ``restart``, ``record``, ``play``)."""

from __future__ import annotations

from plem_runtime.bus.session import DEFAULT_ROUTER, client_connect, open_session


def add_client_options(p) -> None:
    """``--connect ENDPOINT`` (repeatable) and ``--config FILE`` on the parser ``p``."""
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"a router to connect to (default {DEFAULT_ROUTER}); repeatable")
    p.add_argument("--config", metavar="FILE",
                   help="a Zenoh client config (JSON5), e.g. a security profile's "
                        "monitor.json5")


def client_session(args):
    """A Zenoh client session to the routers ``args`` name (``--connect``, ``--config``)."""
    return open_session("client", connect=client_connect(args.connect, args.config),
                        user_config=args.config)
