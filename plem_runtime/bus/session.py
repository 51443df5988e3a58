"""Zenoh sessions the runtime's way: explicit endpoints, multicast scouting off, a short lease.

Facts measured with zenoh-python 1.10 that shape these defaults:

- with no ``listen`` key a session listens on every interface: endpoints are always set;
- multicast scouting is on by default: it is turned off unless a user config turns it on;
- the scouting delay would make ``open()`` wait: it is set to 0;
- peers do not forward for each other: components are clients of one router (a star);
- a crashed process's liveliness token disappears at once, a hung one's only when its lease
  expires (10 s by default): the lease is 1 s, so a hung component is noticed quickly;
- zenoh's shared-memory transport leaves ``/dev/shm/<n>.zenoh`` files when a process is
  killed: it is turned off (loopback TCP does not need it).

``Bus`` wraps a session with typed helpers: every put declares its encoding, and every
queryable decodes its request into the declared msgspec type and replies with a typed error
when it cannot.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import queue
import re
import socket
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, TypeVar

import msgspec

from plem_runtime.bus import messages as m
from plem_runtime.errors import ZenohError
from plem_runtime.bus.keys import LOG, KeySpec, key

log = logging.getLogger("plem.bus")
T = TypeVar("T")

DEFAULT_PORT = 7447
DEFAULT_ROUTER = f"tcp/127.0.0.1:{DEFAULT_PORT}"
LEASE_MS = 1000


def make_config(mode: str = "client", *, listen: Iterable[str] = (),
                connect: Iterable[str] = (), user_config: str | Path | None = None):
    """A zenoh.Config for ``mode`` ("client", "peer" or "router")."""
    import zenoh

    if user_config is not None:
        try:
            conf = zenoh.Config.from_file(str(user_config))
        except Exception as exc:
            raise ZenohError(
                f"Cannot read the Zenoh config {user_config}",
                what="A Zenoh JSON5 config file", why=str(exc),
                how="Fix the file (see the zenoh DEFAULT_CONFIG.json5 for the keys)") from None
        if not _has(conf, "scouting/multicast/enabled"):
            conf.insert_json5("scouting/multicast/enabled", "false")
    else:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
    try:
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/delay", "0")
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        connect = list(connect)
        if connect or user_config is None:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        # zenoh's shared-memory transport leaves /dev/shm/<n>.zenoh behind when a process is
        # killed; loopback TCP needs none of it
        conf.insert_json5("transport/shared_memory/enabled", "false")
        conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        conf.insert_json5("transport/link/tx/keep_alive", "4")
    except Exception as exc:
        raise ZenohError(
            "Invalid Zenoh endpoint or setting", what="Endpoints such as tcp/127.0.0.1:7447",
            why=str(exc), how="Check zenoh_listen:= and zenoh_connect:=") from None
    return conf


def _has(conf, path: str) -> bool:
    try:
        return json.loads(conf.get_json(path)) is not None
    except Exception:
        return False


#: Monotonic times of this process's start-up: "main" (node_runtime.run_node entered: the
#: interpreter and the imports are done), "open" and "opened" (the first Zenoh session),
#: "token" (the first liveliness token). With PLEM_STARTUP_TIMES=1 in the environment, the
#: first token prints them, relative to PLEM_SPAWNED_AT (the supervisor's spawn): the
#: breakdown tests/benchmarks/bench_launch.py prints.
STARTUP: dict[str, float] = {}


def _startup_mark(phase: str) -> None:
    STARTUP.setdefault(phase, time.monotonic())


def _print_startup() -> None:
    spawned = os.environ.get("PLEM_SPAWNED_AT")
    if not os.environ.get("PLEM_STARTUP_TIMES") or not spawned:
        return
    t0 = float(spawned)
    logging.getLogger("plem.startup").info(
        "startup: %s", ", ".join(f"{k} +{(v - t0) * 1000:.0f} ms" for k, v in STARTUP.items()))


def open_session(mode: str = "client", *, listen: Iterable[str] = (),
                 connect: Iterable[str] = (), user_config: str | Path | None = None):
    _startup_mark("open")
    import zenoh

    conf = make_config(mode, listen=listen, connect=connect, user_config=user_config)
    try:
        session = zenoh.open(conf)
        _startup_mark("opened")
        return session
    except Exception as exc:
        raise ZenohError(
            f"Cannot open a Zenoh {mode} session",
            what=f"listen {list(listen) or 'nothing'}, connect {list(connect) or 'nothing'}",
            why=re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc)).strip(),
            how=("Is the port already in use (another plem-launch)? Choose another "
                 "zenoh_listen:= port" if mode == "router" else
                 "Is the robot's router up and reachable? Check --connect (or the config's "
                 "connect endpoints); with a security profile, use one of its configs "
                 "(a certificate of its CA, tls/ endpoints)")) from None


#: A queryable handler returns this to stay silent (another process answers the key).
NO_REPLY = object()


class Bus:
    """A session plus typed publish/query helpers for one robot."""

    def __init__(self, session, robot: str) -> None:
        self.session = session
        self.robot = robot
        self._publishers: dict[str, Any] = {}
        self._declared: list[Any] = []
        self._lock = threading.Lock()
        self._executor = None

    @classmethod
    def open(cls, robot: str, *, connect: Iterable[str] = (), listen: Iterable[str] = (),
             mode: str = "client", user_config: str | Path | None = None) -> "Bus":
        return cls(open_session(mode, listen=listen, connect=connect, user_config=user_config),
                   robot)

    @classmethod
    def for_plan(cls, plan, component: str | None = None) -> "Bus":
        """The session a component of ``plan`` uses (its client config under the security
        profile); with ``component``, its log records (INFO and up) are published on
        ``plem/<robot>/log/<component>`` too, rate-limited."""
        bus = cls.open(plan.robot_name, connect=plan.zenoh.connect,
                       user_config=plan.zenoh.client_config)
        if component:
            bus._log_handler = ZenohLogHandler(bus, component)
            logging.getLogger().addHandler(bus._log_handler)
        return bus

    def key(self, spec: KeySpec, **fields: str) -> str:
        return key(spec, self.robot, **fields)

    # publishing ----------------------------------------------------------------------------
    def publisher(self, spec: KeySpec, **fields: str):
        import zenoh

        k = self.key(spec, **fields)
        with self._lock:
            pub = self._publishers.get(k)
            if pub is None:
                pub = self.session.declare_publisher(
                    k, encoding=zenoh.Encoding(spec.encoding),
                    congestion_control=(zenoh.CongestionControl.DROP
                                        if spec.congestion == "drop"
                                        else zenoh.CongestionControl.BLOCK))
                self._publishers[k] = pub
        return pub

    def publish(self, spec: KeySpec, msg: Any, **fields: str) -> None:
        self.publisher(spec, **fields).put(m.encode(msg, spec.encoding))

    def subscribe(self, spec: KeySpec, callback: Callable[[Any], None], **fields: str):
        """Subscribe to ``spec``: ``callback(message)`` for every sample that decodes (others
        are dropped). Returns the subscriber; ``undeclare()`` it when done (or close)."""
        k = self.key(spec, **fields)

        def on_sample(sample) -> None:
            msg = decode_sample(sample, spec)
            if msg is not None:
                callback(msg)

        sub = self.session.declare_subscriber(k, on_sample)
        self._declared.append(sub)
        return sub

    # queryables ----------------------------------------------------------------------------
    def serve(self, spec: KeySpec, handler: Callable[..., Any], *, with_key: bool = False,
              threaded: bool = False, **fields: str):
        """Declare a queryable for ``spec``: ``handler(request) -> reply`` (with ``with_key``,
        ``handler(request, key)`` where key is the queried key expression, for wildcard
        fields such as ``goal_id="*"``). A request that does not decode gets an error reply
        naming the problem; handler exceptions too. A None reply sends an error "not found";
        :data:`NO_REPLY` sends nothing (several processes serve the key, each its own part).
        With ``threaded``, the handler runs in a worker thread (for long calls such as
        executing a motion), so Zenoh's own threads are never held up."""
        import zenoh

        k = self.key(spec, **fields)
        enc = zenoh.Encoding(spec.encoding)

        def on_query(query) -> None:
            if threaded:
                self._pool().submit(handle, query)
            else:
                handle(query)

        def handle(query) -> None:
            try:
                payload = query.payload
                raw = payload.to_bytes() if payload is not None else b""
                request = m.decode(raw or b"{}", spec.message, spec.encoding) \
                    if spec.message is not None else None
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                query.reply_err(m.encode(m.Ack(ok=False, reason=f"bad request: {exc}")),
                                encoding=zenoh.Encoding(m.JSON))
                return
            try:
                reply = handler(request, str(query.key_expr)) if with_key else handler(request)
                payload = None if reply is None or reply is NO_REPLY else \
                    m.encode(reply, spec.encoding)
            except Exception as exc:  # the node stays up; the caller gets the reason
                log.exception("handler for %s failed", k)
                query.reply_err(m.encode(m.Ack(ok=False, reason=f"{type(exc).__name__}: {exc}")),
                                encoding=zenoh.Encoding(m.JSON))
                return
            if reply is NO_REPLY:
                return  # not ours to answer: another queryable on the key will
            if payload is None:
                query.reply_err(m.encode(m.Ack(ok=False, reason="not found")),
                                encoding=zenoh.Encoding(m.JSON))
                return
            query.reply(str(query.key_expr) if with_key else k, payload, encoding=enc)

        q = self.session.declare_queryable(k, on_query)
        self._declared.append(q)
        return q

    def _pool(self):
        with self._lock:
            if self._executor is None:
                from concurrent.futures import ThreadPoolExecutor

                self._executor = ThreadPoolExecutor(max_workers=4,
                                                    thread_name_prefix="bus-worker")
            return self._executor

    def request(self, spec: KeySpec, req: Any, *, timeout: float = 5.0, **fields: str):
        """``get`` a queryable with a typed request; returns the typed reply. Raises
        ZenohError when nothing answers (denied, or no such service) or on an error reply."""
        k = self.key(spec, **fields)
        payload = m.encode(req, spec.encoding) if req is not None else None
        replies = self.session.get(k, payload=payload, timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                return m.decode(reply.ok.payload.to_bytes(), spec.reply, spec.encoding)
            err = reply.err
            try:
                reason = m.decode(err.payload.to_bytes(), m.Ack).reason
            except Exception:
                reason = err.payload.to_bytes().decode(errors="replace")
            raise ZenohError(f"{k} refused the request", what="A reply from the service",
                             why=reason, how="See the reason")
        raise ZenohError(
            f"No reply from {k}", what=f"A running component answering {k}",
            why=f"Nothing answered within {timeout:g} s (denied, or no such service)",
            how="Check that the robot is up (`plem list`) and that you may send commands")

    def token(self, spec: KeySpec, **fields: str):
        if "{instance}" in spec.template:
            fields.setdefault("instance", instance_id())
        tok = self.session.liveliness().declare_token(self.key(spec, **fields))
        self._declared.append(tok)
        if "token" not in STARTUP:
            _startup_mark("token")
            _print_startup()
        return tok

    def close(self) -> None:
        handler = getattr(self, "_log_handler", None)
        if handler is not None:
            logging.getLogger().removeHandler(handler)
            handler.flush()
            handler.close()
            self._log_handler = None
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
        for obj in [*self._publishers.values(), *reversed(self._declared)]:
            try:
                obj.undeclare()
            except Exception:
                pass
        self._publishers.clear()
        self._declared.clear()
        try:
            self.session.close()
        except Exception:
            pass

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@functools.cache
def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", socket.gethostname()) or "host"


def instance_id(pid: int | None = None) -> str:
    """``<host>-<pid>``: which process holds a liveliness token (key-safe characters)."""
    return f"{_host()}-{pid if pid is not None else os.getpid()}"


def client_connect(connect: Iterable[str] | None, config: str | Path | None) -> list[str]:
    """Where a client connects: ``connect`` when given; else the config's own endpoints
    (a security profile's client config names its router); else the default router."""
    if connect:
        return list(connect)
    return [] if config else [DEFAULT_ROUTER]


def decode_sample(sample, spec: KeySpec):
    """A sample's payload as ``spec``'s message, or None when it does not decode."""
    try:
        return m.decode(sample.payload.to_bytes(), spec.message, spec.encoding)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None


class ZenohLogHandler(logging.Handler):
    """Publishes log records on ``plem/<robot>/log/<component>``: a token bucket (20 records/s,
    bursts of 50) so that a log storm cannot flood the network; what it drops is counted in
    the next record that goes out. ``emit`` never raises and never blocks: it only queues the
    record, and a thread of its own publishes it (a record logged in the RT loop costs that
    loop no Zenoh call)."""

    RATE, BURST = 20.0, 50.0
    QUEUE = 100  # records waiting for the publisher thread; beyond, dropped and counted

    def __init__(self, bus: "Bus", component: str, level: int = logging.INFO) -> None:
        super().__init__(level)
        self.bus, self.component = bus, component
        self.tokens, self.last = self.BURST, None
        self.dropped = 0
        self._queue: queue.Queue = queue.Queue(self.QUEUE)
        self._thread = threading.Thread(target=self._publish, name="log-publisher",
                                        daemon=True)
        self._thread.start()

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith("zenoh") or threading.current_thread() is self._thread:
            return  # zenoh's own records, or one logged while publishing: no recursion
        now = time.monotonic()
        if self.last is not None:
            self.tokens = min(self.BURST, self.tokens + (now - self.last) * self.RATE)
        self.last = now
        if self.tokens < 1.0:
            self.dropped += 1
            return
        try:
            msg = m.LogMessage(stamp=record.created, component=self.component,
                               level=record.levelname, message=record.getMessage()[:2000],
                               logger=record.name, dropped=self.dropped)
            self._queue.put_nowait(msg)
        except queue.Full:
            self.dropped += 1
            return
        except Exception:
            return
        self.tokens -= 1.0
        self.dropped = 0

    def _publish(self) -> None:
        while True:
            msg = self._queue.get()
            if msg is None:
                return
            try:
                self.bus.publish(LOG, msg, component=self.component)
            except Exception:
                pass
            finally:
                self._queue.task_done()

    def flush(self, timeout: float = 2.0) -> None:
        """Wait (at most ``timeout``) until every queued record has been published."""
        deadline = time.monotonic() + timeout
        while self._queue.unfinished_tasks and time.monotonic() < deadline and \
                self._thread.is_alive():
            time.sleep(0.005)

    def close(self) -> None:
        try:
            self._queue.put(None, timeout=1.0)
        except Exception:
            pass
        self._thread.join(2.0)
        super().close()
