"""The AI server's parts in process: the safety filter (a property test), the streamer, the
chunk merge, the replay policy's files, and the openpi msgpack-numpy codec."""

import contextlib
import json
import math
import threading
import time

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from plem_runtime.bus import messages as m
from plem_runtime.ai.openpi import packb, unpackb
from plem_runtime.ai.policies import PolicyContext, ReplayPolicy, make_policy
from plem_runtime.ai.runner import merge
from plem_runtime.ai.safety_filter import SafetyFilter
from plem_runtime.ai.streamer import Streamer
from plem_runtime.errors import ConfigError
from plem_runtime.plan import JointPlan
from plem_runtime.control.trajectory import Point, validate
from conftest import free_port, wait_for

JOINTS = [JointPlan(name=f"j{i}", type="revolute", min_position=-2.0, max_position=2.0,
                    max_velocity=2.0, max_acceleration=5.0, max_jerk=50.0) for i in range(3)]
NAMES = [j.name for j in JOINTS]
DT = 1 / 30


def chunk(rows, dt=DT, stamp=100.0, names=NAMES):
    return m.ActionChunk(joint_names=list(names), positions=[list(r) for r in rows], dt=dt,
                         observation_stamp=stamp)


def check(f, c, now=100.01, mode="TRAJECTORY", accepting=True, ref=None, current=None,
          sent=None):
    """``sent``: the stamp of the observation the runner sent (default: the chunk's)."""
    ref = ref or ([0.0] * 3, [0.0] * 3)
    return f.check(c, now=now, mode=mode, accepting=accepting, reference_positions=ref[0],
                   reference_velocities=ref[1], current_positions=current or ref[0],
                   observation_stamp=c.observation_stamp if sent is None else sent)


# --- the safety filter ---------------------------------------------------------------------
values = st.one_of(st.floats(-3.0, 3.0), st.sampled_from([math.nan, math.inf, -math.inf,
                                                          1e9, 2.0001, -2.5]))
smooth = st.floats(-0.004, 0.004)


@st.composite
def hostile_chunks(draw):
    n = draw(st.integers(1, 12))
    start = [draw(st.floats(-1.9, 1.9)) for _ in range(3)]
    rows, q = [], list(start)
    for _ in range(n):
        if draw(st.booleans()):
            q = [x + draw(smooth) for x in q]  # plausible steps
            rows.append(list(q))
        else:
            rows.append([draw(values) for _ in range(3)])  # NaN, jumps, out of range
    return start, rows


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hostile_chunks(), st.sampled_from([None, 0.05, 0.25]))
def test_no_violation_gets_past_the_filter(case, mrt):
    """Whatever a hostile policy sends, the accepted actions are an unmodified prefix that is
    finite, in range, and steps within the velocity and acceleration limits from the
    reference, the first within max_relative_target of the current state."""
    start, rows = case
    f = SafetyFilter(JOINTS, max_relative_target=mrt, max_staleness=0.5)
    res = check(f, chunk(rows), ref=(start, [0.0] * 3))
    k = len(res.positions)
    assert res.positions == rows[:k]
    assert sum(res.rejected.values()) == len(rows) - k
    # one delay for all (a late chunk, re-timed), never earlier than asked
    assert res.delay >= 0
    assert res.times == pytest.approx([100.0 + (i + 1) * DT + res.delay for i in range(k)])
    prev, prev_v = start, [0.0] * 3
    for i, q in enumerate(res.positions):
        joined = i == 0 and res.delay > 0
        for j, (x, joint) in enumerate(zip(q, JOINTS)):
            assert math.isfinite(x) and joint.min_position <= x <= joint.max_position
            if joined:  # reached within the limits in DT + delay
                assert abs(x - prev[j]) / (DT + res.delay) <= joint.max_velocity
            else:
                v = (x - prev[j]) / DT
                assert abs(v) <= joint.max_velocity
                assert abs(v - prev_v[j]) / DT <= joint.max_acceleration
            if i == 0 and mrt is not None:
                assert abs(x - start[j]) <= mrt
        nxt = res.positions[1] if joined and k > 1 else q
        prev_v = [(b - a) / DT for a, b in zip(q, nxt)] if joined else \
            [(x - p) / DT for x, p in zip(q, prev)]
        prev = q


def test_each_rejection_is_counted_with_its_reason():
    f = SafetyFilter(JOINTS, max_relative_target=0.1, max_staleness=0.5)
    ok = [[0.001 * k] * 3 for k in range(1, 4)]
    assert check(f, chunk(ok)).positions == ok
    cases = {
        "joint_names": chunk(ok, names=["j0", "j1", "x"]),
        "size": chunk([[0.0, 0.0]] * 3),
        "bad_dt": chunk(ok, dt=0.0),
        "stale": chunk(ok, stamp=99.0),
        "empty": chunk([]),
    }
    for reason, c in cases.items():
        res = check(f, c)
        assert res.reason == reason and not res.positions, reason
    assert check(f, chunk(ok), mode="HOLD").reason == "mode"
    assert check(f, chunk(ok), accepting=False).reason == "mode"
    assert check(f, chunk(ok), current=[0.5, 0, 0]).reason == "max_relative_target"
    res = check(f, chunk(ok[:1] + [[math.nan, 0, 0]] + ok[1:]))
    assert res.reason == "not_finite" and len(res.positions) == 1
    assert res.rejected == {"not_finite": 1, "truncated": 2}
    assert check(f, chunk([[0.0, 0.0, 2.5]])).reason == "position_limit"
    assert check(f, chunk([[0.0, 0.0, 0.0], [0.0, 0.0, 0.09]])).reason == "velocity_limit"
    # a step inside the chunk beyond the limits is the policy's: it truncates
    res = check(f, chunk([[0.0, 0.0, 0.0], [0.0, 0.0, 0.001], [0.0, 0.0, 0.03]]))
    assert res.reason == "acceleration_limit" and len(res.positions) == 2
    # names in another order are reordered, not rejected
    res = check(f, chunk([[0.003, 0.001, 0.002]], names=["j2", "j0", "j1"]))
    assert res.positions == [[0.001, 0.002, 0.003]]


