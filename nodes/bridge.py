"""The bridge process: rosbridge v2 over WebSocket plus the dashboard, on one port.

    python -m nodes.bridge --plan /tmp/wim_launch_<ts>/plan.json
    python -m nodes.bridge --package wim_description --connect tcp/127.0.0.1:7447

Parameters (plem-launch: bridge_host:=, bridge_port:=, or a launch file's parameters):
``host`` (127.0.0.1), ``port`` (9090), ``token_file`` (lines "<token> [operator|monitor]"),
``origins`` (browser origins allowed besides the bridge's own: a page from anywhere else is
refused), and the bounds ``max_connections`` (32), ``max_subscriptions`` (64 per
connection), ``max_inflight`` (4 calls per connection and kind), ``query_timeout`` (10 s),
``execute_timeout`` (120 s). Environment: PLEM_BRIDGE_TOKEN (an operator token),
PLEM_BRIDGE_READONLY_TOKEN (a monitor token). Binding anything but loopback requires a
token. Name mapping: plem_runtime/bridge/__init__.py.
"""

from __future__ import annotations

import asyncio
import errno
import os
import sys
import threading
from pathlib import Path
from typing import Annotated

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus.addresses import is_loopback_host
from plem_runtime.bridge.server import Bridge, BridgeConfig, serve
from plem_runtime.bridge.web_files import WebFiles
from plem_runtime.bus.session import Bus
from plem_runtime.description.controllers_config import DEFAULT_CONTROLLER, load_controllers_config
from plem_runtime.errors import ComponentError, ConfigError
from plem_runtime.launch.node_runtime import NodeContext, run_node

NAME = "bridge"
#: Imported inside functions at every start, which the fork server imports once for all
#: its children (fork_server.top_level_imports): the WebSocket
#: server (bridge.server imports it in serve).
STARTUP_IMPORTS = ("websockets.asyncio.server",)


AtLeastOne = Annotated[int, msgspec.Meta(ge=1)]
Seconds = Annotated[float, msgspec.Meta(gt=0, le=3600)]


class BridgeParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    host: str = "127.0.0.1"  # address to bind; anything but loopback needs a token
    port: int = 9090  # rosbridge's default port
    token_file: str | None = None  # lines "<token> [operator|monitor]"
    #: browser Origins allowed besides the bridge's own (http://<host>:<port>, and the
    #: loopback names for a loopback bridge); clients that send none are always allowed
    origins: list[str] = []
    max_message_bytes: int = 4 * 1024 * 1024  # a bigger frame closes that client
    rate_limit: float = 200.0  # messages per second per client (sustained)
    rate_burst: float = 400.0
    read_only: bool = False  # no client may command the robot, whatever its token
    max_connections: AtLeastOne = 32  # WebSocket clients at once; the next is refused (503)
    max_subscriptions: AtLeastOne = 64  # per connection; the next gets a status error
    max_inflight: AtLeastOne = 4  # calls in flight per connection and kind; the next: refused
    query_timeout: Seconds = 10.0  # s the bridge waits for a read query (plan, IK, FK, lists)
    execute_timeout: Seconds = 120.0  # s it waits for planner/execute (plan and motion)


