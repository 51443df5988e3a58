"""Large trajectory goals never stall the controller manager's loop (issue 28, item 4).

Real processes: the RT driver and the controller manager over shared memory, goals through
Zenoh. The loop's health is read where it matters: the RT driver brakes its stream when no
new command came for 10 ms (``stale_brakes``), and its watchdog holds the arm when commands
stop (``watchdog_trips``). Before the fix, a 14 MB junk goal aborted a running move, and a
valid 20,000-point goal took 1.17 s to accept and tripped the watchdog.
"""

import math
import time

import msgspec
import pytest

from plem_runtime.bus import goal_parts, keys, messages as m, stepwise
from plem_runtime.client import RobotClient
from plem_runtime.rt.shm import SHM_DIR, segment_name
from conftest import Node, robot_name, trajectory_mode, wait_for

PKG = "indy7_v2_description"
HOME = [0.0, 0.0, -1.57, 0.0, -1.57, 0.0]
NAMES = [f"joint{i}" for i in range(6)]


@pytest.fixture
def arm(request, router):
    name = robot_name(request)
    nodes = [Node("rt_driver", "--package", PKG, "--robot", name, "--connect", router)]
    nodes[0].wait_line("RT driver running")
    nodes.append(Node("controller_manager", "--package", PKG, "--robot", name, "--connect",
                      router))
    nodes[1].wait_line("controllers active")
    client = RobotClient(name, connect=[router])
    trajectory_mode(client)
    yield client
    client.close()
    for node in reversed(nodes):
        node.stop()
    assert not (SHM_DIR / segment_name(name)).exists()


def rt_counts(client, since: float) -> dict[str, int]:
    """The RT driver's safety counters, from a diagnostics sample sent after ``since``."""
    stats = client._latest_of(keys.RT_DIAGNOSTICS, m.LoopStats, 5.0, since)
    return {**stats.safety, "watchdog_trips": stats.watchdog_trips}


def assert_loop_held(client, before: dict[str, int]) -> None:
    """The watchdog never held the arm. The copy out of Zenoh of a request of several MB
    holds the GIL (measured 15-35 ms for 14 MB), which the RT driver may meet with a stale
    brake of its stream (reported, not asserted: the count depends on the machine's load)."""
    after = rt_counts(client, time.time())
    assert after["watchdog_trips"] == before["watchdog_trips"]
    print(f"stale brakes: {after['stale_brakes'] - before['stale_brakes']}")


def raw_goal(client, payload: bytes, timeout: float = 30.0) -> tuple[bool, str]:
    """Send ``payload`` as it is to the controller's goal key: (accepted, reason)."""
    k = client.bus.key(keys.FJT_GOAL, controller="arm_controller")
    for reply in client.bus.session.get(k, payload=payload, timeout=timeout):
        if reply.ok is not None:
            r = m.decode(reply.ok.payload.to_bytes(), m.GoalReply)
            return r.accepted, r.reason
        return False, m.decode(reply.err.payload.to_bytes(), m.Ack).reason
    return False, "no reply"


def moving(arm):
    move = arm.move_to({"joint0": 0.6}, velocity_scaling=0.2)
    assert move.accepted
    wait_for(lambda: move.feedback_count > 5, what="the move under way")
    return move


def assert_succeeded(handle) -> None:
    done = handle.result(timeout=60)
    assert done.status is m.GoalStatus.SUCCEEDED, done.error_string


def junk_goal(points: int, bad: int) -> bytes:
    """A goal of ``points`` points that decodes as far as point ``bad``: its positions are
    strings."""
    point = {"positions": [0.0] * 6, "velocities": [0.0] * 6, "accelerations": [0.0] * 6,
             "time_from_start": 1.0}
    rows = [dict(point, time_from_start=1.0 + k * 1e-3) for k in range(points)]
    rows[bad]["positions"] = ["junk"] * 6
    return msgspec.json.encode({"joint_names": NAMES, "points": rows})


def test_a_14_mb_goal_is_refused_unread_and_the_running_move_goes_on(arm):
    junk = junk_goal(96_000, 20_000)
    assert len(junk) > 14_000_000
    before = rt_counts(arm, time.time())
    move = moving(arm)
    ok, reason = raw_goal(arm, junk)
    assert not ok and f"more than the {keys.MAX_REQUEST_BYTES} this key takes" in reason
    assert_succeeded(move)
    assert_loop_held(arm, before)