def test_staleness_and_times_are_the_sent_observations_not_the_policys():
    """A remote policy that stamped its chunk as answering a fresh observation defeated
    max_staleness (issue 27): the filter takes the stamp of the observation the runner sent.
    A chunk that claims an older one is taken at its word (stricter, never looser), and the
    actions' times count from the sent observation whatever the chunk says."""
    f = SafetyFilter(JOINTS, max_relative_target=0.25, max_staleness=0.5)
    ok = [[0.001 * k] * 3 for k in range(1, 4)]
    res = check(f, chunk(ok, stamp=100.95), now=101.0, sent=100.0)  # claims 0.05 s old
    assert res.reason == "stale" and "1.000 s old" in res.detail and not res.positions
    res = check(f, chunk(ok, stamp=100.4), now=100.45, sent=100.0)  # claims the future
    assert res.reason == "" and res.times == pytest.approx([100.0 + k * DT for k in (1, 2, 3)])
    for older in (99.0, -1e9, math.nan):  # claims an older one, or nonsense
        assert check(f, chunk(ok, stamp=older), sent=100.0).reason == "stale", older


def test_a_chunk_of_too_many_actions_is_rejected_whole():
    from plem_runtime.ai.safety_filter import MAX_ACTIONS

    f = SafetyFilter(JOINTS, max_relative_target=0.25, max_staleness=0.5)
    rows = [[0.0] * 3] * (MAX_ACTIONS + 1)
    res = check(f, chunk(rows))
    assert res.reason == "size" and "at most" in res.detail and not res.positions
    assert res.rejected == {"size": MAX_ACTIONS + 1}
    assert len(check(f, chunk(rows[:MAX_ACTIONS])).positions) == MAX_ACTIONS


class NoController:
    """A bus for a Runner whose chunks must never reach the controller."""

    robot = "t"

    def request(self, *args, **kw):
        raise AssertionError(f"sent to the controller: {args}")

    def key(self, spec, **fields):
        return spec.key


def test_the_runner_checks_a_chunk_against_the_observation_it_sent():
    from plem_runtime.ai.runner import Runner

    runner = Runner(NoController(), JOINTS, make_policy("hold", {}, PolicyContext("t", JOINTS)),
                    "lying", m.AiStartRequest(policy="lying", max_staleness=0.5))
    runner.js = m.JointState(stamp=100.0, name=NAMES, position=[0.0] * 3,
                             velocity=[0.0] * 3, effort=[0.0] * 3)
    runner.rs = m.RobotState(stamp=100.0, mode=m.RobotMode.TRAJECTORY, accepting_commands=True)
    sent = runner._observation(runner.js, runner.rs)
    sent = msgspec.structs.replace(sent, stamp=time.time() - 2.0)  # answered 2 s later
    lying = chunk([[0.001 * k] * 3 for k in range(1, 4)], stamp=time.time())
    runner._take(lying, sent, time.time())
    assert runner.rejected == {"stale": 3} and "stale" in runner.last_error


def test_a_late_chunk_is_re_timed_not_rejected():
    """The stream fell behind (the machine was busy): the chunk's first action is further
    from the reference than one dt allows. It keeps every position and its spacing, and is
    delayed by the time-optimal join within the limits."""
    f = SafetyFilter(JOINTS, max_relative_target=0.25, max_staleness=0.5)
    rows = [[0.1 + 0.004 * k, 0.0, 0.0] for k in range(10)]  # 0.1 rad ahead, at 0.12 rad/s
    res = check(f, chunk(rows))
    assert res.reason == "" and res.rejected == {} and res.positions == rows
    assert res.delay > 0.1  # 0.1 rad cannot be covered in one dt
    assert res.times == pytest.approx([100.0 + (k + 1) * DT + res.delay for k in range(10)])
    # the join is the time-optimal one, and nothing faster is within the limits
    vmax = JOINTS[0].max_velocity
    duration, arrival = f.join([0] * 3, [0] * 3, rows[0], rows[1], DT)
    assert 0.1 / vmax <= DT + res.delay <= duration + 1e-9
    assert arrival == pytest.approx([0.004 / DT, 0.0, 0.0])  # at the chunk's own pace
    # meeting the chunk's speed would swing back: the join arrives at rest, and a chunk that
    # asks for full speed where the arm stands still is truncated there
    fast = [[0.001 + 0.05 * k, 0.0, 0.0] for k in range(3)]  # 1.5 rad/s from action 0
    res = check(f, chunk(fast))
    assert res.reason == "acceleration_limit" and res.positions == fast[:1]


