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

Queryables never run their handlers on Zenoh's threads, and no queryable can take another's
turn: each has a :class:`Lane` of its own (its workers and a bounded queue). zenoh-python 1.10
calls each declared callback from one Python thread of its own, one query after another,
from an unbounded channel. Handlers used to run there (a slow one held every later query of
its key, and the channel grew without bound) or, "threaded", in one pool of four that every
threaded key shared (four IK calls with a huge timeout left no worker for a plan or an
execute). Now the callback only hands the query to its lane, or refuses it at once with a
"busy" error reply when the lane is full. So a flood of slow reads costs its senders answers,
never a command its turn: a command key (``role="command"``: set_mode, cancel, a goal) has a
lane that only its own callers fill.
"""

from __future__ import annotations

import collections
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

from plem_runtime import key_chunks
from plem_runtime.bus import messages as m
from plem_runtime.errors import BusTimeout, PlemError, RequestRefused, ZenohError
from plem_runtime.bus.keys import LOG, KeySpec, key
from plem_runtime.bus.stepwise import collector_paused, decode_stepwise, release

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


def startup_mark(phase: str) -> None:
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
    startup_mark("open")
    import zenoh

    conf = make_config(mode, listen=listen, connect=connect, user_config=user_config)
    try:
        session = zenoh.open(conf)
        startup_mark("opened")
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

#: Requests a lane holds waiting beyond those it runs; one more is refused as busy.
DEFAULT_BACKLOG = 16
#: Workers of a ``threaded`` queryable's lane: the handler may be long (executing a motion,
#: an inference), and four of them ran at once in the pool all threaded handlers shared.
THREADED_WORKERS = 4
#: s that closing a bus waits for the handlers still running (each stops on its own
#: node's stop event) before it closes the session anyway.
CLOSE_WAIT = 3.0


def _normal_priority() -> None:
    """SCHED_OTHER for the calling thread: a lane's worker never inherits the real-time
    policy of a loop thread (the RT driver's FIFO 80, the controller manager's 50)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass


class Lane:
    """Where the handlers of one queryable run: ``workers`` threads of its own (started on
    first use) and at most ``backlog`` requests waiting for them, first come first served.

    :meth:`offer` never blocks and never runs the job: it queues it, or calls ``refuse``
    with the reason at once (the lane is full, or closing). :meth:`close` refuses the jobs
    still waiting and waits, bounded, for those running."""

    def __init__(self, name: str, workers: int = 1, backlog: int = DEFAULT_BACKLOG) -> None:
        if workers < 1 or backlog < 0:
            raise ValueError(f"lane {name}: workers >= 1 and backlog >= 0, got {workers}, "
                             f"{backlog}")
        self.name, self.workers, self.backlog = name, workers, backlog
        self._waiting: collections.deque = collections.deque()
        self._running = 0
        self._threads: list[threading.Thread] = []
        self._cond = threading.Condition()
        self._closed = False

    def offer(self, job: Callable[[], None], refuse: Callable[[str], None]) -> bool:
        """Queue ``job``; True when queued. Otherwise ``refuse(reason)`` was called."""
        with self._cond:
            if self._closed:
                reason = f"stopping: {self.name} takes no more requests"
            elif self._running + len(self._waiting) >= self.workers + self.backlog:
                reason = (f"busy: {self.name} runs {self._running} request(s) and "
                          f"{len(self._waiting)} wait, its most; try again later")
            else:
                self._waiting.append((job, refuse))
                idle = len(self._threads) - self._running
                if idle < len(self._waiting) and len(self._threads) < self.workers:
                    worker = threading.Thread(target=self._work, daemon=True,
                                              name=f"lane {self.name}")
                    self._threads.append(worker)
                    worker.start()
                self._cond.notify()
                return True
        refuse(reason)
        return False

    def _work(self) -> None:
        _normal_priority()
        while True:
            with self._cond:
                while not self._waiting and not self._closed:
                    self._cond.wait()
                if not self._waiting:
                    return
                job = self._waiting.popleft()[0]
                self._running += 1
            try:
                job()
            except Exception:
                log.exception("lane %s: a job failed", self.name)
            finally:
                # a query is answered for good (zenoh's final reply) only once the last
                # reference to it goes: a finished job must not wait here with it
                job = None
                with self._cond:
                    self._running -= 1
                    self._cond.notify_all()

    def close(self, timeout: float = CLOSE_WAIT) -> bool:
        """Refuse what waits, then wait up to ``timeout`` for what runs; True when nothing
        runs any more."""
        with self._cond:
            self._closed = True
            waiting = list(self._waiting)
            self._waiting.clear()
            self._cond.notify_all()
        for _, refuse in waiting:
            try:
                refuse(f"stopping: {self.name} was closed before this request ran")
            except Exception:
                pass
        deadline = time.monotonic() + timeout
        for worker in self._threads:
            if worker is not threading.current_thread():
                worker.join(max(0.0, deadline - time.monotonic()))
        with self._cond:
            return self._running == 0