def test_junk_within_the_cap_is_refused_naming_the_point_and_the_move_goes_on(arm):
    junk = junk_goal(5_800, 5_000)
    assert stepwise.STEPWISE_FROM < len(junk) <= keys.MAX_REQUEST_BYTES
    before = rt_counts(arm, time.time())
    move = moving(arm)
    ok, reason = raw_goal(arm, junk)
    assert not ok and "points[5000].positions[0]" in reason, reason
    assert_succeeded(move)
    assert_loop_held(arm, before)


def test_a_30000_point_goal_preempts_a_move_without_a_stall_and_plays_to_its_end(arm):
    """The shape ``plem play`` sends (positions, velocities and accelerations), 30,000 points
    of 0.5 ms: 15 s of a slow swing on every joint, out and back to rest, taken while another
    move runs."""
    n, dt, amp, w = 30_000, 5e-4, 0.05, 2 * math.pi / 15.0
    start = arm.joint_state().position
    points = []
    for k in range(1, n + 1):
        t = k * dt
        points.append(m.TrajectoryPoint(
            positions=[x + amp * (1 - math.cos(w * t)) for x in start],
            velocities=[amp * w * math.sin(w * t)] * 6,
            accelerations=[amp * w * w * math.cos(w * t)] * 6, time_from_start=2.0 + t))
    points[-1] = msgspec.structs.replace(points[-1], velocities=[0.0] * 6,
                                         accelerations=[0.0] * 6)
    assert len(m.encode(m.FollowJointTrajectoryGoal(joint_names=NAMES, points=points))) > \
        10 * keys.MAX_REQUEST_BYTES  # so it goes in parts
    before = rt_counts(arm, time.time())
    # a slow move (0.3 rad at 1 % of the limits: about 10 s), still under way when the goal
    # is taken
    move = arm.move_to({"joint0": start[0] + 0.3}, velocity_scaling=0.01,
                       acceleration_scaling=0.01)
    assert move.accepted
    wait_for(lambda: move.feedback_count > 5, what="the move under way")
    sent = time.monotonic()
    goal = arm.follow_joint_trajectory(NAMES, points)
    assert goal.accepted, goal.reason
    print(f"sent and accepted in {time.monotonic() - sent:.2f} s")
    assert move.result(timeout=10).status is m.GoalStatus.CANCELED
    assert_succeeded(goal)
    assert_loop_held(arm, before)


# --- the parts of a goal, in process ---------------------------------------------------------
def big_goal(n: int = 12_000) -> m.FollowJointTrajectoryGoal:
    return m.FollowJointTrajectoryGoal(joint_names=NAMES, points=[
        m.TrajectoryPoint(positions=[0.1 * math.sin(k * 1e-3 + j) for j in range(6)],
                          time_from_start=(k + 1) * 1e-3) for k in range(n)])


def test_a_goal_over_one_request_is_cut_into_parts_that_each_fit():
    goal = big_goal()
    before, last = goal_parts.parts(goal)
    assert len(before) >= 2 and last.upload == before[0].upload
    assert [p.index for p in before] == list(range(len(before)))
    for part in (*before, last):
        assert len(m.encode(part)) <= keys.MAX_REQUEST_BYTES
    assert [p for part in before for p in part.points] + last.points == goal.points
    small = m.FollowJointTrajectoryGoal(joint_names=NAMES, points=goal.points[:10])
    assert goal_parts.parts(small) == ([], small)


