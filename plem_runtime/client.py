"""A small Python client for a running robot, over Zenoh. Scripts, tests, launch-file hooks
and the later components use it::

    from plem_runtime.client import RobotClient

    with RobotClient("wim") as robot:                  # connects to tcp/127.0.0.1:7447
        robot.set_mode("TRAJECTORY")
        print(robot.list_controllers())
        result = robot.move_to({"joint0": 0.5}).result(timeout=30)
        goal = robot.follow_joint_trajectory(
            ["joint0", "joint1"], [([0.2, 0.1], 2.0), ([0.0, 0.0], 4.0)])
        goal.cancel()

Every call that needs an answer raises a :class:`~plem_runtime.errors.ZenohError` (WHAT/WHY/
HOW): :class:`~plem_runtime.errors.BusTimeout` when nothing answers in time ("denied, or no
such service"), :class:`~plem_runtime.errors.RequestRefused` when the component says no.
A controller the robot does not run is a :class:`~plem_runtime.errors.NotFoundError`.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Iterable, Sequence

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.goal_parts import request_goal
from plem_runtime.bus.session import Bus, client_connect
from plem_runtime.control.goal_joints import ambiguous_joints
from plem_runtime.description.controllers_config import DEFAULT_CONTROLLER
from plem_runtime.errors import BusTimeout, NotFoundError, PlemError, ZenohError


#: error_code of a goal whose controller manager vanished before it ended (not one of
#: control_msgs' codes, which all come from a live server)
SERVER_LOST = -100


def controller_joints(info: m.ControllerInfo) -> list[str]:
    """The joints of a controller, from its ``<joint>/position`` command interfaces (a joint
    name may hold a '/': a prefix such as ``r1/``)."""
    return [k.rsplit("/", 1)[0] for k in info.required_command_interfaces
            if k.endswith("/position")]


class GoalHandle:
    """One goal: its id, its feedback as it comes, its result, and cancel()."""

    def __init__(self, client: "RobotClient", controller: str, reply: m.GoalReply) -> None:
        self.client = client
        self.controller = controller
        self.reply = reply
        self.goal_id = reply.goal_id
        self.accepted = reply.accepted
        self.reason = reply.reason
        self.feedback: m.TrajectoryFeedback | None = None
        self.feedback_count = 0
        self._result: m.TrajectoryResult | None = None
        self._done = threading.Event()
        self._callbacks: list[Callable[[m.TrajectoryFeedback], None]] = []
        self._done_callbacks: list[Callable[[m.TrajectoryResult], None]] = []
        self._lock = threading.Lock()
        #: the controller managers alive when it was accepted (liveliness token keys)
        self.servers: set[str] = set()
        if not self.accepted:
            self._result = m.TrajectoryResult(goal_id="", status=m.GoalStatus.ABORTED,
                                              error_code=reply.error_code,
                                              error_string=reply.reason)
            self._done.set()

    def on_feedback(self, callback: Callable[[m.TrajectoryFeedback], None]) -> None:
        self._callbacks.append(callback)

    def _feedback(self, msg: m.TrajectoryFeedback) -> None:
        self.feedback = msg
        self.feedback_count += 1
        for cb in self._callbacks:
            cb(msg)

    def add_done_callback(self, callback: Callable[[m.TrajectoryResult], None]) -> None:
        """Call ``callback(result)`` once the goal ends (at once if it has): from the thread
        that sees the result, so it must be quick. Waiting without a thread per goal."""
        with self._lock:
            if self._result is None:
                self._done_callbacks.append(callback)
                return
        callback(self._result)

    def _finish(self, msg: m.TrajectoryResult) -> None:
        with self._lock:
            if self._result is not None:
                return
            self._result = msg
            self._done.set()
            callbacks, self._done_callbacks = self._done_callbacks, []
        self.client._forget(self)
        for cb in callbacks:
            cb(msg)

    @property
    def done(self) -> bool:
        return self._done.is_set()

    def result(self, timeout: float | None = None) -> m.TrajectoryResult:
        """Wait for the result; raises TimeoutError when it does not come in time."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._done.wait(0.25):
            if self.accepted:  # a result published before we listened: ask for it
                found = self.client._query_result(self.controller, self.goal_id)
                if found is not None:
                    self._finish(found)
                    break
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"goal {self.goal_id} gave no result within {timeout} s")
        return self._result

    def cancel(self, timeout: float = 5.0) -> m.Ack:
        return self.client.bus.request(keys.FJT_CANCEL, m.CancelRequest(goal_id=self.goal_id),
                                       controller=self.controller, timeout=timeout)