def check_robot(robot: str) -> str:
    """``robot`` when it can be the ``{robot}`` chunk of every key; else a UsageError naming
    the character and why (plem_runtime.key_chunks): a robot named ``*`` would serve and
    subscribe to the keys of every robot on the router."""
    return key_chunks.check(robot, "robot name",
                            how="Name the robot with letters, digits and '_' only (its "
                                "robot_name:=); a wildcard never names a robot")


def check_controller(controller: str) -> str:
    """``controller`` when it can be the ``{controller}`` chunk of a goal key; else a
    UsageError naming the character and why: ``*`` sent one goal to every controller."""
    return key_chunks.check(controller, "controller name",
                            how="Name a controller of this robot (`plem monitor` lists them); "
                                "a wildcard never names a controller")


class _Matching:
    """A publisher's matching status, as Zenoh's matching listener last reported it."""

    def __init__(self, pub) -> None:
        self._lock = threading.Lock()
        self._version = 0
        self._callbacks: list[Callable[[], None]] = []
        self.now = False
        self._pub = pub
        self.listener = pub.declare_matching_listener(self._changed)
        status = pub.matching_status.matching  # after the listener: no change is lost
        with self._lock:
            if self._version == 0:  # (a change reported meanwhile is newer than this)
                self.now = status

    def _changed(self, status) -> None:
        # the status as it is now, not as reported: two reports on two Zenoh threads may
        # run in either order, and the last to run must not leave the older state behind
        with self._lock:
            self._version += 1
            try:
                self.now = self._pub.matching_status.matching
            except Exception:  # noqa: BLE001 - (a publisher undeclared meanwhile)
                self.now = status.matching
            callbacks = list(self._callbacks)
        for wake in callbacks:
            wake()

    def subscribe(self, wake: Callable[[], None]) -> None:
        with self._lock:
            self._callbacks.append(wake)
        wake()