def load_tokens(params: BridgeParams) -> dict[str, str]:
    tokens: dict[str, str] = {}
    if params.token_file:
        try:
            lines = Path(params.token_file).read_text().splitlines()
        except OSError as exc:
            raise ConfigError(f"Cannot read the bridge token file {params.token_file}",
                              what="A readable file of '<token> [operator|monitor]' lines",
                              why=exc.strerror or str(exc), how="Fix token_file") from None
        for n, line in enumerate(lines, 1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            role = parts[1] if len(parts) > 1 else "operator"
            if role not in ("operator", "monitor"):  # never shown: it may be a token
                raise ConfigError(f"Bad role in {params.token_file}, line {n}",
                                  what="Lines '<token> [operator|monitor]'",
                                  why=f"line {n}: the word after the token is neither operator "
                                      "nor monitor (not shown: a line of this file may hold "
                                      "a token)",
                                  how="Fix the line: the token first, then its role",
                                  file=params.token_file, line=n)
            tokens[parts[0]] = role
    if os.environ.get("PLEM_BRIDGE_TOKEN"):
        tokens[os.environ["PLEM_BRIDGE_TOKEN"]] = "operator"
    if os.environ.get("PLEM_BRIDGE_READONLY_TOKEN"):
        tokens[os.environ["PLEM_BRIDGE_READONLY_TOKEN"]] = "monitor"
    return tokens


def work(ctx: NodeContext) -> int:
    plan, log = ctx.plan, ctx.log
    import logging

    logging.getLogger("websockets").setLevel(logging.WARNING)  # one line per connection
    try:
        params = msgspec.convert(ctx.params, BridgeParams)
    except msgspec.ValidationError as exc:
        raise ConfigError("Invalid parameter for bridge", what="host, port, token_file, read_only, "
                          "origins, max_message_bytes, rate_limit, rate_burst, "
                          "max_connections, max_subscriptions, max_inflight, query_timeout, "
                          "execute_timeout", why=str(exc),
                          how="Fix the bridge parameters") from None
    tokens = load_tokens(params)
    if not is_loopback_host(params.host) and not tokens:
        raise ComponentError(
            f"The bridge refuses to listen on {params.host} without authentication",
            what="A token (PLEM_BRIDGE_TOKEN or token_file) for any address beyond loopback",
            why="No token is configured, so anyone on the network could command the robot",
            how="Set PLEM_BRIDGE_TOKEN (and give clients the token), or keep "
                "bridge_host:=127.0.0.1")
    config = BridgeConfig(host=params.host, port=params.port, tokens=tokens,
                          origins=list(params.origins),
                          max_message_bytes=params.max_message_bytes,
                          read_only=params.read_only, components=list(plan.components),
                          rate_limit=params.rate_limit, rate_burst=params.rate_burst,
                          max_connections=params.max_connections,
                          max_subscriptions=params.max_subscriptions,
                          max_inflight=params.max_inflight, query_timeout=params.query_timeout,
                          execute_timeout=params.execute_timeout,
                          cameras=cameras(plan))
    controllers = [DEFAULT_CONTROLLER]
    if plan.controllers_file:
        try:
            controllers = list(load_controllers_config(plan).controllers) or controllers
        except ConfigError:
            pass
    with Bus.for_plan(plan, NAME) as bus:
        loop = asyncio.new_event_loop()
        bridge = Bridge(bus, plan.robot_name, controllers, plan.joints, loop, config)
        bridge.web = view_files(plan, log)
        stop = asyncio.Event()
        threading.Thread(target=lambda: (ctx.stop.wait(), loop.call_soon_threadsafe(stop.set)),
                         name="stop-relay", daemon=True).start()

        async def main() -> None:
            task = asyncio.ensure_future(serve(bridge, stop))
            await asyncio.sleep(0)
            # listening once serve() is inside the server (no probe connection: websockets
            # before 17 logs a client that connects and closes as a failed handshake)
            while not task.done() and not bridge.listening.is_set():
                await asyncio.sleep(0.01)
            if task.done():
                task.result()
            token = bus.token(keys.ALIVE, component=NAME)
            log.info("bridge ready for robot '%s'%s", plan.robot_name,
                     " (token required)" if tokens else "")
            await task
            token.undeclare()

        try:
            loop.run_until_complete(main())
        except OSError as exc:
            raise ComponentError(
                f"The bridge cannot listen on {params.host}:{params.port}",
                what="A free TCP port for the bridge", why=exc.strerror or str(exc),
                how="Choose another port with bridge_port:= (another robot's bridge may hold "
                    "it)",
                restart_heals=exc.errno == errno.EADDRINUSE) from None  # it may be let go
        finally:
            bridge.close()
            loop.close()
    log.info("bridge stopped")
    return 0


def cameras(plan) -> list[str]:
    """The cameras the plan's camera component renders (none when it is off)."""
    cam = plan.components.get("camera")
    if cam is None or not cam.enabled:
        return []
    names = cam.params.get("cameras") or ["scene"]
    return [n for n in names if isinstance(n, str)]


def view_files(plan, log) -> WebFiles:
    """The 3D view's files: the vendored scripts and the meshes the robot description names
    (resolved once, here; a mesh that cannot be found is drawn as nothing, and said once)."""
    try:
        urdf = Path(plan.urdf_file).read_text()
    except OSError:
        urdf = ""
    web = WebFiles(urdf, own={plan.package: Path(plan.package_path)})
    if web.missing:
        log.warning("3D view: %d mesh(es) not found, drawn as nothing: %s", len(web.missing),
                    ", ".join(web.missing[:3]) + (" ..." if len(web.missing) > 3 else ""))
    return web


def main(argv: list[str] | None = None) -> int:
    return run_node(NAME, argv, work)


if __name__ == "__main__":
    sys.exit(main())
