"""The rosbridge v2 server: one asyncio loop, the ``websockets`` library for the protocol
(no framing by hand), msgspec for JSON, Zenoh through the bus.

Per connection (:class:`Session`): subscriptions with ``throttle_rate`` (ms between
messages), ``queue_length`` (messages kept while the client is slow; older ones are dropped)
and ``fragment_size``; service calls answered with ``service_response`` (``values`` and
``result``); FollowJointTrajectory goals with ``action_feedback`` and ``action_result``
(integer ``status``: 4 succeeded, 5 canceled, 6 aborted; boolean ``result``); ``status``
messages only at or above the level the client set with ``set_level`` (default ``error``);
incoming ``fragment`` ops reassembled. Text frames only (roslibpy has no binary frames).

Security: a token (file or environment) may be required; a client authenticates with the
``auth`` op (``mac`` or ``token``), an ``Authorization: Bearer`` header, a ``?token=`` in the
URL or the cookie the dashboard gets when it is opened with one. With tokens, the dashboard,
``/web/`` and the meshes need one too (``/healthz`` does not). Read-only tokens may subscribe
and call read services, never command. A browser page is a stranger: a foreign ``Origin`` is
refused at the handshake unless ``origins`` names it (:mod:`plem_runtime.bus.web_access`).
A client that sends malformed JSON, a frame above ``max_message_bytes`` or more than its
rate allows is closed, with a reason; nobody else is affected.

Bounded (the numbers are :class:`BridgeConfig`'s): connections (the next is refused at the
handshake, 503), subscriptions per connection (the next gets a ``status`` error), calls in
flight per connection and kind (the next is answered at once with the reason). A call never
holds up the connection's next message: each runs as a task, in a thread pool of its kind,
so that nothing can fill what a command needs:

- commands (``set_mode``, ``robot_mode_command``: the e-stop path) have a pool of their
  own, and ``cancel_action_goal`` another (a hung controller manager holds up no e-stop);
- goals and state changes (``send_action_goal``, ``joint_trajectory``,
  ``switch_controller``, ``planner/execute``) have theirs;
- reads and slow queries (the planner's plan, IK, FK, the controller manager's lists, a
  latched topic's first message) have one per role: a monitor token's connections can fill
  only the monitors' pool. ``rosapi`` and ``joint_limits`` are answered on the loop.

Every time the bridge waits is its own, never the client's: a read query at most
``query_timeout`` (10 s), ``planner/execute`` at most ``execute_timeout`` (120 s: the motion
runs meanwhile), a command 5 s. The IK ``timeout`` a client gives is capped at
:data:`IK_TIMEOUT_MAX`. Meshes and the 3D view's scripts are read off the event loop, in a
pool of their own, at most ``web_files.MAX_FILE_BYTES`` each.
"""

from __future__ import annotations

import asyncio
import collections
import hmac
import logging
import math
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, NamedTuple
from urllib.parse import parse_qs, quote, unquote, urlsplit

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.goal_parts import request_goal
from plem_runtime.bus.web_access import ConnectionSlots, WebAccess
from plem_runtime.errors import ZenohError
from plem_runtime.ros2 import conversions as conv
from plem_runtime.bridge.web_files import FileTooLarge, WebFiles, content_type
from plem_runtime.ros2 import ros_messages as ros
from plem_runtime.ros2 import topics

log = logging.getLogger("plem.bridge")
LEVELS = {"info": 0, "warning": 1, "error": 2, "none": 3}
DASHBOARD = Path(__file__).with_name("dashboard.html")


#: the kinds of call, each with its own thread pool (queries: one per role). COMMAND is a
#: mode change (the RT driver: set_mode, robot_mode_command, the e-stop); CANCEL a goal's
#: cancel (the controller manager: a hung one must not hold up an e-stop)
COMMAND, CANCEL, MOTION, QUERY, LOCAL = "command", "cancel", "motion", "query", "local"
#: threads per pool. Commands and cancels are quick (one Zenoh request each) and never wait
#: behind anything else; goals wait for their acceptance, execute for its motion; queries
#: wait for the planner, and monitors get fewer than operators.
POOL_THREADS = {COMMAND: 2, CANCEL: 2, MOTION: 4, f"{QUERY}/operator": 4,
                f"{QUERY}/monitor": 2, "files": 2}
#: s: the longest IK a client may ask for (MoveIt's kinematics_solver_timeout is 5 ms by
#: default; an unreachable pose with timeout 1e6 once held a planner worker for good)
IK_TIMEOUT_MAX = 1.0
#: s: the bridge's wait for a command (set_mode, cancel) and a goal's acceptance
COMMAND_TIMEOUT = 5.0
#: bytes: the smallest fragment_size honoured (a smaller one is raised to it): one
#: character per fragment made every message a hundred
MIN_FRAGMENT = 1024
#: goals one connection has running at once (a new goal preempts the controller's last,
#: so more are goals whose result has not come back yet)
MAX_GOALS = 16
#: messages waiting to be sent to a slow client before its feedback is dropped (results
#: and status messages are never dropped)
MAX_PENDING_POSTS = 256
DASHBOARD_PATHS = ("/", "/index.html", "/dashboard")


@dataclass
class BridgeConfig:
    host: str = "127.0.0.1"
    port: int = 9090  # rosbridge's default
    tokens: dict[str, str] = field(default_factory=dict)  # token -> operator | monitor
    #: browser Origins allowed besides the bridge's own (http://<host>:<port> and its
    #: loopback names); a request without Origin (not a browser) is always allowed
    origins: list[str] = field(default_factory=list)
    max_message_bytes: int = 4 * 1024 * 1024
    rate_limit: float = 200.0  # messages per second a client may send (sustained)
    rate_burst: float = 400.0
    #: A read-only bridge (a monitoring station): no client may command, whatever its token.
    read_only: bool = False
    #: The robot's components, for rosapi/nodes (the plan's, in start order).
    components: list[str] = field(default_factory=list)
    #: WebSocket connections at once (a dashboard tab holds 2); the next is refused (503)
    max_connections: int = 32
    #: subscriptions per connection; the next gets a status error
    max_subscriptions: int = 64
    #: calls in flight per connection and kind (command, motion, query); the next is
    #: answered at once with the reason
    max_inflight: int = 4
    #: s the bridge waits for a read query (the planner's plan, IK, FK; the lists)
    query_timeout: float = 10.0
    #: s it waits for planner/execute (plan, then the motion to its end)
    execute_timeout: float = 120.0
    #: The cameras the plan's camera component renders: an image topic each.
    cameras: list[str] = field(default_factory=list)


