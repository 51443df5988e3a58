"""Nobody can starve a command (issue 27.4). The bus: every queryable serves its calls in a
lane of its own, bounded, so that no slow key holds up another and a full one refuses at
once ("busy") instead of queueing for ever. Real Zenoh sessions on a loopback router.
"""

from __future__ import annotations

import threading

import pytest

from conftest import wait_for
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.errors import ZenohError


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
