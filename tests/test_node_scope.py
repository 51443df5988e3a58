"""The nodes' scaffold (launch.node_scope): a timer for a node's periodic work, and a scope
that releases every declaration in reverse order on exit, even on an error, with the token
withdrawn first and the requests in flight still answered. Real Zenoh sessions on a
loopback router."""

import logging
import threading

import pytest

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.errors import ZenohError
from plem_runtime.launch.node_scope import NodeScope, Timer
from conftest import robot_name, wait_for


@pytest.fixture
def robot(request):
    return robot_name(request)


def alive(bus, robot):
    key = f"plem/{robot}/alive/scoped/*"
    return any(r.ok is not None for r in bus.session.liveliness().get(key, timeout=0.5))


def named_states(bus, timeout=2.0):
    return bus.request(keys.NAMED_STATES, m.EmptyRequest(), timeout=timeout)


REPLY = m.NamedStatesReply(groups={"arm": {"home": {"joint0": 0.0}}})


def test_a_timer_ticks_in_order_and_stops_on_exit():
    ticks, threads = [], set()

    def tick(n):
        ticks.append(n)
        threads.add(threading.current_thread().name)

    with Timer(0.002, tick, name="nodes-tick") as timer:
        wait_for(lambda: len(ticks) >= 5, what="five ticks")
        assert timer.running
    assert not timer.running  # joined, not left behind as a daemon
    seen = len(ticks)
    assert ticks == list(range(1, seen + 1))
    assert threads == {"nodes-tick"}
    timer.stop()  # again: nothing to do
    assert len(ticks) == seen


def test_a_failing_tick_is_logged_and_the_timer_goes_on():
    records, ticks = [], []

    class Keep(logging.Handler):
        def emit(self, record):
            records.append(record.getMessage())

    logger = logging.getLogger("plem.test_node_scope")
    logger.addHandler(Keep())
    logger.propagate = False

    def tick(n):
        ticks.append(n)
        if n == 1:
            raise RuntimeError("the first one breaks")

    with Timer(0.002, tick, name="nodes-flaky", logger=logger):
        wait_for(lambda: len(ticks) >= 3, what="ticks after the failing one")
    assert records[0] == "nodes-flaky failed: the first one breaks"


def test_a_timer_failing_every_tick_does_not_flood_the_log():
    """A joint_states publisher failing at 100 Hz logged 100 warnings a second into the
    node's bounded log queue, which drops lines: the RT driver's own fault lines among them.
    The first failure is logged, then at most one line every REPEAT_LOG_S with the count;
    a tick that works again says so."""
    records, broken = [], {"on": True}

    class Keep(logging.Handler):
        def emit(self, record):
            records.append(record.getMessage())

    logger = logging.getLogger("plem.test_node_scope.flood")
    logger.addHandler(Keep())
    logger.setLevel(logging.INFO)
    logger.propagate = False

    def tick(n):
        if broken["on"]:
            raise RuntimeError("no session")

    with Timer(0.001, tick, name="nodes-broken", logger=logger) as timer:
        wait_for(lambda: timer.failures >= 200, what="200 failed ticks")
        broken["on"] = False
        wait_for(lambda: any("works again" in r for r in records), what="the recovery line")
    assert records[0] == "nodes-broken failed: no session"
    assert len(records) <= 3, records  # the first, perhaps one repeat, the recovery


def test_a_timer_needs_a_positive_period():
    with pytest.raises(ValueError, match="positive"):
        Timer(0.0, lambda n: None, name="nodes-zero")


def test_declarations_are_released_in_reverse_order_even_on_an_error(router, robot):
    order = []
    with Bus.open(robot, connect=[router]) as node, Bus.open(robot, connect=[router]) as peer:
        with pytest.raises(RuntimeError, match="wiring failed"):
            with NodeScope(node) as scope:
                scope.callback(order.append, "first")
                scope.serve(keys.NAMED_STATES, lambda req: REPLY)
                timer = scope.timer(0.005, lambda n: None, name="nodes-status")
                scope.callback(order.append, "last")
                scope.token(keys.ALIVE, component="scoped")
                wait_for(lambda: alive(peer, robot), what="the token")
                assert named_states(peer).groups == REPLY.groups
                raise RuntimeError("wiring failed")
        assert order == ["last", "first"]
        assert not timer.running
        assert not alive(peer, robot)
        with pytest.raises(ZenohError, match="No reply"):  # undeclared, the bus still open
            named_states(peer, timeout=0.5)


def test_the_token_goes_first_and_a_request_in_flight_is_still_answered(router, robot):
    entered, release = threading.Event(), threading.Event()
    answers = []

    def slow(req):
        entered.set()
        release.wait(10.0)
        return REPLY

    with Bus.open(robot, connect=[router]) as node, Bus.open(robot, connect=[router]) as peer:
        scope = NodeScope(node)
        scope.serve(keys.NAMED_STATES, slow)
        scope.token(keys.ALIVE, component="scoped")
        wait_for(lambda: alive(peer, robot), what="the token")
        caller = threading.Thread(target=lambda: answers.append(named_states(peer, 10.0)))
        caller.start()
        assert entered.wait(10.0)
        closing = threading.Thread(target=scope.close)
        closing.start()
        # the token is withdrawn while the handler still runs; the scope waits for it
        wait_for(lambda: not alive(peer, robot), what="the token withdrawn")
        assert closing.is_alive() and not answers
        release.set()
        closing.join(10.0)
        caller.join(10.0)
        assert answers and answers[0].groups == REPLY.groups