# --- the streamer --------------------------------------------------------------------------
def accepted_by_controller(plan, start):
    pts = [Point(p.time_from_start, tuple(p.positions), tuple(p.velocities),
                 tuple(p.accelerations)) for p in plan.points]
    validate(NAMES, pts, {j.name: j for j in JOINTS}, start[0], start_velocities=start[1],
             start_accelerations=start[2], allow_nonzero_end_velocity=False)


def sine(t):
    return [0.3 * math.sin(1.5 * t), 0.2 * math.sin(t), -0.1 * math.sin(2 * t)]


def test_stream_tracks_chains_and_ends_at_rest():
    s = Streamer(JOINTS)
    start = ([0.0] * 3, [0.0] * 3, [0.0] * 3)
    plan = s.plan(0.0, start, [((k + 1) * DT, sine((k + 1) * DT)) for k in range(10)])
    accepted_by_controller(plan, start)
    errors = []
    for _ in range(40):  # a new chunk every ~0.17 s, each planned from the last plan
        now = plan.t0 + 0.17
        t0 = plan.grid_time(now + 0.005)
        state = plan.state_at(t0)
        obs = now - 0.01
        new = s.plan(t0, state, [(obs + (k + 1) * DT, sine(obs + (k + 1) * DT))
                                 for k in range(10)])
        accepted_by_controller(new, state)
        assert new.samples[0][1] == state[0]  # starts exactly where the old one was
        errors += [abs(p[j] - sine(new.t0 + t)[j]) for t, p, _, _ in new.samples[:8]
                   for j in range(3)]
        plan = new
    assert max(errors[60:]) < 2e-3  # after the start-up transient: within 2 mrad
    last = plan.samples[-1]
    assert last[2] == [0.0] * 3 and last[3] == [0.0] * 3  # at rest: a starved stream holds


@pytest.mark.parametrize("late", [-0.019, -0.01, -0.002, 0.0, 0.004, 0.011])
def test_a_joining_goal_is_accepted_by_the_controller_early_or_late(late):
    """A streamed goal joins the running one at one of its samples (its header stamp, LEAD
    ahead); when it reaches the controller ``late`` s after that (negative: before), the
    controller starts it from where the running goal has got to. A start just short of the
    next point made a segment of a fraction of a millisecond, and the goal was rejected for
    acceleration (bench_ai: 120 rejections in a run). Later than about a step is not
    always joinable within the limits: hence the runner's LEAD."""
    from plem_runtime.control.joint_trajectory_controller import JointTrajectoryController
    from plem_runtime.control.trajectory import Trajectory

    s = Streamer(JOINTS)
    rest = ([0.0] * 3, [0.0] * 3, [0.0] * 3)
    old = s.plan(0.0, rest, [((k + 1) * DT, sine((k + 1) * DT)) for k in range(10)])
    running = Trajectory(Point(0.0, *(tuple(x) for x in rest)),
                         [Point(p.time_from_start, tuple(p.positions), tuple(p.velocities),
                                tuple(p.accelerations)) for p in old.points])
    t0 = old.grid_time(0.2 + 0.005)
    new = s.plan(t0, old.state_at(t0), [(0.19 + (k + 1) * DT, [x + 0.05 for x in
                                                                sine(0.19 + (k + 1) * DT)])
                                         for k in range(10)])
    arrived = t0 + late
    start = running.sample(arrived - old.t0)
    joined = validate(NAMES, [Point(p.time_from_start, tuple(p.positions), tuple(p.velocities),
                                    tuple(p.accelerations)) for p in new.points],
                      {j.name: j for j in JOINTS}, start[0], start_velocities=start[1],
                      start_accelerations=start[2], allow_nonzero_end_velocity=False,
                      **JointTrajectoryController._join_args(new.t0, arrived))
    assert joined.point_times()[0] >= 0.01 - 1e-9


def test_after_a_rejected_goal_the_next_starts_on_the_running_one():
    """A rejected goal leaves the running one running: the next plan starts on its path, at
    its velocity. (It started from the measured state at rest instead, while the arm moved,
    and every next goal was rejected too: 120 in a bench_ai run.)"""
    import time

    from plem_runtime.ai.runner import Runner

    class Controller:  # the joint trajectory controller's goal key, in process
        def __init__(self):
            self.goals, self.accept = [], True

        def request(self, spec, goal, **fields):
            self.goals.append(goal)
            return m.GoalReply(accepted=self.accept, goal_id=f"g{len(self.goals)}",
                               reason="" if self.accept else "refused for the test")

    bus = Controller()
    r = Runner(bus, JOINTS, policy=None, policy_name="t", request=m.AiStartRequest(policy="t"))
    try:
        now = time.time()
        r.js = m.JointState(stamp=now, name=NAMES, position=[0.0] * 3, velocity=[0.0] * 3,
                            effort=[0.0] * 3)
        r.queue = [(now + (k + 1) * DT, [0.02 * (k + 1)] * 3) for k in range(20)]
        assert r._send(now)
        running = r.plan
        bus.accept = False
        assert not r._send(now + 0.1)
        assert r.plan is running and not r.goal_done and r.rejected["controller"] > 0
        bus.accept = True
        assert r._send(now + 0.12)
        t0 = bus.goals[-1].stamp
        p, v, _ = running.state_at(t0)
        assert r.plan.samples[0][1] == p and r.plan.samples[0][2] == v
        assert min(v) > 0.1  # joined in motion, not from rest
    finally:
        r._worker.shutdown()


