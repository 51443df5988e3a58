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
``auth`` op (``mac`` or ``token``) or an ``Authorization: Bearer`` header. Read-only tokens
may subscribe and call read services, never command. Origins can be restricted. A client that
sends malformed JSON, a frame above ``max_message_bytes`` or more than its rate allows is
closed, with a reason; nobody else is affected.
"""

from __future__ import annotations

import asyncio
import collections
import hmac
import logging
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable
from urllib.parse import unquote

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.errors import ZenohError
from plem_runtime.bridge import conversions as conv
from plem_runtime.bridge.web_files import WebFiles, content_type
from plem_runtime.bridge import ros_messages as ros

log = logging.getLogger("plem.bridge")
LEVELS = {"info": 0, "warning": 1, "error": 2, "none": 3}
DASHBOARD = Path(__file__).with_name("dashboard.html")


@dataclass
class BridgeConfig:
    host: str = "127.0.0.1"
    port: int = 9090  # rosbridge's default
    tokens: dict[str, str] = field(default_factory=dict)  # token -> operator | monitor
    origins: list[str] = field(default_factory=list)  # allowed Origin headers; [] = any
    max_message_bytes: int = 4 * 1024 * 1024
    rate_limit: float = 200.0  # messages per second a client may send (sustained)
    rate_burst: float = 400.0
    #: A read-only bridge (a monitoring station): no client may command, whatever its token.
    read_only: bool = False
    #: The robot's components, for rosapi/nodes (the plan's, in start order).
    components: list[str] = field(default_factory=list)


@dataclass
class Topic:
    type: str
    spec: keys.KeySpec | None  # what it subscribes to (None: a command topic)
    decode: type | None
    convert: Callable[[Any], dict] | None
    command: Callable[[dict], None] | None = None  # for topics clients publish to
    #: a latched topic's queryable (transient local in ROS2 terms): a new subscriber gets
    #: the latest message at once, even one published before it subscribed
    latched: keys.KeySpec | None = None
    #: the key's fields besides the robot (``*`` for every one), e.g. a controller's goals
    fields: dict[str, str] = field(default_factory=dict)


@dataclass
class Subscription:
    sid: str | None
    topic: str  # exactly as the client wrote it
    throttle: float  # s
    queue: collections.deque
    fragment_size: int | None = None
    last_sent: float = 0.0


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
        from plem_runtime.client import RobotClient

        self.client = RobotClient(robot, bus=bus, timeout=5.0)
        r = robot
        self.topics: dict[str, Topic] = {
            f"{r}/joint_states": Topic("sensor_msgs/msg/JointState", keys.JOINT_STATES,
                                       m.JointState, conv.joint_state),
            f"{r}/robot_state": Topic("plem_msgs/msg/RobotState", keys.ROBOT_STATE,
                                      m.RobotState, conv.robot_state),
            f"{r}/diagnostics/rt_driver": Topic("plem_msgs/msg/LoopStats", keys.RT_DIAGNOSTICS,
                                                m.LoopStats, conv.loop_stats),
            f"{r}/supervisor/status": Topic("plem_msgs/msg/SupervisorStatus",
                                            keys.SUPERVISOR_STATUS, m.SupervisorStatus,
                                            conv.supervisor_status),
            f"{r}/robot_mode_command": Topic("plem_msgs/msg/ModeCommand", None, None, None,
                                             command=self._mode_command),
        }
        # robot_state_publisher's topics, under their global ROS names (as ROS2 has them)
        self.topics.update({
            "robot_description": Topic("std_msgs/msg/String", keys.ROBOT_DESCRIPTION,
                                       m.RobotDescription, conv.robot_description,
                                       latched=keys.ROBOT_DESCRIPTION_QUERY),
            "tf": Topic("tf2_msgs/msg/TFMessage", keys.TF, m.TfMessage, conv.tf_message),
            "tf_static": Topic("tf2_msgs/msg/TFMessage", keys.TF_STATIC, m.TfMessage,
                               conv.tf_message, latched=keys.TF_STATIC_QUERY),
        })
        self._latched: dict[str, bytes] = {}
        self.topics[f"{r}/planner/goal"] = Topic("sensor_msgs/msg/JointState", keys.PLANNER_GOAL,
                                                 m.PlannedGoal, conv.planned_goal)
        for c in controllers:
            # ros2_controllers' controller_state, while a goal runs (the view's ghost)
            self.topics[f"{r}/{c}/controller_state"] = Topic(
                "control_msgs/msg/JointTrajectoryControllerState", keys.FJT_FEEDBACK,
                m.TrajectoryFeedback, conv.controller_state,
                fields={"controller": c, "goal_id": "*"})
            self.topics[f"{r}/{c}/joint_trajectory"] = Topic(
                "trajectory_msgs/msg/JointTrajectory", None, None, None,
                command=lambda msg, c=c: self._trajectory_command(c, msg))
        cm = f"{r}/controller_manager"
        self.services: dict[str, tuple[str, Callable[[dict], dict], bool]] = {
            # name -> (type, handler(args) -> values, changes state?)
            f"{cm}/list_controllers": ("controller_manager_msgs/srv/ListControllers",
                                       lambda a: conv.list_controllers(self.bus.request(
                                           keys.LIST_CONTROLLERS, m.EmptyRequest())), False),
            f"{cm}/list_hardware_interfaces": (
                "controller_manager_msgs/srv/ListHardwareInterfaces",
                lambda a: conv.list_hardware(self.bus.request(keys.LIST_HARDWARE,
                                                              m.EmptyRequest())), False),
            f"{cm}/switch_controller": ("controller_manager_msgs/srv/SwitchController",
                                        self._switch, True),
            f"{r}/set_mode": ("plem_msgs/srv/SetMode", self._set_mode, True),
            f"{r}/joint_limits": ("plem_msgs/srv/JointLimits", self._joint_limits, False),
            f"{r}/planner/plan": ("plem_msgs/srv/Plan", lambda a: self._planner(
                keys.PLAN, m.PlanRequest, a), False),
            f"{r}/planner/execute": ("plem_msgs/srv/Plan", lambda a: self._planner(
                keys.EXECUTE, m.PlanRequest, a, timeout=120.0), True),
            f"{r}/planner/ik": ("plem_msgs/srv/IK", lambda a: self._planner(
                keys.IK, m.IkRequest, a), False),
            f"{r}/planner/fk": ("plem_msgs/srv/FK", lambda a: self._planner(
                keys.FK, m.FkRequest, a), False),
            f"{r}/planner/named_states": ("plem_msgs/srv/NamedStates", lambda a: self._planner(
                keys.NAMED_STATES, m.EmptyRequest, a), False),
            "rosapi/topics": ("rosapi/srv/Topics", self._rosapi_topics, False),
            "rosapi/services": ("rosapi/srv/Services", lambda a: {
                "services": ["/" + s for s in self.services]}, False),
            "rosapi/topic_type": ("rosapi/srv/TopicType", self._topic_type, False),
            "rosapi/service_type": ("rosapi/srv/ServiceType", self._service_type, False),
            "rosapi/get_time": ("rosapi/srv/GetTime", self._get_time, False),
            "rosapi/nodes": ("rosapi/srv/Nodes", lambda a: {"nodes": [
                f"/{r}/{n}" for n in self.config.components]}, False),
            "rosapi/action_servers": ("rosapi/srv/GetActionServers", lambda a: {
                "action_servers": ["/" + x for x in self.actions]}, False),
        }
        self.actions = {f"{r}/{c}/follow_joint_trajectory": c for c in controllers}
        self.action_type = "control_msgs/action/FollowJointTrajectory"

    def check_token(self, token: str) -> str | None:
        """The role of ``token`` (operator or monitor), or None; constant-time compare."""
        for known, role in self.config.tokens.items():
            if hmac.compare_digest(known.encode(), token.encode()):
                return role
        return None

    # zenoh side ---------------------------------------------------------------------------
    def _key(self, topic: Topic) -> str:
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
                msg = topic.convert(m.decode(sample.payload.to_bytes(), topic.decode))
            except (msgspec.DecodeError, msgspec.ValidationError):
                return
            data = msgspec.json.encode(msg)  # encoded once for every client
            if topic.latched is not None:
                self._latched[ros_name] = data
            self.loop.call_soon_threadsafe(self._fan_out, ros_name, key, data)

        self._zsubs[key] = self.bus.session.declare_subscriber(key, on_sample)

    def _send_latched(self, ros_name: str, topic: Topic, session: "Session") -> None:
        """The latest message of a latched topic to a new subscriber: the bridge's copy, or
        (the first time) its publisher's queryable, asked off the event loop."""
        data = self._latched.get(ros_name)
        if data is not None:
            session.deliver(ros_name, data)
            return

        def fetch() -> None:
            try:
                msg = self.bus.request(topic.latched, m.EmptyRequest(), timeout=5.0)
            except ZenohError:
                return  # not running (yet): the first sample it publishes comes through
            data = msgspec.json.encode(topic.convert(msg))
            self._latched.setdefault(ros_name, data)
            self.loop.call_soon_threadsafe(session.deliver, ros_name, data)
        threading.Thread(target=fetch, name="latched", daemon=True).start()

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
        self.client.close()

    # handlers (run in worker threads) -------------------------------------------------------
    # a published command has no reply in rosbridge: a refusal is returned here, and the
    # publisher gets it as a status message at level error (the controller's log was the only
    # place it appeared)
    def _mode_command(self, msg: dict) -> str | None:
        reply = self.bus.request(keys.SET_MODE, conv.mode_command(msg))
        return None if reply.accepted else f"the RT driver refused the mode: {reply.reason}"

    def _trajectory_command(self, controller: str, msg: dict) -> str | None:
        goal = conv.joint_trajectory(msg)
        reply = self.bus.request(keys.FJT_GOAL, goal, controller=controller)
        return None if reply.accepted else \
            f"controller '{controller}' rejected the trajectory: {reply.reason}"

    def _switch(self, args: dict) -> dict:
        req = ros.parse(args, ros.SwitchController, "args")
        reply = self.bus.request(keys.SWITCH_CONTROLLER, m.SwitchControllerRequest(
            activate=list(req.activate_controllers or req.start_controllers),
            deactivate=list(req.deactivate_controllers or req.stop_controllers),
            strictness="best_effort" if req.strictness == 1 else "strict"))
        return {"ok": reply.ok, "message": reply.reason}

    def _set_mode(self, args: dict) -> dict:
        reply = self.bus.request(keys.SET_MODE, conv.mode_command(args))
        return {"accepted": reply.accepted, "mode": reply.mode.value, "reason": reply.reason}

    def _joint_limits(self, args: dict) -> dict:
        return {"joints": [msgspec.to_builtins(j) for j in self.joints]}

    def _planner(self, spec, type_, args: dict, timeout: float = 30.0) -> dict:
        try:
            req = msgspec.convert(args or {}, type_)
        except msgspec.ValidationError as exc:
            raise conv.ConversionError(f"args: {exc}") from None
        return msgspec.to_builtins(self.bus.request(spec, req, timeout=timeout))

    def _rosapi_topics(self, args: dict) -> dict:
        names = sorted(self.topics)
        return {"topics": ["/" + n for n in names], "types": [self.topics[n].type for n in names]}

    def _topic_type(self, args: dict) -> dict:
        topic = self.topics.get(_norm(ros.parse(args, ros.TopicArgs, "args").topic))
        return {"type": topic.type if topic else ""}

    def _service_type(self, args: dict) -> dict:
        svc = self.services.get(_norm(ros.parse(args, ros.ServiceArgs, "args").service))
        return {"type": svc[0] if svc else ""}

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


