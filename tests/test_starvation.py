"""Nobody can starve a command (issue 27.4): a flood of IK requests with a huge timeout on an
unreachable pose, sent by a reader, must not keep the operator's commands from being answered,
and a busy planner stops when it is asked to.

Seen before: the planner ran plan, execute and IK in one pool of four workers, and took the
caller's IK timeout as it came; four IK calls with ``timeout: 1e6`` held every worker, so a
plan or an execute got no answer at all, and the planner had to be forced out at shutdown.

plem-launch runs the RT driver, the controller manager and the planner as processes; the flood
and the commands go through real Zenoh sessions on its loopback router.
"""

from __future__ import annotations

import threading

import pytest

from conftest import Launch, robot_name, trajectory_mode, wait_for
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.client import RobotClient
from plem_runtime.errors import ZenohError

NAMES = [f"joint{i}" for i in range(6)]
UNREACHABLE = m.PoseGoal(position=[4.0, 0.0, 0.0])  # 4 m away: the arm reaches about 1 m
HUGE = 1e6  # s: the timeout of every IK call in the flood
FLOODERS = 8  # concurrent IK callers, more than the planner has workers and queue places


class Flood:
    """``FLOODERS`` threads, each with an IK request in flight at every moment: as soon as one
    is answered the next goes out, until :meth:`stop`. Every answer is kept: an IkReply or
    the reason of an error reply (a busy planner refuses)."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.replies: list[m.IkReply] = []
        self.refusals: list[str] = []
        self.sent = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._run, daemon=True)
                         for _ in range(FLOODERS)]

    def start(self) -> "Flood":
        for t in self._threads:
            t.start()
        wait_for(lambda: self.sent >= FLOODERS, what="every flooder's first request")
        return self

    @property
    def running(self) -> bool:
        """Some IK request is still in flight (the flood is not done)."""
        return any(t.is_alive() for t in self._threads)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                self.sent += 1
            try:
                reply = self.bus.request(keys.IK, m.IkRequest(pose=UNREACHABLE, timeout=HUGE),
                                         timeout=30.0)
            except ZenohError as exc:
                with self._lock:
                    self.refusals.append(exc.why)
                continue
            with self._lock:
                self.replies.append(reply)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(35.0)


class Execute:
    """``client.execute`` of a slow move in a thread of its own, once its goal runs (its
    first feedback has come)."""

    def __init__(self, client: RobotClient) -> None:
        feedback = threading.Event()
        sub = client.bus.session.declare_subscriber(
            client.bus.key(keys.FJT_FEEDBACK, controller="arm_controller", goal_id="*"),
            lambda sample: feedback.set())
        self._replies: list[m.PlanReply] = []
        self._thread = threading.Thread(target=lambda: self._replies.append(client.execute(
            joint_positions={"joint0": 1.2}, velocity_scaling=0.05,
            acceleration_scaling=0.05, timeout=60.0)), daemon=True)
        self._thread.start()
        try:
            wait_for(lambda: feedback.is_set() or not self._thread.is_alive(), timeout=30,
                     what="the executed goal's feedback")
        finally:
            sub.undeclare()
        assert feedback.is_set(), f"the execute ended before its goal ran: {self._replies}"

    def reply(self) -> m.PlanReply:
        self._thread.join(60.0)
        assert self._replies, "execute gave no answer"
        return self._replies[0]


@pytest.fixture
def stack(request, tmp_path):
    """plem-launch of the default robot under a name of the test's own: the RT driver, the
    controller manager and the planner as processes. Yields (launch, client, flood bus)."""
    name = robot_name(request)
    with Launch(tmp_path, f"robot_name:={name}", "bridge:=false", "ai_server:=false") \
            as launch:
        launch.ready()
        client = RobotClient(name, connect=[launch.endpoint])
        flood_bus = Bus.open(name, connect=[launch.endpoint])
        try:
            yield launch, client, flood_bus
        finally:
            client.close()
            flood_bus.close()


def test_commands_are_answered_while_an_ik_flood_runs(stack):
    launch, client, flood_bus = stack
    trajectory_mode(client)
    flood = Flood(flood_bus).start()
    try:
        # the planner is full: it refuses IK calls beyond its worker and its queue
        wait_for(lambda: any("busy" in why for why in flood.refusals), timeout=30,
                 what=lambda: "an IK call refused as busy (the flood fills the planner); "
                              f"refused: {flood.refusals[:3]}")
        # set_mode (the RT driver), a plan (the planner, beside the flood)
        assert client.set_mode("TRAJECTORY").accepted
        assert flood.running
        plan = client.plan(joint_positions={"joint0": 0.4})
        assert plan.ok, plan.reason
        assert flood.running

        # an execute through the planner starts a goal; the goal is cancelled
        execute = Execute(client)
        assert flood.running
        cancel = client.bus.request(keys.FJT_CANCEL, m.CancelRequest(),
                                    controller="arm_controller")
        assert cancel.ok, cancel.reason
        executed = execute.reply()
        assert not executed.ok and executed.result is not None, executed
        assert executed.result.status is m.GoalStatus.CANCELED, executed
        assert flood.running

        # a goal straight to the controller, and its cancel
        state = client.joint_state()
        goal = client.follow_joint_trajectory(NAMES, [([0.2] + list(state.position[1:]),
                                                       20.0)])
        assert goal.accepted, goal.reason
        assert goal.cancel().ok
        assert goal.result(timeout=20).status is m.GoalStatus.CANCELED
        assert flood.running
    finally:
        flood.stop()
    # every IK the planner ran was capped; the others were refused because it was busy
    assert flood.replies and flood.refusals, (flood.replies, flood.refusals)
    for reply in flood.replies:
        assert not reply.ok and reply.error_code == "NO_IK_SOLUTION", reply
        assert "capped" in reply.reason, reply.reason
    for reason in flood.refusals:
        assert "busy" in reason, reason


def test_a_busy_planner_stops_when_asked(stack):
    """An operator's restart while the planner's IK worker is busy, requests wait and an
    execute runs: the planner exits by itself (code 0) on the supervisor's SIGINT, and the
    execute's goal is cancelled (move_group's trajectory execution manager stops its
    trajectory when it goes down). It was forced out (the shutdown guard's exit code 1, or
    SIGKILL): its pool waited for the IK calls."""
    launch, client, flood_bus = stack
    trajectory_mode(client)
    flood = Flood(flood_bus).start()
    try:
        execute = Execute(client)
        ack = client.bus.request(keys.SUPERVISOR_RESTART, m.RestartRequest(component="planner"))
        assert ack.ok, ack.reason
        line = launch.wait_line("planner: stopping -> stopped (", timeout=30)
        executed = execute.reply()
    finally:
        flood.stop()
    assert "exit code 0;" in line, launch.text
    assert "forcing it out" not in launch.text
    assert not executed.ok and executed.error_code == "PREEMPTED", executed

    def ended():
        try:
            return client.bus.request(keys.FJT_RESULT_QUERY, m.ResultRequest(),
                                      controller="arm_controller", goal_id=executed.goal_id)
        except ZenohError:  # not ended yet: braking
            return None
    result = wait_for(ended, what="the execute's goal ended")
    assert result.status is m.GoalStatus.CANCELED, result


# --- the bus: a lane per queryable ------------------------------------------------------------
@pytest.fixture
def buses(router):
    """A serving bus and a calling bus on the loopback router, for robot 'lanes'."""
    server, caller = Bus.open("lanes", connect=[router]), Bus.open("lanes", connect=[router])
    try:
        yield server, caller
    finally:
        caller.close()
        server.close()


def declared(server: Bus, caller: Bus) -> None:
    """Wait until the router knows the server's queryables: a get routed before a
    declaration reached it ends with no answer at all. Declarations of one session arrive
    in order, so a probe declared last and answered means the others have arrived too."""
    server.serve(keys.ROBOT_DESCRIPTION_QUERY,
                 lambda req: m.RobotDescription(stamp=0.0, urdf=""))

    def answered() -> bool:
        try:
            return caller.request(keys.ROBOT_DESCRIPTION_QUERY, m.EmptyRequest()) is not None
        except ZenohError:
            return False
    wait_for(answered, what="the server's queryables known to the router")


def blocking(entered: threading.Semaphore, release: threading.Event):
    def handler(req):
        entered.release()
        release.wait(30)
        return m.NamedStatesReply(groups={})
    return handler


def test_a_slow_queryable_never_holds_up_another(buses):
    """Six calls of a handler that blocks, and meanwhile another key of the same process is
    answered. Before, every threaded handler shared one pool of four: four blocked calls
    left none for the other key."""
    server, caller = buses
    entered, release = threading.Semaphore(0), threading.Event()
    server.serve(keys.NAMED_STATES, blocking(entered, release), threaded=True)
    server.serve(keys.JOINT_LIMITS, lambda req: m.JointLimitsReply(robot="lanes", joints=[]),
                 threaded=True)
    declared(server, caller)
    answers: list = []
    callers = [threading.Thread(target=lambda: answers.append(caller.request(
        keys.NAMED_STATES, m.EmptyRequest(), timeout=30)), daemon=True) for _ in range(6)]
    try:
        for t in callers:
            t.start()
        for _ in range(4):  # every worker the slow key may have is busy
            assert entered.acquire(timeout=30)
        assert caller.request(keys.JOINT_LIMITS, m.EmptyRequest()).robot == "lanes"
        assert not answers  # the slow calls still run
    finally:
        release.set()
        for t in callers:
            t.join(30)
    assert len(answers) == 6


def test_a_full_lane_refuses_at_once_and_says_busy(buses):
    """One worker and one place in the queue, three calls: whichever comes last is refused
    while the first still runs, with a reason naming the key; the two others are
    answered."""
    server, caller = buses
    entered, release = threading.Semaphore(0), threading.Event()
    server.serve(keys.NAMED_STATES, blocking(entered, release), workers=1, backlog=1)
    declared(server, caller)
    outcomes = calls(caller, 3)
    try:
        assert entered.acquire(timeout=30)  # the worker runs one
        wait_for(lambda: any(isinstance(o, str) for o in outcomes), what="a refusal")
        refused = [o for o in outcomes if isinstance(o, str)]
        assert len(refused) == 1 and len(outcomes) == 1, outcomes  # the others wait
        assert "busy" in refused[0] and "planner/named_states" in refused[0], refused
    finally:
        release.set()
    wait_for(lambda: len(outcomes) == 3, what="every call answered")
    assert sum(isinstance(o, m.NamedStatesReply) for o in outcomes) == 2, outcomes


def calls(caller: Bus, n: int) -> list:
    """``n`` calls of named_states, each in a thread of its own; the list fills with their
    outcomes: a reply, or the reason of a refusal."""
    outcomes: list = []

    def call() -> None:
        try:
            outcomes.append(caller.request(keys.NAMED_STATES, m.EmptyRequest(), timeout=30))
        except ZenohError as exc:
            outcomes.append(exc.why)
    for _ in range(n):
        threading.Thread(target=call, daemon=True).start()
    return outcomes


def test_closing_a_bus_refuses_what_waits(router):
    """A bus that closes answers the calls still waiting ("stopping"), and those that come
    after; the one that runs finishes."""
    server, caller = Bus.open("lanes", connect=[router]), Bus.open("lanes", connect=[router])
    entered, release = threading.Semaphore(0), threading.Event()
    server.serve(keys.NAMED_STATES, blocking(entered, release), workers=1, backlog=4)
    declared(server, caller)
    outcomes = calls(caller, 3)
    try:
        assert entered.acquire(timeout=30)
        closer = threading.Thread(target=server.stop_serving, daemon=True)
        closer.start()
        wait_for(lambda: sum(isinstance(o, str) for o in outcomes) == 2,
                 what="the two waiting calls refused")
        assert all("stopping" in o for o in outcomes), outcomes
        release.set()
        closer.join(30)
        wait_for(lambda: len(outcomes) == 3, what="every call answered")
        assert sum(isinstance(o, m.NamedStatesReply) for o in outcomes) == 1, outcomes
    finally:
        release.set()
        caller.close()
        server.close()