class Bus:
    """A session plus typed publish/query helpers for one robot (a name that is one key
    chunk: :func:`check_robot`)."""

    def __init__(self, session, robot: str, reports: bool = True) -> None:
        self.session = session
        self.robot = check_robot(robot)
        #: whether Zenoh's matching reports may run here (:meth:`listened`,
        #: :meth:`on_listened`); False in a process that must not run Python at a
        #: stranger's rate (the RT driver's: :meth:`look` only)
        self.reports = reports
        self._publishers: dict[str, Any] = {}
        self._declared: list[Any] = []
        self._lock = threading.Lock()
        self._lanes: list[Lane] = []
        self._heard: dict[Any, _Matching] = {}
        #: the publisher of each key spec without fields, looked up with no key built and
        #: no lock taken (a 100 Hz publication's, a look's: 6 us against 1.7 us)
        self._by_spec: dict[KeySpec, Any] = {}

    @classmethod
    def open(cls, robot: str, *, connect: Iterable[str] = (), listen: Iterable[str] = (),
             mode: str = "client", user_config: str | Path | None = None) -> "Bus":
        check_robot(robot)  # before a session is opened for it
        return cls(open_session(mode, listen=listen, connect=connect, user_config=user_config),
                   robot)

    @classmethod
    def for_plan(cls, plan, component: str | None = None, reports: bool = True) -> "Bus":
        """The session a component of ``plan`` uses (its client config under the security
        profile); with ``component``, its log records (INFO and up) are published on
        ``plem/<robot>/log/<component>`` too, rate-limited."""
        bus = cls.open(plan.robot_name, connect=plan.zenoh.connect,
                       user_config=plan.zenoh.client_config)
        bus.reports = reports
        if component:
            bus._log_handler = ZenohLogHandler(bus, component)
            logging.getLogger().addHandler(bus._log_handler)
        return bus

    def key(self, spec: KeySpec, **fields: str) -> str:
        """The key of ``spec`` for this robot. A ``controller`` field must be one key chunk
        (plem_runtime.key_chunks), as the robot: it comes from callers and from requests
        (an execute's or an AI start's controller), and ``*`` or ``**`` reached every
        controller of the robot with one goal."""
        if "controller" in fields:
            check_controller(fields["controller"])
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

    def listened(self, spec: KeySpec, **fields: str) -> bool:
        """Whether any subscriber (anywhere on the network, a wildcard one too) matches
        ``spec``'s key now: Zenoh's matching status of its publisher, kept up to date by a
        matching listener, so a look is a dict lookup. A periodic publication nobody listens
        to need be neither built nor serialised (issue 31: the idle stack's joint_states,
        robot_state and tf); a subscriber that appears is matched within milliseconds
        (measured 2 ms through the router), before the next period."""
        matching = self._heard.get((spec, *sorted(fields.items())) if fields else spec)
        if matching is None:
            matching = self._matching(spec, fields)
        return matching.now

    def look(self, spec: KeySpec, **fields: str) -> bool:
        """Whether any subscriber matches ``spec``'s key now, asked of Zenoh at this call
        (2-6 us; about 30 us on a cold cache), with no matching listener. A listener's
        reports run Python on a Zenoh thread for every subscriber that comes or goes,
        anyone's: in the RT driver's process they took the GIL from the loop (a stranger's
        subscribers coming and going 10,000-12,500 times in 10 s: the loop's period-error
        p99 48-52 -> 137-389 us). A process that must not run Python at a stranger's rate
        looks at a rate of its own instead (``reports=False`` holds it to that)."""
        return self._publisher_of(spec, fields).matching_status.matching

    def _publisher_of(self, spec: KeySpec, fields: dict):
        pub = None if fields else self._by_spec.get(spec)
        if pub is None:
            pub = self.publisher(spec, **fields)
            if not fields:
                self._by_spec[spec] = pub
        return pub

    def on_listened(self, spec: KeySpec, wake: Callable[[], None], **fields: str) -> None:
        """``wake()`` on every change of :meth:`listened` (from a Zenoh thread), and once
        now. A wake-up only: read :meth:`listened` for the state (two reports on two Zenoh
        threads may arrive in either order)."""
        self._matching(spec, fields).subscribe(wake)

    def _matching(self, spec: KeySpec, fields: dict) -> "_Matching":
        if not self.reports:
            raise RuntimeError(
                f"a matching listener for {spec.template} on a bus that takes no reports: "
                "each would run Python for every subscriber that comes or goes, anyone's; "
                "use Bus.look at a rate of the caller's own")
        cache_key = (spec, *sorted(fields.items())) if fields else spec
        pub = self.publisher(spec, **fields)
        with self._lock:
            matching = self._heard.get(cache_key)
            if matching is None:
                matching = _Matching(pub)
                self._declared.append(matching.listener)
                self._heard[cache_key] = matching
        return matching

    def publish(self, spec: KeySpec, msg: Any, **fields: str) -> None:
        """Publish ``msg`` on ``spec``'s key. A key that names one goal (a ``{goal_id}``
        field: a goal's feedback and result) is put without a declared publisher: a
        publisher kept per goal was never undeclared, and each one a Zenoh router keeps
        (about 3 KB each, undeclared or not: the router's key-expression state) made
        plem-launch, the router, grow by 1.5-1.9 MB/min while a policy streamed 6 goals a
        second, and the controller manager too (issue 31). An undeclared put on a new key
        leaves nothing behind."""
        if "{goal_id}" in spec.template:
            self.put_once(spec, msg, **fields)
            return
        self._publisher_of(spec, fields).put(m.encode(msg, spec.encoding))

    def put_once(self, spec: KeySpec, msg: Any, **fields: str) -> None:
        """``msg`` on ``spec``'s key with no publisher declared (nor kept)."""
        import zenoh

        self.session.put(self.key(spec, **fields), m.encode(msg, spec.encoding),
                         encoding=zenoh.Encoding(spec.encoding),
                         congestion_control=(zenoh.CongestionControl.DROP
                                             if spec.congestion == "drop"
                                             else zenoh.CongestionControl.BLOCK))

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
              threaded: bool = False, workers: int | None = None,
              backlog: int = DEFAULT_BACKLOG, **fields: str):
        """Declare a queryable for ``spec``: ``handler(request) -> reply`` (with ``with_key``,
        ``handler(request, key)`` where key is the queried key expression, for wildcard
        fields such as ``goal_id="*"``). A request that does not decode gets an error reply
        naming the problem; handler exceptions too. A None reply sends an error "not found";
        :data:`NO_REPLY` sends nothing (several processes serve the key, each its own part).

        The handler runs in the queryable's own :class:`Lane`: ``workers`` threads (1, or
        :data:`THREADED_WORKERS` with ``threaded``, for long calls such as executing a
        motion) and ``backlog`` requests waiting; one more gets a "busy" error reply at
        once. Zenoh's own threads never run a handler."""
        import zenoh

        k = self.key(spec, **fields)
        enc = zenoh.Encoding(spec.encoding)
        lane = Lane(k, workers or (THREADED_WORKERS if threaded else 1), backlog)
        with self._lock:
            self._lanes.append(lane)

        def on_query(query) -> None:
            lane.offer(lambda: handle(query), lambda reason: refuse(query, reason))

        def refuse(query, reason: str) -> None:
            try:
                query.reply_err(m.encode(m.Ack(ok=False, reason=reason)),
                                encoding=zenoh.Encoding(m.JSON))
            except Exception as exc:  # the session closed under it: nobody to tell
                log.debug("could not refuse a query on %s: %s", k, exc)

        def handle(query) -> None:
            if not spec.stepwise:
                answer(query)
                return
            # a large request is many objects: the collector waits until they are freed (a
            # step at a time), or its passes over them would hold the GIL for tens of ms
            with collector_paused():
                request = answer(query)
                if request is not None:
                    release(getattr(request, spec.stepwise))

        def answer(query):
            """Decode, handle and reply; the request (to be freed), or None."""
            try:
                payload = query.payload
                if payload is not None and len(payload) > spec.max_bytes:
                    refuse(query, f"the request is {len(payload)} bytes, more than the "
                                  f"{spec.max_bytes} this key takes")
                    return
                raw = payload.to_bytes() if payload is not None else b""
                request = None if spec.message is None else \
                    decode_stepwise(raw, spec.message, spec.stepwise) \
                    if spec.stepwise and spec.encoding == m.JSON else \
                    m.decode(raw or b"{}", spec.message, spec.encoding)
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                refuse(query, f"bad request: {exc}")
                return None
            try:
                reply = handler(request, str(query.key_expr)) if with_key else handler(request)
                payload = None if reply is None or reply is NO_REPLY else \
                    m.encode(reply, spec.encoding)
            except Exception as exc:  # the node stays up; the caller gets the reason
                log.exception("handler for %s failed", k)
                refuse(query, f"{type(exc).__name__}: {exc}")
                return request
            if reply is NO_REPLY:
                return request  # not ours to answer: another queryable on the key will
            if payload is None:
                refuse(query, "not found")
                return request
            query.reply(str(query.key_expr) if with_key else k, payload, encoding=enc)
            return request

        q = self.session.declare_queryable(k, on_query)
        self._declared.append(q)
        return q

    def stop_serving(self, timeout: float = CLOSE_WAIT) -> None:
        """Every queryable refuses new requests and those waiting ("stopping"); waits up to
        ``timeout`` in all for the handlers still running (a node's handlers end on its
        stop event). Named when some still run: the session closes under them."""
        with self._lock:
            lanes, self._lanes = self._lanes, []
        deadline = time.monotonic() + timeout
        stuck = [lane.name for lane in lanes
                 if not lane.close(max(0.0, deadline - time.monotonic()))]
        if stuck:
            log.warning("handlers still running after %g s: %s", timeout, ", ".join(stuck))

    def request(self, spec: KeySpec, req: Any, *, timeout: float = 5.0, **fields: str):
        """``get`` a queryable with a typed request; returns the typed reply. Raises
        BusTimeout when nothing answers (denied, or no such service), RequestRefused on an
        error reply (both are ZenohErrors)."""
        k = self.key(spec, **fields)
        problem = m.nonfinite(req) if spec.encoding == m.JSON else None
        if problem:
            raise PlemError(f"A request to {k} holds a number JSON cannot carry",
                            what="Finite numbers in every field", why=problem,
                            how="Give a number (NaN and infinity would be sent as null)")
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
            raise RequestRefused(f"{k} refused the request", what="A reply from the service",
                                 reason=reason, how="See the reason")
        raise BusTimeout(
            f"No reply from {k}", what=f"A running component answering {k}",
            why=f"Nothing answered within {timeout:g} s (denied, or no such service)",
            how="Check that the robot is up (`plem list`) and that you may send commands")

    def token(self, spec: KeySpec, **fields: str):
        if "{instance}" in spec.template:
            fields.setdefault("instance", instance_id())
        tok = self.session.liveliness().declare_token(self.key(spec, **fields))
        self._declared.append(tok)
        if "token" not in STARTUP:
            startup_mark("token")
            _print_startup()
        return tok

    def close(self) -> None:
        handler = getattr(self, "_log_handler", None)
        if handler is not None:
            logging.getLogger().removeHandler(handler)
            handler.flush()
            handler.close()
            self._log_handler = None
        self.stop_serving()
        for obj in [*self._publishers.values(), *reversed(self._declared)]:
            try:
                obj.undeclare()
            except Exception:
                pass
        self._publishers.clear()
        self._by_spec.clear()
        self._declared.clear()
        self._heard.clear()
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
