"""The shared-memory layout: documented offsets, the sequence lock under a real concurrent
writer, and the segment lifecycle (create, attach with DOF checks, stale reclaim, removal)."""

import os
import signal
import struct
import subprocess
import sys
import textwrap

import pytest

from plem_runtime.errors import IpcError
from plem_runtime.rt.shm import (
    HEADER_SIZE,
    LAYOUT_VERSION,
    MAGIC,
    SHM_DIR,
    CommandSample,
    Layout,
    Segment,
    StateSample,
    segment_name,
)
from conftest import robot_name


@pytest.fixture
def robot(request):
    name = robot_name(request)
    yield name
    path = SHM_DIR / segment_name(name)
    assert not path.exists(), f"{path} left behind"


def test_layout_matches_the_documented_table():
    for dof, state, command in ((6, 192, 256), (7, 256, 256)):
        lay = Layout(dof)
        assert lay.state_offset == HEADER_SIZE == 128
        assert lay.state_size == state and lay.command_offset == 128 + state
        assert lay.command_size == command and lay.size == 128 + state + command


def test_header_and_blocks_are_where_the_docstring_says(robot):
    with Segment.create(robot, 6, 1000.0) as seg:
        raw = (SHM_DIR / segment_name(robot)).read_bytes()
        magic, version, dof, pid = struct.unpack_from("<QIIQ", raw, 0)
        assert (magic, version, dof, pid) == (MAGIC, LAYOUT_VERSION, 6, os.getpid())
        assert struct.unpack_from("<d", raw, 64)[0] == 1000.0
        seg.state.write(123, 4.5, 7, 1, 2, 3, [1.0] * 6, [2.0] * 6, [3.0] * 6)
        raw = (SHM_DIR / segment_name(robot)).read_bytes()
        off = seg.layout.state_offset
        assert struct.unpack_from("<QQdQIII", raw, off) == (2, 123, 4.5, 7, 1, 2, 3)
        assert struct.unpack_from("<6d", raw, off + 48) == (1.0,) * 6
        assert struct.unpack_from("<6d", raw, off + 48 + 96) == (3.0,) * 6
        seg.command.write(9, 42, 1, [0.5] * 6, [0.0] * 6, [0.0] * 6, [0.0] * 6)
        raw = (SHM_DIR / segment_name(robot)).read_bytes()
        c = seg.layout.command_offset
        assert struct.unpack_from("<QQQI", raw, c) == (2, 9, 42, 1)
        assert struct.unpack_from("<6d", raw, c + 32) == (0.5,) * 6


WRITER = textwrap.dedent("""
    import sys, time
    from plem_runtime.rt.shm import Segment
    seg = Segment.attach(sys.argv[1], 7)
    i = 0
    deadline = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < deadline:
        i += 1
        v = [float(i)] * 7
        seg.command.write(i, i, 1, v, v, v, v)
    seg.close()
    print(i)
""")


def test_seqlock_never_returns_a_torn_read(robot):
    """A second process writes as fast as it can; every accepted read must be consistent:
    all 28 doubles and both counters carry the same value."""
    with Segment.create(robot, 7, 1000.0) as seg:
        writer = subprocess.Popen([sys.executable, "-c", WRITER, robot, "1.5"],
                                  stdout=subprocess.PIPE, text=True)
        sample = CommandSample(7)
        reads = failed = 0
        while writer.poll() is None:
            if seg.command.read(sample):
                reads += 1
                value = float(sample.sequence)
                assert sample.stamp_ns == sample.sequence
                for field in (sample.position, sample.velocity, sample.acceleration,
                              sample.effort):
                    assert all(x == value for x in field), (sample.sequence, field)
            else:
                failed += 1
        written = int(writer.communicate()[0])
        assert writer.returncode == 0 and written > 1000 and reads > 1000


def test_state_read_round_trip(robot):
    with Segment.create(robot, 6, 500.0) as seg:
        seg.state.write(1, 2.0, 3, 4, 0, 1, range(6), [0.5] * 6, [-1.0] * 6)
        out = StateSample(6)
        assert seg.state.read(out)
        assert out.position == tuple(float(i) for i in range(6)) and out.mode == 4


def test_attach_checks_dof_and_version(robot):
    with Segment.create(robot, 6, 1000.0) as seg:
        with pytest.raises(IpcError) as info:
            Segment.attach(robot, 7)
        assert "DOF mismatch" in info.value.title and "6 DOF" in info.value.why
        with Segment.attach(robot, 6) as client:
            client.beat_controller(99)
            assert seg.controller_heartbeat_ns == 99
        # a client leaving never removes the driver's segment
        assert seg.path.exists()
        struct.pack_into("<I", seg.buf, 8, LAYOUT_VERSION + 1)
        with pytest.raises(IpcError) as info:
            Segment.attach(robot, 6)
        assert "layout version" in info.value.title.lower()
        struct.pack_into("<I", seg.buf, 8, LAYOUT_VERSION)


def test_unsupported_dof_is_refused(robot):
    with pytest.raises(IpcError) as info:
        Segment.create(robot, 8, 1000.0)
    assert "custom build" in info.value.how


def test_no_driver(robot):
    with pytest.raises(IpcError) as info:
        Segment.attach(robot, 6)
    assert "No RT driver is running" in info.value.title


def test_a_live_owner_is_never_taken_over(robot):
    with Segment.create(robot, 6, 1000.0):
        with pytest.raises(IpcError) as info:
            Segment.create(robot, 6, 1000.0)
        assert "already has a running RT driver" in info.value.title