def test_a_goal_late_to_join_is_planned_again_as_far_ahead_as_it_was_late(monkeypatch):
    """A process held up between planning and the reply (SIGSTOPped, a busy CPU) came late
    to join three times over at the same LEAD, and lost its chunk (test_ai_server's replay
    under load, once in a CI run). Each new attempt is planned as far ahead as the last one
    took."""
    from plem_runtime.ai import runner as runner_mod
    from plem_runtime.ai.runner import LEAD, MAX_LEAD, Runner
    from plem_runtime.control.trajectory import JOIN_SEGMENT

    clock = [1000.0]
    monkeypatch.setattr(runner_mod.time, "time", lambda: clock[0])
    held = 0.02  # s each request takes from planning to its reply

    class Controller:  # refuses a goal whose time 0 has passed when it arrives
        def __init__(self):
            self.leads = []

        def request(self, spec, goal, **fields):
            planned = clock[0]
            clock[0] += held
            self.leads.append(goal.stamp - planned)
            if goal.stamp < clock[0]:
                return m.GoalReply(accepted=False, error_code=-1, reason=(
                    f"segment {JOIN_SEGMENT}, joint 'joint0': acceleration 5.571 exceeds "
                    "the limit 5.236 (slow the trajectory down)"))
            return m.GoalReply(accepted=True, goal_id=f"g{len(self.leads)}")

    bus = Controller()
    r = Runner(bus, JOINTS, policy=None, policy_name="t", request=m.AiStartRequest(policy="t"))
    try:
        now = clock[0]
        r.js = m.JointState(stamp=now, name=NAMES, position=[0.0] * 3, velocity=[0.0] * 3,
                            effort=[0.0] * 3)
        r.queue = [(now + (k + 1) * DT, [0.02 * (k + 1)] * 3) for k in range(20)]
        assert r._send(now), bus.leads
        assert bus.leads[0] == pytest.approx(LEAD, abs=1e-9)
        assert LEAD < bus.leads[-1] <= MAX_LEAD and "controller" not in r.rejected
    finally:
        r._worker.shutdown()


def test_stream_that_would_leave_the_range_brakes_inside_it():
    s = Streamer(JOINTS)
    start = ([1.9, 0.0, 0.0], [1.5, 0.0, 0.0], [0.0] * 3)
    plan = s.plan(0.0, start, [(0.5, [1.999, 0.0, 0.0])])
    assert plan.truncated
    assert plan.samples[-1][2] == [0.0] * 3
    # it brakes as hard as the limits allow; ruckig has no position limits, so the plan
    # stops at the first sample that would leave the range and brakes from there
    assert all(abs(v) <= 2.0 for _, _, vs, _ in plan.samples for v in vs)


def test_merge_latest_only_and_weighted_average():
    q = [(1.0, [0.0]), (2.0, [0.0]), (3.0, [0.0])]
    assert merge(q, [2.0, 3.0, 4.0], [[1.0]] * 3, 1.0, "latest_only") == \
        [(1.0, [0.0]), (2.0, [1.0]), (3.0, [1.0]), (4.0, [1.0])]
    out = merge(q, [2.0, 3.0, 4.0], [[1.0]] * 3, 1.0, "weighted_average")
    assert out == [(1.0, [0.0]), (2.0, [pytest.approx(0.7)]), (3.0, [pytest.approx(0.7)]),
                   (4.0, [1.0])]


# --- policies ------------------------------------------------------------------------------
def obs_at(stamp, q=(0.0, 0.0, 0.0)):
    return m.Observation(stamp=stamp, joint_names=NAMES, positions=list(q),
                         velocities=[0.0] * 3, efforts=[0.0] * 3)


def test_replay_plays_csv_and_json_at_their_rate(tmp_path):
    ctx = PolicyContext("t", JOINTS)
    csv = tmp_path / "rec.csv"
    csv.write_text("time,j2,j0,j1\n" + "".join(f"{0.1 * k},{k},{-k},{2 * k}\n"
                                                for k in range(11)))
    p = ReplayPolicy({"file": str(csv), "chunk_size": 3}, ctx)
    assert p.dt == pytest.approx(0.1)
    c = p.infer(obs_at(50.0))
    assert c.positions == [pytest.approx([-k, 2 * k, k]) for k in (1, 2, 3)]
    c = p.infer(obs_at(50.25))  # between samples: interpolated at the action's own time
    assert c.positions[0] == pytest.approx([-3.5, 7.0, 3.5])
    assert p.infer(obs_at(52.0)).positions[-1] == pytest.approx([-10, 20, 10])  # holds
    js = tmp_path / "rec.json"
    js.write_text(json.dumps({"joint_names": NAMES, "dt": 0.05,
                              "positions": [[0.01 * k] * 3 for k in range(5)]}))
    p = make_policy("replay", {"file": str(js), "chunk_size": 2, "loop": True}, ctx)
    assert p.infer(obs_at(7.0)).positions == [pytest.approx([0.01] * 3),
                                              pytest.approx([0.02] * 3)]


