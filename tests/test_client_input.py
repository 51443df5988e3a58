"""The Python client reads what anyone on the network may put on the robot's keys: other
people's bytes never raise out of it (issue 18)."""

import time

import pytest

from conftest import wait_for
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.client import RobotClient

GARBAGE = [b"", b"\x00\xff", b"{", b"[]", b'{"stamp": "x"}', b"null", "é".encode("latin-1"),
           b'{"stamp": 1e999, "name": 5}']


def test_garbage_on_joint_states_is_skipped_and_counted(router):
    client = RobotClient("fuzzbot", connect=[router])
    other = Bus.open("fuzzbot", connect=[router])
    try:
        key = other.key(keys.JOINT_STATES)
        pub = other.session.declare_publisher(key)
        good = m.JointState(stamp=time.time(), name=["j0"], position=[0.5], velocity=[0.0],
                            effort=[0.0])

        def send_all():  # the client subscribes on its first read: keep sending
            for raw in GARBAGE:
                pub.put(raw)
            pub.put(m.encode(good))
            for raw in GARBAGE:  # garbage after the good sample does not replace it
                pub.put(raw)
            return True

        send_all()
        try:
            state = client.joint_state(timeout=0.2)
        except Exception as exc:  # nothing yet (the subscription was new): only a timeout
            assert "No sample" in str(exc), exc
        wait_for(lambda: send_all() and sum(client.undecodable.values()) >= len(GARBAGE),
                 10, what="the garbage counted")
        state = client.joint_state(timeout=5)
        assert state.position == [0.5]
        assert client.undecodable[key] >= len(GARBAGE)
    finally:
        other.session.close()
        client.close()


def test_finished_goals_are_not_kept(router):
    """RobotClient kept a handle for every goal it sent, for ever: the bridge and the planner
    (long-lived clients) grew with every goal (issue 27). A goal is forgotten when it ends;
    its handle still has the result."""
    import itertools

    robot = "goalbot"
    controller = Bus.open(robot, connect=[router])
    client = RobotClient(robot, connect=[router])
    ids = itertools.count()
    controller.serve(keys.FJT_GOAL, lambda req: m.GoalReply(accepted=True,
                                                            goal_id=f"g{next(ids)}"),
                     controller="arm_controller")
    try:
        handles = [client.follow_joint_trajectory(["j0"], [([0.1], 1.0)]) for _ in range(50)]
        assert all(h.accepted for h in handles) and len(client._goals) == 50
        seen = []
        handles[0].add_done_callback(seen.append)
        for h in handles:
            controller.publish(keys.FJT_RESULT, m.TrajectoryResult(
                goal_id=h.goal_id, status=m.GoalStatus.SUCCEEDED), controller="arm_controller",
                goal_id=h.goal_id)
        wait_for(lambda: all(h.done for h in handles), 10, what="every result")
        assert client._goals == {}
        assert handles[-1].result(timeout=1).status is m.GoalStatus.SUCCEEDED
        assert [r.goal_id for r in seen] == ["g0"]
        late = []
        handles[0].add_done_callback(late.append)  # after the end: called at once
        assert late == seen
        # goals that never end are bounded too: the oldest is no longer tracked (its handle
        # still asks for its result)
        client.max_tracked_goals = 5
        more = [client.follow_joint_trajectory(["j0"], [([0.1], 1.0)]) for _ in range(8)]
        assert list(client._goals) == [h.goal_id for h in more[-5:]]
    finally:
        controller.session.close()
        client.close()


def test_a_nan_is_named_before_it_is_sent(router):
    """JSON has no NaN: it went as null, and the controller answered "Expected `float`, got
    `null`" (issue 28, item 16)."""
    from plem_runtime.errors import PlemError

    with RobotClient("nan_robot", connect=[router]) as client:
        with pytest.raises(PlemError) as err:
            client.move_to({"joint0": float("nan")})
        assert "$.positions[0] = nan" in err.value.why
        with pytest.raises(PlemError) as err:
            client.follow_joint_trajectory(["joint0"], [([0.0], 1.0), ([float("inf")], 2.0)])
        assert "$.points[1].positions[0] = inf" in err.value.why


def test_joint_names_with_a_slash_are_one_joint_each(router, monkeypatch):
    """A prefix such as ``r1/`` holds a '/': the controller's joints came out as 'r1' six
    times, and move_to([...]) refused its own robot ("names r1 more than once"), as did
    `plem play` of the robot's own bag (issue 28, item 15)."""
    from plem_runtime.client import controller_joints

    names = [f"r1/joint{i}" for i in range(6)]
    info = m.ControllerInfo(name="arm_controller", type="joint_trajectory_controller",
                            state="active", claimed_interfaces=[],
                            required_command_interfaces=[f"{n}/position" for n in names],
                            required_state_interfaces=[])
    assert controller_joints(info) == names
    sent = []
    with RobotClient("slash_robot", connect=[router]) as client:
        monkeypatch.setattr(client, "list_controllers", lambda: [info])
        monkeypatch.setattr(client, "_send", lambda spec, goal, controller: sent.append(goal))
        client.move_to([0.1] * 6)
    assert sent[0].joint_names == names