class RobotClient:
    #: goals tracked at once (for their feedback and results); a goal is forgotten when it
    #: ends, and past this many the oldest is (its handle still asks for its result)
    max_tracked_goals = 1000

    def __init__(self, robot: str, *, connect: Iterable[str] | None = None,
                 bus: Bus | None = None, timeout: float = 5.0,
                 config: str | None = None) -> None:
        """``connect``: the router (default tcp/127.0.0.1:7447). ``config``: a Zenoh client
        config (e.g. a security profile's operator.json5), whose own connect endpoints are
        used unless ``connect`` is given."""
        self.robot = robot
        self.timeout = timeout
        self._own_bus = bus is None
        self.bus = bus or Bus.open(robot, connect=client_connect(connect, config),
                                   user_config=config)
        self._goals: dict[str, GoalHandle] = {}
        self._lock = threading.Lock()
        self._subs: dict[str, object] = {}
        self._latest: dict[str, object] = {}  # key -> the latest sample that decoded
        #: key -> samples skipped because they did not decode (someone else's bytes)
        self.undecodable: dict[str, int] = {}
        self._servers: set[str] = set()  # the controller managers' liveliness token keys

    # the robot ----------------------------------------------------------------------------
    def set_mode(self, mode: str | m.RobotMode, reset: bool = False) -> m.SetModeReply:
        return self.bus.request(keys.SET_MODE, m.SetModeRequest(mode=m.RobotMode(mode),
                                                                 reset=reset),
                                timeout=self.timeout)

    def _latest_of(self, spec: keys.KeySpec, type_, timeout: float, newer_than: float):
        key = self.bus.key(spec)
        if key not in self._subs:
            def on_sample(sample, key=key) -> None:
                # anyone on the network can put on the key: a sample that does not decode
                # is skipped and counted, never raised to the caller
                try:
                    self._latest[key] = m.decode(sample.payload.to_bytes(), type_)
                except (msgspec.DecodeError, msgspec.ValidationError):
                    self.undecodable[key] = self.undecodable.get(key, 0) + 1
            self._subs[key] = self.bus.session.declare_subscriber(key, on_sample)
        deadline = time.monotonic() + timeout
        while True:
            msg = self._latest.get(key)
            if msg is not None and msg.stamp > newer_than:
                return msg
            if time.monotonic() > deadline:
                raise BusTimeout(f"No sample on {key}", what="A running RT driver publishing it",
                                 why=f"Nothing arrived within {timeout:g} s",
                                 how="Check that the robot is up (`plem list`)")
            time.sleep(0.005)

    def joint_state(self, timeout: float = 5.0, newer_than: float = 0.0) -> m.JointState:
        """The latest joint state (one stamped after ``newer_than``, a time.time())."""
        return self._latest_of(keys.JOINT_STATES, m.JointState, timeout, newer_than)

    def robot_state(self, timeout: float = 5.0, newer_than: float = 0.0) -> m.RobotState:
        """The latest robot state (one stamped after ``newer_than``, a time.time())."""
        return self._latest_of(keys.ROBOT_STATE, m.RobotState, timeout, newer_than)

    # the controller manager -------------------------------------------------------------
    def list_controllers(self) -> list[m.ControllerInfo]:
        return self.bus.request(keys.LIST_CONTROLLERS, m.EmptyRequest(),
                                timeout=self.timeout).controllers

    def list_hardware_interfaces(self) -> m.ListHardwareReply:
        return self.bus.request(keys.LIST_HARDWARE, m.EmptyRequest(), timeout=self.timeout)

    def switch_controller(self, activate: Sequence[str] = (), deactivate: Sequence[str] = (),
                          strict: bool = True) -> m.Ack:
        return self.bus.request(keys.SWITCH_CONTROLLER, m.SwitchControllerRequest(
            activate=list(activate), deactivate=list(deactivate),
            strictness="strict" if strict else "best_effort"), timeout=self.timeout)

    def _listen(self, controller: str) -> None:
        if controller in self._subs:
            return
        fb = self.bus.key(keys.FJT_FEEDBACK, controller=controller, goal_id="*")
        res = self.bus.key(keys.FJT_RESULT, controller=controller, goal_id="*")

        def on_feedback(sample) -> None:
            try:
                msg = m.decode(sample.payload.to_bytes(), m.TrajectoryFeedback)
            except (msgspec.DecodeError, msgspec.ValidationError):
                return
            handle = self._goals.get(msg.goal_id)
            if handle is not None:
                handle._feedback(msg)

        def on_result(sample) -> None:
            try:
                msg = m.decode(sample.payload.to_bytes(), m.TrajectoryResult)
            except (msgspec.DecodeError, msgspec.ValidationError):
                return
            handle = self._goals.get(msg.goal_id)
            if handle is not None:
                handle._finish(msg)

        self._subs[controller] = (self.bus.session.declare_subscriber(fb, on_feedback),
                                  self.bus.session.declare_subscriber(res, on_result))

    def _query_result(self, controller: str, goal_id: str) -> m.TrajectoryResult | None:
        try:
            return self.bus.request(keys.FJT_RESULT_QUERY, m.ResultRequest(), timeout=1.0,
                                    controller=controller, goal_id=goal_id)
        except ZenohError:
            return None

    def _watch_servers(self) -> set[str]:
        """The controller managers alive now (their liveliness token keys), watched from
        here on: when one's token disappears (a crash at once; a hang once the supervisor
        has killed it), every goal it held ends ABORTED, for its result is lost."""
        import zenoh

        spec = self.bus.key(keys.ALIVE, component="controller_manager", instance="*")
        if "__servers__" not in self._subs:
            def on_token(sample) -> None:
                key = str(sample.key_expr)
                if sample.kind == zenoh.SampleKind.PUT:
                    self._servers.add(key)
                    return
                self._servers.discard(key)
                for handle in list(self._goals.values()):
                    self._lost_if_orphaned(handle, key.rsplit("/", 1)[-1])
            self._subs["__servers__"] = self.bus.session.liveliness().declare_subscriber(
                spec, on_token)
            for reply in self.bus.session.liveliness().get(spec, timeout=1.0):
                if reply.ok is not None:
                    self._servers.add(str(reply.ok.key_expr))
        return set(self._servers)

    def _send(self, spec, request, controller: str) -> GoalHandle:
        self._listen(controller)
        servers = self._watch_servers()
        reply = request_goal(self.bus, request, controller, self.timeout) \
            if spec is keys.FJT_GOAL else \
            self.bus.request(spec, request, controller=controller, timeout=self.timeout)
        handle = GoalHandle(self, controller, reply)
        if reply.accepted:
            handle.servers = servers
            with self._lock:
                self._goals[reply.goal_id] = handle
                while len(self._goals) > self.max_tracked_goals:
                    self._goals.pop(next(iter(self._goals)))
            self._lost_if_orphaned(handle, "while the goal was being accepted")
        return handle

    def _forget(self, handle: GoalHandle) -> None:
        """An ended goal is not tracked any more (the bridge and the planner are long-lived
        clients: they kept one handle per goal for ever)."""
        with self._lock:
            if self._goals.get(handle.goal_id) is handle:
                del self._goals[handle.goal_id]

    def _lost_if_orphaned(self, handle: GoalHandle, which: str) -> None:
        """End ``handle`` ABORTED (SERVER_LOST) when none of the controller managers alive
        at its acceptance is alive any more: its result will never come."""
        if not handle.servers or handle.servers & self._servers:
            return
        handle._finish(m.TrajectoryResult(
            goal_id=handle.goal_id, status=m.GoalStatus.ABORTED, error_code=SERVER_LOST,
            error_string=f"the controller manager that accepted the goal went away ({which}: "
                         "its liveliness token disappeared) before the goal ended; its result "
                         "is lost"))

    def follow_joint_trajectory(self, joint_names: Sequence[str],
                                points: Sequence[m.TrajectoryPoint | tuple],
                                controller: str = DEFAULT_CONTROLLER, *,
                                path_tolerance: dict[str, float] | None = None,
                                goal_tolerance: dict[str, float] | None = None,
                                goal_time_tolerance: float = 0.0) -> GoalHandle:
        """Send a trajectory. ``points`` are TrajectoryPoints or tuples
        ``(positions, time_from_start)`` / ``(positions, velocities, time_from_start)``."""
        pts = []
        for p in points:
            if isinstance(p, m.TrajectoryPoint):
                pts.append(p)
            elif len(p) == 2:
                pts.append(m.TrajectoryPoint(positions=list(p[0]), time_from_start=float(p[1])))
            else:
                pts.append(m.TrajectoryPoint(positions=list(p[0]), velocities=list(p[1]),
                                             time_from_start=float(p[2])))
        goal = m.FollowJointTrajectoryGoal(
            joint_names=list(joint_names), points=pts,
            path_tolerance=[m.JointToleranceMsg(name=n, position=v)
                            for n, v in (path_tolerance or {}).items()],
            goal_tolerance=[m.JointToleranceMsg(name=n, position=v)
                            for n, v in (goal_tolerance or {}).items()],
            goal_time_tolerance=goal_time_tolerance)
        return self._send(keys.FJT_GOAL, goal, controller)

    def move_to(self, positions: dict[str, float] | Sequence[float],
                controller: str = DEFAULT_CONTROLLER, *, joint_names: Sequence[str] | None = None,
                velocity_scaling: float = 1.0, acceleration_scaling: float = 1.0) -> GoalHandle:
        """Move time-optimally to ``positions`` (a {joint: position} dict, or a list for
        ``joint_names``, default: the controller's joints)."""
        if isinstance(positions, dict):
            names, values = list(positions), list(positions.values())
        else:
            if joint_names is None:
                info = next((c for c in self.list_controllers() if c.name == controller), None)
                if info is None:
                    raise NotFoundError(f"No controller '{controller}'", what="A running "
                                     "controller", why="list_controllers does not name it",
                                     how="Check the controller name")
                joint_names = controller_joints(info)
            names, values = list(joint_names), list(positions)
        problem = ambiguous_joints(names) or (
            None if len(names) == len(values) else
            f"{len(values)} positions for {len(names)} joints")
        if problem:
            raise PlemError("move_to: an ambiguous goal", what="Each joint once, with one "
                            "position", why=problem, how="Fix joint_names and positions")
        return self._send(keys.MOVE_TO, m.MoveToGoal(
            joint_names=names, positions=values, velocity_scaling=velocity_scaling,
            acceleration_scaling=acceleration_scaling), controller)

    # the planner ------------------------------------------------------------------------
    def _planner(self, spec, request, timeout: float | None = None):
        return self.bus.request(spec, request, timeout=timeout or self.timeout)

    def named_states(self) -> dict[str, dict[str, dict[str, float]]]:
        return self._planner(keys.NAMED_STATES, m.EmptyRequest()).groups

    def plan(self, *, group: str = "arm", named_state: str | None = None,
             joint_positions: dict[str, float] | None = None, pose: m.PoseGoal | None = None,
             start_state: dict[str, float] | None = None, velocity_scaling: float = 1.0,
             acceleration_scaling: float = 1.0) -> m.PlanReply:
        """Plan to one goal (a named state, joint positions, or a tip pose)."""
        return self._planner(keys.PLAN, m.PlanRequest(
            group=group, named_state=named_state, joint_positions=joint_positions, pose=pose,
            start_state=start_state, max_velocity_scaling_factor=velocity_scaling,
            max_acceleration_scaling_factor=acceleration_scaling), timeout=30.0)

    def execute(self, *, group: str = "arm", named_state: str | None = None,
                joint_positions: dict[str, float] | None = None, pose: m.PoseGoal | None = None,
                velocity_scaling: float = 1.0, acceleration_scaling: float = 1.0,
                controller: str = DEFAULT_CONTROLLER, timeout: float = 120.0) -> m.PlanReply:
        """Plan, then execute through the controller; returns when the motion ended."""
        return self._planner(keys.EXECUTE, m.PlanRequest(
            group=group, named_state=named_state, joint_positions=joint_positions, pose=pose,
            max_velocity_scaling_factor=velocity_scaling,
            max_acceleration_scaling_factor=acceleration_scaling, controller=controller),
            timeout=timeout)

    def ik(self, position: Sequence[float], orientation: Sequence[float] | None = None, *,
           group: str = "arm", seed: dict[str, float] | None = None,
           timeout: float | None = None, avoid_collisions: bool = True) -> m.IkReply:
        return self._planner(keys.IK, m.IkRequest(
            group=group, pose=m.PoseGoal(position=list(position),
                                         orientation=list(orientation) if orientation else None),
            seed=seed, timeout=timeout, avoid_collisions=avoid_collisions), timeout=10.0)

    def fk(self, positions: dict[str, float] | None = None, *, group: str = "arm"
           ) -> m.FkReply:
        return self._planner(keys.FK, m.FkRequest(group=group, positions=positions))

    def close(self) -> None:
        for sub in list(self._subs.values()):
            for s in (sub if isinstance(sub, tuple) else (sub,)):
                try:
                    s.undeclare()
                except Exception:
                    pass
        self._subs.clear()
        if self._own_bus:
            self.bus.close()

    def __enter__(self) -> "RobotClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