@pytest.mark.parametrize("text,why", [
    ("time,j0,j1\n0,1,2\n", "lacks joints"),
    ("time,j0,j1,j2\n0,1,2\n", "3 values for 4 columns"),
    ("time,j0,j1,j2\n0,1,2,x\n", "not all numbers"),
    ("time,j0,j1,j2\n0,1,2,3\n0,1,2,3\n", "increase strictly"),
])
def test_replay_file_errors_say_what_to_fix(tmp_path, text, why):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        ReplayPolicy({"file": str(f)}, PolicyContext("t", JOINTS))
    assert why in info.value.title + info.value.why


def test_replay_reads_only_a_bounded_regular_file(tmp_path):
    """ai/start with params {"file": "/dev/zero"} got no reply, and the AI server grew to
    3 GB in 6 s (issue 18)."""
    import os

    from plem_runtime.recordings.recording import MAX_RECORDING_BYTES

    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)  # opening it to read would block until a writer came
    big = tmp_path / "big.csv"
    with open(big, "wb") as f:
        f.truncate(MAX_RECORDING_BYTES + 1)
    for path, why in [("/dev/zero", "not a regular file"), (fifo, "not a regular file"),
                      (tmp_path, "not a regular file"), (big, "MiB"),
                      (tmp_path / "none.csv", "No such file")]:
        with pytest.raises(ConfigError) as info:
            ReplayPolicy({"file": str(path)}, PolicyContext("t", JOINTS))
        assert why in info.value.why, (path, info.value.why)
    bad_json = tmp_path / "bad.json"
    for text in ['{"joint_names": ["j0"], "points": 5}', '{"joint_names": ["j0"], '
                 '"points": [{"positions": [1]}]}', "[" * 100000]:
        bad_json.write_text(text)
        with pytest.raises(ConfigError):
            ReplayPolicy({"file": str(bad_json)}, PolicyContext("t", JOINTS))


def test_policy_parameters_are_typed():
    with pytest.raises(ConfigError) as info:
        make_policy("hold", {"chunk_sise": 3}, PolicyContext("t", JOINTS))
    assert "chunk_size" in info.value.what
    with pytest.raises(Exception) as info:
        make_policy("no_such_policy", {}, PolicyContext("t", JOINTS))
    assert "hold" in str(getattr(info.value, "why", info.value))
    for kind in ("remote_zenoh", "remote_openpi"):  # the caller's wait is capped
        for timeout in (1e6, 0, -1):
            with pytest.raises(ConfigError) as info:
                make_policy(kind, {"name": "x", "timeout": timeout} if kind == "remote_zenoh"
                            else {"timeout": timeout}, PolicyContext("t", JOINTS))
            assert "timeout" in info.value.why, (kind, timeout)


def test_msgpack_numpy_matches_openpi():
    obs = {"observation/state": np.arange(6, dtype=np.float32),
           "observation/image": np.zeros((4, 5, 3), dtype=np.uint8), "prompt": "pick",
           "n": np.int64(3)}
    back = unpackb(packb(obs))
    assert back["observation/state"].dtype == np.float32
    assert back["observation/state"].tolist() == list(range(6))
    assert back["observation/image"].shape == (4, 5, 3)
    assert back["prompt"] == "pick" and back["n"] == 3
    raw = packb({"a": np.ones(2, dtype="<f4")})
    import msgpack
    plain = msgpack.unpackb(raw)  # the wire format openpi-client reads
    assert plain["a"][b"__ndarray__"] is True and plain["a"][b"dtype"] == "<f4"
    assert plain["a"][b"shape"] == [2]


# --- a peer's arrays: numeric only, sized by their shape (issue 27) ------------------------
def ndarray_frame(data=b"\x00" * 8, dtype="<f4", shape=(2,)) -> bytes:
    import msgpack

    return msgpack.packb({"observation/state": {b"__ndarray__": True, b"data": data,
                                                 b"dtype": dtype, b"shape": list(shape)
                                                 if isinstance(shape, tuple) else shape}})


HOSTILE_ARRAYS = [
    ("object", dict(dtype="|O", data=b"\x01" * 16), "not allowed"),
    ("object by name", dict(dtype="object", data=b"\x01" * 16), "not allowed"),
    ("void", dict(dtype="|V4"), "not allowed"),
    ("unicode", dict(dtype="<U1"), "not allowed"),
    ("bytes", dict(dtype="|S4"), "not allowed"),
    ("datetime", dict(dtype="<M8[s]", data=b"\x00" * 16), "not allowed"),
    ("complex", dict(dtype="<c8", data=b"\x00" * 16), "not allowed"),
    ("record", dict(dtype="f4,i4", data=b"\x00" * 16), "not allowed"),
    ("sub-array", dict(dtype="(2,)f4", data=b"\x00" * 16), "not allowed"),
    ("not a dtype", dict(dtype="nonsense"), "not a numpy dtype"),
    ("dtype a number", dict(dtype=5), "as text"),
    ("dtype a list", dict(dtype=[["a", "<f4"]]), "as text"),
    ("dtype very long", dict(dtype="<f4" + " " * 100), "as text"),
    ("too few bytes", dict(shape=(4,)), "8 bytes for shape [4]"),
    ("too many bytes", dict(shape=(1,)), "8 bytes for shape [1]"),
    ("negative extent", dict(shape=(-2,)), "extents"),
    ("huge extents", dict(data=b"", shape=(2 ** 62, 2 ** 62)), "extents"),
    ("zero with a huge one", dict(data=b"", shape=(0, 2 ** 40)), "extents"),
    ("too many dimensions", dict(data=b"\x00" * 4, shape=(1,) * 40), "extents"),
    ("shape a number", dict(shape=2), "extents"),
    ("shape of text", dict(shape=["2"]), "extents"),
    ("shape of bools", dict(shape=[True, True]), "extents"),
    ("data text", dict(data="\x00" * 8), "bytes, not"),
]