def test_uploads_are_bounded_and_strict():
    from plem_runtime.control import goal_uploads as gu

    uploads = gu.Uploads()
    part = m.GoalPart(upload="u1", index=0, joint_names=NAMES,
                      points=big_goal(10).points)
    assert uploads.add(part).ok
    late = uploads.add(msgspec.structs.replace(part, index=2))  # part 1 never came
    assert not late.ok and "after 1 parts" in late.reason
    with pytest.raises(gu.TrajectoryError, match="no such upload"):  # the upload is gone
        uploads.take("u1", NAMES)
    for name in ("a", "b", "c"):  # a third upload drops the oldest
        assert uploads.add(msgspec.structs.replace(part, upload=name)).ok
    with pytest.raises(gu.TrajectoryError, match="no such upload"):
        uploads.take("a", NAMES)
    with pytest.raises(gu.TrajectoryError, match="joint_names differ"):
        uploads.take("b", NAMES[::-1])
    assert len(gu.joined(uploads.take("c", NAMES) * 2)) == 20
    mixed = msgspec.structs.replace(part, upload="d", points=[
        msgspec.structs.replace(p, velocities=[0.0] * 6) for p in part.points])
    assert uploads.add(msgspec.structs.replace(part, upload="d")).ok
    assert uploads.add(msgspec.structs.replace(mixed, index=1)).ok
    with pytest.raises(gu.TrajectoryError, match="mix"):
        gu.joined(uploads.take("d", NAMES))
    huge = m.GoalPart(upload="e", index=0, joint_names=["joint0"], points=[
        m.TrajectoryPoint(positions=[0.0], time_from_start=k + 1.0)
        for k in range(gu.MAX_GOAL_POINTS + 1)])
    assert "more than" in uploads.add(huge).reason