class ClientError(Exception):
    """Closes the connection with a code and a reason."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


class Session:
    def __init__(self, bridge: Bridge, ws, role: str | None) -> None:
        self.bridge = bridge
        self.ws = ws
        self.role = role  # None until authenticated (when auth is required)
        self.level = LEVELS["error"]
        self.subs: dict[str, list[Subscription]] = collections.defaultdict(list)
        self.goals: dict[str, Any] = {}  # rosbridge goal id -> GoalHandle
        self.fragments: dict[str, dict[int, str]] = {}
        self.fragment_bytes = 0  # held by self.fragments, across all ids
        self.wakeup = asyncio.Event()
        self.tokens = bridge.config.rate_burst
        self.last_refill = time.monotonic()
        self.closed = False

    @property
    def auth_required(self) -> bool:
        return bool(self.bridge.config.tokens)

    # sending ------------------------------------------------------------------------------
    async def send(self, obj: dict) -> None:
        if not self.closed:
            await self.ws.send(msgspec.json.encode(obj).decode())

    def post(self, obj: dict) -> None:
        """Send from a worker thread or a callback."""
        def go() -> None:
            asyncio.ensure_future(self._safe_send(obj))
        self.bridge.loop.call_soon_threadsafe(go)

    async def _safe_send(self, obj: dict) -> None:
        try:
            await self.send(obj)
        except Exception:
            pass

    async def status(self, level: str, msg: str, id_: str | None = None) -> None:
        if LEVELS[level] >= self.level:
            await self.send({"op": "status", "level": level, "msg": msg,
                             **({"id": id_} if id_ else {})})

    def deliver(self, ros_name: str, data: bytes) -> None:
        for sub in self.subs.get(ros_name, []):
            sub.queue.append(data)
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
                    data = sub.queue.popleft() if sub.throttle == 0 else sub.queue.pop()
                    if sub.throttle:
                        sub.queue.clear()  # throttled: only the latest matters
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
            raise ClientError(1008, f"rate limit: more than {self.bridge.config.rate_limit:g} "
                                    "messages per second")
        try:
            msg = msgspec.json.decode(text)
        except msgspec.DecodeError as exc:
            raise ClientError(1007, f"malformed JSON: {exc}") from None
        except RecursionError:  # deeply nested: valid JSON, but not a message
            await self.status("error", f"the message nests deeper than {sys.getrecursionlimit()}"
                                       " levels: not a rosbridge message")
            return
        if not isinstance(msg, dict) or not isinstance(msg.get("op"), str):
            raise ClientError(1007, "a message must be a JSON object with an 'op'")
        try:
            await self.dispatch(msg)
        except (ClientError, asyncio.CancelledError):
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
                    raise ClientError(1007, str(exc)) from None
                return
        if op == "auth":
            return await self.auth(msg)
        if self.auth_required and self.role is None:
            await self.status("error", "authentication required: send the auth op first", id_)
            raise ClientError(1008, "not authenticated")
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
            raise ClientError(1008, "authentication failed")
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
            raise ClientError(1007, "a fragment needs id, num, total and data") from None
        if not 0 <= num < total <= 10000:
            raise ClientError(1007, "fragment numbers out of range")
        if fid not in self.fragments and len(self.fragments) >= MAX_PENDING_FRAGMENTED:
            raise ClientError(1009, f"more than {MAX_PENDING_FRAGMENTED} fragmented messages "
                                    "pending at once")
        parts = self.fragments.setdefault(fid, {})
        self.fragment_bytes += len(data) - len(parts.get(num, ""))
        parts[num] = data
        # the cap holds across every fragment id of the connection (40 ids of 3 MiB each
        # once took the bridge from 75 to 199 MB)
        if self.fragment_bytes > self.bridge.config.max_message_bytes:
            raise ClientError(1009, "fragmented messages too large: more than "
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
            frag = int(msg["fragment_size"]) if msg.get("fragment_size") else None
        except (TypeError, ValueError):
            await self.status("error", "throttle_rate, queue_length and fragment_size are "
                                       "numbers", msg.get("id"))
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

        id_ = msg.get("id")

        def run() -> None:
            try:
                refused = topic.command(body)
            except conv.ConversionError as exc:
                refused = str(exc)
            except ZenohError as exc:
                refused = exc.title
            if refused and LEVELS["error"] >= self.level:
                status = {"op": "status", "level": "error", "msg": f"{name}: {refused}"}
                if id_ is not None:
                    status["id"] = id_
                self.post(status)
        await asyncio.to_thread(run)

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
        _, handler, changes = svc
        if changes and not self._may_command():
            await self.send({**reply, "values": f"refused: {self.refusal}", "result": False})
            return
        args = msg.get("args") or {}
        if isinstance(args, list):
            args = {}
        try:
            values = await asyncio.to_thread(handler, args)
            await self.send({**reply, "values": values, "result": True})
        except conv.ConversionError as exc:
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
        want_feedback = bool(msg.get("feedback", True))

        def run():
            client = self.bridge.client
            handle = client.follow_joint_trajectory(goal_msg.joint_names, goal_msg.points,
                                                    controller,
                                                    goal_time_tolerance=goal_msg.goal_time_tolerance,
                                                    path_tolerance={t.name: t.position for t in
                                                                    goal_msg.path_tolerance},
                                                    goal_tolerance={t.name: t.position for t in
                                                                    goal_msg.goal_tolerance})
            return handle

        try:
            handle = await asyncio.to_thread(run)
        except ZenohError as exc:
            await self._aborted(base, f"{exc.title}: {exc.why}")
            return
        if not handle.accepted:
            await self._aborted(base, handle.reason, handle.reply.error_code)
            return
        self.goals[id_] = handle
        if want_feedback:
            handle.on_feedback(lambda fb: self.post({"op": "action_feedback", **base,
                                                     "values": conv.feedback(fb)}))

        def wait() -> None:
            res = handle.result()
            self.goals.pop(id_, None)
            self.post({"op": "action_result", **base, "values": conv.result(res),
                       "status": conv.result_status(res),
                       "result": res.status is m.GoalStatus.SUCCEEDED})
        asyncio.get_running_loop().run_in_executor(None, wait)

    async def cancel_action_goal(self, msg: dict) -> None:
        id_ = str(msg.get("id", ""))
        handle = self.goals.get(id_)
        if handle is None:
            await self.status("warning", f"no active goal '{id_}' to cancel", id_)
            return
        if not self._may_command():
            await self.status("error", f"cancel refused: {self.refusal}", id_)
            return
        await asyncio.to_thread(handle.cancel)

    def close(self) -> None:
        self.closed = True
        for key in list(self.subs):
            if key in self.bridge.topics and self.bridge.topics[key].spec is not None:
                self.bridge.unlisten(key, self)
        self.subs.clear()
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
    from websockets.datastructures import Headers
    from websockets.exceptions import ConnectionClosed
    from websockets.http11 import Response

    cfg = bridge.config

    def process_request(connection, request):
        origin = request.headers.get("Origin")
        if cfg.origins and origin is not None and origin not in cfg.origins:
            return Response(403, "Forbidden", Headers([("Content-Type", "text/plain")]),
                            b"origin not allowed\n")
        if request.headers.get("Upgrade", "").lower() != "websocket":
            path = request.path.split("?", 1)[0]
            if path in ("/", "/index.html", "/dashboard"):
                body = DASHBOARD.read_bytes().replace(b"{{ROBOT}}", bridge.robot.encode())
                return Response(200, "OK", Headers([("Content-Type",
                                                     "text/html; charset=utf-8")]), body)
            found = bridge.web.lookup(unquote(path)) if bridge.web and \
                path.startswith(("/web/", "/mesh/")) else None  # the 3D view's files
            if found is not None:
                return Response(200, "OK", Headers([("Content-Type", content_type(found)),
                                                    ("Cache-Control", "max-age=300")]),
                                found.read_bytes())
            if path == "/healthz":
                return Response(200, "OK", Headers([("Content-Type", "text/plain")]), b"ok\n")
            return Response(404, "Not Found", Headers([("Content-Type", "text/plain")]),
                            b"not found\n")
        return None

    async def handler(ws) -> None:
        role = None
        auth = ws.request.headers.get("Authorization", "") if ws.request else ""
        if auth.lower().startswith("bearer "):
            role = bridge.check_token(auth[7:].strip())
            if role is None:
                await ws.close(1008, "authentication failed")
                return
        session = Session(bridge, ws, role)
        bridge.sessions.add(session)
        pump = asyncio.ensure_future(session.pump())
        try:
            async for text in ws:
                if isinstance(text, bytes):
                    text = text.decode("utf-8", errors="replace")
                try:
                    await session.handle(text)
                except ClientError as exc:
                    log.warning("closing client %s: %s", ws.remote_address, exc.reason)
                    await ws.close(exc.code, exc.reason[:120])
                    break
        except ConnectionClosed:
            pass
        finally:
            session.close()
            bridge.sessions.discard(session)
            pump.cancel()

    async with ws_serve(handler, cfg.host, cfg.port, process_request=process_request,
                        max_size=cfg.max_message_bytes, compression=None,
                        ping_interval=20, ping_timeout=20):
        log.info("bridge listening on ws://%s:%d (dashboard http://%s:%d/)", cfg.host,
                 cfg.port, cfg.host, cfg.port)
        bridge.listening.set()
        await stop.wait()