@pytest.mark.parametrize("case,frame,why", HOSTILE_ARRAYS, ids=[c for c, _, _ in HOSTILE_ARRAYS])
def test_a_peers_array_is_numeric_and_sized_by_its_shape(case, frame, why):
    """np.ndarray(buffer=..., dtype='|O') made object pointers of a client's bytes: one
    frame killed the AI server with SIGSEGV."""
    from plem_runtime.ai.arrays import ArrayError

    with pytest.raises(ArrayError, match=why.replace("[", r"\[").replace("]", r"\]")):
        unpackb(ndarray_frame(**frame))


def test_a_peers_scalar_is_numeric():
    import msgpack

    from plem_runtime.ai.arrays import ArrayError

    def scalar(data, dtype):
        return unpackb(msgpack.packb({"n": {b"__npgeneric__": True, b"data": data,
                                            b"dtype": dtype}}))["n"]
    assert scalar(3, "<i8") == 3 and scalar(2.5, "<f4") == np.float32(2.5)
    for data, dtype in ((b"\x00" * 8, "|O"), ("x", "<f8"), ([1, 2], "<f8"), (300, "|i1"),
                        (1, "<M8[s]")):
        with pytest.raises(ArrayError):
            scalar(data, dtype)


def test_numeric_arrays_in_any_byte_order_are_read_and_bools_normalised():
    big = np.arange(3, dtype=">f4")
    back = unpackb(packb({"a": big}))["a"]
    assert back.dtype == np.dtype(">f4") and back.tolist() == [0.0, 1.0, 2.0]
    flags = unpackb(ndarray_frame(data=b"\x00\x01\x07", dtype="|b1", shape=(3,)))
    assert flags["observation/state"].tolist() == [False, True, True]
    empty = unpackb(ndarray_frame(data=b"", shape=(0, 6)))["observation/state"]
    assert empty.shape == (0, 6)


def test_sensor_arrays_and_extras_are_numeric_too():
    from plem_runtime.ai.arrays import ArrayError
    from plem_runtime.ai.policies import from_array, to_array

    good = to_array(np.ones((2, 3), dtype=np.uint8))
    assert from_array(good).shape == (2, 3)
    for bad in (m.Array(dtype="|O", shape=[2], data=b"\x00" * 16),
                m.Array(dtype="<f4", shape=[3], data=b"\x00" * 8)):
        with pytest.raises(ArrayError):
            from_array(bad)
    with pytest.raises(ArrayError):
        to_array(np.array(["a", 1], dtype=object))


@contextlib.contextmanager
def hostile_policy_server(metadata: bytes, reply: bytes):
    """A WebSocket server in a thread that sends ``metadata`` on connect and ``reply`` to
    every frame: a policy server that is not what it should be."""
    import asyncio
    import threading

    from websockets.asyncio.server import serve

    async def handler(ws):
        await ws.send(metadata)
        async for _ in ws:
            await ws.send(reply)

    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    started = threading.Event()
    port = free_port()

    async def main():
        async with serve(handler, "127.0.0.1", port):
            started.set()
            await stop.wait()
    thread = threading.Thread(target=lambda: loop.run_until_complete(main()), daemon=True)
    thread.start()
    assert started.wait(10)
    try:
        yield f"ws://127.0.0.1:{port}"
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(10)
        loop.close()


def test_a_policy_servers_hostile_reply_is_a_policy_error():
    """remote_openpi's client reads the server's frames with the same decoder: a malicious
    policy server must not crash the robot's AI server either."""
    import msgpack

    from plem_runtime.ai.openpi import OpenpiClient, OpenpiError
    from plem_runtime.ai.policies import PolicyError, RemoteOpenpiPolicy

    objects = msgpack.packb({"actions": {b"__ndarray__": True, b"data": b"\x01" * 48,
                                         b"dtype": "|O", b"shape": [6]}})
    obs = m.Observation(stamp=1.0, joint_names=NAMES, positions=[0.0] * 3,
                        velocities=[0.0] * 3, efforts=[0.0] * 3)
    with hostile_policy_server(packb({"policy": "x"}), objects) as uri:
        client = OpenpiClient(uri)
        with pytest.raises(OpenpiError, match="not allowed"):
            client.infer({"observation/state": np.zeros(3, dtype=np.float32)})
        client.close()
        policy = RemoteOpenpiPolicy({"uri": uri}, PolicyContext("t", JOINTS))
        with pytest.raises(PolicyError):
            policy.infer(obs)
        policy.close()
    with hostile_policy_server(packb({"policy": "x"}), packb({"actions": ["a", "b"]})) as uri:
        policy = RemoteOpenpiPolicy({"uri": uri}, PolicyContext("t", JOINTS))
        with pytest.raises(PolicyError, match="actions"):
            policy.infer(obs)
        policy.close()
    with hostile_policy_server(packb([1, 2]), packb({"actions": [[0.0] * 3]})) as uri:
        with pytest.raises(OpenpiError, match="metadata"):
            OpenpiClient(uri).infer({"observation/state": np.zeros(3, dtype=np.float32)})