class Service(NamedTuple):
    type: str
    handler: Callable[[dict], dict]
    kind: str  # COMMAND, MOTION, QUERY or LOCAL

    @property
    def changes(self) -> bool:
        """Whether it changes the robot's state (refused to a monitor)."""
        return self.kind in (COMMAND, MOTION)


@dataclass
class Route:
    """A topic name the bridge answers: its catalogue entry with the key's fields filled in
    and, for a topic clients publish to, the handler and the pool it runs in."""
    topic: topics.TopicSpec
    #: the key's fields besides the robot (``*`` for every one), e.g. a controller's goals
    fields: dict[str, str] = field(default_factory=dict)
    command: Callable[[dict], str | None] | None = None  # for topics clients publish to
    kind: str = MOTION  # a command topic's pool (the mode command: COMMAND)

    @property
    def type(self) -> str:
        return self.topic.type

    @property
    def spec(self) -> keys.KeySpec | None:
        """What it subscribes to (None: a command topic)."""
        return None if self.topic.publish else self.topic.key

    @property
    def latched(self) -> keys.KeySpec | None:
        return self.topic.latched


@dataclass
class Subscription:
    sid: str | None
    topic: str  # exactly as the client wrote it
    throttle: float  # s
    queue: collections.deque
    fragment_size: int | None = None
    last_sent: float = 0.0
    queued: int = 0  # bytes in ``queue``

    def put(self, data: bytes) -> None:
        """Queue ``data``; the oldest go while the queue holds more than QUEUE_MAX_BYTES (the
        newest always stays): queue_length is the client's, up to 1000 messages, and a
        camera's frames are 200 KB each as JSON."""
        if len(self.queue) == self.queue.maxlen:
            self.queued -= len(self.queue[0])
        self.queue.append(data)
        self.queued += len(data)
        while len(self.queue) > 1 and self.queued > QUEUE_MAX_BYTES:
            self.queued -= len(self.queue.popleft())

    def take(self) -> bytes:
        """The next message to send: the oldest, or when throttled only the newest."""
        if self.throttle:
            data = self.queue.pop()
            self.queue.clear()  # throttled: only the latest matters
            self.queued = 0
        else:
            data = self.queue.popleft()
            self.queued -= len(data)
        return data


#: bytes a subscription keeps queued for a slow client (its queue_length counts messages).
QUEUE_MAX_BYTES = 32 * 1024 * 1024


def _norm(name: str) -> str:
    return name.lstrip("/")