# --- review 4 ---------------------------------------------------------------------------------
def raw_request(client, spec, payload: bytes, timeout: float = 30.0, **fields) -> str:
    """Send ``payload`` as it is to ``spec``'s key: the error reply's reason, or "" when it
    was answered."""
    k = client.bus.key(spec, **fields)
    for reply in client.bus.session.get(k, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return ""
        return m.decode(reply.err.payload.to_bytes(), m.Ack).reason
    return "no reply"


@pytest.mark.parametrize("spec,payload", [
    (keys.MOVE_TO, b'{"joint_names":["joint0"],"positions":[' +
     b",".join([b"0"] * 500_000) + b"]}"),
    (keys.SWITCH_CONTROLLER, b'{"activate":[' + b",".join([b'"a"'] * 250_000) + b"]}"),
])
def test_a_command_of_a_mib_is_refused_unread_and_the_loop_never_stalls(arm, spec, payload):
    """A command that is not a goal (move_to, switch_controller, ...) is decoded in one C
    call: 1 MiB of numbers held the GIL 24-50 ms, the stream braked and the watchdog (50 ms)
    could hold the arm. A command is small: it is refused before it is copied or decoded."""
    assert len(payload) <= keys.MAX_REQUEST_BYTES
    before = rt_counts(arm, time.time())
    move = moving(arm)
    reason = raw_request(arm, spec, payload, controller="arm_controller")
    assert_succeeded(move)  # before: aborted, the watchdog held the arm
    assert_loop_held(arm, before)
    assert f"more than the {spec.max_bytes} this key takes" in reason, reason


def test_every_key_of_a_1khz_process_is_decoded_in_short_calls():
    """The RT driver and the controller manager run a 1 kHz loop: every request they serve is
    decoded stepwise (a goal's points) or is a command of at most MAX_COMMAND_BYTES, decoded
    in one short call. Before, move_to, switch_controller, cancel and set_mode took 1 MiB."""
    rt = ("plem/{robot}/rt_driver/", "plem/{robot}/controller_manager/",
          "plem/{robot}/{controller}/")
    served = [s for s in keys.CATALOGUE if s.kind == "query" and s.template.startswith(rt)]
    assert keys.MOVE_TO in served and keys.SET_MODE in served
    for spec in served:
        assert spec.stepwise or spec.max_bytes <= keys.MAX_COMMAND_BYTES, spec.template


def test_parts_of_points_of_unequal_sizes_each_fit_one_request():
    """A recording at rest (0.0 everywhere), then moving (full-precision floats): parts cut
    at the mean point size were 1.17 MB, over the cap, and the goal was refused (review 4)."""
    rest = m.TrajectoryPoint(positions=[0.0] * 6, velocities=[0.0] * 6,
                             accelerations=[0.0] * 6, time_from_start=1.0)
    moving_ = [math.sin(k + 0.123456789) / 3.0 for k in range(6)]
    full = m.TrajectoryPoint(positions=moving_, velocities=moving_, accelerations=moving_,
                             time_from_start=1.0)
    points = [msgspec.structs.replace(rest if k < 6000 else full, time_from_start=1.0 + k * 0.02)
              for k in range(12_000)]
    goal = m.FollowJointTrajectoryGoal(joint_names=NAMES, points=points)
    before, last = goal_parts.parts(goal)
    assert before
    for part in (*before, last):
        assert len(m.encode(part)) <= keys.MAX_REQUEST_BYTES
    assert [p for part in before for p in part.points] + last.points == points


def test_a_second_part_0_never_takes_over_an_open_upload():
    """Part 0 again under an open upload id replaced the upload: the sender's later parts and
    goal were joined to another's points (review 4)."""
    from plem_runtime.control import goal_uploads as gu

    uploads = gu.Uploads()
    mine = big_goal(20).points
    theirs = [msgspec.structs.replace(p, positions=[1.0] * 6) for p in mine[:10]]
    assert uploads.add(m.GoalPart(upload="u", index=0, joint_names=NAMES,
                                  points=mine[:10])).ok
    second = uploads.add(m.GoalPart(upload="u", index=0, joint_names=NAMES, points=theirs))
    assert not second.ok and "open already" in second.reason
    assert uploads.add(m.GoalPart(upload="u", index=1, joint_names=NAMES,
                                  points=mine[10:])).ok
    whole = gu.joined(uploads.take("u", NAMES))
    assert whole.positions.tolist() == [list(p.positions) for p in mine]


def test_no_call_of_a_stepwise_decode_reads_more_than_an_item(monkeypatch):
    """Each call into msgspec holds the GIL for as long as it reads: a request under
    STEPWISE_FROM (256 KiB) was decoded in one call, and so was the rest of the object (up to
    REST_MAX, 256 KiB), 7-10 ms of dense numbers (a point of 125,000 positions, tolerances),
    which a stepwise decode was to keep at about 1 ms (review 4)."""
    longest = []

    class Counting:
        def __init__(self, decoder):
            self.decoder = decoder

        def decode(self, raw):
            longest.append(len(raw))
            return self.decoder.decode(raw)

    plain = msgspec.json.decode

    def counting_decode(raw, **kw):
        longest.append(len(raw))
        return plain(raw, **kw)

    key = (m.FollowJointTrajectoryGoal, "points")
    monkeypatch.setattr(msgspec.json, "decode", counting_decode)
    monkeypatch.setitem(stepwise._decoders, key, (
        Counting(msgspec.json.Decoder(m.FollowJointTrajectoryGoal)),
        Counting(msgspec.json.Decoder(list[m.TrajectoryPoint]))))
    zeros = b",".join([b"0"] * 120_000)
    tolerances = b",".join([b'{"name":"joint0"}'] * 12_000)
    point = b'{"positions":[0.5],"time_from_start":1}'
    for raw in (
            b'{"joint_names":["joint0"],"points":[{"positions":[' + zeros +
            b'],"time_from_start":1}]}',
            b'{"joint_names":["joint0"],"path_tolerance":[' + tolerances + b'],"points":[' +
            b",".join([point] * 15_000) + b"]}"):
        assert len(raw) <= keys.MAX_REQUEST_BYTES
        longest.clear()
        try:
            stepwise.decode_stepwise(raw, m.FollowJointTrajectoryGoal, "points")
        except (msgspec.DecodeError, msgspec.ValidationError):
            pass  # refused is as good: the point is how much one call read
        assert max(longest, default=0) <= stepwise.ITEM_MAX + 2, max(longest)


def test_an_upload_of_many_tiny_parts_is_refused_at_max_parts():
    """100,000 parts of one point each were kept (85 MB), and joining them held the GIL
    55 ms, more than the watchdog's 50 ms (review 4)."""
    from plem_runtime.control import goal_uploads as gu

    uploads = gu.Uploads()
    point = big_goal(1).points
    for k in range(gu.MAX_PARTS):
        assert uploads.add(m.GoalPart(upload="u", index=k, joint_names=NAMES,
                                      points=point)).ok
    over = uploads.add(m.GoalPart(upload="u", index=gu.MAX_PARTS, joint_names=NAMES,
                                  points=point))
    assert not over.ok and f"more than {gu.MAX_PARTS} parts" in over.reason
    with pytest.raises(gu.TrajectoryError, match="no such upload"):  # and it is dropped
        uploads.take("u", NAMES)