OWNER = textwrap.dedent("""
    import sys, time
    from plem_runtime.rt.shm import Segment
    seg = Segment.create(sys.argv[1], 6, 1000.0)
    print("ready", flush=True)
    time.sleep(60)
""")


def test_a_stale_segment_is_reported_and_reclaimed(robot, caplog):
    owner = subprocess.Popen([sys.executable, "-c", OWNER, robot], stdout=subprocess.PIPE,
                             text=True)
    assert owner.stdout.readline().strip() == "ready"
    os.kill(owner.pid, signal.SIGKILL)
    owner.wait()
    path = SHM_DIR / segment_name(robot)
    assert path.exists()  # left behind by the killed owner
    with pytest.raises(IpcError) as info:
        Segment.attach(robot, 6)
    assert "not running" in info.value.title
    import logging
    log = logging.getLogger("test")
    with caplog.at_level(logging.WARNING):
        with Segment.create(robot, 6, 1000.0, log=log) as seg:
            assert seg.owner_pid == os.getpid()
    assert "reclaiming stale shared-memory segment" in caplog.text


def test_garbage_file_is_reclaimed(robot):
    path = SHM_DIR / segment_name(robot)
    path.write_bytes(b"junk")
    with Segment.create(robot, 7, 1000.0) as seg:
        assert seg.dof == 7


def test_close_releases_everything_and_is_idempotent(robot):
    seg = Segment.create(robot, 6, 1000.0)
    sample = StateSample(6)
    seg.state.read(sample)
    seg.close()
    seg.close()
    assert not seg.path.exists()


DIES_MID_WRITE = textwrap.dedent("""
    import os, sys
    from plem_runtime.rt.shm import Segment
    seg = Segment.attach(sys.argv[1], 6)
    seg.command.write(1, 1, 1, [0.1] * 6, [0.0] * 6, [0.0] * 6, [0.0] * 6)
    i = seg.command._seq
    seg.words[i] = seg.words[i] + 1  # the first of the two stores of a write, then killed
    os.kill(os.getpid(), 9)
""")


def test_a_writer_killed_mid_write_leaves_no_trap(robot):
    """A controller manager killed between its two stores left seq odd, and the next writer
    continued from it: every later write ended odd, 0 of 1000 reads were accepted and the
    watchdog held the arm until the driver restarted. The next writer's first write heals
    the lock: it ends even, and every read after it is accepted and consistent."""
    with Segment.create(robot, 6, 1000.0) as seg:
        proc = subprocess.run([sys.executable, "-c", DIES_MID_WRITE, robot])
        assert proc.returncode == -signal.SIGKILL
        assert seg.command.seq & 1
        sample = CommandSample(6)
        assert not seg.command.read(sample)  # held by a dead writer
        with Segment.attach(robot, 6) as restarted:
            for k in range(2, 1002):
                restarted.command.write(k, k, 1, [k / 1e4] * 6, [0.0] * 6, [0.0] * 6,
                                        [0.0] * 6)
                assert seg.command.seq % 2 == 0
                assert seg.command.read(sample) and sample.sequence == k
                assert sample.position == (k / 1e4,) * 6


HOLDS_THE_WRITER = textwrap.dedent("""
    import sys, time
    from plem_runtime.rt.shm import Segment
    seg = Segment.attach(sys.argv[1], 6)
    seg.claim_writer()
    print("claimed", flush=True)
    time.sleep(60)
""")


def test_one_writer_per_segment_while_it_lives(robot):
    """Issue 28, item 1: a second launch with the same robot_name (its RT driver refused)
    attached its controller manager to the first robot's segment and wrote into its command
    block: the first arm reversed and froze. The writer's claim is an exclusive lock the
    kernel drops when its process dies: a second writer is refused, naming the live one,
    and a restarted one (after a crash) claims it again."""
    with Segment.create(robot, 6, 1000.0):
        proc = subprocess.Popen([sys.executable, "-c", HOLDS_THE_WRITER, robot],
                                stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "claimed"
            with Segment.attach(robot, 6) as second:
                with pytest.raises(IpcError) as info:
                    second.claim_writer()
                assert f"live process {proc.pid}" in info.value.render()
                assert "robot_name:=" in info.value.render()
            proc.kill()
            proc.wait(10)
            with Segment.attach(robot, 6) as restarted:
                restarted.claim_writer()  # the dead writer's claim went with it
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(10)
            proc.stdout.close()


@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another user needs root")
def test_a_segment_another_user_owns_is_never_attached(robot):
    """Issue 28, item 13, the client's side: a file another user planted (or their own
    driver's) is not this controller manager's to read states from or write commands into."""
    with Segment.create(robot, 6, 1000.0) as seg:
        os.chown(seg.path, 65534, 65534)
        try:
            with pytest.raises(IpcError) as info:
                Segment.attach(robot, 6)
            assert "uid 65534" in info.value.why and "sudo rm" in info.value.how
        finally:
            os.chown(seg.path, 0, 0)


def test_a_stale_temporary_of_a_dead_driver_is_removed(robot):
    """Issue 28, item 10: a driver that died between making its temporary file and linking
    it left .plem_<robot>.tmp-<pid>; the next driver of the robot removes it."""
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = SHM_DIR / f".{segment_name(robot)}.tmp-{dead.pid}"
    stale.write_bytes(b"\0" * 64)
    try:
        with Segment.create(robot, 6, 1000.0):
            assert not stale.exists()
    finally:
        stale.unlink(missing_ok=True)