class Bridge:
    """The catalogue of names and the Zenoh side, shared by every session."""

    def __init__(self, bus, robot: str, controllers: list[str], joints: list,
                 loop: asyncio.AbstractEventLoop, config: BridgeConfig) -> None:
        self.bus = bus
        self.robot = robot
        self.loop = loop
        self.config = config
        self.joints = joints
        #: the 3D view's files (set by the node from the robot description), or None
        self.web: WebFiles | None = None
        #: set once the server accepts connections
        self.listening = asyncio.Event()
        self.sessions: set[Session] = set()
        self._zsubs: dict[str, Any] = {}
        self._listeners: dict[str, set[Session]] = collections.defaultdict(set)
        self.pools = {name: ThreadPoolExecutor(n, thread_name_prefix=f"bridge-{name}")
                      for name, n in POOL_THREADS.items()}
        self.access = WebAccess(config.host, config.port, config.origins)
        self.slots = ConnectionSlots(config.max_connections)
        #: HTTP requests at once (the dashboard's files): each holds a file until it is sent
        self.http_slots = ConnectionSlots(16)
        from plem_runtime.client import RobotClient

        self.client = RobotClient(robot, bus=bus, timeout=COMMAND_TIMEOUT)
        self.topics: dict[str, Route] = self._routes(controllers)
        self._latched: dict[str, bytes] = {}
        self._latched_waiting: dict[str, set[Session]] = {}
        self.services: dict[str, Service] = self._services()
        action = topics.FOLLOW_JOINT_TRAJECTORY
        self.actions = {_norm(action.bridge.format(robot=robot, controller=c)): c
                        for c in controllers}
        self.action_type = action.type

    def _routes(self, controllers: list[str]) -> dict[str, Route]:
        """The catalogue's bridge topics by name (without the leading ``/``): a name with a
        ``{controller}`` once per controller, with a ``{name}`` (a camera's image) once per
        camera."""
        values = {"controller": controllers, "name": list(self.config.cameras)}
        routes: dict[str, Route] = {}
        for t in topics.bridge_topics():
            every: list[dict[str, str]] = [{}]
            for f in t.name_fields(t.bridge):
                every = [{**fields, f: v} for fields in every for v in values[f]]
            for fields in every:
                name = _norm(t.bridge.format(robot=self.robot, **fields))
                routes[name] = Route(t, {**fields, **{f: "*" for f in t.wild}},
                                     *self._command(t, fields.get("controller")))
        return routes

    def _command(self, t: topics.TopicSpec, controller: str | None):
        """A published topic's handler and pool (the mode command: the commands' own)."""
        if t is topics.MODE_COMMAND:
            return self._mode_command, COMMAND
        if t is topics.JOINT_TRAJECTORY:
            return (lambda msg: self._trajectory_command(controller, msg)), MOTION
        return None, MOTION

    def _services(self) -> dict[str, Service]:
        """The catalogue's services by name, each with its handler and pool."""
        handlers = self._service_handlers()
        return {_norm(sv.bridge.format(robot=self.robot)): Service(sv.type, *handlers[sv])
                for sv in topics.SERVICES}

    def _service_handlers(self) -> dict:
        """Each catalogue service's handler and the pool it runs in (reads in the query
        pools, mode changes in the commands', state changes in the goals')."""
        qt = self.config.query_timeout

        def ask(sv: topics.ServiceSpec, convert):
            return lambda a: convert(self.bus.request(sv.key, m.EmptyRequest(), timeout=qt))

        def planner(sv: topics.ServiceSpec, timeout: float | None = None):
            return lambda a: self._planner(sv.key, a, timeout)
        t = topics
        return {
            t.LIST_CONTROLLERS: (ask(t.LIST_CONTROLLERS, conv.list_controllers), QUERY),
            t.LIST_HARDWARE: (ask(t.LIST_HARDWARE, conv.list_hardware), QUERY),
            t.SWITCH_CONTROLLER: (self._switch, MOTION),
            t.SET_MODE: (self._set_mode, COMMAND),
            t.JOINT_LIMITS: (self._joint_limits, LOCAL),
            t.PLAN: (planner(t.PLAN), QUERY),
            t.EXECUTE: (planner(t.EXECUTE, self.config.execute_timeout), MOTION),
            t.IK: (planner(t.IK), QUERY),
            t.FK: (planner(t.FK), QUERY),
            t.NAMED_STATES: (planner(t.NAMED_STATES), QUERY),
            t.ROSAPI_TOPICS: (self._rosapi_topics, LOCAL),
            t.ROSAPI_SERVICES: (lambda a: {"services": ["/" + s for s in self.services]}, LOCAL),
            t.ROSAPI_TOPIC_TYPE: (self._topic_type, LOCAL),
            t.ROSAPI_SERVICE_TYPE: (self._service_type, LOCAL),
            t.ROSAPI_GET_TIME: (self._get_time, LOCAL),
            t.ROSAPI_NODES: (lambda a: {"nodes": [f"/{self.robot}/{n}"
                                                  for n in self.config.components]}, LOCAL),
            t.ROSAPI_ACTION_SERVERS: (lambda a: {"action_servers": [
                "/" + x for x in self.actions]}, LOCAL),
        }

    def check_token(self, token: str) -> str | None:
        """The role of ``token`` (operator or monitor), or None; constant-time compare."""
        for known, role in self.config.tokens.items():
            if hmac.compare_digest(known.encode(), token.encode()):
                return role
        return None

    @property
    def cookie(self) -> str:
        """The dashboard's cookie, named after the port (cookies are not per port: two
        robots' bridges on one host must not share one)."""
        return f"plem_bridge_{self.config.port}"

    def request_token(self, headers, query: dict[str, list[str]]) -> tuple[str | None, str]:
        """The token a request carries and where: an ``Authorization: Bearer`` header, a
        ``?token=`` query parameter or the dashboard's cookie; (None, "") without one."""
        auth = headers.get("Authorization", "") or ""
        if auth.lower().startswith("bearer "):
            return auth[7:].strip(), "header"
        if query.get("token"):
            return query["token"][0], "query"
        for part in (headers.get("Cookie", "") or "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == self.cookie:
                return unquote(value), "cookie"
        return None, ""

    def pool(self, kind: str, role: str | None) -> ThreadPoolExecutor:
        """The thread pool for a call of ``kind`` by a connection of ``role`` (queries: the
        monitors' own pool for a monitor token, the operators' for anyone else)."""
        if kind == QUERY:
            return self.pools[f"{QUERY}/{'monitor' if role == 'monitor' else 'operator'}"]
        return self.pools[kind]

    # zenoh side ---------------------------------------------------------------------------
    def _key(self, topic: Route) -> str:
        return self.bus.key(topic.spec, **topic.fields)

    def listen(self, ros_name: str, session: "Session") -> None:
        topic = self.topics[ros_name]
        key = self._key(topic)
        self._listeners[key].add(session)
        if topic.latched is not None:
            self._send_latched(ros_name, topic, session)
        if key in self._zsubs:
            return

        def on_sample(sample, key=key, topic=topic) -> None:
            try:
                msg = topic.topic.convert(self.robot, m.decode(
                    sample.payload.to_bytes(), topic.spec.message, topic.spec.encoding))
            except (msgspec.DecodeError, msgspec.ValidationError, conv.ConversionError):
                return  # not the runtime's bytes, or no ROS2 shape (a reading that is no image)
            data = msgspec.json.encode(msg)  # encoded once for every client
            if topic.latched is not None:
                self._latched[ros_name] = data
            self.loop.call_soon_threadsafe(self._fan_out, ros_name, key, data)

        self._zsubs[key] = self.bus.session.declare_subscriber(key, on_sample)

    def _send_latched(self, ros_name: str, topic: Route, session: "Session") -> None:
        """The latest message of a latched topic to a new subscriber: the bridge's copy, or
        (the first time) its publisher's queryable, asked off the event loop in the
        subscriber's query pool, once however many subscribe meanwhile (a thread per
        subscribe once, and subscribe-unsubscribe made threads without end)."""
        data = self._latched.get(ros_name)
        if data is not None:
            session.deliver(ros_name, data)
            return
        waiting = self._latched_waiting.setdefault(ros_name, set())
        waiting.add(session)
        if len(waiting) > 1:
            return  # asked already

        def fetch() -> bytes | None:
            try:
                msg = self.bus.request(topic.latched, m.EmptyRequest(), timeout=5.0)
            except ZenohError:
                return None  # not running (yet): the first sample it publishes comes through
            return msgspec.json.encode(topic.topic.convert(self.robot, msg))

        def done(future) -> None:
            data = None if future.cancelled() or future.exception() else future.result()
            if data is not None:
                self._latched.setdefault(ros_name, data)
            for waiter in self._latched_waiting.pop(ros_name, set()):
                if data is not None and not waiter.closed:
                    waiter.deliver(ros_name, data)
        self.loop.run_in_executor(self.pool(QUERY, session.role), fetch).add_done_callback(done)

    def unlisten(self, ros_name: str, session: "Session") -> None:
        key = self._key(self.topics[ros_name])
        self._listeners[key].discard(session)
        if not self._listeners[key] and key in self._zsubs:
            self._zsubs.pop(key).undeclare()

    def _fan_out(self, ros_name: str, key: str, data: bytes) -> None:
        for session in list(self._listeners.get(key, ())):
            session.deliver(ros_name, data)

    def close(self) -> None:
        for sub in self._zsubs.values():
            try:
                sub.undeclare()
            except Exception:
                pass
        self._zsubs.clear()
        for pool in self.pools.values():
            pool.shutdown(wait=False, cancel_futures=True)
        self.client.close()

    # handlers (run in worker threads) -------------------------------------------------------
    # a published command has no reply in rosbridge: a refusal is returned here, and the
    # publisher gets it as a status message at level error (the controller's log was the only
    # place it appeared)
    def _mode_command(self, msg: dict) -> str | None:
        reply = self.bus.request(topics.MODE_COMMAND.key, conv.mode_command(msg))
        return None if reply.accepted else f"the RT driver refused the mode: {reply.reason}"

    def _trajectory_command(self, controller: str, msg: dict) -> str | None:
        goal = conv.joint_trajectory(msg)
        reply = request_goal(self.bus, goal, controller)
        return None if reply.accepted else \
            f"controller '{controller}' rejected the trajectory: {reply.reason}"

    def _switch(self, args: dict) -> dict:
        req = ros.parse(args, ros.SwitchController, "args")
        reply = self.bus.request(topics.SWITCH_CONTROLLER.key, m.SwitchControllerRequest(
            activate=list(req.activate_controllers or req.start_controllers),
            deactivate=list(req.deactivate_controllers or req.stop_controllers),
            strictness="best_effort" if req.strictness == 1 else "strict"))
        return {"ok": reply.ok, "message": reply.reason}

    def _set_mode(self, args: dict) -> dict:
        reply = self.bus.request(topics.SET_MODE.key, conv.mode_command(args))
        return {"accepted": reply.accepted, "mode": reply.mode.value, "reason": reply.reason}

    def _joint_limits(self, args: dict) -> dict:
        return {"joints": [msgspec.to_builtins(j) for j in self.joints]}

    def _planner(self, spec: keys.KeySpec, args: dict, timeout: float | None = None) -> dict:
        try:
            req = msgspec.convert(args or {}, spec.message)
        except msgspec.ValidationError as exc:
            raise conv.ConversionError(f"args: {exc}") from None
        if isinstance(req, m.IkRequest) and req.timeout is not None:
            if not math.isfinite(req.timeout) or req.timeout < 0:
                raise conv.ConversionError(f"args.timeout: seconds, at least 0 (at most "
                                           f"{IK_TIMEOUT_MAX:g} are used), not {req.timeout}")
            # the caller's time is capped here, whatever the planner does with it
            req = msgspec.structs.replace(req, timeout=min(req.timeout, IK_TIMEOUT_MAX))
        return msgspec.to_builtins(self.bus.request(
            spec, req, timeout=self.config.query_timeout if timeout is None else timeout))

    def _rosapi_topics(self, args: dict) -> dict:
        names = sorted(self.topics)
        return {"topics": ["/" + n for n in names], "types": [self.topics[n].type for n in names]}

    def _topic_type(self, args: dict) -> dict:
        topic = self.topics.get(_norm(ros.parse(args, ros.TopicArgs, "args").topic))
        return {"type": topic.type if topic else ""}

    def _service_type(self, args: dict) -> dict:
        svc = self.services.get(_norm(ros.parse(args, ros.ServiceArgs, "args").service))
        return {"type": svc.type if svc else ""}

    def _get_time(self, args: dict) -> dict:
        t = conv.stamp(time.time())
        return {"time": {"sec": t["sec"], "nanosec": t["nanosec"], "secs": t["sec"],
                         "nsecs": t["nanosec"]}}


#: fragmented messages one connection may have open at once
MAX_PENDING_FRAGMENTED = 16


def _id(msg: dict) -> str | None:
    """A message's id as rosbridge echoes it (a string), or None."""
    id_ = msg.get("id")
    return None if id_ is None else str(id_)


class _ClientError(Exception):
    """Closes the connection with a code and a reason."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


class _Refused(Exception):
    """A call over this connection's limit: answered at once with the reason."""


class PendingGoal:
    """A goal sent and not yet accepted: a cancel that comes meanwhile is kept here, and
    sent once the goal has an id (a cancel used to find no goal and be lost)."""

    cancel_requested = False


class Session:
    def __init__(self, bridge: Bridge, ws, role: str | None) -> None:
        self.bridge = bridge
        self.ws = ws
        self.role = role  # None until authenticated (when auth is required)
        self.level = LEVELS["error"]
        self.subs: dict[str, list[Subscription]] = collections.defaultdict(list)
        self.goals: dict[str, Any] = {}  # rosbridge goal id -> GoalHandle or PendingGoal
        self.fragments: dict[str, dict[int, str]] = {}
        self.fragment_bytes = 0  # held by self.fragments, across all ids
        self.wakeup = asyncio.Event()
        self.tokens = bridge.config.rate_burst
        self.last_refill = time.monotonic()
        self.closed = False
        self.inflight: collections.Counter[str] = collections.Counter()  # calls, by kind
        self.tasks: set[asyncio.Task] = set()
        #: one lock per topic: messages published to one topic reach it in order, as
        #: through one ROS publisher
        self.publish_order: dict[str, asyncio.Lock] = collections.defaultdict(asyncio.Lock)
        self.pending_posts = 0
        self.dropped_feedback = 0

    @property
    def auth_required(self) -> bool:
        return bool(self.bridge.config.tokens)

    # sending ------------------------------------------------------------------------------
    async def send(self, obj: dict) -> None:
        if not self.closed:
            await self.ws.send(msgspec.json.encode(obj).decode())

    def post(self, obj: dict, droppable: bool = False) -> None:
        """Send from a worker thread or a callback. ``droppable`` (feedback: the next one
        says more) is dropped while :data:`MAX_PENDING_POSTS` wait for a slow client."""
        def go() -> None:
            if droppable and self.pending_posts >= MAX_PENDING_POSTS:
                self.dropped_feedback += 1
                return
            self.pending_posts += 1
            asyncio.ensure_future(self._safe_send(obj))
        self.bridge.loop.call_soon_threadsafe(go)

    async def _safe_send(self, obj: dict) -> None:
        try:
            await self.send(obj)
        except Exception:
            pass
        finally:
            self.pending_posts -= 1

    # calls --------------------------------------------------------------------------------
    def _spawn(self, coro, op: str, id_: str | None) -> None:
        """Run a call as a task of this connection: the next message is read at once."""
        task = asyncio.ensure_future(self._guarded(coro, op, id_))
        self.tasks.add(task)
        task.add_done_callback(self.tasks.discard)

    async def _guarded(self, coro, op: str, id_: str | None) -> None:
        """The last net of a call's task: the reason goes to the client, nothing escapes."""
        from websockets.exceptions import ConnectionClosed

        try:
            await coro
        except (asyncio.CancelledError, ConnectionClosed):
            pass
        except conv.ConversionError as exc:
            await self._quiet(self.status("error", f"{op}: {exc}", id_))
        except Exception as exc:
            log.warning("op '%s' failed: %s: %s", op, type(exc).__name__, exc)
            await self._quiet(self.status("error", f"{op} failed: {type(exc).__name__}: "
                                                   f"{exc}", id_))

    @staticmethod
    async def _quiet(coro) -> None:
        try:
            await coro
        except Exception:
            pass

    async def _in_pool(self, kind: str, fn, *args):
        """``fn(*args)`` in the pool of its kind; _Refused over this connection's
        ``max_inflight`` calls of that kind."""
        limit = self.bridge.config.max_inflight
        if self.inflight[kind] >= limit:
            raise _Refused(f"too many {kind} calls in flight on this connection (at most "
                          f"{limit}): wait for their answers")
        self.inflight[kind] += 1
        try:
            return await self.bridge.loop.run_in_executor(self.bridge.pool(kind, self.role),
                                                          fn, *args)
        finally:
            self.inflight[kind] -= 1

    async def status(self, level: str, msg: str, id_: str | None = None) -> None:
        if LEVELS[level] >= self.level:
            await self.send({"op": "status", "level": level, "msg": msg,
                             **({"id": id_} if id_ else {})})

    def deliver(self, ros_name: str, data: bytes) -> None:
        for sub in self.subs.get(ros_name, []):
            sub.put(data)
        self.wakeup.set()

    async def pump(self) -> None:
        """Send queued topic messages, honouring each subscription's throttle_rate."""
        while not self.closed:
            await self.wakeup.wait()
            self.wakeup.clear()
            now = time.monotonic()
            next_due = None
            for subs in list(self.subs.values()):
                for sub in subs:
                    if not sub.queue:
                        continue
                    due = sub.last_sent + sub.throttle
                    if now < due:
                        next_due = due if next_due is None else min(next_due, due)
                        continue
                    data = sub.take()
                    sub.last_sent = now
                    text = b'{"op":"publish","topic":' + msgspec.json.encode(sub.topic) + \
                        b',"msg":' + data + b"}"
                    await self._send_text(text.decode(), sub.fragment_size)
                    if sub.queue:
                        self.wakeup.set()
            if next_due is not None:
                asyncio.get_running_loop().call_later(max(0.0, next_due - now),
                                                      self.wakeup.set)

    async def _send_text(self, text: str, fragment_size: int | None) -> None:
        if not fragment_size or len(text) <= fragment_size:
            await self.ws.send(text)
            return
        total = (len(text) + fragment_size - 1) // fragment_size
        fid = f"fragment:{id(text)}"
        for num in range(total):
            await self.send({"op": "fragment", "id": fid, "num": num, "total": total,
                             "data": text[num * fragment_size:(num + 1) * fragment_size]})

    # receiving ----------------------------------------------------------------------------
    def _rate_ok(self) -> bool:
        cfg = self.bridge.config
        now = time.monotonic()
        self.tokens = min(cfg.rate_burst, self.tokens + (now - self.last_refill) * cfg.rate_limit)
        self.last_refill = now
        if self.tokens < 1:
            return False
        self.tokens -= 1
        return True

    async def handle(self, text: str) -> None:
        if not self._rate_ok():
            raise _ClientError(1008, f"rate limit: more than {self.bridge.config.rate_limit:g} "
                                    "messages per second")
        try:
            msg = msgspec.json.decode(text)
        except msgspec.DecodeError as exc:
            raise _ClientError(1007, f"malformed JSON: {exc}") from None
        except RecursionError:  # deeply nested: valid JSON, but not a message
            await self.status("error", f"the message nests deeper than {sys.getrecursionlimit()}"
                                       " levels: not a rosbridge message")
            return
        if not isinstance(msg, dict) or not isinstance(msg.get("op"), str):
            raise _ClientError(1007, "a message must be a JSON object with an 'op'")
        try:
            await self.dispatch(msg)
        except (_ClientError, asyncio.CancelledError):
            raise
        except conv.ConversionError as exc:
            await self.status("error", f"{msg['op']}: {exc}", _id(msg))
        except Exception as exc:  # the last net: this connection lives, the reason is sent
            from websockets.exceptions import ConnectionClosed

            if isinstance(exc, ConnectionClosed):
                raise
            log.warning("op '%s' failed: %s: %s", msg["op"], type(exc).__name__, exc)
            await self.status("error", f"{msg['op']} failed: {type(exc).__name__}: {exc}",
                              _id(msg))

    async def dispatch(self, msg: dict) -> None:
        op = msg["op"]
        id_ = _id(msg)
        envelope = ros.ENVELOPES.get(op)
        if envelope is not None:  # every field the handlers read, typed, before they run
            try:
                ros.parse(msg, envelope, "$")
            except conv.ConversionError as exc:
                await self.status("error", f"{op}: {exc}", id_)
                if op == "send_action_goal":
                    await self._aborted({"action": str(msg.get("action")), "id": id_},
                                        str(exc))
                elif op == "call_service":
                    await self.send({"op": "service_response", "service":
                                     str(msg.get("service")), "id": id_, "values": str(exc),
                                     "result": False})
                elif op == "fragment" or op == "auth":
                    raise _ClientError(1007, str(exc)) from None
                return
        if op == "auth":
            return await self.auth(msg)
        if self.auth_required and self.role is None:
            await self.status("error", "authentication required: send the auth op first", id_)
            raise _ClientError(1008, "not authenticated")
        handler = {
            "subscribe": self.subscribe, "unsubscribe": self.unsubscribe,
            "advertise": self.advertise, "unadvertise": self.advertise,
            "publish": self.publish, "call_service": self.call_service,
            "send_action_goal": self.send_action_goal,
            "cancel_action_goal": self.cancel_action_goal, "set_level": self.set_level,
            "fragment": self.fragment, "service_response": self.ignore,
            "advertise_service": self.unsupported, "unadvertise_service": self.ignore,
            "status": self.ignore,
        }.get(op)
        if handler is None:
            await self.status("error", f"unknown op '{op}'", id_)
            return
        await handler(msg)

    async def ignore(self, msg: dict) -> None:
        return None

    async def unsupported(self, msg: dict) -> None:
        await self.status("error", f"op '{msg['op']}' is not supported by this bridge "
                                   "(it serves the robot; clients do not serve it)",
                          msg.get("id"))

    async def auth(self, msg: dict) -> None:
        token = msg.get("mac") or msg.get("token") or ""
        role = self.bridge.check_token(str(token))
        if role is None:
            await self.status("error", "authentication failed", msg.get("id"))
            raise _ClientError(1008, "authentication failed")
        self.role = role

    def _may_command(self) -> bool:
        if self.bridge.config.read_only:
            return False
        return not self.auth_required or self.role == "operator"

    @property
    def refusal(self) -> str:
        return "read-only bridge" if self.bridge.config.read_only else "read-only token"

    async def set_level(self, msg: dict) -> None:
        level = str(msg.get("level", "error"))
        if level not in LEVELS:
            await self.status("error", f"unknown level '{level}' (info, warning, error, none)")
            return
        self.level = LEVELS[level]

    async def fragment(self, msg: dict) -> None:
        try:
            fid, num, total, data = str(msg["id"]), int(msg["num"]), int(msg["total"]), \
                str(msg["data"])
        except (KeyError, TypeError, ValueError):
            raise _ClientError(1007, "a fragment needs id, num, total and data") from None
        if not 0 <= num < total <= 10000:
            raise _ClientError(1007, "fragment numbers out of range")
        if fid not in self.fragments and len(self.fragments) >= MAX_PENDING_FRAGMENTED:
            raise _ClientError(1009, f"more than {MAX_PENDING_FRAGMENTED} fragmented messages "
                                    "pending at once")
        parts = self.fragments.setdefault(fid, {})
        self.fragment_bytes += len(data) - len(parts.get(num, ""))
        parts[num] = data
        # the cap holds across every fragment id of the connection (40 ids of 3 MiB each
        # once took the bridge from 75 to 199 MB)
        if self.fragment_bytes > self.bridge.config.max_message_bytes:
            raise _ClientError(1009, "fragmented messages too large: more than "
                                    f"{self.bridge.config.max_message_bytes} bytes pending")
        if len(parts) == total:
            del self.fragments[fid]
            self.fragment_bytes -= sum(len(x) for x in parts.values())
            await self.handle("".join(parts[i] for i in range(total)))

    async def subscribe(self, msg: dict) -> None:
        name = str(msg.get("topic", ""))
        topic = self.bridge.topics.get(_norm(name))
        if topic is None or topic.spec is None:
            await self.status("error", f"unknown topic '{name}' (see /rosapi/topics)",
                              msg.get("id"))
            return
        wanted = msg.get("type")
        if wanted and _type_matches(wanted, topic.type) is False:
            await self.status("error", f"topic '{name}' has type {topic.type}, not {wanted}",
                              msg.get("id"))
            return
        try:
            throttle = max(0.0, float(msg.get("throttle_rate") or 0) / 1000.0)
            qlen = max(1, int(msg.get("queue_length") or 1))
            frag = max(MIN_FRAGMENT, int(msg["fragment_size"])) if msg.get("fragment_size") \
                else None
        except (TypeError, ValueError):
            await self.status("error", "throttle_rate, queue_length and fragment_size are "
                                       "numbers", msg.get("id"))
            return
        limit = self.bridge.config.max_subscriptions
        if sum(len(subs) for subs in self.subs.values()) >= limit:
            await self.status("error", f"subscribe to '{name}' refused: at most {limit} "
                                       "subscriptions per connection (unsubscribe one first)",
                              _id(msg))
            return
        self.subs[_norm(name)].append(Subscription(
            msg.get("id"), name, throttle, collections.deque(maxlen=min(qlen, 1000)), frag))
        self.bridge.listen(_norm(name), self)

    async def unsubscribe(self, msg: dict) -> None:
        key = _norm(str(msg.get("topic", "")))
        subs = self.subs.get(key, [])
        sid = msg.get("id")
        keep = [s for s in subs if sid is not None and s.sid is not None and s.sid != sid]
        self.subs[key] = keep
        if not keep:
            self.subs.pop(key, None)
            if key in self.bridge.topics and self.bridge.topics[key].spec is not None:
                self.bridge.unlisten(key, self)

    async def advertise(self, msg: dict) -> None:
        name = str(msg.get("topic", ""))
        topic = self.bridge.topics.get(_norm(name))
        if topic is None or topic.command is None:
            await self.status("error", f"topic '{name}' cannot be published to (see "
                                       "/rosapi/topics)", msg.get("id"))

    async def publish(self, msg: dict) -> None:
        name = str(msg.get("topic", ""))
        topic = self.bridge.topics.get(_norm(name))
        if topic is None or topic.command is None:
            await self.status("error", f"topic '{name}' cannot be published to", msg.get("id"))
            return
        if not self._may_command():
            await self.status("error", f"publish to '{name}' refused: {self.refusal}",
                              msg.get("id"))
            return
        body = msg.get("msg", {})
        self._spawn(self._publish(topic, name, body, msg.get("id")), "publish", _id(msg))

    async def _publish(self, topic: Route, name: str, body: dict, id_) -> None:
        def run() -> str | None:
            try:
                return topic.command(body)
            except conv.ConversionError as exc:
                return str(exc)
            except ZenohError as exc:
                return exc.title
        async with self.publish_order[_norm(name)]:
            try:
                refused = await self._in_pool(topic.kind, run)
            except _Refused as exc:
                refused = str(exc)
        if refused:
            await self.status("error", f"{name}: {refused}", None if id_ is None else id_)

    async def call_service(self, msg: dict) -> None:
        name = str(msg.get("service", ""))
        id_ = msg.get("id")
        svc = self.bridge.services.get(_norm(name))
        reply: dict[str, Any] = {"op": "service_response", "service": name}
        if id_ is not None:
            reply["id"] = id_
        if svc is None:
            await self.send({**reply, "values": f"unknown service '{name}'", "result": False})
            await self.status("error", f"unknown service '{name}' (see /rosapi/services)", id_)
            return
        if svc.changes and not self._may_command():
            await self.send({**reply, "values": f"refused: {self.refusal}", "result": False})
            return
        args = msg.get("args") or {}
        if isinstance(args, list):
            args = {}
        if svc.kind == LOCAL:  # answered by the bridge itself, at once
            await self._answer(svc, name, reply, args, id_)
        else:
            self._spawn(self._answer(svc, name, reply, args, id_), "call_service", id_)

    async def _answer(self, svc: Service, name: str, reply: dict, args: dict, id_) -> None:
        try:
            values = svc.handler(args) if svc.kind == LOCAL else \
                await self._in_pool(svc.kind, svc.handler, args)
            await self.send({**reply, "values": values, "result": True})
        except conv.ConversionError as exc:
            await self.send({**reply, "values": str(exc), "result": False})
            await self.status("error", f"{name}: {exc}", id_)
        except _Refused as exc:
            await self.send({**reply, "values": str(exc), "result": False})
            await self.status("error", f"{name}: {exc}", id_)
        except ZenohError as exc:
            await self.send({**reply, "values": f"{exc.title}: {exc.why}", "result": False})

    async def _aborted(self, base: dict, why: str, code: int = -1) -> None:
        """An action goal's result, ABORTED before it ran."""
        await self.send({"op": "action_result", **base, "values": {
            "error_code": code, "error_string": why}, "status": conv.STATUS_ABORTED,
            "result": False})

    async def send_action_goal(self, msg: dict) -> None:
        name = str(msg.get("action", ""))
        id_ = str(msg.get("id", ""))
        controller = self.bridge.actions.get(_norm(name))
        base = {"action": name, "id": id_}
        if controller is None:
            await self.status("error", f"unknown action '{name}'", id_)
            await self._aborted(base, f"unknown action '{name}'")
            return
        wanted = msg.get("action_type")
        if wanted and _type_matches(wanted, self.bridge.action_type) is False:
            await self.status("error", f"action '{name}' has type {self.bridge.action_type}, "
                                       f"not {wanted}", id_)
            await self._aborted(base, "wrong action type")
            return
        if not self._may_command():
            await self._aborted(base, f"refused: {self.refusal}")
            return
        try:
            goal_msg = conv.trajectory_goal(msg.get("args") or {})
        except conv.ConversionError as exc:
            await self.status("error", f"{name}: {exc}", id_)
            await self._aborted(base, str(exc))
            return
        if len(self.goals) >= MAX_GOALS:
            await self._aborted(base, f"refused: {len(self.goals)} goals of this connection "
                                      f"are still running (at most {MAX_GOALS})")
            return
        pending = self.goals[id_] = PendingGoal()
        self._spawn(self._goal(controller, goal_msg, base, pending,
                               bool(msg.get("feedback", True))), "send_action_goal", id_)

    async def _goal(self, controller: str, goal_msg: m.FollowJointTrajectoryGoal, base: dict,
                    pending: PendingGoal, want_feedback: bool) -> None:
        id_ = base["id"]

        def run():
            return self.bridge.client.follow_joint_trajectory(
                goal_msg.joint_names, goal_msg.points, controller,
                goal_time_tolerance=goal_msg.goal_time_tolerance,
                path_tolerance={t.name: t.position for t in goal_msg.path_tolerance},
                goal_tolerance={t.name: t.position for t in goal_msg.goal_tolerance})

        try:
            handle = await self._in_pool(MOTION, run)
        except (ZenohError, _Refused) as exc:
            self._forget_goal(id_, pending)
            await self._aborted(base, f"{exc.title}: {exc.why}" if isinstance(exc, ZenohError)
                                else f"refused: {exc}")
            return
        if not handle.accepted:
            self._forget_goal(id_, pending)
            await self._aborted(base, handle.reason, handle.reply.error_code)
            return
        if self.goals.get(id_) is pending:
            self.goals[id_] = handle
        if want_feedback:
            handle.on_feedback(lambda fb: self.post({"op": "action_feedback", **base,
                                                     "values": conv.feedback(fb)},
                                                    droppable=True))

        def ended(res: m.TrajectoryResult) -> None:  # a Zenoh thread: over to the loop
            self.bridge.loop.call_soon_threadsafe(self._forget_goal, id_, handle)
            self.post({"op": "action_result", **base, "values": conv.result(res),
                       "status": conv.result_status(res),
                       "result": res.status is m.GoalStatus.SUCCEEDED})
        handle.add_done_callback(ended)
        self._spawn(self._watch_result(handle), "send_action_goal", id_)
        if pending.cancel_requested:
            await self._cancel(handle, id_)

    def _forget_goal(self, id_: str, entry) -> None:
        if self.goals.get(id_) is entry:
            del self.goals[id_]

    async def _watch_result(self, handle) -> None:
        """A result published before the client's subscription reached the router is
        asked for now and then (GoalHandle.result did it in a thread per goal)."""
        while not handle.done and not self.closed:
            await asyncio.sleep(1.0)
            if not handle.done:
                try:
                    found = await self._in_pool(QUERY, self.bridge.client._query_result,
                                                handle.controller, handle.goal_id)
                except _Refused:
                    continue
                if found is not None:
                    handle._finish(found)

    async def cancel_action_goal(self, msg: dict) -> None:
        id_ = str(msg.get("id", ""))
        entry = self.goals.get(id_)
        if entry is None:
            await self.status("warning", f"no active goal '{id_}' to cancel", id_)
            return
        if not self._may_command():
            await self.status("error", f"cancel refused: {self.refusal}", id_)
            return
        if isinstance(entry, PendingGoal):  # sent once the goal is accepted
            entry.cancel_requested = True
            return
        self._spawn(self._cancel(entry, id_), "cancel_action_goal", id_)

    async def _cancel(self, handle, id_: str) -> None:
        try:
            ack = await self._in_pool(CANCEL, handle.cancel, COMMAND_TIMEOUT)
        except (ZenohError, _Refused) as exc:
            await self.status("error", f"cancel of goal '{id_}' failed: "
                                       f"{getattr(exc, 'title', exc)}", id_)
            return
        if not ack.ok:
            await self.status("warning", f"cancel of goal '{id_}': {ack.reason}", id_)

    def close(self) -> None:
        self.closed = True
        for key in list(self.subs):
            if key in self.bridge.topics and self.bridge.topics[key].spec is not None:
                self.bridge.unlisten(key, self)
        self.subs.clear()
        for task in list(self.tasks):
            task.cancel()
        self.wakeup.set()


def _type_matches(wanted: str, actual: str) -> bool:
    """ROS2 'pkg/msg/Type' or ROS1-style 'pkg/Type'."""
    def norm(t: str) -> str:
        parts = t.strip().split("/")
        return f"{parts[0]}/{parts[-1]}" if len(parts) >= 2 else t
    return norm(wanted) == norm(actual)


async def serve(bridge: Bridge, stop: asyncio.Event) -> None:
    """Run the WebSocket server (and the dashboard page) until ``stop``."""
    from websockets.asyncio.server import serve as ws_serve

    cfg = bridge.config
    pages = _Pages(bridge)

    async def process_request(connection, request):
        try:
            return await _handshake(bridge, pages, connection, request)
        except LookupError:  # websockets' MultipleValuesError: which one would count?
            return _text(400, "a header is given more than once")

    async with ws_serve(lambda ws: _connection(bridge, ws), cfg.host, cfg.port,
                        process_request=process_request, max_size=cfg.max_message_bytes,
                        compression=None, ping_interval=20, ping_timeout=20):
        log.info("bridge listening on ws://%s:%d (dashboard http://%s:%d/)", cfg.host,
                 cfg.port, cfg.host, cfg.port)
        bridge.listening.set()
        await stop.wait()


async def _handshake(bridge: Bridge, pages: "_Pages", connection, request):
    """Before the WebSocket upgrade: a refused Origin, an HTTP page, a wrong token or no
    free connection slot is answered here; None lets the upgrade go on."""
    refusal = bridge.access.refusal(request.headers)
    if refusal is not None:
        log.warning("refused a request from %s: %s", connection.remote_address, refusal[1])
        return _text(*refusal)
    url = urlsplit(request.path)
    token, source = bridge.request_token(request.headers, parse_qs(url.query))
    role = bridge.check_token(token) if token is not None else None
    if request.headers.get("Upgrade", "").lower() != "websocket":
        return await pages.answer(connection, unquote(url.path), role, source, token)
    if bridge.config.tokens and role is None and source in ("header", "query"):
        return _text(401, "authentication failed: the token is not one of this bridge's")
    if not bridge.slots.take(connection):
        status, why = bridge.slots.refusal()
        log.warning("refused a connection from %s: %s", connection.remote_address, why)
        return _text(status, why)
    return None


class _Pages:
    """The HTTP side of the port: ``/healthz``, the dashboard, and the 3D view's files."""

    def __init__(self, bridge: Bridge) -> None:
        self.bridge = bridge
        self.dashboard = DASHBOARD.read_bytes().replace(b"{{ROBOT}}", bridge.robot.encode())

    async def answer(self, connection, path: str, role, source: str, token):
        bridge, cfg = self.bridge, self.bridge.config
        if path == "/healthz":
            return _text(200, "ok")
        page = path in DASHBOARD_PATHS
        if not page and (bridge.web is None or not path.startswith(("/web/", "/mesh/"))):
            return _text(404, "not found")
        if cfg.tokens and role is None:
            return _text(401, f"this bridge needs a token: open the dashboard as "
                              f"http://<host>:{cfg.port}/?token=<token> (PLEM_BRIDGE_TOKEN, "
                              "or PLEM_BRIDGE_READONLY_TOKEN for a read-only view), or send "
                              "'Authorization: Bearer <token>'")
        if not bridge.http_slots.take(connection):
            return _text(*bridge.http_slots.refusal())
        if page:
            headers = [("Content-Type", "text/html; charset=utf-8"),
                       ("Cache-Control", "no-store")]
            if source == "query":  # the page's scripts, meshes and WebSockets carry it on
                headers.append(("Set-Cookie", f"{bridge.cookie}={quote(token, safe='')}; "
                                              "Path=/; HttpOnly; SameSite=Strict"))
            return _response(200, headers, self.dashboard)
        return await self._file(path)

    async def _file(self, path: str):
        """A file of the 3D view, read in the files' pool: a mesh can be large, and a disk
        slow, so never in the event loop."""
        bridge = self.bridge
        try:
            found = await asyncio.get_running_loop().run_in_executor(
                bridge.pools["files"], bridge.web.read, path)
        except FileTooLarge as exc:
            log.warning("3D view: %s", exc)
            return _text(413, str(exc))
        except OSError as exc:
            return _text(404, f"not found ({exc.strerror or exc})")
        if found is None:
            return _text(404, "not found")
        file, data = found
        return _response(200, [("Content-Type", content_type(file)),
                               ("Cache-Control", "private, max-age=300")], data)


async def _connection(bridge: Bridge, ws) -> None:
    """One WebSocket client, as a :class:`Session`, until it or the bridge closes."""
    from websockets.exceptions import ConnectionClosed

    token, _ = bridge.request_token(ws.request.headers,
                                    parse_qs(urlsplit(ws.request.path).query))
    role = bridge.check_token(token) if token is not None else None
    session = Session(bridge, ws, role)
    bridge.sessions.add(session)
    pump = asyncio.ensure_future(session.pump())
    try:
        async for text in ws:
            if isinstance(text, bytes):
                text = text.decode("utf-8", errors="replace")
            try:
                await session.handle(text)
            except _ClientError as exc:
                log.warning("closing client %s: %s", ws.remote_address, exc.reason)
                await ws.close(exc.code, exc.reason[:120])
                break
    except ConnectionClosed:
        pass
    finally:
        session.close()
        bridge.sessions.discard(session)
        pump.cancel()


def _response(status: int, headers: list[tuple[str, str]], body: bytes):
    import http

    from websockets.datastructures import Headers
    from websockets.http11 import Response

    return Response(status, http.HTTPStatus(status).phrase, Headers(headers), body)


def _text(status: int, text: str):
    return _response(status, [("Content-Type", "text/plain; charset=utf-8")],
                     (text + "\n").encode())
