"""The Python client reads what anyone on the network may put on the robot's keys: other
people's bytes never raise out of it (issue 18)."""

import time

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