# --- the openpi server: origins, frames and connections (issue 27) -------------------------
@contextlib.contextmanager
def openpi_server(**kw):
    """An OpenpiServer in a thread, answering a hold of the state it is sent."""
    import asyncio
    import threading

    from plem_runtime.ai.openpi import OpenpiServer

    def infer(obs):
        return {"actions": np.tile(np.asarray(obs["observation/state"], np.float32), (2, 1))}

    port = free_port()
    server = OpenpiServer(infer, {"policy": "test"}, port=port, **kw)
    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    started = threading.Event()
    thread = threading.Thread(target=lambda: loop.run_until_complete(
        server.serve(stop, started.set)), daemon=True)
    thread.start()
    assert started.wait(10)
    try:
        yield server, f"ws://127.0.0.1:{port}"
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(10)
        loop.close()


def http_get(port, path, **headers):
    """(status, body) of a plain GET to 127.0.0.1:``port`` with exactly these headers (a
    page rebinding its name to 127.0.0.1 sends its own Host)."""
    import http.client

    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.putrequest("GET", path, skip_host="Host" in headers)
        for name, value in headers.items():
            conn.putheader(name, value)
        conn.endheaders()
        reply = conn.getresponse()
        return reply.status, reply.read().decode()
    finally:
        conn.close()


def refused(uri, **kw):
    """The HTTP status and body a handshake to ``uri`` is refused with."""
    import websockets.sync.client as wsc
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus) as info:
        wsc.connect(uri, **kw).close()
    return info.value.response.status_code, info.value.response.body.decode()


def test_the_openpi_server_refuses_a_foreign_origin():
    """A page in a browser on the robot PC is a stranger: it may not use the policy server
    (browsers let any page open a WebSocket anywhere; only Origin says where it came from)."""
    import websockets.sync.client as wsc

    with openpi_server() as (server, uri):
        status, body = refused(uri, origin="http://evil.example.com")
        assert status == 403 and "not allowed" in body and "origins" in body
        assert http_get(server.port, "/healthz", Host="evil.example.com")[0] == 421
        assert http_get(server.port, "/healthz") == (200, "OK\n")
        for origin in (None, f"http://127.0.0.1:{server.port}",
                       f"http://localhost:{server.port}"):
            with wsc.connect(uri, origin=origin) as ws:
                assert unpackb(ws.recv(5))["policy"] == "test"
    with openpi_server(origins=["http://ui.example.com"]) as (server, uri):
        with wsc.connect(uri, origin="http://ui.example.com") as ws:
            assert unpackb(ws.recv(5))["policy"] == "test"


def test_the_openpi_server_bounds_frames_and_connections():
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    from plem_runtime.ai.openpi import MAX_FRAME_BYTES, OpenpiServer

    assert OpenpiServer(dict, {}).max_message_bytes == MAX_FRAME_BYTES <= 16 * 2 ** 20
    with openpi_server(max_connections=2, max_message_bytes=1024) as (server, uri), \
            contextlib.ExitStack() as stack:
        first = wsc.connect(uri).__enter__()
        second = stack.enter_context(wsc.connect(uri))
        status, body = refused(uri)
        assert status == 503 and "at most 2" in body
        first.__exit__(None, None, None)
        third = stack.enter_context(wait_for(lambda: _connect_or_none(uri),
                                             what="a slot given back"))
        third.recv(5)
        third.send(packb({"observation/state": np.zeros(1000, np.float32)}))  # 4 kB
        with pytest.raises(ConnectionClosed) as info:
            while True:
                third.recv(5)
        assert info.value.rcvd.code == 1009
        second.recv(5)
        second.send(packb({"observation/state": np.zeros(3, np.float32)}))
        assert unpackb(second.recv(5))["actions"].shape == (2, 3)


def _connect_or_none(uri):
    import websockets.sync.client as wsc
    from websockets.exceptions import InvalidStatus

    try:
        return wsc.connect(uri)
    except InvalidStatus:
        return None


class RecordingBus:
    """A bus for a Runner in process: its subscriptions get nothing (the test sets the
    states), goals are accepted, every request is recorded."""

    robot = "t"

    def __init__(self) -> None:
        self.requests: list = []

    def subscribe(self, spec, callback, **fields):
        return self

    def undeclare(self) -> None:
        pass

    def key(self, spec, **fields):
        return spec.key

    def request(self, spec, req, **kw):
        from plem_runtime.bus import keys

        self.requests.append(req)
        return m.GoalReply(accepted=True, goal_id=f"g{len(self.requests)}") \
            if spec is keys.FJT_GOAL else m.Ack(ok=True)


