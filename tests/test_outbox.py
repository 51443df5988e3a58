"""The bounded outbox: a control loop never waits on a publish; state samples drop oldest
first when publishing cannot keep up, results never."""

import threading

from conftest import wait_for
from plem_runtime.bus.outbox import Outbox


class StuckBus:
    """publish blocks until released, as a BLOCK-congestion key on a slow link would."""

    def __init__(self):
        self.release = threading.Event()
        self.published = []

    def publish(self, spec, msg, **fields):
        self.release.wait()
        self.published.append((spec, msg))


def test_state_samples_drop_oldest_and_results_are_never_dropped():
    bus = StuckBus()
    box = Outbox(bus, backlog=100)
    box.start()
    for i in range(10_000):  # never blocks, however stuck the publisher is
        box.put("state", i)
    for i in range(3):
        box.put("result", f"r{i}", keep=True)
    assert box.pending() <= 100 + 3 + 1
    assert box.dropped >= 10_000 - 101
    bus.release.set()
    wait_for(lambda: box.pending() == 0, what="the outbox drained")
    box.stop()
    results = [msg for spec, msg in bus.published if spec == "result"]
    states = [msg for spec, msg in bus.published if spec == "state"]
    assert results == ["r0", "r1", "r2"]
    assert states[-1] == 9_999 and len(states) <= 101  # the newest kept, the oldest dropped