def test_ai_stop_cancels_the_goal_at_once_even_while_the_policy_hangs():
    """ai/stop waited for the inference in flight (as long as the policy's timeout, which the
    caller chose) before it cancelled the streamed goal: the arm went on meanwhile."""
    import threading

    from plem_runtime.ai.runner import Runner

    gate, calls = threading.Event(), []

    class Hanging:
        metadata: dict = {}

        def reset(self):
            pass

        def infer(self, obs):
            calls.append(obs)
            if len(calls) > 1:
                gate.wait(30)  # a remote policy that stopped answering
            return m.ActionChunk(joint_names=list(obs.joint_names),
                                 positions=[list(obs.positions)] * 10, dt=DT,
                                 observation_stamp=obs.stamp)

    bus = RecordingBus()
    runner = Runner(bus, JOINTS, Hanging(), "hanging", m.AiStartRequest(policy="hanging"))
    runner.js = m.JointState(stamp=time.time(), name=NAMES, position=[0.0] * 3,
                             velocity=[0.0] * 3, effort=[0.0] * 3)
    runner.rs = m.RobotState(stamp=time.time(), mode=m.RobotMode.TRAJECTORY,
                             accepting_commands=True)
    runner.start()
    try:
        wait_for(lambda: len(calls) > 1 and runner.goal_id, what="a goal, then a hung call")
        goal = runner.goal_id
        stopper = threading.Thread(target=runner.stop)
        stopper.start()
        wait_for(lambda: any(isinstance(r, m.CancelRequest) and r.goal_id == goal
                             for r in bus.requests), what="the goal cancelled")
        stopper.join(10)
        assert not stopper.is_alive() and not gate.is_set()  # stopped, the policy still hung
        assert runner.state == "stopped"
    finally:
        gate.set()


def test_a_stream_ruckig_cannot_plan_is_truncated_not_a_crash():
    """The streamer caught only RuckigError: ruckig 0.19.4 raises ValueError for a result
    its enum lacks (-101, a trajectory longer than ~7600 s, here: limits at 1e-5 of the
    joints'), and its braking plan caught nothing. Any ruckig failure truncates the plan
    and brakes; the planning never raises."""
    from plem_runtime.ai.streamer import Streamer
    from plem_runtime.description.loader import load
    from plem_runtime.launch.description_to_plan import joints_from

    joints = joints_from(load("indy7_v2_description")[0])
    s = Streamer(joints, margin=1e-5)
    start = ([j.initial for j in joints], [0.0] * 6, [0.0] * 6)
    plan = s.plan(100.0, start, [(100.5, [j.initial + 3.0 * (-1) ** i
                                          for i, j in enumerate(joints)])])
    assert plan.truncated
    assert plan.samples[-1][2] == [0.0] * 6


def test_replay_reads_only_a_bounded_bag(tmp_path):
    """A bag named by ai/start is a peer's choice too: a FIFO among its files, or more
    than the bound, is refused before the bag is read."""
    import os

    from plem_runtime.recordings.recording import MAX_RECORDING_BYTES

    fifo_bag = tmp_path / "fifo"
    fifo_bag.mkdir()
    (fifo_bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    os.mkfifo(fifo_bag / "fifo.mcap")  # reading it would block until a writer came
    big_bag = tmp_path / "big"
    big_bag.mkdir()
    (big_bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    with open(big_bag / "big.mcap", "wb") as f:
        f.truncate(MAX_RECORDING_BYTES + 1)
    # the files the reader opens are those metadata.yaml names, whatever their suffix: a
    # FIFO named there blocked the AI server's start (and its lock) for ever
    named_fifo = _recorded_bag(tmp_path / "named_fifo")
    meta = named_fifo / "metadata.yaml"
    meta.write_text(meta.read_text().replace("named_fifo.mcap", "pipe.db"))
    (named_fifo / "named_fifo.mcap").unlink()
    os.mkfifo(named_fifo / "pipe.db")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  relative_file_paths: [../big/big.mcap]\n")
    bomb = tmp_path / "bomb"  # 1 KB of aliases that would expand to 10^9 names
    bomb.mkdir()
    (bomb / "metadata.yaml").write_text(
        "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
            f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
            for p, c in zip("abcdefgh", "bcdefghi"))
        + "rosbag2_bagfile_information:\n  relative_file_paths: *i\n")
    zero = tmp_path / "zero"
    zero.mkdir()
    (zero / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (zero / "zero.mcap").symlink_to("/dev/zero")
    for path, why in [(fifo_bag, "not a regular file"), (big_bag, "MiB"),
                      (named_fifo, "not a regular file"), (outside, "not a file of the bag"),
                      (zero, "not a regular file"), (bomb, "not a rosbag2 metadata")]:
        got: list = []

        def start(path=path):
            try:
                ReplayPolicy({"file": str(path)}, PolicyContext("t", JOINTS))
            except Exception as exc:  # noqa: BLE001 - judged below
                got.append(exc)
        reader = threading.Thread(target=start, daemon=True)  # one that blocks is a failure
        reader.start()
        reader.join(30)
        assert got and isinstance(got[0], ConfigError), (path, got or "blocked")
        assert why in got[0].why, (path, got[0].why)


def _recorded_bag(path):
    """A bag as plem record writes it: five joint states."""
    import time as _time

    from plem_runtime.bus import messages as msgs
    from plem_runtime.recordings.bag_files import BagWriter
    from plem_runtime.ros2 import topics

    writer = BagWriter(path, robot="r1", latched=topics.latched_bag_names())
    for i in range(5):
        js = msgs.JointState(stamp=1.0 + i * 0.01, name=[j.name for j in JOINTS],
                             position=[0.0] * len(JOINTS), velocity=[0.0] * len(JOINTS),
                             effort=[0.0] * len(JOINTS))
        writer.write("/joint_states", topics.JOINT_STATES.type,
                     topics.JOINT_STATES.convert("r1", js), _time.time_ns())
    writer.close()
    return path
